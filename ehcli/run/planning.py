"""Which cases run together: batches of cases, planned a window at a time.

Cases batch together (arrays of cases, one compiled plant call per period)
when they share their plugins and every non-float setting; float settings
become per-case arrays (:func:`ehcli.plugin.contracts.stack_params`). A
sweep up to :data:`PLAN_WINDOW` cases is planned whole, a larger one window
by window as the executor takes its batches, so that its memory stays flat.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ehcli.config import Case, Experiment
from ehcli.run.batch import BatchJob

__all__ = [
    "PLAN_WINDOW",
    "CaseSummary",
    "batch_jobs",
    "batch_key",
    "plan_batches",
    "planned_jobs",
    "split_for_jobs",
]

#: Cases planned into batches at a time: a sweep up to this size is planned whole,
#: a larger one window by window, so that only a window's cases are held at once
#: (the cases of different windows never share a batch; their numbers do not change).
PLAN_WINDOW = 10_000


def _structure(value):
    """A setting with its floats blanked: what must agree within a batch."""
    if isinstance(value, dict):
        return {key: _structure(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_structure(item) for item in value]
    return None if isinstance(value, float) else value


def batch_key(case: Case) -> str:
    """Cases with equal keys can run as one batch."""
    parts = {
        "config": _structure(case.config.model_dump()),
        "controller": _structure(case.controller_params.model_dump()),
        "friction": _structure(case.friction_params.model_dump()),
    }
    return json.dumps(parts, sort_keys=True, default=str)


def plan_batches(cases: list[Case], batch_size: int | None = None) -> list[list[Case]]:
    """Group cases by :func:`batch_key`, in case order, at most ``batch_size`` a batch."""
    groups: dict[str, list[Case]] = {}
    for case in cases:
        groups.setdefault(batch_key(case), []).append(case)
    batches: list[list[Case]] = []
    for group in groups.values():
        size = batch_size or len(group)
        batches.extend(group[i : i + size] for i in range(0, len(group), size))
    return batches


def split_for_jobs(batches: list[list[Case]], jobs: int) -> list[list[Case]]:
    """Split the largest batches in halves until there are ``jobs`` of them (or single cases).

    So that ``--jobs N`` keeps N processes busy whenever there are N cases:
    a batch's cases give the same numbers whatever batch they run in, so the
    split changes the time a run takes, never its results.
    """
    batches = [list(batch) for batch in batches]
    while len(batches) < jobs:
        largest = max(range(len(batches)), key=lambda i: len(batches[i]), default=None)
        if largest is None or len(batches[largest]) < 2:
            break
        batch = batches.pop(largest)
        half = (len(batch) + 1) // 2
        batches[largest:largest] = [batch[:half], batch[half:]]
    return batches


@dataclass
class CaseSummary:
    """What run.json and the run's notes need of every case, taken in one pass over them."""

    #: (kind, model) -> the class that ran
    used: dict[tuple[str, str], type] = field(default_factory=dict)
    #: the key asking for the true state ("" when the controller always does) -> its cases
    true_state: dict[str, list[int]] = field(default_factory=dict)

    def add(self, case: Case) -> None:
        """Count one case in."""
        self.used["controller", case.config.controller.model] = case.controller_cls
        self.used["friction", case.config.friction.model] = case.friction_cls
        key = case.controller_cls.needs(case.controller_params).get("true_state")
        if key is not None:
            self.true_state.setdefault(key, []).append(case.index)

    @classmethod
    def of(cls, experiment: Experiment) -> CaseSummary:
        """The summary of every case of ``experiment`` (a pass that builds each case)."""
        summary = cls()
        for case in experiment.cases:
            summary.add(case)
        return summary


def planned_jobs(
    experiment: Experiment,
    done: set[int],
    timeseries_dir: Path,
    batch_size: int | None,
    jobs: int,
    summary: CaseSummary,
    window: int | None = None,
) -> Iterator[BatchJob]:
    """The batch jobs of the cases not in ``done``, planned ``window`` cases at a time.

    Each case is built once here and counted into ``summary`` on the way
    (every case, the ``done`` ones too), so that no pass builds them all again.
    ``window`` defaults to :data:`PLAN_WINDOW`.
    """
    n = len(experiment.cases)
    window = window or PLAN_WINDOW
    for start in range(0, n, window):
        cases = [experiment.cases[i] for i in range(start, min(n, start + window))]
        for case in cases:
            summary.add(case)
        todo = [case for case in cases if case.index not in done]
        if todo:
            yield from batch_jobs(experiment, todo, timeseries_dir, batch_size, jobs)


def batch_jobs(
    experiment: Experiment,
    todo: list[Case],
    timeseries_dir: Path,
    batch_size: int | None,
    jobs: int = 1,
) -> list[BatchJob]:
    """The cases still to run, as batch jobs that write into ``timeseries_dir``.

    At least ``jobs`` batches when there are that many cases (:func:`split_for_jobs`).
    """
    output = experiment.config.output
    total = len(experiment.cases)
    batches = split_for_jobs(
        plan_batches(todo, batch_size or experiment.config.sweep.batch_size), jobs
    )
    return [
        BatchJob(
            batch,
            experiment.recording,
            timeseries_dir,
            [output.stores(case.index, total) for case in batch],
            output.every,
            experiment.varied_keys,
        )
        for batch in batches
    ]
