"""The fit: a batched CMA-ES search, then least squares with batched finite differences.

All in the keys' unit box (:class:`ehcli.tune.spec.KeyRange`, bounds and log
scales as in ``[tune]``):

1. **Checks at the start point** (one set of batches): the command's sign
   (the plant driven by ``-u`` must not reproduce the recording better), and
   each key's visibility: from the central-difference Jacobian in units of
   each channel's noise, a key whose interval alone would span its bounds
   is *held* at its start, not fitted to noise (:func:`~ehcli.identify.uncertainty.unseen`).
2. **CMA-ES** (``method`` ``cmaes`` or ``cmaes+lsq``): pycma's ask and tell,
   each generation one set of batches through the runner, the cost from the
   cases' rows (:meth:`Evaluator.costs`); the start point runs in generation 0.
3. **Least squares** (``lsq`` or ``cmaes+lsq``): scipy's ``least_squares``
   (trust-region reflective, bounded to the box) on the weighted residuals,
   its Jacobian by central differences, all 2p points one set of batches.
   With ``weights = "noise"`` the channels are then re-weighted by the rms
   of their residuals (the noise the fit leaves) and the fit refined.
4. **Uncertainty** (:mod:`ehcli.identify.uncertainty`) from the Jacobian at
   the optimum; a key whose interval spans its bounds (it trades off
   against another, or the data barely see it) is held and the rest refit.
5. **Bootstrap** on request (:mod:`ehcli.identify.bootstrap`).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ehcli.analysis.fit import noise_level
from ehcli.config.identify import CHANNELS
from ehcli.errors import UserError
from ehcli.identify.evaluate import PENALTY_RESIDUAL, Evaluator
from ehcli.identify.problem import IdentifyProblem, negated
from ehcli.identify.uncertainty import Uncertainty, from_jacobian, unseen
from ehcli.tune.cmaes import default_population, unit_box_cmaes

__all__ = ["STEP", "Checked", "Fit", "Say", "Stage", "check_start", "fit"]

#: Central-difference step in the unit box (a key's range is 1): large enough to step
#: over the small kinks friction's stick events put in the cost (a stick starts on a
#: substep), small enough that the differences' own error, O(STEP^2), is nil.
STEP = 1e-2
#: Least squares is started again from where it stopped at most this many times.
RESTARTS = 3
#: The plant driven by -u reproducing the recording this much better: a reversed sign.
SIGN_RATIO = 0.5
#: Least squares' tolerances on the cost, the step and the gradient (scipy's ftol, xtol,
#: gtol): relative; a change of 1e-6 of the cost is far below what the noise lets one tell
TOLERANCE = 1e-6
#: A key this close to a bound (unit box) is reported there.
AT_BOUND = 1e-6

#: Told what the fit does, one line at a time (the CLI prints them).
Say = Callable[[str], None]


@dataclass
class Stage:
    """One stage of the fit: what it ran and how it ended."""

    name: str
    evaluations: int  # candidates
    cost: float  # the weighted sum of squares it ended at
    converged: bool
    message: str
    seconds: float = 0.0


@dataclass
class Fit:
    """The fitted keys, those held, the uncertainty, and how the search went."""

    z: np.ndarray  # every key's unit coordinate
    values: dict[str, float]  # every key's value (held ones at their start)
    free: list[str]  # the keys fitted
    held: dict[str, str]  # key -> why it was held
    at_bound: dict[str, str]  # key -> "low" or "high"
    uncertainty: Uncertainty | None
    jacobian: np.ndarray  # (N, p) weighted residuals' dr/dz at the optimum, free keys
    residuals: np.ndarray  # (N,) weighted residuals at the optimum
    weights: dict[str, float]  # channel -> the divisor of its residuals (SI)
    noise: dict[str, float]  # channel -> the noise estimated from the recordings (SI)
    stages: list[Stage] = field(default_factory=list)
    trials: list[dict[str, Any]] = field(default_factory=list)  # every CMA-ES evaluation

    @property
    def converged(self) -> bool:
        """Whether the last stage converged."""
        return bool(self.stages) and self.stages[-1].converged

    @property
    def cost(self) -> float:
        """The weighted sum of squares at the end."""
        return float(self.residuals @ self.residuals)


class _Residuals:
    """The weighted residuals of the free keys' unit coordinates, and their Jacobian.

    Holds the other keys at ``z`` and runs every point of a call as one set
    of batches.
    """

    def __init__(
        self, problem: IdentifyProblem, evaluator: Evaluator, z: np.ndarray, free: list[int]
    ):
        self.problem, self.evaluator = problem, evaluator
        self.z, self.free = z.copy(), list(free)
        self.scale = evaluator.scale()
        self.evaluations = 0

    def full(self, zf: np.ndarray) -> np.ndarray:
        z = self.z.copy()
        z[self.free] = zf
        return z

    def raw(self, points: list[np.ndarray]) -> list[np.ndarray]:
        """Raw residuals (SI, NaN where a candidate did not simulate) at free-key points."""
        self.evaluations += len(points)
        return self.evaluator.residuals([self.problem.values(self.full(p)) for p in points])

    def weighted(self, raw: np.ndarray) -> np.ndarray:
        r = raw * self.scale
        return np.where(np.isfinite(r), r, PENALTY_RESIDUAL)

    def __call__(self, zf: np.ndarray) -> np.ndarray:
        return self.weighted(self.raw([np.asarray(zf, dtype=float)])[0])

    def steps(self, zf: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """The central-difference points about ``zf`` (one-sided at a bound) and their spans."""
        points, spans = [], np.empty(len(zf))
        for j in range(len(zf)):
            up, down = zf.copy(), zf.copy()
            up[j] = min(zf[j] + STEP, 1.0)
            down[j] = max(zf[j] - STEP, 0.0)
            points += [up, down]
            spans[j] = up[j] - down[j]
        return points, spans

    def raw_jacobian(self, zf: np.ndarray) -> np.ndarray:
        """``d(raw residuals)/dz`` by central differences, every point in one call, (N, p)."""
        points, spans = self.steps(np.asarray(zf, dtype=float))
        raws = self.raw(points)
        columns = [(raws[2 * j] - raws[2 * j + 1]) / spans[j] for j in range(len(zf))]
        return np.stack(columns, axis=1) if columns else np.empty((self.evaluator.samples, 0))

    def jacobian(self, zf: np.ndarray) -> np.ndarray:
        """``d(weighted residuals)/dz``, (N, p); a non-finite entry is 0 (it moves nothing)."""
        j = self.raw_jacobian(zf) * self.scale[:, None]
        return np.where(np.isfinite(j), j, 0.0)


def _pooled(values: list[tuple[int, float]]) -> float:
    """The rms of standard deviations weighted by their sample counts."""
    total = sum(n for n, _ in values)
    return math.sqrt(sum(n * s * s for n, s in values) / total) if total else 0.0


def _noise(evaluator: Evaluator) -> tuple[dict[str, float], dict[str, float]]:
    """Each channel's noise estimated from the recordings, and its range (both SI)."""
    noise, spread = {}, {}
    for channel in evaluator.problem.channels:
        blocks = [b for b in evaluator.blocks if b.channel == channel]
        values = np.concatenate([b.values for b in blocks])
        spread[channel] = float(np.ptp(values)) if values.size else 0.0
        floor = 1e-9 * spread[channel] if spread[channel] > 0 else 1.0
        signal = [
            (b.count, noise_level(b.recorded.recording.signals[CHANNELS[channel]])) for b in blocks
        ]
        noise[channel] = max(_pooled(signal), floor)
    return noise, spread


