"""One batch of cases as a unit of work: simulate, measure, store its time series.

A :class:`BatchJob` is picklable, so the same :func:`execute` runs inline, on
a local process pool or on a Dask worker, and gives the same rows.
:func:`run_batch` does the work without writing anything, returning the
time series to keep as :class:`SeriesPart` frames, and :func:`write_parts`
writes them: :func:`execute` is the two in one (where the store is local to
the worker), and a Dask client calls the second itself on what its workers
return, so the parts are the same bytes wherever the batch ran.

:func:`run_batch` is the one guarded path of every executor: whatever a
batch raises, in building its loop, running it, measuring or framing its
cases, becomes failed rows with a labelled reason (the stage, the plugin),
never an exception. When a plugin raises, the batch is rerun in parts to
find the cases that raise (:func:`simulate_isolating`); the others keep the
numbers they have alone, as a case's numbers never depend on its batch.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ehcli.analysis.fit import FIT_CHANNELS, FORCE_ERROR_METRICS, fit_metrics
from ehcli.analysis.metrics import METRIC_UNITS, estimate_metrics, tracking_metrics
from ehcli.analysis.stability import unstable_reason
from ehcli.config import Case, resolved_plant
from ehcli.config.recording import Recording
from ehcli.engine.loop import (
    TIMESERIES_UNITS,
    BatchResult,
    ProgressHook,
    StepError,
    simulate_batch,
)
from ehcli.run.time_limit import CaseTimedOut, time_limit
from ehcli.store import StoreError, part_name, write_parquet

__all__ = [
    "BatchJob",
    "SeriesPart",
    "batch_samples",
    "case_rows",
    "case_timeout",
    "execute",
    "failure_reason",
    "run_batch",
    "simulate_isolating",
    "write_parts",
]

#: At most this many cases, a batch with a raise is rerun one case at a time; above,
#: in halves (each half again so), so that k raising cases of n cost about k log2(n) runs.
ONE_BY_ONE = 4
#: Characters of an exception's text kept in a row's error.
ERROR_CHARS = 300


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


def _one_line(text: str) -> str:
    """The first line of ``text``, cut to :data:`ERROR_CHARS`."""
    lines = text.strip().splitlines() or [""]
    line = lines[0]
    return line if len(line) <= ERROR_CHARS else line[: ERROR_CHARS - 3] + "..."


def _plugins(case: Case) -> str:
    """The plugins a case runs, for an error's label."""
    config = case.config
    return (
        f"controller {config.controller.model!r}, friction {config.friction.model!r}, "
        f"estimator {config.estimator.model!r}"
    )


def failure_reason(stage: str, case: Case, exc: BaseException) -> str:
    """A failed case's error: the stage, the case's plugins, the exception, one line."""
    return _one_line(f"{stage} failed ({_plugins(case)}): {type(exc).__name__}: {exc}")


#: The recorded columns the metrics read (a driven run's fit: both columns of each channel).
_METRIC_INPUTS = (
    "force",
    "force_ref",
    "u",
    "u_recorded",
    "force_hat",
    "force_hat_smooth",
    *(name for columns in FIT_CHANNELS.values() for name in columns[:2]),
)


def _metrics(result: BatchResult, at: list[int], cases: list[Case]) -> list[dict[str, float]]:
    """The metrics of the cases ``cases`` (columns ``at`` of ``result``), computed
    together; they share their metrics window (see :func:`_metric_groups`)."""
    config = cases[0].config
    every = at == list(range(result.columns["u"].shape[1]))
    columns = {
        name: values if every else values[:, at]
        for name, values in result.columns.items()
        if name in _METRIC_INPUTS
    }
    # arrays (n,) by metric: the batch form of the metrics
    metrics: dict[str, Any] = tracking_metrics(
        result.t,
        columns["force"],
        columns["force_ref"],
        columns["u"],
        np.array([resolved_plant(case.config.plant)["u_max"] for case in cases]),
        config.metrics.start,
        [case.config.reference for case in cases],
        config.metrics.settle,
    )
    if "u_recorded" in columns:
        # a case a contiguous row, summed along it: the same bits in any batch
        difference = np.ascontiguousarray((columns["u"] - columns["u_recorded"]).T)
        finite = np.isfinite(difference)
        counted = finite.sum(axis=1)
        squares = np.where(finite, difference, 0.0) ** 2
        metrics["u_rms_difference"] = np.where(
            counted > 0, np.sqrt(squares.sum(axis=1) / np.maximum(counted, 1)), np.nan
        )
    estimates: dict[str, np.ndarray] = {
        n: columns[n] for n in ("force_hat", "force_hat_smooth") if n in columns
    }
    metrics.update(estimate_metrics(result.t, columns["force"], estimates, config.metrics.start))
    if config.experiment.source == "driven":
        # a driven run tracks nothing; how well each channel reproduces the recorded one
        metrics.update(dict.fromkeys(FORCE_ERROR_METRICS, np.full(len(at), np.nan)))
        metrics.update(fit_metrics(result.t, columns, config.metrics.start))
    return [{key: float(values[j]) for key, values in metrics.items()} for j in range(len(at))]


