"""Runs an experiment's cases in batches and stores the results.

Cases batch together (arrays of cases, one compiled plant call per period)
when they share their plugins and every non-float setting; float settings
become per-case arrays (:func:`ehcli.contracts.stack_params`).
"""

from __future__ import annotations

import hashlib
import json
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np
import pandas as pd

from . import __version__
from .config import Case, Experiment, resolved_plant
from .loop import TIMESERIES_UNITS, BatchResult, StepError, simulate_batch
from .metrics import ESTIMATE_METRIC_UNITS, METRIC_UNITS, estimate_metrics, tracking_metrics
from .plugins import discover
from .store import RunWriter

__all__ = ["RunSummary", "analysis_notes", "batch_key", "plan_batches", "run_experiment"]


@dataclass
class RunSummary:
    """What a run produced."""

    run_dir: Path
    cases: pd.DataFrame

    @property
    def failed(self) -> bool:
        """True when any case failed (a plugin raised)."""
        return bool((self.cases["status"] == "failed").any())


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
    batches = []
    for group in groups.values():
        size = batch_size or len(group)
        batches.extend(group[i:i + size] for i in range(0, len(group), size))
    return batches


def _case_rows(batch: list[Case], result: BatchResult | None, error: str | None,
               varied: list[str]) -> list[dict]:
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
                result.t, result.columns["force"][:, i], result.columns["force_ref"][:, i],
                result.columns["u"][:, i], resolved_plant(config.plant)["u_max"],
                config.metrics.start, config.reference)
            if "u_recorded" in result.columns:
                difference = result.columns["u"][:, i] - result.columns["u_recorded"][:, i]
                finite = np.isfinite(difference)
                metrics["u_rms_difference"] = (float(np.sqrt(np.mean(difference[finite] ** 2)))
                                               if finite.any() else np.nan)
            metrics.update(estimate_metrics(
                result.t, result.columns["force"][:, i],
                {name: result.columns[name][:, i] for name in ("force_hat", "force_hat_smooth")
                 if name in result.columns}, config.metrics.start))
            if np.isfinite(result.diverged_at[i]):
                row.update(status="diverged", error=(
                    f"diverged at t={result.diverged_at[i]:.6g} s "
                    "(state non-finite or |p_load| > 2 Ps); frozen from then on"))
        row.update(metrics)
        rows.append(row)
    return rows


def _timeseries_frame(result: BatchResult, i: int) -> pd.DataFrame:
    frame = {"case": np.full(result.t.size, result.case_ids[i], dtype=np.int64), "t": result.t}
    frame.update({name: values[:, i] for name, values in result.columns.items()})
    return pd.DataFrame(frame)


def _git_commit(folder: Path) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(folder), "rev-parse", "HEAD"],
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None if out.returncode == 0 else None


def _versions() -> dict[str, str]:
    names = ["numpy", "scipy", "numba", "pandas", "pyarrow", "pydantic", "filterpy"]
    found = {"ehcli": __version__, "python": platform.python_version()}
    for name in names:
        try:
            found[name] = version(name)
        except PackageNotFoundError:
            found[name] = "absent"
    return found


def _plugin_versions(experiment: Experiment) -> dict[str, dict]:
    used = {("controller", c.config.controller.model) for c in experiment.cases}
    used |= {("friction", c.config.friction.model) for c in experiment.cases}
    return {f"{info.kind}:{info.name}": {"distribution": info.distribution,
                                         "version": info.version}
            for info in discover() if (info.kind, info.name) in used}


def analysis_notes(experiment: Experiment) -> list[str]:
    """Warnings that a run used what a real rig cannot have (the true velocity)."""
    true_velocity = sorted(c.index for c in experiment.cases
                           if getattr(c.controller_params, "velocity", None) == "true")
    if not true_velocity:
        return []
    shown = ", ".join(map(str, true_velocity[:10])) + (" ..." if len(true_velocity) > 10 else "")
    return [f"analysis only: case(s) {shown} feed back the simulated true velocity "
            "(controller velocity = \"true\"), which no rig measures"]


def run_experiment(experiment: Experiment, run_dir: Path,
                   report: Callable[[dict], None] = lambda row: None,
                   batch_size: int | None = None) -> RunSummary:
    """Run every case of ``experiment`` and store the run in ``run_dir``.

    Parameters
    ----------
    experiment : Experiment
        Loaded and validated (:func:`ehcli.config.load_experiment`).
    run_dir : Path
        Destination folder; replaced only once the new run is complete.
    report : callable
        Called with each case's row as soon as its batch is done.
    batch_size : int, optional
        At most this many cases a batch (default: all that can batch together).
    """
    started = time.time()
    writer = RunWriter(run_dir)
    rows: list[dict] = []
    timings = []
    try:
        for batch in plan_batches(experiment.cases, batch_size):
            t0 = time.perf_counter()
            try:
                result, error = simulate_batch(batch, experiment.recording), None
            except StepError as exc:
                result, error = None, str(exc)
            batch_rows = _case_rows(batch, result, error, experiment.varied_keys)
            if result is not None and experiment.config.output.timeseries == "all":
                for i, case in enumerate(batch):
                    units = {**TIMESERIES_UNITS,
                             **{name: "" for name in result.columns if name.startswith("ctrl.")}}
                    writer.write_timeseries(case.index, _timeseries_frame(result, i), units)
            timings.append({"cases": len(batch), "seconds": time.perf_counter() - t0})
            for row in batch_rows:
                report(row)
            rows.extend(batch_rows)
        cases = pd.DataFrame(rows).sort_values("case", ignore_index=True)
        canonical = json.dumps(experiment.raw, sort_keys=True, default=str)
        run_info = {
            "ehcli_command": sys.argv,
            "versions": _versions(),
            "plugins": _plugin_versions(experiment),
            "config_hash": hashlib.sha256(canonical.encode()).hexdigest(),
            "experiment_file": str(experiment.path),
            "git_commit": _git_commit(experiment.path.resolve().parent),
            "seed": experiment.config.experiment.seed,
            "n_cases": len(experiment.cases),
            "host": platform.node(),
            "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
            "timings": {"wall_seconds": time.time() - started, "batches": timings},
        }
        run_info["notes"] = analysis_notes(experiment)
        if experiment.recording is not None:
            run_info["replay"] = {"file": str(experiment.recording.path),
                                  "samples": int(experiment.recording.t.size),
                                  "missing_samples": experiment.recording.missing}
        units = {"case": "", "status": "", "error": "", "u_rms_difference": "V", **METRIC_UNITS,
                 **ESTIMATE_METRIC_UNITS}
        path = writer.finish(cases, units, experiment.raw, run_info)
    except BaseException:
        writer.abort()
        raise
    return RunSummary(path, cases)