def _initial_weights(
    problem: IdentifyProblem, noise: dict[str, float], spread: dict[str, float]
) -> dict[str, float]:
    weights = problem.table.weights
    if isinstance(weights, dict):
        return {c: float(weights[c]) for c in problem.channels}
    if weights == "range":
        return {c: spread[c] if spread[c] > 0 else 1.0 for c in problem.channels}
    return dict(noise)


def _command(problem: IdentifyProblem) -> str:
    """The first recording and its command's column, for a message: ``FILE: column 'u' ...``."""
    replay = problem.config.replay
    assert replay is not None and replay.u is not None  # a driven run maps its command
    return f"{problem.fitted[0].path}: column {replay.u.column!r} ([replay] u)"


def _check_sign(problem: IdentifyProblem, evaluator: Evaluator, start: dict[str, float]) -> float:
    """The start's cost; a UserError when the command reversed fits much better."""
    forward = evaluator.costs([start])[0]
    backward = evaluator.costs([start], [negated(r) for r in problem.fitted])[0]
    if math.isfinite(backward) and backward < SIGN_RATIO * forward:
        raise UserError(
            f"{_command(problem)}: the command's sign looks reversed: the plant driven by -u "
            f"reproduces {', '.join(problem.channels)} better (weighted cost {backward:.4g} "
            f"against {forward:.4g}); negate its [replay] u scale, or check the valve's wiring"
        )
    return forward