def _metric_groups(batch: list[Case]) -> dict[tuple[float, float], list[int]]:
    """The batch's columns by their cases' metrics window (start, settle) [s]."""
    groups: dict[tuple[float, float], list[int]] = {}
    for i, case in enumerate(batch):
        window = case.config.metrics
        groups.setdefault((window.start, window.settle), []).append(i)
    return groups


def _all_metrics(
    result: BatchResult, batch: list[Case], at: list[int]
) -> dict[int, dict[str, float] | str]:
    """The metrics of the cases ``at`` (those that ran to the end), or the one-line
    error of a case whose metrics raise.

    Cases are computed a window at a time, diverged ones with them (their
    numbers are dropped) so that the usual batch, one window, is passed
    without copying its columns; when that raises, the cases of ``at`` case by
    case, so that the case that breaks fails alone.
    """
    found: dict[int, dict[str, float] | str] = {}
    wanted = set(at)
    for group in _metric_groups(batch).values():
        try:
            computed = _metrics(result, group, [batch[i] for i in group])
            found.update((i, m) for i, m in zip(group, computed, strict=True) if i in wanted)
            continue
        except Exception:  # find the case that raises
            pass
        for i in (i for i in group if i in wanted):
            try:
                found[i] = _metrics(result, [i], [batch[i]])[0]
            except Exception as exc:  # a metric that breaks fails its case, labelled
                found[i] = failure_reason("metrics", batch[i], exc)
    return found


def case_rows(
    batch: list[Case], result: BatchResult | None, error: str | None, varied: list[str]
) -> list[dict]:
    """The cases.parquet rows of a batch (metrics NaN when the batch failed).

    A diverged case's metrics are NaN too: its state froze at the divergence,
    and numbers over the frozen rest would describe no response (its error
    says when it diverged). A case whose metrics raise is failed, labelled.
    A simulated case whose loop ran away (:mod:`ehcli.analysis.stability`)
    is ``unstable``, its metrics kept and its error saying why.
    """
    ran = (
        []
        if result is None
        else [i for i in range(len(batch)) if not np.isfinite(result.diverged_at[i])]
    )
    found = {} if result is None else _all_metrics(result, batch, ran)
    rows = []
    for i, case in enumerate(batch):
        row = {"case": case.index, "status": "ok", "error": None}  # null when the case ran
        row.update({key: case.values.get(key) for key in varied})
        metrics = dict.fromkeys(METRIC_UNITS, np.nan)
        if result is None:
            row.update(status="failed", error=error)
        elif i not in found:
            row.update(
                status="diverged",
                error=(
                    f"diverged at t={result.diverged_at[i]:.6g} s "
                    "(state non-finite or |p_load| > 2 Ps); frozen from then on, metrics NaN"
                ),
            )
        else:
            outcome = found[i]
            if isinstance(outcome, str):
                row.update(status="failed", error=outcome)
            else:
                metrics = outcome
                reason = _runaway(case, metrics)
                if reason is not None:
                    row.update(status="unstable", error=reason)
        row.update(metrics)
        rows.append(row)
    return rows


def _runaway(case: Case, metrics: dict[str, float]) -> str | None:
    """Why a simulated case's loop ran away (None: it did not, or a replay: open loop)."""
    if case.config.experiment.source != "simulation":
        return None
    plant = resolved_plant(case.config.plant)
    return unstable_reason(metrics, plant["A"] * plant["Ps"])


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


def case_timeout(cases: list[Case]) -> float | None:
    """The time limit of a batch of ``cases``: their largest ``[experiment] case_timeout``
    [s] (None: no limit)."""
    limits = [c.config.experiment.case_timeout for c in cases]
    given = [limit for limit in limits if limit is not None]
    return max(given) if given else None


def _simulate(
    cases: list[Case],
    recording: Recording | None,
    record_all: bool,
    progress: ProgressHook | None,
) -> tuple[BatchResult | None, str | None]:
    """:func:`simulate_batch` within the cases' time limit, a raise turned into its
    labelled reason.

    Whatever a plugin raises fails the batch (``SystemExit`` too); only
    ``KeyboardInterrupt``, the user's Ctrl-C or SIGTERM, goes through.
    """
    try:
        with time_limit(case_timeout(cases)):
            return simulate_batch(cases, recording, record_all, progress), None
    except StepError as exc:  # the engine labelled it: which plugin, when
        return None, _one_line(str(exc))
    except CaseTimedOut as exc:
        return None, _one_line(f"timed out ({_plugins(cases[0])}): {exc}")
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # anything else the engine, numpy or a plugin raised
        return None, failure_reason("simulation", cases[0], exc)


