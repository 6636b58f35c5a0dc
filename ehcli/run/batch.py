"""One batch of cases as a unit of work: simulate, measure, store its time series.

A :class:`BatchJob` is picklable, so the same :func:`execute` runs inline, on
a local process pool or on a Dask worker, and gives the same rows.
:func:`run_batch` does the work without writing anything, returning the
time series to keep as :class:`SeriesPart` frames, and :func:`write_parts`
writes them: :func:`execute` is the two in one (where the store is local to
the worker), and a Dask client calls the second itself on what its workers
return, so the parts are the same bytes wherever the batch ran.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ehcli.analysis.metrics import METRIC_UNITS, estimate_metrics, tracking_metrics
from ehcli.config import Case, resolved_plant
from ehcli.config.recording import Recording
from ehcli.engine.loop import (
    TIMESERIES_UNITS,
    BatchResult,
    ProgressHook,
    StepError,
    simulate_batch,
)
from ehcli.store import part_name, write_parquet

__all__ = [
    "BatchJob",
    "SeriesPart",
    "batch_samples",
    "case_rows",
    "execute",
    "run_batch",
    "write_parts",
]


@dataclass
class BatchJob:
    """What a worker needs to run one batch and store it."""

    cases: list[Case]
    recording: Recording | None  # the recording, for a replay
    timeseries_dir: Path  # where stored cases' parts go
    stored: list[bool]  # per case: keep its time series
    every: int  # keep every k-th sample of a stored series
    varied: list[str]  # dotted keys recorded as columns

    @property
    def samples(self) -> int:
        """Samples of each case of the batch (the recording's, on a replay)."""
        return batch_samples(self.cases, self.recording)


def batch_samples(cases: list[Case], recording: Recording | None) -> int:
    """Samples each of ``cases`` runs: duration × sample rate, or the recording's.

    As :func:`ehcli.engine.loop.simulate_batch` counts them, so that progress
    reaches its total exactly.
    """
    if recording is not None:
        return int(recording.t.size)
    experiment = cases[0].config.experiment
    return int(round((experiment.duration or 0.0) * experiment.sample_rate))


@dataclass
class SeriesPart:
    """One stored case's time series, ready to be written as its part."""

    case: int  # the case's index
    frame: pd.DataFrame  # case, t and the recorded columns
    units: dict[str, str] = field(default_factory=dict)  # column -> SI unit
    described: dict[str, dict[str, str]] = field(default_factory=dict)  # plot group, label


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


def run_batch(
    job: BatchJob, progress: ProgressHook | None = None
) -> tuple[list[dict], list[SeriesPart]]:
    """Run a batch and measure it; nothing is written.

    Parameters
    ----------
    job : BatchJob
    progress : callable, optional
        Told the samples done of each case so far, while the batch runs
        (see :func:`ehcli.engine.loop.simulate_batch`).

    Returns
    -------
    rows : list of dict
        The cases.parquet rows of the batch's cases.
    parts : list of SeriesPart
        The time series of the cases ``job.stored`` keeps (none when it failed).
    """
    try:
        # a batch that stores no time series records only what its metrics need
        result = simulate_batch(job.cases, job.recording, any(job.stored), progress)
        error = None
    except StepError as exc:
        result, error = None, str(exc)
    rows = case_rows(job.cases, result, error, job.varied)
    parts = []
    if result is not None:
        units, described = signal_metadata(job.cases[0], result.columns)
        for i, case in enumerate(job.cases):
            if job.stored[i]:
                parts.append(
                    SeriesPart(
                        case.index, _timeseries_frame(result, i, job.every), units, described
                    )
                )
    return rows, parts


def write_parts(parts: Iterable[SeriesPart], timeseries_dir: Path) -> None:
    """Write each part as ``timeseries_dir/case-<id>.parquet`` (atomically)."""
    for part in parts:
        write_parquet(part.frame, timeseries_dir / part_name(part.case), part.units, part.described)


def execute(job: BatchJob, progress: ProgressHook | None = None) -> list[dict]:
    """Run a batch, write the time series it keeps into ``job.timeseries_dir``, return its rows.

    Parameters
    ----------
    job : BatchJob
    progress : callable, optional
        Told the samples done of each case so far, while the batch runs.

    Returns
    -------
    list of dict
        The cases.parquet rows of the batch's cases.
    """
    rows, parts = run_batch(job, progress)
    write_parts(parts, job.timeseries_dir)
    return rows
