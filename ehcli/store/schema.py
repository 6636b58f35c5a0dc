"""One schema for every time-series part of a run, and the run's table of units.

A sweep over controllers (or friction models) records different signals per
batch: C2's ``ctrl.Ka_pos``, PI's ``ctrl.error``. Parts with different
columns make ``pd.read_parquet(folder)`` drop columns, DuckDB's glob fail
("schema mismatch") and polars raise; so when a run finishes, every part is
given the union of the columns, in one order, a column a case does not have
being null (:func:`unify_parts`). Parts that already have it are not
rewritten, so a run of one controller pays nothing.

``units.parquet`` (:func:`write_units_table`) is the units of every column of
``cases.parquet`` and of the time series as a table (``file, column, unit``),
for tools that do not show Parquet field metadata (DuckDB, polars)::

    select c.case, c.rms_error, u.unit
    from 'results/x/cases.parquet' c, 'results/x/units.parquet' u
    where u.file = 'cases' and u.column = 'rms_error'
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ehcli.store.files import write_table

__all__ = ["RUN_ID", "UNITS", "new_run_id", "unify_parts", "write_units_table"]

#: The units table's file name in a run folder.
UNITS = "units.parquet"
_UNITS_KEY = b"ehcli.units"
#: The column of ``cases.parquet`` (and the key of run.json) naming the run a row is of.
RUN_ID = "run_id"


def new_run_id(name: str, started: float) -> str:
    """A run's id: its name, its start (local time) and six random hex digits.

    ``fig14-c2-20261214T102044-3f2a91``: readable where rows of several runs
    are read together (``results/*/cases.parquet``), and kept when a rerun
    moves the run to ``<name>.history/`` (its folder's name changes, its id
    does not).
    """
    import secrets
    import time

    stamp = time.strftime("%Y%m%dT%H%M%S", time.localtime(started))
    return f"{name}-{stamp}-{secrets.token_hex(3)}"


def _union(schemas: list[pa.Schema]) -> pa.Schema:
    """Every field of ``schemas`` once, in order of first appearance, with its metadata."""
    fields: dict[str, pa.Field] = {}
    for schema in schemas:
        for field in schema:
            fields.setdefault(field.name, field.with_nullable(True))
    units: dict[str, str] = {}
    for schema in schemas:
        units.update(json.loads((schema.metadata or {}).get(_UNITS_KEY, b"{}")))
    metadata = {_UNITS_KEY: json.dumps({name: units.get(name, "") for name in fields}).encode()}
    return pa.schema(list(fields.values()), metadata=metadata)


def unify_parts(folder: Path) -> pa.Schema | None:
    """Give every ``*.parquet`` part in ``folder`` the same columns; returns the schema.

    A part without a column gets it as nulls of the column's type; columns
    are put in the union's order. Each rewritten part is written under a
    temporary name and renamed (whole or not at all). None when there are
    no parts.
    """
    parts = sorted(folder.glob("*.parquet"))
    if not parts:
        return None
    schemas = [pq.read_schema(part) for part in parts]
    union = _union(schemas)
    names = union.names
    for part, schema in zip(parts, schemas, strict=True):
        if schema.names == names and all(
            schema.field(n).metadata == union.field(n).metadata for n in names
        ):
            continue
        table = pq.read_table(part)
        columns = [
            table.column(name) if name in schema.names else pa.nulls(len(table), field.type)
            for name, field in zip(names, union, strict=True)
        ]
        write_table(pa.Table.from_arrays(columns, schema=union), part)
    return union


def write_units_table(path: Path, cases_units: dict[str, str], series: pa.Schema | None) -> None:
    """``units.parquet``: one row per column of ``cases.parquet`` and of the time series.

    Parameters
    ----------
    path : Path
        The file to write (``<run>/units.parquet``), atomically.
    cases_units : dict
        Column of ``cases.parquet`` -> unit.
    series : pyarrow.Schema, optional
        The time series' schema (:func:`unify_parts`), units in its field metadata.
    """
    rows = [("cases", column, unit) for column, unit in cases_units.items()]
    for field in series or []:
        unit = (field.metadata or {}).get(b"unit", b"").decode()
        rows.append(("timeseries", field.name, unit))
    table = pa.table(
        {
            "file": [r[0] for r in rows],
            "column": [r[1] for r in rows],
            "unit": [r[2] for r in rows],
        }
    )
    write_table(table, path)
