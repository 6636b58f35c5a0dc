"""One batch of cases as a unit of work: simulate, measure, store its time series.

A :class:`BatchJob` is picklable, so the same :func:`execute` runs inline, on
a local process pool or on a Dask worker, and gives the same rows.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ehcli.analysis.metrics import METRIC_UNITS, estimate_metrics, tracking_metrics
from ehcli.config import Case, resolved_plant
from ehcli.config.recording import Recording
from ehcli.engine.loop import TIMESERIES_UNITS, BatchResult, StepError, simulate_batch
from ehcli.store import part_name, write_parquet

__all__ = ["BatchJob", "case_rows", "execute"]


@dataclass
class BatchJob:
    """What a worker needs to run one batch and store it."""

    cases: list[Case]
    recording: Recording | None  # the recording, for a replay
    timeseries_dir: Path  # where stored cases' parts go
    stored: list[bool]  # per case: keep its time series
    every: int  # keep every k-th sample of a stored series
    varied: list[str]  # dotted keys recorded as columns


def case_rows(
    batch: list[Case], result: BatchResult | None, error: str | None, varied: list[str]
) -> list[dict]:
    """The cases.parquet rows of a batch (metrics NaN when the batch failed)."""
    rows = []
    for i, case in enumerate(batch):
        row = {"case": case.index, "status": "ok", "error": ""}
        row.update({key: case.values.get(key) for key in varied})
        metrics = dict.fromkeys(METRIC_UNITS, np.nan)
        if result is None:
            row.update(status="failed", error=error)
        else:
            config = case.config
            metrics = tracking_metrics(
                result.t,
                result.columns["force"][:, i],
                result.columns["force_ref"][:, i],
                result.columns["u"][:, i],
                resolved_plant(config.plant)["u_max"],
                config.metrics.start,
                config.reference,
                config.metrics.settle,
            )
            if "u_recorded" in result.columns:
                difference = result.columns["u"][:, i] - result.columns["u_recorded"][:, i]
                finite = np.isfinite(difference)
                metrics["u_rms_difference"] = (
                    float(np.sqrt(np.mean(difference[finite] ** 2))) if finite.any() else np.nan
                )
            metrics.update(
                estimate_metrics(
                    result.t,
                    result.columns["force"][:, i],
                    {
                        name: result.columns[name][:, i]
                        for name in ("force_hat", "force_hat_smooth")
                        if name in result.columns
                    },
                    config.metrics.start,
                )
            )
            if np.isfinite(result.diverged_at[i]):
                row.update(
                    status="diverged",
                    error=(
                        f"diverged at t={result.diverged_at[i]:.6g} s "
                        "(state non-finite or |p_load| > 2 Ps); frozen from then on"
                    ),
                )
        row.update(metrics)
        rows.append(row)
    return rows


def _timeseries_frame(result: BatchResult, i: int, every: int) -> pd.DataFrame:
    keep = slice(None, None, every)
    t = result.t[keep]
    frame = {"case": np.full(t.size, result.case_ids[i], dtype=np.int64), "t": t}
    frame.update({name: values[keep, i] for name, values in result.columns.items()})
    return pd.DataFrame(frame)


def signal_metadata(
    case: Case, columns: Iterable[str]
) -> tuple[dict[str, str], dict[str, dict[str, str]]]:
    """Units of the recorded columns, and the plot group and label of the plugins' signals.

    ``ctrl.<name>`` takes the controller's :attr:`~ehcli.api.Controller.SIGNALS`,
    ``friction.<name>`` the friction model's :attr:`~ehcli.api.FrictionModel.STATES`;
    an undeclared signal has no unit.
    """
    declared = {
        **{f"ctrl.{k}": s for k, s in case.controller_cls.SIGNALS.items()},
        **{f"friction.{k}": s for k, s in case.friction_cls.STATES.items()},
    }
    units = dict(TIMESERIES_UNITS)
    described = {}
    for name in columns:
        if name in declared:
            signal = declared[name]
            units[name] = signal.unit
            described[name] = {"group": signal.group, "label": signal.label}
        elif name.startswith(("ctrl.", "friction.")):
            units[name] = ""
    return units, described


def execute(job: BatchJob) -> list[dict]:
    """Run a batch, write the time series it keeps, and return its rows."""
    try:
        # a batch that stores no time series records only what its metrics need
        result, error = simulate_batch(job.cases, job.recording, any(job.stored)), None
    except StepError as exc:
        result, error = None, str(exc)
    rows = case_rows(job.cases, result, error, job.varied)
    if result is not None:
        units, described = signal_metadata(job.cases[0], result.columns)
        for i, case in enumerate(job.cases):
            if job.stored[i]:
                write_parquet(
                    _timeseries_frame(result, i, job.every),
                    job.timeseries_dir / part_name(case.index),
                    units,
                    described,
                )
    return rows
