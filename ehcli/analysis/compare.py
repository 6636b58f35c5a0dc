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

Columns are named as in ``cases.parquet`` (``rms_error``, ``controller.K3``,
``rms_error_ratio``, ``rms_error_diff``); their units come apart, in
:attr:`Comparison.units`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from ehcli.errors import UserError
from ehcli.store import RunFolder

__all__ = ["Comparison", "RunTable", "compare", "format_rows", "read_run", "run_parameters"]

_NON_PARAMETERS = {"case", "status", "error"}
#: Tables of experiment.toml that are not parameters of a case (how a run is
#: swept, stored or tuned), and keys that only name a run.
_NOT_COMPARED = ("sweep", "output", "tune", "plugins")
_NAMES = ("experiment.name",)
#: Keys a baseline should share with every row: the plugins that ran.
_IDENTITY = ("controller.model", "friction.model")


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


@dataclass
class Comparison:
    """What :func:`compare` gives: the rows, their columns' units, and warnings."""

    frame: pd.DataFrame
    units: dict[str, str]
    warnings: list[str]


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
    keys = {k: v for k, v in table.items() if not isinstance(v, dict)}
    model = keys.pop("model", None)
    chosen = table.get(model) if isinstance(model, str) else None
    if isinstance(chosen, dict):
        keys.update(chosen)  # [kind.<model>]: the chosen model's own keys
    try:
        from ehcli.plugin.registry import load_plugin

        cls = load_plugin(kind, str(model), "compare")
        keys = cls.Params.model_validate(keys).model_dump(mode="json")
    except Exception:  # noqa: BLE001 -- not installed, or changed since: the file's keys
        pass
    return {"model": model, **keys}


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
    folder = RunFolder(path)
    cases, units = folder.read_cases()
    metric_names = [c for c in cases.columns if c not in _NON_PARAMETERS and "." not in c]
    varied = [c for c in cases.columns if "." in c]
    parameters = run_parameters(folder.experiment())
    return RunTable(folder.name, folder.path, cases, units, parameters, metric_names, varied)


def compare(
    paths: Sequence[str | Path],
    baseline: str | Path | None = None,
    metrics: list[str] | None = None,
    sort: str | None = None,
    limit: int | None = None,
    only_changed: bool = False,
    parameters: list[str] | None = None,
) -> Comparison:
    """The comparison of stored runs, case by case.

    Parameters
    ----------
    paths : list of path
        Run folders.
    baseline : path, optional
        A run to compare every row against.
    metrics : list of str, optional
        Metric columns to show (default: every metric of the runs).
    sort : str, optional
        Metric to sort by, ascending; ``-metric`` for descending; NaN last.
    limit : int, optional
        At most this many rows (after sorting).
    only_changed : bool
        Leave out the metrics equal in every row.
    parameters : list of str, optional
        Show only these parameter columns (dotted keys) of those that differ.

    Returns
    -------
    Comparison
        ``frame`` with columns ``run, case`` (and ``status`` when a row is
        not ``ok``: failed, diverged, unstable), the parameters that differ
        between rows, the metrics and, with a baseline, ``<metric>_ratio``
        and ``<metric>_diff``; ``units`` of those columns; ``warnings``.
    """
    runs = [read_run(p) for p in paths]
    units = {k: v for run in runs for k, v in run.units.items()}
    descending = sort is not None and sort.startswith("-")
    sort_by = sort[1:] if sort is not None and descending else sort
    chosen = _chosen_metrics(runs, metrics, sort_by)
    rows = _rows(runs, chosen)
    # swept keys first (what a reader looks for), then the rest in the file's order
    swept = [p for run in runs for p in run.varied]
    keys = list(dict.fromkeys([*swept, *(p for row in rows for p in row["_parameters"])]))
    varying = [
        p for p in keys if len({json.dumps(r["_parameters"].get(p), default=str) for r in rows}) > 1
    ]
    if parameters is not None:
        varying = [p for p in varying if p in parameters]
    for row in rows:
        row.update({p: row["_parameters"].get(p) for p in varying})
    warnings = [] if baseline is None else _against_baseline(rows, read_run(baseline), chosen)
    frame = pd.DataFrame(rows).drop(columns=["_run", "_parameters"])
    for p in varying:  # numbers with gaps (a key one plugin has and another not): numeric
        values = [v for v in frame[p] if v is not None]
        if values and all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
            frame[p] = pd.to_numeric(frame[p])
    if sort_by is not None:
        frame = frame.sort_values(
            sort_by, ascending=not descending, na_position="last", kind="stable", ignore_index=True
        )
    if limit is not None:
        frame = frame.head(limit)
    shown = chosen
    if only_changed:
        shown = [m for m in chosen if frame[m].nunique(dropna=False) > 1]
    # a case that failed, diverged or ran away (unstable) is said so beside its numbers
    status = ["status"] if (frame["status"] != "ok").any() else []
    columns = ["run", "case", *status, *varying, *shown]
    if baseline is not None:
        columns += [c for m in shown for c in (f"{m}_ratio", f"{m}_diff")]
    frame = frame[columns]
    column_units = {c: units.get(c, "") for c in ["case", *varying, *shown]}
    column_units["run"] = column_units["status"] = ""
    if baseline is not None:
        for m in shown:
            column_units[f"{m}_ratio"], column_units[f"{m}_diff"] = "", units.get(m, "")
    return Comparison(frame, {c: column_units.get(c, "") for c in columns}, warnings)


