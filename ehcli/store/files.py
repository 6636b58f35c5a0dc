"""Files written whole or not at all: a temporary name, then a rename."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

__all__ = ["atomic_write_bytes", "move_into_place", "open_staging", "read_units", "write_parquet"]


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` under a temporary name, then rename it into place."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_parquet(
    frame: pd.DataFrame,
    path: Path,
    units: dict[str, str],
    fields_metadata: dict[str, dict[str, str]] | None = None,
) -> None:
    """Write ``frame`` to ``path`` atomically, each column's unit in its field metadata.

    Parameters
    ----------
    frame : DataFrame
    path : Path
    units : dict of str to str
        Column -> SI unit, stored as the field metadata ``unit`` and, whole,
        in the schema metadata (``ehcli.units``).
    fields_metadata : dict of str to dict, optional
        Column -> more field metadata, e.g. a signal's plot ``group`` and ``label``.
    """
    table = pa.Table.from_pandas(frame, preserve_index=False)
    extra = fields_metadata or {}
    fields = [
        field.with_metadata({"unit": units.get(field.name, ""), **extra.get(field.name, {})})
        for field in table.schema
    ]
    metadata = dict(table.schema.metadata or {})
    metadata[b"ehcli.units"] = json.dumps(
        {name: units.get(name, "") for name in table.column_names}
    ).encode()
    table = table.cast(pa.schema(fields, metadata=metadata))
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def open_staging(destination: Path, identity: str, resume: bool, made_by: str) -> Path:
    """The hidden staging folder beside ``destination``, kept only for a matching resume.

    ``.<name>.partial`` holds a ``meta.json`` with the identity of what is
    being built. With ``resume`` a staging folder of another identity is a
    UserError (``made_by`` says what differs, for the message); without it,
    one left behind is removed.

    Returns
    -------
    Path
        The staging folder (it exists).
    """
    from ehcli.errors import UserError

    destination.parent.mkdir(parents=True, exist_ok=True)
    staging = destination.parent / f".{destination.name}.partial"
    meta = staging / "meta.json"
    if staging.exists():
        same = meta.is_file() and json.loads(meta.read_text()).get("identity") == identity
        if resume and not same:
            raise UserError(
                f"--resume: {staging} was made from {made_by}; run without --resume to start afresh"
            )
        if not resume:
            shutil.rmtree(staging)
    staging.mkdir(parents=True, exist_ok=True)
    if not meta.is_file():
        atomic_write_bytes(meta, json.dumps({"identity": identity}).encode())
    return staging


def move_into_place(staging: Path, destination: Path) -> Path:
    """Replace ``destination`` by the finished ``staging`` folder (the old one removed after)."""
    old = None
    if destination.exists():
        old = destination.parent / f".{destination.name}.old-{os.getpid()}"
        os.replace(destination, old)
    os.replace(staging, destination)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return destination


def read_units(path: Path) -> dict[str, str]:
    """Column -> unit of a Parquet file written by :func:`write_parquet` (its field metadata)."""
    schema = pq.read_schema(path)
    return {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in schema}
