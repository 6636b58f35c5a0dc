"""CMA-ES over a tuning problem: one generation is one set of batches through the runner.

The optimizer is pycma's ask-and-tell CMA-ES in a unit box (bounds [0, 1]
per key, see :class:`ehcli.tune.spec.KeyRange`). Its normal draws come from
a generator seeded by ``[tune] seed`` and owned by the search, so a tuning
is reproducible, and a resume replays the stored generations through
``ask``/``tell`` (checking that each asks what was stored) to reach the
optimizer state of an uninterrupted run.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from ehcli.errors import UserError
from ehcli.run.batch import BatchJob
from ehcli.run.runner import Executor, open_executor, plan_batches
from ehcli.tune.problem import TuneProblem

if TYPE_CHECKING:  # pycma is imported when a tuning starts
    from cma import CMAEvolutionStrategy

__all__ = ["Generation", "TuneResult", "score", "tune"]

#: Metrics recorded per scenario in trials.parquet (the mean over its replicates).
_SCENARIO_METRICS = (
    "rms_error",
    "max_error",
    "phase_lag_deg",
    "gain_ratio",
    "u_rms",
    "saturation_fraction",
    "settled_rms_error",
    "force_hat_rms_error",
)


@dataclass
class Generation:
    """What one generation asked and measured."""

    number: int
    unit_points: list[np.ndarray]  # what CMA-ES asked, in the unit box
    trials: list[dict]  # one row per candidate, for trials.parquet
    seconds: float = 0.0

    @property
    def fitness(self) -> list[float]:
        """What the optimizer is told: minimized, penalty where a candidate failed."""
        return [row["fitness"] for row in self.trials]


@dataclass
class TuneResult:
    """The whole tuning: every trial, the best one, why it stopped."""

    trials: pd.DataFrame
    best: dict | None  # None when no candidate ran ok
    stop: str
    generations: int
    resumed_generations: int = 0
    seconds: float = 0.0
    timings: list[float] = field(default_factory=list)


def score(
    problem: TuneProblem,
    rows_by_case: dict[int, dict],
    first_index: int,
    candidates: list[dict[str, float]],
    invalid: dict[int, str],
) -> list[dict]:
    """One trials row per candidate from its cases' rows.

    A scenario's value is the mean of the objective over its replicates; the
    candidate's objective is the mean or the worst of its scenarios. A
    candidate with any case not ``ok`` (diverged, failed), a non-finite
    objective, or values that do not validate gets ``fitness = penalty``.
    """
    spec = problem.spec
    sign = 1.0 if spec.direction == "minimize" else -1.0
    per_candidate = len(spec.scenarios) * spec.replicates
    out = []
    for c, values in enumerate(candidates):
        row: dict = {"candidate": c, **values}
        status, error = "ok", ""
        scenario_values = []
        if c in invalid:
            status, error = "invalid", invalid[c]
        for s, name in enumerate(spec.scenario_names):
            start = first_index + c * per_candidate + s * spec.replicates
            rows = [rows_by_case.get(start + r) for r in range(spec.replicates)]
            found = [r for r in rows if r is not None]
            for metric in dict.fromkeys((spec.objective, *_SCENARIO_METRICS)):
                column = np.array([r.get(metric, np.nan) for r in found], dtype=float)
                finite = column[np.isfinite(column)]
                row[f"{name}.{metric}"] = float(np.mean(finite)) if finite.size else np.nan
                if metric == spec.objective:
                    row[f"{name}.{metric}_sd"] = (
                        float(np.std(finite, ddof=1)) if finite.size > 1 else np.nan
                    )
                    value = float(np.mean(column)) if column.size else np.nan
            bad = [r for r in found if r["status"] != "ok"]
            if status == "ok" and bad:
                status, error = bad[0]["status"], bad[0]["error"] or ""
            scenario_values.append(value)
        objective = np.nan
        if status == "ok" and scenario_values and all(map(math.isfinite, scenario_values)):
            if spec.aggregate == "mean":
                objective = float(np.mean(scenario_values))
            else:
                objective = float(max(scenario_values, key=lambda v: sign * v))
        elif status == "ok":
            status, error = "non-finite", f"objective {spec.objective} is not finite"
        row.update(
            objective=objective,
            status=status,
            error=error,
            fitness=sign * objective if status == "ok" else spec.penalty,
        )
        out.append(row)
    return out


def _optimizer(problem: TuneProblem) -> CMAEvolutionStrategy:
    """A fresh CMA-ES in the unit box, seeded by ``[tune] seed``."""
    import cma

    spec = problem.spec
    keys = list(spec.keys)
    x0 = [spec.keys[k].to_unit(problem.starts[k]) for k in keys]
    rng = np.random.default_rng(np.random.SeedSequence(spec.seed))
    options: dict[str, Any] = {
        "bounds": [0.0, 1.0],
        "seed": np.nan,
        "verbose": -9,
        "randn": lambda lam, n: rng.standard_normal((lam, n)),
        "tolfun": 0.0,
        "tolflatfitness": 10**6,
        "tolfunhist": 0.0,
    }
    if spec.population is not None:
        options["popsize"] = spec.population
    if len(keys) == 1:
        # pycma cannot cap the step of a one-dimensional problem at the bound range
        # (its diagonal scaling needs a dimension > 1); the box bounds it anyway
        options["maxstd"] = np.inf
    with warnings.catch_warnings():  # pycma warns about one-dimensional problems
        warnings.simplefilter("ignore")
        return cma.CMAEvolutionStrategy(x0, spec.sigma0, options)


def _values(problem: TuneProblem, unit_point: Iterable[float]) -> dict[str, float]:
    spec = problem.spec
    return {
        key: spec.keys[key].from_unit(z, spec.digits)
        for key, z in zip(spec.keys, unit_point, strict=True)
    }


def _evaluate(
    problem: TuneProblem,
    executor: Executor,
    jobs: int,
    number: int,
    points: Sequence[np.ndarray],
    first_index: int,
) -> Generation:
    """Run one generation's candidates as batches and score them."""
    t0 = time.perf_counter()
    candidates = [_values(problem, p) for p in points]
    cases, invalid = problem.cases(
        candidates, first_index, f"{problem.tune_path}: generation {number}"
    )
    rows_by_case: dict[int, dict] = {}
    if cases:
        size = math.ceil(len(cases) / jobs) if jobs > 1 else problem.config.sweep.batch_size
        batches = plan_batches(cases, size)
        job_list = [
            BatchJob(batch, problem.recording, Path("."), [False] * len(batch), 1, [])
            for batch in batches
        ]
        for rows in executor.run(job_list):
            rows_by_case.update((row["case"], row) for row in rows)
    trials = score(problem, rows_by_case, first_index, candidates, invalid)
    return Generation(number, [np.asarray(p) for p in points], trials, time.perf_counter() - t0)


