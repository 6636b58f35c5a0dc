"""The held-out check of a tuning: the best and the file's values on scenarios never searched.

``[tune.validation]`` names scenarios (and noise streams) the search never
saw. After the search, the best candidate and the file's own values run
there, side by side; the best is "worse on validation" when its aggregate
objective there is worse than the file's values', or when it is penalized
(unstable, diverged, failed) in a scenario where they are not.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pandas as pd

from ehcli.run.executors import open_executor
from ehcli.tune.problem import OBJECTIVE_UNITS, TuneProblem
from ehcli.tune.search import evaluate

__all__ = ["ValidationResult", "validate"]

#: The two candidates validated, in this order.
CANDIDATES = ("file", "best")


@dataclass
class ValidationResult:
    """The held-out scenarios' numbers for the file's values and the best.

    Attributes
    ----------
    table : DataFrame
        One row per (candidate, scenario): ``candidate`` (``file`` or
        ``best``), ``scenario``, the scenario's overrides, ``objective`` (the
        mean over its replicates), ``objective_sd``, ``status`` (ok, or the
        first other status of the scenario's cases).
    objectives : dict
        Candidate -> its aggregate objective over every scenario x replicate
        (NaN when penalized).
    statuses : dict
        Candidate -> ``ok``, or the status of its first case that was not.
    replicates : int
    """

    table: pd.DataFrame
    objectives: dict[str, float]
    statuses: dict[str, str]
    replicates: int

    def best_is_worse(self, direction: str) -> bool:
        """Whether the best does worse than the file's values on the held-out scenarios."""
        file, best = self.objectives["file"], self.objectives["best"]
        if self.statuses["best"] != "ok":
            return self.statuses["file"] == "ok"
        if self.statuses["file"] != "ok":
            return False
        return bool(best > file if direction == "minimize" else best < file)

    def units(self, objective: str) -> dict[str, str]:
        """The unit of each column of :attr:`table`."""
        unit = OBJECTIVE_UNITS[objective]
        return {"objective": unit, "objective_sd": unit}


def validate(
    problem: TuneProblem,
    best: dict[str, float],
    jobs: int = 1,
    executor: str = "local",
    scheduler: str | None = None,
) -> ValidationResult | None:
    """Run the best values and the file's on the held-out scenarios (None: there are none).

    Parameters
    ----------
    problem : TuneProblem
    best : dict
        The best candidate's values.
    jobs, executor, scheduler
        As for ``ehcli run``.
    """
    held_out = problem.validation_set
    if held_out is None:
        return None
    spec = problem.spec
    candidates = [dict(problem.file_values), dict(best)]
    runner = open_executor(executor, jobs, scheduler, batches=2)
    try:
        rows = evaluate(
            problem, runner, jobs, candidates, 0, f"{problem.tune_path}: validation", held_out
        )
    finally:
        runner.close()
    records: list[dict[str, Any]] = []
    for name, row in zip(CANDIDATES, rows, strict=True):
        for scenario, overrides in held_out.scenarios:
            records.append(
                {
                    "candidate": name,
                    "scenario": scenario,
                    **overrides,
                    "objective": row[f"{scenario}.{spec.objective}"],
                    "objective_sd": row[f"{scenario}.{spec.objective}_sd"],
                    "status": row.get(f"{scenario}.status", row["status"]),
                }
            )
    table = pd.DataFrame(records)
    return ValidationResult(
        table,
        {name: float(row["objective"]) for name, row in zip(CANDIDATES, rows, strict=True)},
        {name: str(row["status"]) for name, row in zip(CANDIDATES, rows, strict=True)},
        len(held_out.streams),
    )
