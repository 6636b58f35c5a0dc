"""`ehcli runs`: the stored runs and tunings under a folder, newest first, with their
headline numbers.

A run is a folder holding ``cases.parquet`` and ``run.json``, a tuning one
holding ``trials.parquet`` and ``tune.json``: ``results/<name>`` (the newest
of that name) and ``results/<name>.history/<started>`` (those a rerun
replaced, kept). Given a run (or tuning) folder itself, or its history
folder, the list is that run and its history.
"""

from __future__ import annotations

import json
import math
import shlex
from pathlib import Path
from typing import Any

import pandas as pd

from ehcli.errors import UserError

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
]


def _kind_of(folder: Path) -> str | None:
    """``"run"`` or ``"tuning"`` when ``folder`` is one, else None."""
    for kind, (table, info) in _KINDS.items():
        if (folder / table).is_file() and (folder / info).is_file():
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
            found.update(
                (kind, p.parent) for p in root.glob(pattern) if (p.parent / info).is_file()
            )
    return sorted(found, key=lambda pair: (str(pair[1]), pair[0]))


def _headline(kind: str, folder: Path) -> dict[str, Any]:
    """One row: when, what command, how many cases (a tuning's: evaluations), how they went.

    A run's ``rms_error_mean`` is over its ok cases; a tuning's ``best`` is its
    best objective (in tune.json's objective and unit).
    """
    table, info_name = _KINDS[kind]
    info = json.loads((folder / info_name).read_text(encoding="utf-8"))
    rows = pd.read_parquet(folder / table)
    status = rows["status"] if "status" in rows else pd.Series("ok", index=rows.index)
    ok = rows[status == "ok"]
    rms = math.nan
    if kind == "run" and "rms_error" in ok and len(ok):
        rms = float(ok["rms_error"].mean())
    best = (info.get("best") or {}).get("objective", math.nan) if kind == "tuning" else math.nan
    command = info.get("ehcli_command") or []
    return {
        "kind": kind,
        "run": str(folder),
        "run_id": info.get("run_id", ""),
        "started_at": info.get("started_at", ""),
        "latest": folder.parent.suffix != ".history",
        "cases": len(rows),
        **{name: int((status == name).sum()) for name in _COUNTED},
        "rms_error_mean": rms,
        "best": math.nan if best is None else float(best),
        "command": shlex.join(["ehcli", *command[1:]]) if command else "",
    }


def list_runs(root: str | Path = "results") -> pd.DataFrame:
    """Every stored run and tuning under ``root``, newest first.

    Returns
    -------
    DataFrame
        ``kind`` (``run`` or ``tuning``), ``run`` (its folder), ``run_id``
        (run.json's; empty for older runs and tunings), ``started_at``,
        ``latest`` (False for one kept in ``<name>.history``), ``cases`` (a
        tuning's: its evaluations), ``failed``, ``diverged``, ``unstable``
        (cases, or a tuning's candidates, of that status), ``rms_error_mean``
        [N] (a run's, over its ok cases), ``best`` (a tuning's best
        objective), ``command``.
    """
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: no such folder; runs are stored under results/ by default")
    rows = []
    for kind, folder in _folders_under(root):
        try:
            rows.append(_headline(kind, folder))
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            # a torn folder: listed, not fatal
            rows.append(
                {
                    "kind": kind,
                    "run": str(folder),
                    "started_at": "",
                    "command": f"unreadable: {exc}",
                }
            )
    frame = pd.DataFrame(rows, columns=COLUMNS)
    return frame.sort_values("started_at", ascending=False, kind="stable", ignore_index=True)