def _chosen_metrics(runs: list[RunTable], metrics: list[str] | None, sort: str | None) -> list[str]:
    """The metrics asked for (default: all the runs have); UserError for an unknown one."""
    all_metrics = list(dict.fromkeys(m for run in runs for m in run.metrics))
    chosen = metrics or all_metrics
    unknown = [m for m in chosen if m not in all_metrics]
    if unknown:
        raise UserError(
            f"--metrics: unknown {', '.join(unknown)}; the runs have {', '.join(all_metrics)}"
        )
    if sort is not None and sort not in all_metrics:
        raise UserError(
            f"--sort: unknown metric {sort!r}; the runs have {', '.join(all_metrics)} "
            "(-METRIC sorts descending)"
        )
    return chosen


def _rows(runs: list[RunTable], chosen: list[str]) -> list[dict]:
    """One row per (run, case): the chosen metrics, and ``_parameters``: its run's
    parameters with the case's swept values over them."""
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
                    "_parameters": {**run.parameters, **{p: record.get(p) for p in run.varied}},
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


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.6g}"
    return "" if value is None else str(value)


def _header(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def _plain(value: Any) -> Any:
    """A cell for JSON: NaN and empty text as null."""
    if isinstance(value, float) and math.isnan(value):
        return None
    return None if value == "" else value


def format_rows(comparison: Comparison, fmt: str) -> str:
    """Render a comparison as ``table``, ``markdown``, ``csv`` or ``json``.

    ``table`` and ``markdown`` put the units in the headers and show six
    significant digits. ``csv`` and ``json`` carry full precision under the
    column names of ``cases.parquet``, units apart: JSON is an object
    ``{"columns", "units", "rows", "warnings"}`` (NaN and empty cells null);
    CSV starts with one comment line ``# units: column=unit, ...`` (read it
    with ``pandas.read_csv(path, comment="#")``).
    """
    frame, units = comparison.frame, comparison.units
    if fmt == "csv":
        described = ", ".join(f"{c}={u}" for c, u in units.items() if u)
        body = frame.to_csv(index=False, float_format=lambda x: repr(float(x)))
        return f"# units: {described}\n{body}"
    if fmt == "json":
        rows = [{k: _plain(v) for k, v in r.items()} for r in frame.to_dict("records")]
        document = {
            "columns": list(frame.columns),
            "units": units,
            "rows": rows,
            "warnings": comparison.warnings,
        }
        return json.dumps(document, indent=2, default=str) + "\n"
    header = [_header(c, units.get(c, "")) for c in frame.columns]
    body = [[_cell(v) for v in row] for row in frame.itertuples(index=False)]
    align = ["right" if pd.api.types.is_numeric_dtype(frame[c]) else "left" for c in frame.columns]
    from tabulate import tabulate  # only the text formats need it

    text = tabulate(
        body,
        headers=header,
        tablefmt="pipe" if fmt == "markdown" else "plain",
        colalign=align,
        disable_numparse=True,  # cells are already formatted to six digits
    )
    return text + "\n"
