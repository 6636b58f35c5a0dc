"""`ehcli runs`: the stored runs and tunings under a folder, newest first, with their
headline numbers.

A run is a folder holding ``cases.parquet`` and ``run.json``, a tuning one
holding ``trials.parquet`` and ``tune.json``: ``results/<name>`` (the newest
of that name) and ``results/<name>.history/<started>`` (those a rerun
replaced, kept). Given a run (or tuning) folder itself, or its history
folder, the list is that run and its history.
"""

from __future__ import annotations

import math
import shlex
from pathlib import Path
from typing import Any

import pandas as pd

from ehcli.errors import UserError
from ehcli.store import RunFolder
from ehcli.store.reading import damaged, read_json_object, read_table, require_columns

__all__ = ["COLUMNS", "list_runs"]

_DEPTH = 3  # results/<name>.history/<started>/cases.parquet


#: Each kind of stored folder: the table of its rows and its provenance JSON.
_KINDS = {"run": ("cases.parquet", "run.json"), "tuning": ("trials.parquet", "tune.json")}
#: The statuses counted in a row of their own.
_COUNTED = ("failed", "diverged", "unstable")
COLUMNS = [
    "kind",
    "run",
    "run_id",
    "started_at",
    "latest",
    "cases",
    *_COUNTED,
    "rms_error_mean",
    "best",
    "command",
    "damaged",
]


def _kind_of(folder: Path) -> str | None:
    """``"run"`` or ``"tuning"`` when ``folder`` is one, else None.

    By the names alone: one whose table or JSON is a folder, or empty, is
    listed as damaged (:func:`list_runs`), not passed over.
    """
    for kind, (table, info) in _KINDS.items():
        if (folder / table).exists() and (folder / info).exists():
            return kind
    return None


def _run_and_history(folder: Path) -> list[tuple[str, Path]] | None:
    """A run folder (or its ``.history``): (kind, folder) of it and of the runs it replaced.

    None when ``folder`` is neither.
    """
    from ehcli.store import history_folder

    if folder.suffix == ".history":
        folder = folder.with_suffix("")
    kind = _kind_of(folder)
    history = history_folder(folder)
    if kind is None and not history.is_dir():
        return None
    found = [(kind, folder)] if kind is not None else []
    kept = sorted(history.iterdir()) if history.is_dir() else []
    found += [(k, p) for p in kept if (k := _kind_of(p)) is not None]
    return found


def _folders_under(root: Path) -> list[tuple[str, Path]]:
    """(kind, folder) of every stored run and tuning under ``root`` (or, when ``root``
    is a run or its history folder, of it and its history)."""
    own = _run_and_history(root)
    if own is not None:
        return own
    found: set[tuple[str, Path]] = set()
    for kind, (table, info) in _KINDS.items():
        for depth in range(1, _DEPTH + 1):
            pattern = "/".join(["*"] * depth) + f"/{table}"
            found.update((kind, p.parent) for p in root.glob(pattern) if (p.parent / info).exists())
    return sorted(found, key=lambda pair: (str(pair[1]), pair[0]))


def _rows_of(kind: str, folder: Path) -> pd.DataFrame:
    """A run's cases (checked by the store), or a tuning's trials."""
    if kind == "run":
        return RunFolder(folder).read_cases()[0]
    path = folder / _KINDS[kind][0]
    table = read_table(path)
    if "status" in table.schema.names:
        require_columns(path, table.schema, {"status": "text"})
    return table.to_pandas()


def _field(info: dict[str, Any], path: Path, key: str, kind: type | tuple[type, ...]) -> Any:
    """``info[key]`` (None when absent); DamagedStore when it is of another type."""
    value = info.get(key)
    if value is not None and not isinstance(value, kind):
        raise damaged(path, f"{key} is a {type(value).__name__}")
    return value


def _headline(kind: str, folder: Path) -> dict[str, Any]:
    """One row: when, what command, how many cases (a tuning's: evaluations), how they went.

    A run's ``rms_error_mean`` is over its ok cases; a tuning's ``best`` is its
    best objective (in tune.json's objective and unit). A DamagedStore when a
    file of it is not what the store writes.
    """
    path = folder / _KINDS[kind][1]
    info = read_json_object(path)
    rows = _rows_of(kind, folder)
    status = rows["status"] if "status" in rows else pd.Series("ok", index=rows.index)
    ok = rows[status == "ok"]
    rms = math.nan
    if kind == "run" and "rms_error" in ok and len(ok):
        rms = float(ok["rms_error"].mean())
    best = math.nan
    if kind == "tuning":
        objective = (_field(info, path, "best", dict) or {}).get("objective")
        if objective is not None and not isinstance(objective, int | float):
            raise damaged(path, f"best.objective is a {type(objective).__name__}")
        best = math.nan if objective is None else float(objective)
    command = _field(info, path, "ehcli_command", list) or []
    return {
        "kind": kind,
        "run": str(folder),
        "run_id": _field(info, path, "run_id", str) or "",
        "started_at": _field(info, path, "started_at", str) or "",
        "latest": folder.parent.suffix != ".history",
        "cases": len(rows),
        **{name: int((status == name).sum()) for name in _COUNTED},
        "rms_error_mean": rms,
        "best": best,
        "command": shlex.join(["ehcli", *map(str, command[1:])]) if command else "",
        "damaged": None,
    }


def list_runs(root: str | Path = "results") -> pd.DataFrame:
    """Every stored run and tuning under ``root``, newest first; the damaged ones last.

    Returns
    -------
    DataFrame
        ``kind`` (``run`` or ``tuning``), ``run`` (its folder), ``run_id``
        (run.json's; empty for older runs and tunings), ``started_at``,
        ``latest`` (False for one kept in ``<name>.history``), ``cases`` (a
        tuning's: its evaluations), ``failed``, ``diverged``, ``unstable``
        (cases, or a tuning's candidates, of that status), ``rms_error_mean``
        [N] (a run's, over its ok cases), ``best`` (a tuning's best
        objective), ``command``, ``damaged``: None, or for a folder whose
        files the store cannot read (a torn cases.parquet, a run.json that
        is a list) the one line that names the file, its other columns empty.
    """
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: no such folder; runs are stored under results/ by default")
    rows, broken = [], []
    for kind, folder in _folders_under(root):
        try:
            rows.append(_headline(kind, folder))
        except UserError as exc:  # a damaged folder: named, the others listed
            broken.append({"kind": kind, "run": str(folder), "damaged": str(exc)})
    frame = pd.DataFrame(rows, columns=COLUMNS)
    frame = frame.sort_values("started_at", ascending=False, kind="stable", ignore_index=True)
    if not broken:
        return frame
    frame = pd.concat([frame, pd.DataFrame(broken, columns=COLUMNS)], ignore_index=True)
    # counts stay integers beside the damaged folders' empty cells
    return frame.astype({name: "Int64" for name in ("cases", *_COUNTED)})
