"""The run's record: run.json's content, and the units of cases.parquet's columns.

Where a run came from is :func:`ehcli.run.provenance.origin` (shared with
tune.json); this module adds what only a run has: its plugins as they ran,
its cases, its executor, its timings and the analysis notes.
"""

from __future__ import annotations

import functools
import hashlib
import json
import sys
import time
from collections.abc import Mapping, Sequence
from importlib.metadata import packages_distributions, version
from pathlib import Path
from typing import Any

from ehcli.analysis.fit import FIT_METRIC_UNITS
from ehcli.analysis.metrics import ESTIMATE_METRIC_UNITS, METRIC_UNITS
from ehcli.config import Experiment
from ehcli.config.units import experiment_plugins, parameter_units
from ehcli.plugin.registry import resolve_plugin
from ehcli.run.planning import CaseSummary
from ehcli.run.provenance import file_sha256, origin, source_state
from ehcli.store.schema import RUN_ID

__all__ = ["ROW_UNITS", "analysis_notes", "config_hash", "run_info", "stored_units"]

#: Units of the columns of cases.parquet.
ROW_UNITS: dict[str, str] = {
    "case": "",
    "status": "",
    "error": "",
    "u_rms_difference": "V",
    **METRIC_UNITS,
    **ESTIMATE_METRIC_UNITS,
    **FIT_METRIC_UNITS,  # a driven run's
}


def config_hash(experiment: Experiment) -> str:
    """SHA-256 of the experiment as run (file and overrides)."""
    canonical = json.dumps(experiment.raw, sort_keys=True, default=str)
    return hashlib.sha256(canonical.encode()).hexdigest()


def stored_units(experiment: Experiment) -> dict[str, str]:
    """The unit of every column of the run's cases.parquet: its metrics' (:data:`ROW_UNITS`)
    and its parameters', as the core tables and the run's plugins declare them."""
    plugins = experiment_plugins(experiment.raw)
    return {**ROW_UNITS, RUN_ID: "", **parameter_units(experiment.varied_keys, plugins)}


@functools.cache
def _distributions_by_package() -> Mapping[str, list[str]]:
    # a scan of every installed distribution (~0.2 s): once per process
    return packages_distributions()


def _distribution_of(kind: str, model: str, prefer: Sequence[str], cls: type) -> tuple[str, str]:
    """Name and version of the installed distribution that holds class ``cls``."""
    info = resolve_plugin(kind, model, "run.json", prefer)
    if info.cls is cls:
        return info.distribution, info.version
    top = cls.__module__.split(".")[0]
    names = _distributions_by_package().get(top, [])
    if not names:
        return "?", "?"
    return names[0], version(names[0])


def _plugin_versions(experiment: Experiment, summary: CaseSummary) -> dict[str, dict]:
    """The plugins that ran: by the classes the cases hold, so a name two
    distributions offer is recorded as the one that actually ran."""
    found = {}
    prefer = experiment.config.plugins.prefer
    for (kind, model), cls in sorted(summary.used.items()):
        distribution, installed = _distribution_of(kind, model, prefer, cls)
        found[f"{kind}:{model}"] = {
            "distribution": distribution,
            "version": installed,
            "class": f"{cls.__module__}:{cls.__qualname__}",
            "api_version": getattr(cls, "api_version", None),
            # the checkout the plugin's code ran from (an editable install), else null
            "source": _source_of(cls),
        }
    return found


def _source_of(cls: type) -> dict[str, Any] | None:
    """Commit and dirty flag of the checkout holding ``cls``'s package (None: not in one)."""
    module = sys.modules.get(cls.__module__)
    file = getattr(module, "__file__", None)
    if file is None:
        return None
    package = Path(file).resolve().parent
    top = cls.__module__.split(".")[0]
    while package.name != top and package.parent != package:
        package = package.parent
    return source_state(package)


def analysis_notes(experiment: Experiment, summary: CaseSummary | None = None) -> list[str]:
    """Warnings that a run used what a real rig cannot have (controllers' ``true_state`` need).

    ``summary``: the cases' summary when a pass over them took it already
    (else one is taken here, building every case).
    """
    keys = (summary or CaseSummary.of(experiment)).true_state
    notes = []
    for key, indices in keys.items():
        shown = ", ".join(map(str, indices[:10])) + (" ..." if len(indices) > 10 else "")
        value = getattr(experiment.cases[indices[0]].controller_params, key, None)
        why = f"controller {key} = {value!r}" if value is not None else "the controller's design"
        notes.append(
            f"analysis only: case(s) {shown} feed back the simulated true state "
            f"({why}), which no rig measures"
        )
    return notes


def run_info(
    experiment: Experiment,
    started: float,
    timings: dict,
    resumed: int,
    executor: str,
    jobs: int,
    command: Sequence[str] | None = None,
    summary: CaseSummary | None = None,
) -> dict:
    """run.json: what ran, where, with which versions and plugins, how long it took.

    Parameters
    ----------
    experiment : Experiment
    started : float
        When the run started (seconds since the epoch).
    timings : dict
        Seconds: ``wall_seconds``, ``compute_seconds``, ``startup_seconds``, ...
    resumed : int
        Cases a previous run of the same experiment had stored.
    executor : str
        What was asked for (``local`` or ``dask``); the runner adds what ran.
    jobs : int
    command : sequence of str, optional
        The command recorded (default ``sys.argv``).
    summary : CaseSummary, optional
        The cases' summary when the run took it on its way (else a pass takes it).
    """
    summary = summary or CaseSummary.of(experiment)
    info = {
        **origin(
            experiment.path,
            sys.argv if command is None else command,
            ("dask",) if executor == "dask" else (),
        ),
        "plugins": _plugin_versions(experiment, summary),
        "config_hash": config_hash(experiment),
        "seed": experiment.config.experiment.seed,
        "n_cases": len(experiment.cases),
        "resumed_cases": resumed,
        "executor": executor,
        "jobs": jobs,
        "started_at": time.strftime("%Y-%m-%dT%H:%M:%S%z", time.localtime(started)),
        "timings": timings,
        "notes": analysis_notes(experiment, summary),
    }
    if experiment.recording is not None:
        info["replay"] = {
            "file": str(experiment.recording.path),
            "sha256": file_sha256(experiment.recording.path),
            "samples": int(experiment.recording.t.size),
            "missing_samples": experiment.recording.missing,
        }
    return info
