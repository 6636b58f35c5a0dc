"""`ehcli runs`: the stored runs under a folder, newest first, with their headline numbers.

A run is a folder holding ``cases.parquet`` and ``run.json``: ``results/<name>``
(the newest run of that name) and ``results/<name>.history/<started>`` (the
runs a rerun replaced, kept).
"""

from __future__ import annotations

import json
import math
import shlex
from pathlib import Path
from typing import Any

import pandas as pd

from ehcli.errors import UserError

__all__ = ["list_runs"]

_DEPTH = 3  # results/<name>.history/<started>/cases.parquet


def _runs_under(root: Path) -> list[Path]:
    found = []
    for depth in range(1, _DEPTH + 1):
        pattern = "/".join(["*"] * depth) + "/cases.parquet"
        found += [p.parent for p in root.glob(pattern) if (p.parent / "run.json").is_file()]
    return sorted(set(found))


def _headline(folder: Path) -> dict[str, Any]:
    """One run's row: when, what command, how many cases, how they went."""
    info = json.loads((folder / "run.json").read_text(encoding="utf-8"))
    cases = pd.read_parquet(folder / "cases.parquet", columns=None)
    ok = cases[cases["status"] == "ok"] if "status" in cases else cases
    rms = float(ok["rms_error"].mean()) if "rms_error" in ok and len(ok) else math.nan
    command = info.get("ehcli_command") or []
    return {
        "run": str(folder),
        "started_at": info.get("started_at", ""),
        "latest": folder.parent.suffix != ".history",
        "cases": len(cases),
        "failed": int((cases.get("status") == "failed").sum()) if "status" in cases else 0,
        "diverged": int((cases.get("status") == "diverged").sum()) if "status" in cases else 0,
        "rms_error_mean": rms,
        "command": shlex.join(["ehcli", *command[1:]]) if command else "",
    }


def list_runs(root: str | Path = "results") -> pd.DataFrame:
    """Every stored run under ``root``, newest first.

    Returns
    -------
    DataFrame
        ``run`` (its folder), ``started_at``, ``latest`` (False for a run
        kept in ``<name>.history``), ``cases``, ``failed``, ``diverged``,
        ``rms_error_mean`` [N] (over the ok cases), ``command``.
    """
    root = Path(root)
    if not root.is_dir():
        raise UserError(f"{root}: no such folder; runs are stored under results/ by default")
    rows = []
    for folder in _runs_under(root):
        try:
            rows.append(_headline(folder))
        except (OSError, ValueError, KeyError) as exc:  # a torn run: listed, not fatal
            rows.append({"run": str(folder), "started_at": "", "command": f"unreadable: {exc}"})
    frame = pd.DataFrame(
        rows,
        columns=[
            "run",
            "started_at",
            "latest",
            "cases",
            "failed",
            "diverged",
            "rms_error_mean",
            "command",
        ],
    )
    return frame.sort_values("started_at", ascending=False, kind="stable", ignore_index=True)
