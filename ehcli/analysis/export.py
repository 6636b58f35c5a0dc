"""A stored case's sensor signals written out in the replay format."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from ehcli.config.recording import SIGNALS
from ehcli.errors import UserError
from ehcli.store import RunFolder, write_parquet

__all__ = ["EXPORT_COLUMNS", "export_case"]


#: Columns of an exported case (replay format) -> the stored column they come from.
EXPORT_COLUMNS = {
    "t": "t",
    "position": "meas.x",
    "p_load": "meas.p_load",
    "x_spool": "meas.x_spool",
    "u": "u",
    "force": "force",
}


def export_case(run_dir: Path, case: int, out: Path) -> str:
    """Write a stored case's sensor signals, with their noise, in the replay format.

    Columns ``t, position, p_load, x_spool, u, force`` (SI units, in the
    Parquet field metadata); ``u`` is the command the controller gave,
    ``force`` the simulated true force (a perfect load cell). Returns a
    ``[replay]`` table that maps them, for an experiment file.
    """
    folder = RunFolder(run_dir)
    frame, _ = folder.read_case(case)
    missing = [c for c in EXPORT_COLUMNS.values() if c not in frame.columns]
    if missing:
        raise UserError(
            f"{folder.part(case)}: no column {', '.join(missing)}: not a simulated case"
        )
    exported = pd.DataFrame({name: frame[column] for name, column in EXPORT_COLUMNS.items()})
    if out.suffix.lower() != ".parquet":
        raise UserError(f"-o {out}: the export is Parquet; name the file *.parquet")
    out.parent.mkdir(parents=True, exist_ok=True)
    units = {"t": "s", **{k: v for k, v in SIGNALS.items()}}
    write_parquet(exported, out, units)
    lines = ["[replay]", f'file = "{out.resolve()}"', 'time = { column = "t" }']
    lines += [f'{name} = {{ column = "{name}" }}' for name in EXPORT_COLUMNS if name != "t"]
    return "\n".join(lines) + "\n"