def tune(
    problem: TuneProblem,
    done: pd.DataFrame | None = None,
    on_generation: Callable[[Generation, pd.DataFrame], None] = lambda g, t: None,
    jobs: int = 1,
    executor: str = "local",
    scheduler: str | None = None,
) -> TuneResult:
    """Run CMA-ES on ``problem`` until its budget is spent.

    Parameters
    ----------
    problem : TuneProblem
    done : DataFrame, optional
        trials.parquet of an interrupted tuning of the same problem: its
        generations are replayed into the optimizer instead of run again.
    on_generation : callable
        Called after each generation with it and every trial so far (to
        store them and print a line).
    jobs, executor, scheduler
        As for ``ehcli run``: each generation's cases are split into
        ``jobs`` batches on local processes, or run on Dask.

    Returns
    -------
    TuneResult
    """
    spec = problem.spec
    es = _optimizer(problem)
    population = es.popsize
    generations = max(1, spec.budget // population)
    per_candidate = len(spec.scenarios) * spec.replicates
    trials: list[dict] = []
    number = 0
    resumed = 0
    t0 = time.perf_counter()
    if done is not None and len(done):
        for number, stored in done.groupby("generation", sort=True):
            points = es.ask()
            asked = [_values(problem, p) for p in points]
            stored_values = stored.sort_values("candidate")[list(spec.keys)].to_dict("records")
            if len(stored) != population or asked != stored_values:
                raise UserError(
                    f"--resume: generation {number} of the stored trials is not "
                    "what this tuning asks; run without --resume to start afresh"
                )
            es.tell(points, stored.sort_values("candidate")["fitness"].tolist())
            trials.extend(stored.sort_values("candidate").to_dict("records"))
            resumed += 1
        number = resumed
    timings = []
    runner = open_executor(executor, jobs, scheduler, batches=2)
    try:
        while number < generations and not _stopped(es):
            points = es.ask()
            first_index = number * population * per_candidate
            generation = _evaluate(problem, runner, jobs, number, points, first_index)
            for offset, row in enumerate(generation.trials):
                row.update(generation=number, evaluation=number * population + offset)
            es.tell(points, generation.fitness)
            trials.extend(generation.trials)
            timings.append(generation.seconds)
            on_generation(generation, _frame(problem, trials))
            number += 1
    finally:
        runner.close()
    frame = _frame(problem, trials)
    ok = frame[frame["status"] == "ok"]
    best = ok.loc[ok["fitness"].idxmin()].to_dict() if len(ok) else None
    stop = "budget" if number >= generations else ", ".join(sorted(_stopped(es)))
    return TuneResult(frame, best, stop, number, resumed, time.perf_counter() - t0, timings)


def _stopped(es: CMAEvolutionStrategy) -> dict[str, Any]:
    """CMA-ES's own termination criteria, less the budget (which the loop counts)."""
    return {k: v for k, v in es.stop().items() if k not in ("maxfevals", "maxiter")}


def _frame(problem: TuneProblem, trials: list[dict]) -> pd.DataFrame:
    """The trials as a table: evaluation, generation, candidate, keys, objective, the rest."""
    frame = pd.DataFrame(trials)
    first = [
        "evaluation",
        "generation",
        "candidate",
        *problem.spec.keys,
        "objective",
        "fitness",
        "status",
        "error",
    ]
    return frame[first + [c for c in frame.columns if c not in first]]
