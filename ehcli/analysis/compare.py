"""`ehcli compare`: runs side by side, from the store alone.

One row per (run, case): the run's folder name, the case, the parameters
that vary between the rows, and the metrics. With a baseline run, each row
also gets the ratio and difference of every metric against its matching
baseline case: the baseline case whose values agree on every parameter
column the two runs share (a baseline of one case with no shared parameter
matches every row). A row without a match gets NaN there, and a warning.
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

__all__ = ["RunTable", "compare", "format_rows", "read_run"]

_NON_PARAMETERS = {"case", "status", "error"}
#: Columns always shown when they differ between rows, though no sweep varied them.
_IDENTITY = ("controller.model", "friction.model")


@dataclass
class RunTable:
    """One run's cases with the units of its columns."""

    name: str
    path: Path
    cases: pd.DataFrame
    units: dict[str, str]
    parameters: list[str]  # swept or overridden keys, then synthesized identity keys
    metrics: list[str]
    varied: list[str]  # the swept or overridden keys alone (used for matching)


def read_run(path: str | Path) -> RunTable:
    """A run's cases with their units and parameter columns; UserError if not a run."""
    folder = RunFolder(path)
    cases, units = folder.read_cases()
    as_run = folder.experiment()
    metric_names = [c for c in cases.columns if c not in _NON_PARAMETERS and "." not in c]
    parameters = [c for c in cases.columns if "." in c]
    varied = list(parameters)
    for key in _IDENTITY:
        if key not in cases.columns:
            table_name, leaf = key.split(".")
            cases[key] = as_run.get(table_name, {}).get(leaf, "none")
            parameters.append(key)
    return RunTable(folder.name, folder.path, cases, units, parameters, metric_names, varied)


def _header(name: str, units: dict[str, str]) -> str:
    unit = units.get(name, "")
    return f"{name} [{unit}]" if unit else name


def compare(
    paths: Sequence[str | Path],
    baseline: str | Path | None = None,
    metrics: list[str] | None = None,
    sort: str | None = None,
) -> tuple[pd.DataFrame, list[str]]:
    """The comparison as a DataFrame, plus warnings.

    Parameters
    ----------
    paths : list of path
        Run folders.
    baseline : path, optional
        A run to compare every row against.
    metrics : list of str, optional
        Metric columns to show (default: every metric of the runs).
    sort : str, optional
        Metric to sort by, ascending, NaN last.

    Returns
    -------
    frame : DataFrame
        Columns ``run, case``, the varying parameters, the metrics (headers
        with units) and, with a baseline, ``<metric> ratio`` and
        ``<metric> diff [unit]``.
    warnings : list of str
    """
    runs = [read_run(p) for p in paths]
    units = {k: v for run in runs for k, v in run.units.items()}
    chosen = _chosen_metrics(runs, metrics, sort)
    rows = _rows(runs, chosen)
    parameters = list(dict.fromkeys(p for run in runs for p in run.parameters))
    varying = [p for p in parameters if len({json.dumps(r.get(p), default=str) for r in rows}) > 1]
    warnings = [] if baseline is None else _against_baseline(rows, read_run(baseline), chosen)
    frame = pd.DataFrame(rows).drop(columns="_run")
    if sort is not None:
        frame = frame.sort_values(sort, na_position="last", kind="stable", ignore_index=True)
    columns = ["run", "case", *varying, *chosen]
    if baseline is not None:
        columns += [c for m in chosen for c in (f"{m} ratio", f"{m} diff")]
    frame = frame[columns]
    headers = {m: _header(m, units) for m in chosen}
    headers.update(
        {f"{m} diff": _header(f"{m} diff", {f"{m} diff": units.get(m, "")}) for m in chosen}
    )
    return frame.rename(columns=headers), warnings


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
        raise UserError(f"--sort: unknown metric {sort!r}; the runs have {', '.join(all_metrics)}")
    return chosen


def _rows(runs: list[RunTable], chosen: list[str]) -> list[dict]:
    """One row per (run, case): parameters and the chosen metrics (``_run``: its run)."""
    rows = []
    for run in runs:
        for record in run.cases.to_dict("records"):
            rows.append(
                {
                    "run": run.name,
                    "case": int(record["case"]),
                    **{p: record.get(p) for p in run.parameters},
                    **{m: record.get(m, math.nan) for m in chosen},
                    "_run": run,
                }
            )
    return rows


def _against_baseline(rows: list[dict], base: RunTable, chosen: list[str]) -> list[str]:
    """Add ``<metric> ratio`` and ``<metric> diff`` to each row; warnings for unmatched rows."""
    warnings = []
    for row in rows:
        shared = [p for p in row["_run"].varied if p in base.varied]
        match = base.cases
        for p in shared:
            match = match[match[p] == row.get(p)]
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
            row[f"{m} ratio"] = value / ref if ref != 0.0 else math.nan
            row[f"{m} diff"] = value - ref
    return warnings


def _cell(value: Any) -> str:
    if isinstance(value, float):
        return "nan" if math.isnan(value) else f"{value:.6g}"
    return "" if value is None else str(value)


def format_rows(frame: pd.DataFrame, fmt: str) -> str:
    """Render the comparison as ``table``, ``markdown``, ``csv`` or ``json``.

    ``csv`` and ``json`` carry full precision; ``table`` and ``markdown``
    show six significant digits.
    """
    if fmt == "csv":
        return frame.to_csv(index=False, float_format=lambda x: repr(float(x)))
    if fmt == "json":
        records = frame.to_dict("records")
        clean = [
            {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()}
            for r in records
        ]
        return json.dumps(clean, indent=2, default=str) + "\n"
    header = list(frame.columns)
    body = [[_cell(v) for v in row] for row in frame.itertuples(index=False)]
    numeric = [pd.api.types.is_numeric_dtype(frame[c]) for c in header]
    if fmt == "markdown":
        align = ["---:" if n else "---" for n in numeric]
        lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
        lines += ["| " + " | ".join(row) + " |" for row in body]
        return "\n".join(lines) + "\n"
    widths = [
        max(len(h), *(len(r[j]) for r in body)) if body else len(h) for j, h in enumerate(header)
    ]

    def line(cells: list[str]) -> str:
        return "  ".join(
            c.rjust(w) if n else c.ljust(w) for c, w, n in zip(cells, widths, numeric, strict=True)
        ).rstrip()

    return "\n".join([line(header), *(line(r) for r in body)]) + "\n"
