"""The text of a comparison (:class:`~ehcli.analysis.compare.Comparison`): the
formats of ``ehcli compare --format``.

``table`` and ``markdown`` for reading (units in the headers, six significant
digits, a missing value blank, a grouped metric as one ``mean ± sd`` cell),
``csv`` and ``json`` for tools (full precision, the column names of
``cases.parquet``, the units apart).
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING, Any

import pandas as pd

if TYPE_CHECKING:
    from ehcli.analysis.compare import Comparison

__all__ = ["format_rows"]


def _cell(value: Any) -> str:
    """A text table's cell: six significant digits; NaN and None blank."""
    if isinstance(value, float):
        return "" if math.isnan(value) else f"{value:.6g}"
    return "" if value is None or value is pd.NA else str(value)


def _statistic_cell(mean: Any, sd: Any, n: Any, cases: int) -> str:
    """``mean ± sd`` of a group (the mean alone for one value), its count when some
    of the group's cases have no value (NaN); blank for none."""
    if not isinstance(mean, float) or math.isnan(mean):
        return ""
    text = _cell(mean) if not isinstance(sd, float) or math.isnan(sd) else f"{mean:.6g} ± {sd:.4g}"
    return text if n == cases else f"{text} (n={n})"


def _header(name: str, unit: str) -> str:
    return f"{name} [{unit}]" if unit else name


def _plain(value: Any) -> Any:
    """A cell for JSON: NaN and empty text as null."""
    if isinstance(value, float) and math.isnan(value):
        return None
    return None if value == "" else value


def _text_columns(comparison: Comparison) -> tuple[list[str], list[list[str]], list[str]]:
    """Headers, cells and alignments of a text table (a grouped column: one ``mean ± sd``)."""
    frame, units = comparison.frame, comparison.units
    if comparison.group_by is None:
        header = [_header(c, units.get(c, "")) for c in frame.columns]
        body = [[_cell(v) for v in row] for row in frame.itertuples(index=False)]
        numeric = [pd.api.types.is_numeric_dtype(frame[c]) for c in frame.columns]
        return header, body, ["right" if n else "left" for n in numeric]
    plain = [*comparison.group_by, *(c for c in ("cases", "ok") if c in frame.columns)]
    header = [_header(c, units.get(c, "")) for c in plain]
    header += [_header(f"{m} (mean ± sd)", units.get(f"{m}_mean", "")) for m in comparison.grouped]
    body = []
    for record in frame.to_dict("records"):
        cells = [_cell(record[c]) for c in plain]
        for m in comparison.grouped:
            stats = (record[f"{m}_mean"], record[f"{m}_sd"], record[f"{m}_n"])
            cells.append(_statistic_cell(*stats, record["cases"]))
        body.append(cells)
    numeric = [pd.api.types.is_numeric_dtype(frame[c]) for c in plain]
    align = ["right" if n else "left" for n in numeric] + ["right"] * len(comparison.grouped)
    return header, body, align


def format_rows(comparison: Comparison, fmt: str) -> str:
    """Render a comparison as ``table``, ``markdown``, ``csv`` or ``json``.

    ``table`` and ``markdown`` put the units in the headers and show six
    significant digits, NaN and missing values blank; a grouped comparison
    shows each metric as one ``mean ± sd`` cell (``(n=k)`` after it when
    only k of the group's cases have a value). ``csv`` and ``json`` carry
    full precision under the column names of ``cases.parquet`` (grouped:
    ``<metric>_mean``, ``_sd``, ``_n``), units apart: JSON is an object
    ``{"columns", "units", "rows", "warnings"}`` (NaN and empty cells null,
    and ``"group_by"`` when grouped); CSV starts with one comment line
    ``# units: column=unit, ...`` (read it with ``pandas.read_csv(path,
    comment="#")``), NaN an empty field.
    """
    frame, units = comparison.frame, comparison.units
    if fmt == "csv":
        described = ", ".join(f"{c}={u}" for c, u in units.items() if u)
        body = frame.to_csv(index=False, float_format=lambda x: repr(float(x)))
        return f"# units: {described}\n{body}"
    if fmt == "json":
        rows = [{k: _plain(v) for k, v in r.items()} for r in frame.to_dict("records")]
        document: dict[str, Any] = {"columns": list(frame.columns), "units": units}
        if comparison.group_by is not None:
            document["group_by"] = comparison.group_by
        document.update(rows=rows, warnings=comparison.warnings)
        return json.dumps(document, indent=2, default=str) + "\n"
    header, body, align = _text_columns(comparison)
    from tabulate import tabulate  # only the text formats need it

    text = tabulate(
        body,
        headers=header,
        tablefmt="pipe" if fmt == "markdown" else "plain",
        colalign=align,
        disable_numparse=True,  # cells are already formatted to six digits
    )
    return text + "\n"
