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
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from ehcli.errors import UserError
from ehcli.run.batch import BatchJob
from ehcli.run.executors import Executor, open_executor
from ehcli.run.planning import plan_batches
from ehcli.tune.cmaes import default_population, unit_box_cmaes
from ehcli.tune.problem import ScenarioSet, TuneProblem
from ehcli.tune.scoring import score
from ehcli.tune.spec import TuneTable

if TYPE_CHECKING:  # pycma is imported when a tuning starts
    from cma import CMAEvolutionStrategy

__all__ = ["FILE", "Generation", "TuneResult", "evaluate", "population_of", "tune"]

#: The trials row of the file's own values: its ``candidate``.
FILE = -1


@dataclass
class Generation:
    """What one generation asked and measured."""

    number: int
    unit_points: list[np.ndarray]  # what CMA-ES asked, in the unit box
    trials: list[dict]  # one row per candidate, for trials.parquet (the file's values last)
    seconds: float = 0.0

    @property
    def fitness(self) -> list[float]:
        """What the optimizer is told of its own candidates: minimized, penalty where one
        failed."""
        return [row["fitness"] for row in self.trials if row["role"] == "search"]


@dataclass
class TuneResult:
    """The whole tuning: every trial, the best one, the file's values, why it stopped."""

    trials: pd.DataFrame
    best: dict | None  # None when no candidate ran ok (the file's values may be it)
    start: dict  # the trial of the file's own values
    best_search: dict | None  # the best of CMA-ES's candidates (None: none ran ok)
    stop: str
    generations: int
    population: int
    resumed_generations: int = 0
    seconds: float = 0.0
    timings: list[float] = field(default_factory=list)


def population_of(spec: TuneTable) -> int:
    """Candidates a generation: ``[tune] population``, else CMA-ES's 4 + 3 ln n for n keys."""
    return spec.population or default_population(len(spec.keys))


def _optimizer(problem: TuneProblem) -> CMAEvolutionStrategy:
    """A fresh CMA-ES in the unit box, seeded by ``[tune] seed``; converged when its step
    is below the values' rounding (the candidates would repeat)."""
    spec = problem.spec
    x0 = [spec.keys[k].to_unit(problem.starts[k]) for k in spec.keys]
    return unit_box_cmaes(x0, spec.sigma0, spec.seed, population_of(spec), 10.0**-spec.digits)


def _values(problem: TuneProblem, unit_point: Iterable[float]) -> dict[str, float]:
    spec = problem.spec
    return {
        key: spec.keys[key].from_unit(z, spec.digits)
        for key, z in zip(spec.keys, unit_point, strict=True)
    }


def evaluate(
    problem: TuneProblem,
    executor: Executor,
    jobs: int,
    candidates: list[dict[str, float]],
    first_index: int,
    label: str,
    scenarios: ScenarioSet | None = None,
) -> list[dict]:
    """Run candidates as batches (every scenario, every replicate) and score them.

    Parameters
    ----------
    problem : TuneProblem
    executor : Executor
        Open, as for ``ehcli run``.
    jobs : int
        Local processes: the cases are split in that many batches.
    candidates : list of dict
        Each candidate's dotted keys and values.
    first_index : int
        Id of the first case.
    label : str
        Names the evaluation in messages.
    scenarios : ScenarioSet, optional
        Where they run (default: the search's scenarios and replicates).

    Returns
    -------
    list of dict
        A trials row per candidate (:func:`ehcli.tune.scoring.score`).
    """
    cases, invalid = problem.cases(candidates, first_index, label, scenarios)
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
    return score(problem, rows_by_case, first_index, candidates, invalid, scenarios)


def _generation(
    problem: TuneProblem, executor: Executor, jobs: int, number: int, points: Sequence[np.ndarray]
) -> Generation:
    """One generation: CMA-ES's candidates, and in the first one the file's own values."""
    t0 = time.perf_counter()
    candidates = [_values(problem, p) for p in points]
    with_file = number == 0
    if with_file:  # what the user has, on the same replicates, beside the first candidates
        candidates.append(dict(problem.file_values))
    per_candidate = problem.search_set.per_candidate
    first_index = number * len(points) * per_candidate
    rows = evaluate(
        problem,
        executor,
        jobs,
        candidates,
        first_index,
        f"{problem.tune_path}: generation {number}",
    )
    population = len(points)
    for offset, row in enumerate(rows):
        if offset < population:
            row.update(
                role="search", generation=number, evaluation=number * population + offset + 1
            )
        else:
            row.update(role="file", candidate=FILE, generation=0, evaluation=0)
    return Generation(number, [np.asarray(p) for p in points], rows, time.perf_counter() - t0)


