"""`ehcli compare`: runs side by side, from the store alone.

One row per (run, case): the run's folder name, the case, every parameter
that differs between the rows, and the metrics. A row's parameters are its
run's experiment as run (``experiment.toml``, resolved: the defaults of
the core tables and of the run's plugins filled in), with the case's swept
values over them; so two runs whose files differ in a key no sweep varied
show that key. With a baseline run, each row also gets the ratio and the
difference of every metric against its matching baseline case: the
baseline case whose values agree on every swept key the two runs share (a
baseline of one case with no shared swept key matches every row). A row
without a match gets NaN there, and a warning; so does a baseline that runs
another controller or friction model.

A row's plugin parameters are its own: in a sweep over ``controller.model``
a C2 row shows ``controller.K3`` and a PI row ``controller.Kp`` and
``controller.Ki`` (blank where a row's plugin has no such key), resolved from
the run's file with the row's swept values set.

With ``group_by``, the rows that share the given keys (default: the run and
every parameter but ``sweep.replicate``, i.e. the replicates of one
parameter set) become one row: the number of its cases (``cases``) and each
metric's mean, sample standard deviation and count over them
(``<metric>_mean``, ``<metric>_sd``, ``<metric>_n``), NaN values (a diverged
case's) left out, as pandas' ``groupby(keys).agg(["mean", "std", "count"])``.

Columns are named as in ``cases.parquet`` (``rms_error``, ``controller.K3``,
``rms_error_ratio``, ``rms_error_diff``); their units come apart, in
:attr:`Comparison.units`, for every column: the store's, else what the core
tables and the run's plugins declare (:mod:`ehcli.config.units`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from ehcli.analysis.compare_format import format_rows
from ehcli.errors import UserError, did_you_mean
from ehcli.store import RunFolder

__all__ = [
    "REPLICATE",
    "Comparison",
    "RunTable",
    "compare",
    "format_rows",
    "read_run",
    "run_parameters",
]

#: Columns of cases.parquet that are neither parameters nor metrics.
_NON_PARAMETERS = {"run_id", "case", "status", "error"}
#: Tables of experiment.toml that are not parameters of a case (how a run is
#: swept, stored or tuned), and keys that only name a run.
_NOT_COMPARED = ("sweep", "output", "tune", "plugins")
_NAMES = ("experiment.name",)
#: Keys a baseline should share with every row: the plugins that ran.
_IDENTITY = ("controller.model", "friction.model")
#: The column that numbers a parameter set's noise replicates (``[sweep] repeat``).
REPLICATE = "sweep.replicate"
#: What each statistic of a group is called in its column's name.
_STATISTICS = {"mean": "mean", "std": "sd", "count": "n"}


@dataclass
class RunTable:
    """One run's cases with the units of its columns."""

    name: str
    path: Path
    cases: pd.DataFrame
    units: dict[str, str]
    parameters: dict[str, Any]  # the run's resolved experiment, dotted keys
    metrics: list[str]
    varied: list[str]  # the swept or overridden keys (columns of cases.parquet)
    raw: dict[str, Any] = field(default_factory=dict)  # experiment.toml as read
    plugins: dict[str, dict[str, type]] = field(default_factory=dict)  # kind -> model -> class
    _own: dict[tuple[str, str], dict[str, Any]] = field(default_factory=dict, repr=False)

    def row_parameters(self, values: dict[str, Any]) -> dict[str, Any]:
        """A row's parameters: the run's, its swept ``values`` over them, and the
        plugin tables those values choose resolved anew (its own model's keys)."""
        parameters = dict(self.parameters)
        for kind in ("controller", "friction"):
            mine = {k: v for k, v in values.items() if k.startswith(f"{kind}.")}
            # a plain key over the run's own model changes only itself; a model, or a
            # key of a model's subtable, changes which keys the row's plugin has
            if not any(k == f"{kind}.model" or k.count(".") > 1 for k in mine):
                continue
            signature = (kind, json.dumps(mine, sort_keys=True, default=str))
            own = self._own.get(signature)
            if own is None:
                own = _own_plugin_keys(kind, self.raw.get(kind), mine)
                self._own[signature] = own
            parameters = {k: v for k, v in parameters.items() if not k.startswith(f"{kind}.")}
            parameters.update(own)
        parameters.update(values)
        return parameters


@dataclass
class Comparison:
    """What :func:`compare` gives: the rows, their columns' units, and warnings.

    ``group_by`` is the keys the rows were grouped by (None: a row per case),
    and ``grouped`` the columns whose statistics a grouped row holds
    (``<name>_mean``, ``<name>_sd``, ``<name>_n``).
    """

    frame: pd.DataFrame
    units: dict[str, str]
    warnings: list[str]
    group_by: list[str] | None = None
    grouped: list[str] = field(default_factory=list)


