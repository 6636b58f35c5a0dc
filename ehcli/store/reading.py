"""Reading the store's files: a damaged one is one line naming it, never a traceback.

Every reader of a run (``ehcli plot``, ``export``, ``identify``, ``compare``,
``runs``, ``report``, ``ehcli.open``) reads its files through these
functions, which refuse what a finished run never holds: a file that is
empty, torn (no Parquet footer), a folder or missing; a table without the
columns the store writes, or with a column of another type; a JSON file that
is not an object; TOML that does not parse. The refusal is a
:class:`DamagedStore`, a :class:`~ehcli.errors.UserError`: the CLI prints it
as ``error: <file>: ...`` and exits with status 2.
"""

from __future__ import annotations

import json
import re
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from ehcli.errors import UserError

__all__ = [
    "DamagedStore",
    "damaged",
    "read_json_object",
    "read_schema",
    "read_table",
    "read_toml",
    "require_columns",
]

#: What a damaged run's message ends with: how to get a sound one back.
REBUILD = "rerun the command that made the folder to rebuild it"
#: Kinds of column :func:`require_columns` checks, and what each accepts.
_KINDS = {
    "integer": (pa.types.is_integer,),
    "number": (pa.types.is_integer, pa.types.is_floating, pa.types.is_boolean),
    "text": (pa.types.is_string, pa.types.is_large_string, pa.types.is_string_view),
}
_WORDS = {"integer": "integers", "number": "numbers", "text": "text"}
_ARROW_PREFIX = re.compile(r"^Could not open Parquet input source '.*?': ")


class DamagedStore(UserError):
    """A file of the store that is not what the store writes there (torn, empty, foreign).

    The message names the file, what is wrong with it, and how to get a
    sound store back.
    """


def damaged(path: Path, what: str, fix: str = REBUILD) -> DamagedStore:
    """The error for a damaged file, to raise: ``<path>: damaged: <what>; <fix>``.

    Parameters
    ----------
    path : Path
        The file.
    what : str
        What is wrong with it (``empty (0 bytes)``).
    fix : str, optional
        How to get a sound store back (default: rerun what made the folder).

    Returns
    -------
    DamagedStore
    """
    return DamagedStore(f"{path}: damaged: {what}; {fix}")


def _reason(exc: BaseException) -> str:
    """What a reader's exception says, in one short line without the path it repeats."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    text = _ARROW_PREFIX.sub("", text).split(". Either the file")[0]
    return text if len(text) <= 160 else text[:157] + "..."


def _check_file(path: Path) -> None:
    """Refuse a file that is missing, a folder (or anything but a file) or empty."""
    if not path.exists():
        raise damaged(path, "missing")
    if not path.is_file():
        raise damaged(path, "a folder, not a file" if path.is_dir() else "not a regular file")
    if path.stat().st_size == 0:
        raise damaged(path, "empty (0 bytes)")


def read_schema(path: Path) -> pa.Schema:
    """The schema of the Parquet file ``path`` (its footer alone).

    Raises
    ------
    DamagedStore
        When it is missing, empty, a folder or not Parquet.
    """
    _check_file(path)
    try:
        return pq.read_schema(path)
    except (OSError, pa.ArrowException, ValueError) as exc:
        raise damaged(path, f"not a readable Parquet file ({_reason(exc)})") from None


def read_table(path: Path, columns: Sequence[str] | None = None) -> pa.Table:
    """The Parquet file ``path`` whole (or ``columns`` of it).

    Raises
    ------
    DamagedStore
        When it is missing, empty, a folder, not Parquet, or torn in its data.
    UserError
        When a column of ``columns`` is not in it.
    """
    schema = read_schema(path)
    missing = [c for c in columns or () if c not in schema.names]
    if missing:
        raise UserError(
            f"{path}: no column {', '.join(map(repr, missing))}; it has {_names(schema)}"
        )
    try:
        return pq.read_table(path, columns=list(columns) if columns is not None else None)
    except (OSError, pa.ArrowException, ValueError) as exc:
        raise damaged(path, f"not a readable Parquet file ({_reason(exc)})") from None


def _names(schema: pa.Schema, limit: int = 12) -> str:
    names = schema.names
    more = f", ... ({len(names)} in all)" if len(names) > limit else ""
    return ", ".join(names[:limit]) + more if names else "none"


def require_columns(path: Path, schema: pa.Schema, kinds: Mapping[str, str]) -> None:
    """Refuse a table without a column of ``kinds``, or with one of another type.

    Parameters
    ----------
    path : Path
        The file, for the message.
    schema : pyarrow.Schema
    kinds : dict of str to str
        Column -> ``"integer"``, ``"number"`` or ``"text"``; a column of
        nothing but nulls passes any kind.

    Raises
    ------
    DamagedStore
    """
    for name, kind in kinds.items():
        if name not in schema.names:
            raise damaged(path, f"no column {name!r} (it has {_names(schema)})")
        found = schema.field(name).type
        if not (pa.types.is_null(found) or any(test(found) for test in _KINDS[kind])):
            raise damaged(
                path, f"column {name!r} holds {found}, where the store writes {_WORDS[kind]}"
            )


def read_json_object(path: Path) -> dict[str, Any]:
    """The JSON object in ``path`` (run.json, tune.json).

    Raises
    ------
    DamagedStore
        When it is missing, empty, a folder, not JSON or not an object.
    """
    _check_file(path)
    try:
        found = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # UnicodeDecodeError is a ValueError
        raise damaged(path, f"not JSON ({_reason(exc)})") from None
    if not isinstance(found, dict):
        raise damaged(path, f"a JSON {type(found).__name__}, not an object")
    return found


def read_toml(path: Path) -> dict[str, Any]:
    """The TOML document in ``path`` (experiment.toml).

    Raises
    ------
    DamagedStore
        When it is missing, empty, a folder, not UTF-8 or not TOML.
    """
    _check_file(path)
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:  # TOMLDecodeError, UnicodeDecodeError
        raise damaged(path, f"not TOML ({_reason(exc)})") from None