def tune(
    problem: TuneProblem,
    done: pd.DataFrame | None = None,
    on_generation: Callable[[Generation, pd.DataFrame], None] = lambda g, t: None,
    jobs: int = 1,
    executor: str = "local",
    scheduler: str | None = None,
) -> TuneResult:
    """Run CMA-ES on ``problem`` until it converges or its budget is spent.

    The first generation also evaluates the file's own values
    (:attr:`TuneProblem.file_values`) on the same replicates: the trial
    every result is measured against, a candidate for the best like any
    other. The search stops at the first of: the budget (at most ``budget``
    evaluations of CMA-ES's, in whole generations, at least one), no
    relative improvement of the best beyond ``tolerance`` over ``patience``
    generations, or CMA-ES's own criteria (its step below the values'
    rounding, ``tolx``; flat or stagnating fitness).

    Parameters
    ----------
    problem : TuneProblem
    done : DataFrame, optional
        The trials of an interrupted (or, for a larger budget, a finished)
        tuning of the same study: its generations are replayed into the
        optimizer instead of run again, as far as this tuning would run them.
    on_generation : callable
        Called after each generation run with it and every trial so far (to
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
    trials: list[dict] = []
    number = 0
    stop = None
    t0 = time.perf_counter()
    if done is not None and len(done):
        number, stop = _replay(problem, es, done, generations, trials)
    resumed = number
    timings = []
    runner = None if stop is not None else open_executor(executor, jobs, scheduler, batches=2)
    try:
        while stop is None:
            assert runner is not None
            points = es.ask()
            generation = _generation(problem, runner, jobs, number, points)
            es.tell(points, generation.fitness)
            trials.extend(generation.trials)
            timings.append(generation.seconds)
            on_generation(generation, _frame(problem, trials))
            number += 1
            stop = _stop_reason(es, trials, number, generations, population, spec)
    finally:
        if runner is not None:
            runner.close()
    frame = _frame(problem, trials)
    ok = frame[frame["status"] == "ok"]
    best = ok.loc[ok["fitness"].idxmin()].to_dict() if len(ok) else None
    searched = ok[ok["role"] == "search"]
    best_search = searched.loc[searched["fitness"].idxmin()].to_dict() if len(searched) else None
    start = frame[frame["role"] == "file"].iloc[0].to_dict()
    return TuneResult(
        frame,
        best,
        start,
        best_search,
        stop,
        number,
        population,
        resumed,
        time.perf_counter() - t0,
        timings,
    )


def _replay(
    problem: TuneProblem,
    es: CMAEvolutionStrategy,
    done: pd.DataFrame,
    generations: int,
    trials: list[dict],
) -> tuple[int, str | None]:
    """Tell the optimizer the stored generations (checking each asks what was stored).

    Returns how many were replayed and the stop reason they already reach.
    """
    spec = problem.spec
    population = es.popsize
    stored = done.sort_values(["generation", "role", "candidate"], kind="stable")
    number, stop = 0, None
    for number, generation in stored[stored["role"] == "search"].groupby("generation", sort=True):
        if number >= generations or stop is not None:
            return number, stop
        points = es.ask()
        asked = [_values(problem, p) for p in points]
        rows = generation.sort_values("candidate")
        if len(rows) != population or asked != rows[list(spec.keys)].to_dict("records"):
            raise UserError(
                f"--resume: generation {number} of the stored trials is not "
                "what this tuning asks; run without --resume to start afresh"
            )
        es.tell(points, rows["fitness"].tolist())
        records = rows.to_dict("records")
        if number == 0:
            records += stored[stored["role"] == "file"].to_dict("records")
        trials.extend(records)
        stop = _stop_reason(es, trials, number + 1, generations, population, spec)
    return (number + 1 if trials else 0), stop


def _stop_reason(
    es: CMAEvolutionStrategy,
    trials: list[dict],
    number: int,
    generations: int,
    population: int,
    spec: TuneTable,
) -> str | None:
    """Why the search stops after ``number`` generations (None: it goes on)."""
    if number >= generations:
        return f"budget: {number * population} evaluations of at most {spec.budget}"
    if spec.tolerance > 0.0 and number > spec.patience:
        best = _best_by_generation(trials, number)
        then, now = best[number - 1 - spec.patience], best[number - 1]
        if np.isfinite(then) and then - now <= spec.tolerance * abs(then):
            return (
                f"converged: the best improved by at most {spec.tolerance:.3g} of itself "
                f"over the last {spec.patience} generations ([tune] tolerance, patience)"
            )
    own = {k: v for k, v in es.stop().items() if k not in ("maxfevals", "maxiter")}
    if own:
        named = "; ".join(
            f"{key} ({_CMA_STOPS.get(key, 'its own criterion')})" for key in sorted(own)
        )
        return f"converged: CMA-ES's {named}"
    return None


#: pycma's termination criteria, in words.
_CMA_STOPS = {
    "tolx": "its step is below the values' rounding, [tune] digits",
    "tolfun": "the objective no longer varies among its candidates",
    "tolfunhist": "the best objective no longer changes",
    "tolstagnation": "no progress in its median objective",
    "tolflatfitness": "every candidate scores the same",
    "tolupsigma": "its step grew out of bounds",
    "conditioncov": "its covariance became singular",
    "noeffectaxis": "a step along an axis changes nothing",
    "noeffectcoord": "a step in a coordinate changes nothing",
}


def _best_by_generation(trials: list[dict], number: int) -> np.ndarray:
    """The best fitness (minimized) of the ok trials up to each generation; inf before any."""
    best = np.full(number, np.inf)
    for row in trials:
        if row["status"] == "ok":
            g = int(row["generation"])
            best[g] = min(best[g], row["fitness"])
    return np.minimum.accumulate(best)


def _frame(problem: TuneProblem, trials: list[dict]) -> pd.DataFrame:
    """The trials as a table: evaluation, generation, role, candidate, keys, objective, ...

    Sorted by evaluation: the file's values (evaluation 0) first.
    """
    frame = pd.DataFrame(trials)
    first = [
        "evaluation",
        "generation",
        "role",
        "candidate",
        *problem.spec.keys,
        "objective",
        "fitness",
        "status",
        "error",
    ]
    frame = frame[first + [c for c in frame.columns if c not in first]]
    return frame.sort_values("evaluation", kind="stable", ignore_index=True)
