"""A sweep's cases as one table: which columns are keys, and each point's statistics.

A run's keys are the columns of its cases.parquet that name parameters
(dotted names) and differ between its cases: ``grid`` keys (set per case by
a grid, a zip or ``--set``) and ``random`` ones (drawn by ``[sweep.random]``);
``sweep.replicate`` is not a key but the replicates a point's statistics are
over. Several runs are read as one table, ``run`` a key, a key one run sweeps
taking the other runs' values from their experiments. The figures
(:mod:`ehcli.analysis.sweep_plot`) and the report read it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from ehcli.analysis.compare import read_run
from ehcli.store import RunFolder

__all__ = [
    "REPLICATE",
    "SweepTable",
    "default_kind",
    "is_numeric",
    "is_sweep",
    "ordered_values",
    "point_statistics",
    "read_sweep",
]

REPLICATE = "sweep.replicate"


@dataclass
class SweepTable:
    """The cases of one or more runs as one table, and what their columns are."""

    frame: pd.DataFrame  # run, case, status, the keys, the metrics
    units: dict[str, str]
    metrics: list[str]
    grid: list[str]  # keys set per case by a grid, a zip or --set (and ``run``), varying
    random: list[str]  # keys drawn by [sweep.random], varying
    runs: list[str]
    seeds: dict[str, Any] = field(default_factory=dict)  # run -> [sweep.random] seed

    @property
    def keys(self) -> list[str]:
        """Every key, grid ones first."""
        return [*self.grid, *self.random]

    @property
    def replicated(self) -> bool:
        """Whether the runs repeat their points (``[sweep] repeat`` > 1)."""
        return REPLICATE in self.frame and self.frame[REPLICATE].nunique() > 1


def _random_keys(folder: RunFolder) -> list[str]:
    sweep = folder.experiment().get("sweep", {})
    drawn = sweep.get("random", {}) if isinstance(sweep, dict) else {}
    return [k for k in drawn if k not in ("n", "seed")] if isinstance(drawn, dict) else []


def read_sweep(runs: Sequence[str | Path]) -> SweepTable:
    """Read the cases of run folders ``runs`` as one :class:`SweepTable`.

    Parameters
    ----------
    runs : list of path
        Run folders (cases.parquet and experiment.toml are read).

    Returns
    -------
    SweepTable
    """
    tables = [read_run(r) for r in runs]
    frames, units, metrics, drawn = [], {}, [], set()
    seeds: dict[str, Any] = {}
    for run in tables:
        frames.append(run.cases.assign(run=run.name))
        units.update({k: v for k, v in run.units.items() if v})
        metrics += [m for m in run.metrics if m not in metrics]
        random = _random_keys(RunFolder(run.path))
        drawn.update(random)
        if random:
            seeds[run.name] = RunFolder(run.path).experiment()["sweep"]["random"].get("seed", 0)
    frame = pd.concat(frames, ignore_index=True)
    names = list(dict.fromkeys(t.name for t in tables))
    columns = [c for c in frame.columns if "." in c and c != REPLICATE]
    for run in tables:  # a key another run sweeps: this run's value from its experiment
        for column in (c for c in columns if c not in run.cases and c in run.parameters):
            frame.loc[frame["run"] == run.name, column] = run.parameters[column]
    varying = [c for c in columns if frame[c].nunique(dropna=False) > 1]
    grid = [c for c in varying if c not in drawn]
    if len(names) > 1:
        grid.append("run")
    random = [c for c in varying if c in drawn]
    return SweepTable(frame, units, metrics, grid, random, names, seeds)


def is_sweep(runs: Sequence[str | Path]) -> bool:
    """Whether some run's cases differ in a parameter (a grid, a zip or random draws)."""
    return any(read_sweep([path]).keys for path in runs)


def default_kind(runs: Sequence[str | Path]) -> str:
    """``"sweep"`` for runs of which one is a sweep, or that stored no time series but
    replicates; else ``"timeseries"``."""
    if is_sweep(runs):
        return "sweep"
    stored = any(RunFolder(path).stored_cases() for path in runs)
    return "sweep" if not stored and read_sweep(runs).replicated else "timeseries"


def point_statistics(frame: pd.DataFrame, keys: list[str], metric: str) -> pd.DataFrame:
    """Mean, sd and count of ``metric`` over the ok cases of each point.

    Parameters
    ----------
    frame : DataFrame
        Cases with a ``status`` column, the ``keys`` and ``metric``.
    keys : list of str
        The columns that make a point (a group).
    metric : str
        The column to describe.

    Returns
    -------
    DataFrame
        One row per point, sorted by the keys: the keys, then ``mean``,
        ``sd`` (sample sd, ddof 1; NaN for one value) and ``n`` (ok cases
        with a finite value), ``ok`` (the point's ok cases) and ``not_ok``
        (its other cases). A point without an ok case has NaN statistics.
    """
    ok = frame["status"] == "ok"
    values = frame[metric].where(ok)
    grouped = frame.assign(_value=values, _ok=ok, _not_ok=~ok).groupby(
        keys, sort=True, dropna=False
    )
    stats = grouped["_value"].agg(mean="mean", sd="std", n="count")
    stats["ok"] = grouped["_ok"].sum().astype(int)
    stats["not_ok"] = grouped["_not_ok"].sum().astype(int)
    return stats.reset_index()


def is_numeric(values: pd.Series) -> bool:
    return bool(pd.api.types.is_numeric_dtype(values) and not pd.api.types.is_bool_dtype(values))


def ordered_values(values: pd.Series) -> list[Any]:
    """Numbers ascending; text (plugin names) in the order the cases give them (the file's)."""
    unique = list(dict.fromkeys(values.dropna()))
    return sorted(unique) if is_numeric(values) else unique
