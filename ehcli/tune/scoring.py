"""A candidate's score from its cases: per-scenario metrics, and one objective over them all.

Every candidate runs each scenario with each noise replicate. Its objective
aggregates the scenario x replicate values of ``[tune] objective``:

- ``mean``: their mean;
- ``worst``: the worst one (the largest when minimizing);
- ``cvar``: the mean of the worst ``ceil(alpha N)`` of the N values (the
  conditional value at risk, a tail mean between the two).

With ``nominal_weight`` w the file as it is runs as one more scenario, and
the objective is ``w * (its mean over the replicates) + (1 - w) * (the
aggregate over the other scenarios)``: a tail objective alone would give
up the operating point for the corners of the box.

A candidate with any case not ``ok`` (diverged, unstable, failed), a
non-finite objective, or values that do not validate gets ``fitness =
penalty``: a loop that runs away in one scenario is a bad candidate
whatever it does elsewhere.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ehcli.tune.problem import ScenarioSet, TuneProblem
from ehcli.tune.spec import TuneTable

__all__ = ["SCENARIO_METRICS", "aggregate", "score"]

#: Metrics recorded per scenario in trials.parquet (the mean over its replicates).
SCENARIO_METRICS = (
    "rms_error",
    "max_error",
    "phase_lag_deg",
    "gain_ratio",
    "u_rms",
    "saturation_fraction",
    "settled_rms_error",
    "force_hat_rms_error",
)


def aggregate(values: np.ndarray, spec: TuneTable) -> float:
    """The objective over a candidate's scenario x replicate values.

    Parameters
    ----------
    values : ndarray, shape (scenarios, replicates)
        Finite values of the objective metric.
    spec : TuneTable
        Its ``aggregate``, ``alpha`` and ``direction``.
    """
    sign = 1.0 if spec.direction == "minimize" else -1.0
    worst_first = np.sort(sign * np.ravel(values))[::-1]  # the worst first, as a cost
    if spec.aggregate == "mean":
        return float(np.mean(values))
    if spec.aggregate == "worst":
        return float(sign * worst_first[0])
    tail = max(1, math.ceil(spec.alpha * worst_first.size - 1e-9))
    return float(sign * np.mean(worst_first[:tail]))


def score(
    problem: TuneProblem,
    rows_by_case: dict[int, dict],
    first_index: int,
    candidates: Sequence[dict[str, float]],
    invalid: dict[int, str],
    scenarios: ScenarioSet | None = None,
) -> list[dict]:
    """One trials row per candidate from its cases' rows.

    Parameters
    ----------
    problem : TuneProblem
    rows_by_case : dict
        Case id -> its cases.parquet row.
    first_index : int
        The first candidate's first case id (cases run candidate-major, then
        scenario, then replicate: :meth:`TuneProblem.cases`).
    candidates : sequence of dict
        Each candidate's values.
    invalid : dict
        Candidate number -> why its values did not validate.
    scenarios : ScenarioSet, optional
        Where they ran (default: the search's).

    Returns
    -------
    list of dict
        ``candidate``, the values, ``<scenario>.<metric>`` (the mean over the
        replicates), ``<scenario>.<objective>_sd`` (their sample sd, NaN for
        one replicate), ``<scenario>.status`` (ok, or the first other status
        of its cases), ``objective``, ``status``, ``error``, ``fitness``.
    """
    spec = problem.spec
    chosen = scenarios or problem.search_set
    replicates = len(chosen.streams)
    sign = 1.0 if spec.direction == "minimize" else -1.0
    out = []
    for c, values in enumerate(candidates):
        row: dict = {"candidate": c, **values}
        status, error = ("invalid", invalid[c]) if c in invalid else ("ok", "")
        table = np.full((len(chosen.scenarios), replicates), np.nan)
        for s, name in enumerate(chosen.names):
            start = first_index + c * chosen.per_candidate + s * replicates
            found = [
                rows_by_case[start + r] for r in range(replicates) if start + r in rows_by_case
            ]
            for metric in dict.fromkeys((spec.objective, *SCENARIO_METRICS)):
                column = np.array([r.get(metric, np.nan) for r in found], dtype=float)
                finite = column[np.isfinite(column)]
                row[f"{name}.{metric}"] = float(np.mean(finite)) if finite.size else np.nan
                if metric == spec.objective:
                    row[f"{name}.{metric}_sd"] = (
                        float(np.std(finite, ddof=1)) if finite.size > 1 else np.nan
                    )
                    table[s, : column.size] = column
            bad = [r for r in found if r["status"] != "ok"]
            row[f"{name}.status"] = bad[0]["status"] if bad else "ok"
            if status == "ok" and bad:
                status, error = bad[0]["status"], f"{bad[0]['error'] or ''} (scenario {name})"
        objective = np.nan
        if status == "ok" and np.all(np.isfinite(table)):
            w = chosen.nominal_weight
            objective = aggregate(table[1:], spec) if w > 0.0 else aggregate(table, spec)
            if w > 0.0:
                objective = w * float(np.mean(table[0])) + (1.0 - w) * objective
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