def _flatten(table: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in table.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(_flatten(value, f"{name}."))
        elif isinstance(value, list):
            flat[name] = json.dumps(value)  # a list compares, and shows, as one value
        else:
            flat[name] = value
    return flat


def _plugin_keys(kind: str, table: dict[str, Any]) -> dict[str, Any]:
    """A ``[controller]`` or ``[friction]`` table with the plugin's defaults filled in."""
    from ehcli.plugin.registry import load_plugin, split_name

    keys = {k: v for k, v in table.items() if not isinstance(v, dict)}
    model = keys.pop("model", None)
    chosen = table.get(split_name(model)[1]) if isinstance(model, str) else None
    if isinstance(chosen, dict):
        keys.update(chosen)  # [kind.<model>]: the chosen model's own keys
    try:
        cls = load_plugin(kind, str(model), "compare", smoke=False)  # its Params alone
        keys = cls.Params.model_validate(keys).model_dump(mode="json")
    except Exception:  # noqa: BLE001 -- not installed, or changed since: the file's keys
        pass
    return {"model": model, **keys}


def _own_plugin_keys(kind: str, table: Any, values: dict[str, Any]) -> dict[str, Any]:
    """``kind``'s resolved keys (dotted) for a row whose swept ``values`` are set over
    the run's ``[kind]`` table."""
    from ehcli.config.overrides import set_dotted

    own = json.loads(json.dumps(table if isinstance(table, dict) else {}))  # a deep copy
    for key, value in values.items():
        set_dotted(own, key.split(".", 1)[1], value, "compare")
    return _flatten({kind: _plugin_keys(kind, own)})


def run_parameters(raw: dict[str, Any]) -> dict[str, Any]:
    """An experiment as run, resolved and flattened to dotted keys.

    Parameters
    ----------
    raw : dict
        ``experiment.toml`` as read.

    Returns
    -------
    dict
        ``{"controller.K3": 1.6e-11, "plant.preset": "alleyne2000", ...}``:
        every key of the core tables (defaults filled in) and of the run's
        plugins (their ``Params`` defaults too, when installed), less the
        tables that say how a run is swept, stored or tuned.
    """
    from pydantic import ValidationError

    from ehcli.config import ExperimentFile, resolved_plant

    try:
        validated = ExperimentFile.model_validate(raw)
    except ValidationError:  # a file of another ehcli version: as written
        resolved = dict(raw)
    else:
        resolved = validated.model_dump(mode="json")
        # the plant by value: its preset's parameters with the file's overrides
        resolved["plant"] = {"preset": validated.plant.preset, **resolved_plant(validated.plant)}
    for kind in ("controller", "friction"):
        if isinstance(raw.get(kind), dict):
            resolved[kind] = _plugin_keys(kind, raw[kind])
    kept = {k: v for k, v in resolved.items() if k not in _NOT_COMPARED and v is not None}
    flat = _flatten(kept)
    return {k: v for k, v in flat.items() if k not in _NAMES}


def read_run(path: str | Path) -> RunTable:
    """A run's cases with their units and parameters; UserError if not a run."""
    from ehcli.config.units import experiment_plugins

    folder = RunFolder(path)
    cases, units = folder.read_cases()
    metric_names = [c for c in cases.columns if c not in _NON_PARAMETERS and "." not in c]
    varied = [c for c in cases.columns if "." in c]
    raw = folder.experiment()
    return RunTable(
        folder.name,
        folder.path,
        cases,
        units,
        run_parameters(raw),
        metric_names,
        varied,
        raw,
        experiment_plugins(raw, "compare"),
    )


def compare(
    paths: Sequence[str | Path],
    baseline: str | Path | None = None,
    metrics: list[str] | None = None,
    sort: str | None = None,
    limit: int | None = None,
    only_changed: bool = False,
    parameters: list[str] | None = None,
    group_by: list[str] | None = None,
) -> Comparison:
    """The comparison of stored runs, case by case or by groups of cases.

    Parameters
    ----------
    paths : list of path
        Run folders.
    baseline : path, optional
        A run to compare every row against.
    metrics : list of str, optional
        Metric columns to show (default: every metric of the runs).
    sort : str, optional
        Metric to sort by, ascending; ``-metric`` for descending; NaN last
        (grouped: by the metric's mean).
    limit : int, optional
        At most this many rows (after sorting).
    only_changed : bool
        Leave out the metrics equal in every row.
    parameters : list of str, optional
        Show only these parameter columns (dotted keys) of those that differ.
    group_by : list of str, optional
        Group the rows by these keys (parameters, or ``run``); ``[]``: the
        replicates of each parameter set (the run and every parameter that
        differs between rows, but ``sweep.replicate``).

    Returns
    -------
    Comparison
        ``frame`` with columns ``run, case`` (and ``status`` when a row is
        not ``ok``: failed, diverged, unstable), the parameters that differ
        between rows, the metrics and, with a baseline, ``<metric>_ratio``
        and ``<metric>_diff``; grouped: the keys, ``cases``, and
        ``<column>_mean``, ``<column>_sd``, ``<column>_n`` for each of those
        columns. ``units`` of every column; ``warnings``.
    """
    runs = [read_run(p) for p in paths]
    descending = sort is not None and sort.startswith("-")
    sort_by = sort[1:] if sort is not None and descending else sort
    chosen = _chosen_metrics(runs, metrics, sort_by)
    rows = _rows(runs, chosen)
    varying = _varying(runs, rows)
    keys = None if group_by is None else _group_keys(group_by, varying, rows)
    if parameters is not None:
        if keys is not None:
            raise UserError(
                "--params and --group-by: the grouped rows show the keys they are grouped "
                "by; give those with --group-by KEYS"
            )
        varying = [p for p in varying if p in parameters]
    shown_parameters = varying if keys is None else [k for k in keys if k != "run"]
    for row in rows:
        row.update({p: row["_parameters"].get(p) for p in shown_parameters})
    warnings = [] if baseline is None else _against_baseline(rows, read_run(baseline), chosen)
    frame = pd.DataFrame(rows).drop(columns=["_run", "_parameters"])
    for p in shown_parameters:  # numbers with gaps (a key one plugin has, another not)
        values = [v for v in frame[p] if v is not None]
        if values and all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            frame[p] = pd.to_numeric(frame[p])
    compared = [*chosen, *(f"{m}_{s}" for m in chosen for s in ("ratio", "diff") if baseline)]
    units = _units(runs, [*shown_parameters, *chosen])
    for m in chosen:
        units[f"{m}_ratio"], units[f"{m}_diff"] = "", units.get(m, "")
    if keys is not None:
        frame = _grouped(frame, keys, compared)
        sort_by = None if sort_by is None else f"{sort_by}_mean"
    if sort_by is not None:
        frame = frame.sort_values(
            sort_by, ascending=not descending, na_position="last", kind="stable", ignore_index=True
        )
    if limit is not None:
        frame = frame.head(limit)
    shown = chosen
    if only_changed:
        column = "{}" if keys is None else "{}_mean"
        shown = [m for m in chosen if frame[column.format(m)].nunique(dropna=False) > 1]
    listed = [*shown, *(f"{m}_{s}" for m in shown for s in ("ratio", "diff") if baseline)]
    # a case that failed, diverged or ran away (unstable) is said so beside its numbers
    # (grouped: how many of the group's cases are ok)
    if keys is None:
        not_ok = bool((frame["status"] != "ok").any())
    else:
        not_ok = bool((frame["ok"] < frame["cases"]).any())
    if keys is None:
        columns = ["run", "case", *(["status"] if not_ok else []), *varying, *listed]
        column_units = {c: units.get(c, "") for c in columns}
        return Comparison(frame[columns], column_units, warnings)
    stats = [f"{m}_{s}" for m in listed for s in _STATISTICS.values()]
    columns = [*keys, "cases", *(["ok"] if not_ok else []), *stats]
    column_units = {c: units.get(c, "") for c in [*keys, "cases", "ok"]}
    for m in listed:
        column_units.update({f"{m}_mean": units.get(m, ""), f"{m}_sd": units.get(m, "")})
        column_units[f"{m}_n"] = ""
    return Comparison(frame[columns], column_units, warnings, keys, listed)


def _varying(runs: list[RunTable], rows: list[dict]) -> list[str]:
    """The parameters whose value differs between rows: swept keys first (what a
    reader looks for), then the rest in the file's order."""
    swept = [p for run in runs for p in run.varied]
    keys = list(dict.fromkeys([*swept, *(p for row in rows for p in row["_parameters"])]))
    return [
        p for p in keys if len({json.dumps(r["_parameters"].get(p), default=str) for r in rows}) > 1
    ]


def _units(runs: list[RunTable], columns: list[str]) -> dict[str, str]:
    """Each column's unit: the one a run stored, else what its tables and plugins declare."""
    from ehcli.config.units import key_unit

    units = {"run": "", "case": "", "cases": "", "ok": "", "status": ""}
    for column in columns:
        stored = next((run.units[column] for run in runs if run.units.get(column)), "")
        if not stored and "." in column:
            stored = next((u for run in runs if (u := key_unit(column, run.plugins))), "")
        units[column] = stored
    return units


def _group_keys(asked: list[str], varying: list[str], rows: list[dict]) -> list[str]:
    """The keys to group by: those asked for (checked), or the replicates' default."""
    if not asked:
        return ["run", *(p for p in varying if p != REPLICATE)]
    known = list(dict.fromkeys(["run", *(p for row in rows for p in row["_parameters"])]))
    for key in asked:
        if key in known:
            continue
        if Path(key).is_dir():
            raise UserError(
                f"--group-by {key}: is a folder, not a key; put --group-by after the runs "
                "(ehcli compare RUN... --group-by) to group replicates, or give keys "
                "(--group-by controller.K3)"
            )
        hint = did_you_mean(key, known)
        raise UserError(
            f"--group-by: unknown key {key!r}{hint}; the rows vary in "
            f"{', '.join(varying) or 'nothing'} (or group by run)"
        )
    return list(dict.fromkeys(asked))


def _grouped(frame: pd.DataFrame, keys: list[str], columns: list[str]) -> pd.DataFrame:
    """One row per group of ``keys``, in order of first appearance: ``cases``, ``ok``
    (its cases of status ok), and the mean, sample sd and count of each of
    ``columns`` (NaN left out)."""
    groups = frame.groupby(keys, dropna=False, sort=False)
    statistics = groups[columns].agg(list(_STATISTICS))
    statistics.columns = [f"{c}_{_STATISTICS[s]}" for c, s in statistics.columns]
    statistics.insert(0, "cases", groups.size())
    statistics.insert(1, "ok", groups["status"].agg(lambda status: int((status == "ok").sum())))
    return statistics.reset_index()


def _chosen_metrics(runs: list[RunTable], metrics: list[str] | None, sort: str | None) -> list[str]:
    """The metrics asked for (default: all the runs have); UserError for an unknown one."""
    all_metrics = list(dict.fromkeys(m for run in runs for m in run.metrics))
    chosen = metrics or all_metrics
    unknown = [m for m in chosen if m not in all_metrics]
    if unknown:
        hint = did_you_mean(unknown[0], all_metrics)
        raise UserError(
            f"--metrics: unknown {', '.join(unknown)}{hint}; the runs have {', '.join(all_metrics)}"
        )
    if sort is not None and sort not in all_metrics:
        hint = did_you_mean(sort, all_metrics)
        raise UserError(
            f"--sort: unknown metric {sort!r}{hint}; the runs have {', '.join(all_metrics)} "
            "(-METRIC sorts descending)"
        )
    return chosen


def _rows(runs: list[RunTable], chosen: list[str]) -> list[dict]:
    """One row per (run, case): the chosen metrics, and ``_parameters``: its run's
    parameters with the case's swept values over them (its own plugin's keys)."""
    rows = []
    for run in runs:
        for record in run.cases.to_dict("records"):
            rows.append(
                {
                    "run": run.name,
                    "case": int(record["case"]),
                    "status": record.get("status", "ok"),
                    **{m: record.get(m, math.nan) for m in chosen},
                    "_run": run,
                    "_parameters": run.row_parameters({p: record.get(p) for p in run.varied}),
                }
            )
    return rows


def _against_baseline(rows: list[dict], base: RunTable, chosen: list[str]) -> list[str]:
    """Add ``<metric>_ratio`` and ``<metric>_diff`` to each row; warnings for unmatched rows
    and for a baseline that runs other plugins."""
    warnings = []
    for run in {id(row["_run"]): row["_run"] for row in rows}.values():
        for key in _IDENTITY:
            ours, theirs = run.parameters.get(key), base.parameters.get(key)
            if ours != theirs:
                warnings.append(
                    f"baseline {base.name} runs {key} = {theirs!r}, {run.name} runs {ours!r}: "
                    "the ratios compare different plugins"
                )
    for row in rows:
        shared = [p for p in row["_run"].varied if p in base.varied]
        match = base.cases
        for p in shared:
            match = match[match[p] == row["_parameters"].get(p)]
        if len(match) != 1:
            warnings.append(
                f"{row['run']} case {row['case']}: "
                f"{'no' if len(match) == 0 else 'more than one'} matching "
                f"baseline case in {base.name} (matched on "
                f"{', '.join(shared) or 'no shared parameter'}); ratio and "
                "difference left NaN"
            )
        for m in chosen:
            ref = float(match.iloc[0][m]) if len(match) == 1 and m in match else math.nan
            value = row[m]
            row[f"{m}_ratio"] = value / ref if ref != 0.0 else math.nan
            row[f"{m}_diff"] = value - ref
    return warnings
