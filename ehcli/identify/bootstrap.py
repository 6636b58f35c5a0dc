"""A bootstrap over recording segments: intervals that do not assume white residuals.

Each fitted recording's compared samples are cut into ``segments``
contiguous segments (every channel at the same times). A resample draws as
many segments, with replacement, per recording (a block bootstrap,
Kuensch 1989: a residual's correlation with its neighbours, a model error's
signature, stays inside its segment), and the fit is redone on it: the
weighted least squares with each sample counted as often as its segment was
drawn. The refits start at the optimum and take Gauss-Newton steps with the
Jacobian of the optimum, every resample's candidate of a step run as one set
of batches, until the steps are below :data:`TOLERANCE` (or
:data:`ITERATIONS`). The interval of each key is the percentile interval of
its refitted values at the table's level.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ehcli.identify.evaluate import PENALTY_RESIDUAL, Evaluator
from ehcli.identify.problem import IdentifyProblem
from ehcli.identify.search import Fit, Say
from ehcli.identify.uncertainty import value_at

__all__ = ["ITERATIONS", "TOLERANCE", "Bootstrap", "bootstrap", "segment_counts"]

#: Gauss-Newton steps of a refit at most.
ITERATIONS = 8
#: A refit has converged when no key moves more than this in the unit box.
TOLERANCE = 1e-7


@dataclass
class Bootstrap:
    """The refitted values of every resample, and each key's percentile interval."""

    keys: list[str]
    values: np.ndarray  # (resamples, p)
    low: dict[str, float]
    high: dict[str, float]
    se: dict[str, float]  # the refitted values' standard deviation
    iterations: int
    converged: bool


def segment_counts(evaluator: Evaluator, segments: int, rng: np.random.Generator) -> np.ndarray:
    """How often each residual counts in one resample, shape ``(samples,)``.

    Per fitted recording: its window's time axis in ``segments`` equal parts,
    ``segments`` of them drawn with replacement; each sample counts as often
    as its part was drawn.
    """
    counts: list[np.ndarray] = []
    for blocks in evaluator.by_recording:
        window = np.zeros(blocks[0].window.size, dtype=bool)
        for block in blocks:
            window |= block.window
        times = np.flatnonzero(window)
        part = np.minimum((np.arange(times.size) * segments) // max(times.size, 1), segments - 1)
        drawn = np.bincount(rng.integers(0, segments, segments), minlength=segments)
        weight_at = np.zeros(window.size)
        weight_at[times] = drawn[part]
        counts.extend(weight_at[block.window] for block in blocks)
    return np.concatenate(counts)


def bootstrap(
    problem: IdentifyProblem,
    evaluator: Evaluator,
    result: Fit,
    resamples: int,
    say: Say = lambda line: None,
) -> Bootstrap:
    """Refit ``resamples`` block resamples of the recordings (the module's docstring).

    Parameters
    ----------
    problem : IdentifyProblem
    evaluator : Evaluator
        With the fit's weights.
    result : Fit
        The fit on the whole recordings: its optimum and Jacobian.
    resamples : int
    say : callable
        Told a line per Gauss-Newton step.
    """
    keys = list(problem.keys)
    free = [keys.index(k) for k in result.free]
    rng = np.random.default_rng(np.random.SeedSequence([problem.table.seed, 29]))
    counts = np.stack(
        [segment_counts(evaluator, problem.table.segments, rng) for _ in range(resamples)]
    )
    jacobian = result.jacobian
    scale = evaluator.scale()
    points = np.repeat(result.z[free][None, :], resamples, axis=0)
    converged = False
    iterations = 0
    for iterations in range(1, ITERATIONS + 1):
        full = []
        for zf in points:
            z = result.z.copy()
            z[free] = zf
            full.append(problem.values(z))
        raws = evaluator.residuals(full)
        moved = 0.0
        for b, raw in enumerate(raws):
            r = raw * scale
            r = np.where(np.isfinite(r), r, PENALTY_RESIDUAL)
            w = counts[b]
            # Gauss-Newton with the optimum's Jacobian: (J' W J) dz = -J' W r
            normal = jacobian.T @ (w[:, None] * jacobian)
            step = np.linalg.lstsq(normal, -(jacobian.T @ (w * r)), rcond=None)[0]
            new = np.clip(points[b] + step, 0.0, 1.0)
            moved = max(moved, float(np.max(np.abs(new - points[b]))) if new.size else 0.0)
            points[b] = new
        say(f"bootstrap step {iterations}: {resamples} resamples, largest move {moved:.3g}")
        if moved < TOLERANCE:
            converged = True
            break
    values = np.array(
        [[value_at(problem.keys[keys[j]], zf[i]) for i, j in enumerate(free)] for zf in points]
    )
    tail = 50.0 * (1.0 - problem.table.level)
    low = np.percentile(values, tail, axis=0) if len(values) else np.full(len(free), np.nan)
    high = np.percentile(values, 100.0 - tail, axis=0) if len(values) else low
    sd = np.std(values, axis=0, ddof=1) if len(values) > 1 else np.full(len(free), np.nan)
    names = result.free
    return Bootstrap(
        names,
        values,
        dict(zip(names, map(float, low), strict=True)),
        dict(zip(names, map(float, high), strict=True)),
        dict(zip(names, map(float, sd), strict=True)),
        iterations,
        converged,
    )