def simulate_isolating(
    cases: list[Case],
    recording: Recording | None = None,
    record_all: bool = True,
    progress: ProgressHook | None = None,
) -> list[tuple[list[Case], BatchResult | None, str | None]]:
    """Simulate a batch; when it raises, rerun it in parts to find the cases that raise.

    A batch of at most :data:`ONE_BY_ONE` cases is rerun a case at a time,
    a larger one in halves (and each half that raises again so): the cases
    that raise alone fail with their own reason, the others get the numbers
    they have alone, which are those of any batch (tests/test_batching.py).
    The reruns report no progress: the batch's end does.

    Returns
    -------
    list of (cases, result, error)
        Sub-batches in case order: a result, or None and the reason.
    """
    result, error = _simulate(cases, recording, record_all, progress)
    if result is not None or len(cases) == 1:
        return [(cases, result, error)]
    if len(cases) <= ONE_BY_ONE:
        parts = [[case] for case in cases]
    else:
        half = (len(cases) + 1) // 2
        parts = [cases[:half], cases[half:]]
    return [piece for part in parts for piece in simulate_isolating(part, recording, record_all)]


def _fail(row: dict, reason: str) -> None:
    row.update(dict.fromkeys(METRIC_UNITS, np.nan), status="failed", error=reason)


def _series_parts(
    job: BatchJob, cases: list[Case], result: BatchResult, rows: list[dict]
) -> list[SeriesPart]:
    """The time series of the cases of a sub-batch the job stores; a case whose
    part cannot be made is failed in ``rows``, labelled."""
    stored = dict(zip((case.index for case in job.cases), job.stored, strict=True))
    keep = [
        (i, case, row)
        for i, (case, row) in enumerate(zip(cases, rows, strict=True))
        if stored[case.index] and row["status"] != "failed"
    ]
    if not keep:
        return []
    try:
        units, described = signal_metadata(cases[0], result.columns)
    except Exception as exc:  # a plugin's SIGNALS or STATES that break
        for _, case, row in keep:
            _fail(row, failure_reason("describing the time series", case, exc))
        return []
    parts = []
    for i, case, row in keep:
        try:
            frame = _timeseries_frame(result, i, job.every)
        except Exception as exc:
            _fail(row, failure_reason("time series", case, exc))
            continue
        parts.append(SeriesPart(case.index, frame, units, described))
    return parts


def run_batch(
    job: BatchJob, progress: ProgressHook | None = None
) -> tuple[list[dict], list[SeriesPart]]:
    """Run a batch and measure it; nothing is written, nothing raised but KeyboardInterrupt.

    Parameters
    ----------
    job : BatchJob
    progress : callable, optional
        Told the samples done of each case so far, while the batch runs
        (see :func:`ehcli.engine.loop.simulate_batch`).

    Returns
    -------
    rows : list of dict
        The cases.parquet rows of the batch's cases: a case that raised, or
        whose metrics or time series raised, is ``failed`` with the reason.
    parts : list of SeriesPart
        The time series of the cases ``job.stored`` keeps (none of a failed case).
    """
    rows: list[dict] = []
    parts: list[SeriesPart] = []
    # a batch that stores no time series records only what its metrics need
    for cases, result, error in simulate_isolating(
        job.cases, job.recording, any(job.stored), progress
    ):
        try:
            these = case_rows(cases, result, error, job.varied)
        except Exception as exc:  # a varied key's value that cannot be read
            these = case_rows(cases, None, failure_reason("rows", cases[0], exc), job.varied)
            result = None
        if result is not None:
            parts.extend(_series_parts(job, cases, result, these))
        rows.extend(these)
    return rows, parts


def write_parts(parts: Iterable[SeriesPart], timeseries_dir: Path) -> None:
    """Write each part as ``timeseries_dir/case-<id>.parquet`` (atomically).

    Raises
    ------
    StoreError
        When the filesystem fails (a full disk, a lost folder): one line.
    """
    for part in parts:
        path = timeseries_dir / part_name(part.case)
        try:
            write_parquet(part.frame, path, part.units, part.described)
        except OSError as exc:
            raise StoreError(f"writing {path}: {exc.strerror or exc}") from None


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

    Raises
    ------
    StoreError
        When a time series part cannot be written.
    """
    rows, parts = run_batch(job, progress)
    write_parts(parts, job.timeseries_dir)
    return rows