def _cmaes(
    problem: IdentifyProblem,
    evaluator: Evaluator,
    z: np.ndarray,
    free: list[int],
    then_lsq: bool,
    say: Say,
) -> tuple[np.ndarray, Stage, list[dict[str, Any]]]:
    """CMA-ES over the free keys, a generation a set of batches; the best point found."""
    table = problem.table
    t0 = time.perf_counter()
    population = table.population or default_population(len(free))
    # least squares takes over once CMA-ES is within its reach
    es = unit_box_cmaes(
        z[free].tolist(), table.sigma0, table.seed, population, 1e-3 if then_lsq else 1e-7
    )
    generations = max(1, table.budget // population)
    best_z, best_cost = z.copy(), math.inf
    trials: list[dict[str, Any]] = []
    stop = ""
    for generation in range(generations):
        points = es.ask()
        full = []
        for p in points:
            point = z.copy()
            point[free] = np.clip(p, 0.0, 1.0)
            full.append(point)
        if generation == 0:
            full.append(z.copy())  # the start, beside the first candidates
        candidates = [problem.values(p) for p in full]
        costs = evaluator.costs(candidates)
        for point, values, cost in zip(full, candidates, costs, strict=True):
            trials.append({"stage": "cmaes", "generation": generation, **values, "cost": cost})
            if cost < best_cost:
                best_z, best_cost = point, cost
        finite = [c for c in costs[: len(points)] if math.isfinite(c)]
        worst = max(finite) if finite else 1.0
        es.tell(
            points,
            [c if math.isfinite(c) else 10.0 * abs(worst) + 1e30 for c in costs[: len(points)]],
        )
        say(
            f"cmaes generation {generation:>3}: best cost {best_cost:.6g}  "
            f"this generation {min(costs):.6g}"
        )
        own = {k: v for k, v in es.stop().items() if k not in ("maxfevals", "maxiter")}
        if own:
            stop = "converged: CMA-ES's " + ", ".join(sorted(own))
            break
    else:
        stop = f"budget: {generations * population} evaluations of at most {table.budget}"
    converged = stop.startswith("converged")
    stage = Stage("cmaes", len(trials), best_cost, converged, stop, time.perf_counter() - t0)
    return best_z, stage, trials


def _least_squares(
    residuals: _Residuals, zf: np.ndarray, budget: int, name: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray, Stage]:
    """scipy's least_squares from ``zf``; the optimum, its residuals, Jacobian and stage."""
    from scipy.optimize import least_squares

    t0 = time.perf_counter()
    before = residuals.evaluations
    if zf.size == 0:  # nothing free: the residuals as they are
        r = residuals(zf)
        return zf, r, np.empty((r.size, 0)), Stage(name, 1, float(r @ r), True, "nothing to fit")
    used, cost, point = 0, math.inf, np.clip(zf, 0.0, 1.0)
    for attempt in range(RESTARTS + 1):
        result = least_squares(
            residuals,
            point,
            jac=residuals.jacobian,
            bounds=(0.0, 1.0),
            method="trf",
            x_scale="jac",
            ftol=TOLERANCE,
            xtol=TOLERANCE,
            gtol=TOLERANCE,
            max_nfev=max(budget - used, 1),
        )
        used += result.nfev
        converged = result.status > 0
        gained = cost - 2.0 * result.cost
        cost, point = 2.0 * result.cost, result.x
        # a stop on a kink of the cost (friction's stick events make it rough at small
        # scales) is not the optimum: start again from there, with a fresh trust region,
        # until a restart no longer gains
        if not converged or gained <= TOLERANCE * cost or used >= budget or attempt == RESTARTS:
            break
    message = (
        f"converged: {result.message}"
        if converged
        else f"did not converge: {result.message} ({used} evaluations)"
    )
    stage = Stage(
        name,
        residuals.evaluations - before,
        float(2.0 * result.cost),
        converged,
        message,
        time.perf_counter() - t0,
    )
    return np.asarray(result.x), np.asarray(result.fun), np.asarray(result.jac), stage


@dataclass
class Checked:
    """What the checks at the start found: the noise, the weights, the keys held."""

    noise: dict[str, float]  # channel -> noise estimated from the recordings (SI)
    weights: dict[str, float]  # channel -> the divisor of its residuals at the start (SI)
    cost: float  # the start's weighted sum of squares
    held: dict[str, str]  # key -> why it is held


def check_start(problem: IdentifyProblem, evaluator: Evaluator) -> Checked:
    """Step 1 of the module's docstring: the command's sign, the keys the data see.

    Sets the evaluator's weights to the start's (``[identify] weights``).

    Raises
    ------
    UserError
        When the command's sign looks reversed, or no key can be seen in the data.
    """
    keys = list(problem.keys)
    noise, spread = _noise(evaluator)
    evaluator.weights = _initial_weights(problem, noise, spread)
    z = problem.unit_point(problem.starts)
    cost = _check_sign(problem, evaluator, problem.values(z))
    # which keys the data see, at the start, in units of each channel's noise
    probe = _Residuals(problem, evaluator, z, list(range(len(keys))))
    noise_scale = np.concatenate(
        [np.full(b.count, 1.0 / noise[b.channel]) for b in evaluator.blocks]
    )
    sensitivity = probe.raw_jacobian(z) * noise_scale[:, None]
    hidden = unseen(np.where(np.isfinite(sensitivity), sensitivity, 0.0), problem.table.level)
    held = {
        keys[j]: "the data do not see it: alone, its interval would span its bounds"
        for j in np.flatnonzero(hidden)
    }
    if len(held) == len(keys):
        raise UserError(
            f"{_command(problem)}: the recording does not excite {', '.join(keys)} (their "
            f"effect on {', '.join(problem.channels)} is below the noise over "
            f"{problem.fitted[0].duration:.3g} s); record longer, or under a richer command"
        )
    return Checked(noise, dict(evaluator.weights), cost, held)


def fit(
    problem: IdentifyProblem,
    evaluator: Evaluator,
    checked: Checked | None = None,
    say: Say = lambda line: None,
) -> Fit:
    """Fit the problem's keys to its recordings (the module's docstring says how).

    Parameters
    ----------
    problem : IdentifyProblem
    evaluator : Evaluator
        Its ``weights`` are set here.
    checked : Checked, optional
        What :func:`check_start` found (default: it runs first).
    say : callable
        Told a line at each step (the CLI prints them).

    Returns
    -------
    Fit

    Raises
    ------
    UserError
        From :func:`check_start`.
    """
    table = problem.table
    keys = list(problem.keys)
    if checked is None:
        checked = check_start(problem, evaluator)
    evaluator.weights = dict(checked.weights)
    noise, held = checked.noise, dict(checked.held)
    say(f"start: weighted cost {checked.cost:.6g} over {evaluator.samples} samples")
    z = problem.unit_point(problem.starts)
    free = [j for j, key in enumerate(keys) if key not in held]
    stages: list[Stage] = []
    trials: list[dict[str, Any]] = []
    if held:
        say(f"held (not seen by the data): {', '.join(held)}")
    origins = [("start", z)]
    if table.method in ("cmaes", "cmaes+lsq"):
        best, stage, trials = _cmaes(problem, evaluator, z, free, table.method == "cmaes+lsq", say)
        stages.append(stage)
        say(f"cmaes: {stage.message}; best cost {stage.cost:.6g}")
        # least squares from CMA-ES's best, and from the start when that is elsewhere: the
        # lowest cost is no sure sign of the right valley before either has converged
        origins = [("cmaes", best)] + ([] if np.array_equal(best, z) else origins)
    if table.method == "cmaes":
        z = origins[0][1]
        residuals = _Residuals(problem, evaluator, z, free)
        r = residuals(z[free])
        jacobian = residuals.jacobian(z[free])
    else:
        z, r, jacobian, stage = _best_of(problem, evaluator, origins, free, stages, say)
        if table.weights == "noise" and stage.converged:
            z, r, jacobian = _reweighted(problem, evaluator, z, free, stages, say)
    uncertainty = from_jacobian([keys[j] for j in free], jacobian, r)
    result = Fit(
        z,
        problem.values(z),
        [keys[j] for j in free],
        held,
        {},
        uncertainty,
        jacobian,
        r,
        dict(evaluator.weights),
        noise,
        stages,
        trials,
    )
    if table.method != "cmaes":
        result = _hold_unseen(problem, evaluator, result, say)
    result.at_bound = {
        keys[j]: ("low" if result.z[j] < 0.5 else "high")
        for j in range(len(keys))
        if keys[j] in result.free and min(result.z[j], 1.0 - result.z[j]) < AT_BOUND
    }
    return result


def _best_of(
    problem: IdentifyProblem,
    evaluator: Evaluator,
    origins: list[tuple[str, np.ndarray]],
    free: list[int],
    stages: list[Stage],
    say: Say,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, Stage]:
    """Least squares from each origin; the converged one of lowest cost (else the lowest)."""
    found = []
    for origin, z in origins:
        residuals = _Residuals(problem, evaluator, z, free)
        name = "lsq" if len(origins) == 1 else f"lsq from the {origin}"
        zf, r, jacobian, stage = _least_squares(residuals, z[free], problem.table.iterations, name)
        stages.append(stage)
        say(f"{name}: {stage.message}; cost {stage.cost:.6g}")
        found.append((not stage.converged, stage.cost, residuals.full(zf), r, jacobian, stage))
    _, _, z, r, jacobian, stage = min(found, key=lambda item: (item[0], item[1]))
    stages.remove(stage)
    stages.append(stage)  # the one the fit goes on from is the last stage
    return z, r, jacobian, stage


def _reweighted(
    problem: IdentifyProblem,
    evaluator: Evaluator,
    z: np.ndarray,
    free: list[int],
    stages: list[Stage],
    say: Say,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each channel weighted by the rms of its residuals at ``z``; the fit refined so."""
    raw = evaluator.residuals([problem.values(z)])[0]
    channel = evaluator.channel_of()
    for name in problem.channels:
        mine = raw[channel == name]
        mine = mine[np.isfinite(mine)]
        rms = float(np.sqrt(np.mean(mine**2))) if mine.size else 0.0
        floor = 1e-12 * max(abs(evaluator.weights[name]), 1e-300)
        evaluator.weights[name] = max(rms, floor)
    residuals = _Residuals(problem, evaluator, z, free)
    zf, r, jacobian, stage = _least_squares(
        residuals, z[free], problem.table.iterations, "lsq, re-weighted"
    )
    stages.append(stage)
    say(
        "lsq re-weighted by the residuals' rms ("
        + ", ".join(f"{c} {w:.3g}" for c, w in evaluator.weights.items())
        + f"): {stage.message}; cost {stage.cost:.6g}"
    )
    return residuals.full(zf), r, jacobian


def _hold_unseen(problem: IdentifyProblem, evaluator: Evaluator, result: Fit, say: Say) -> Fit:
    """Hold, one at a time, the key whose interval spans its bounds, and refit the rest."""
    from ehcli.identify.uncertainty import quantile

    keys = list(problem.keys)
    q = quantile(problem.table.level)
    while result.uncertainty is not None and result.free:
        se = result.uncertainty.se
        half = np.where(np.isfinite(se), q * se, np.inf)
        worst = int(np.argmax(half))
        if half[worst] <= 0.5:
            return result
        key = result.free[worst]
        correlation = result.uncertainty.correlation[worst]
        others = [
            (abs(c), name)
            for name, c in zip(result.free, correlation, strict=True)
            if name != key and np.isfinite(c)
        ]
        partner = max(others) if others else None
        why = "its interval spans its bounds"
        if partner is not None and partner[0] > 0.9:
            why += f" (correlation {partner[0]:.3f} with {partner[1]})"
        result.held[key] = why
        j = keys.index(key)
        result.z[j] = problem.unit_point(problem.starts)[j]
        say(f"held {key}: {why}; refitting the rest")
        free = [keys.index(k) for k in result.free if k != key]
        residuals = _Residuals(problem, evaluator, result.z, free)
        zf, r, jacobian, stage = _least_squares(
            residuals, result.z[free], problem.table.iterations, f"lsq without {key}"
        )
        result.stages.append(stage)
        result.z = residuals.full(zf)
        result.values = problem.values(result.z)
        result.free = [keys[i] for i in free]
        result.residuals, result.jacobian = r, jacobian
        result.uncertainty = from_jacobian(result.free, jacobian, r)
    return result
