"""The results store: one folder per run, Parquet inside.

    results/<name>/
      cases.parquet        one row per case: case, status, error, varied keys, metrics
      timeseries/          case-<id>.parquet, one part per case
      experiment.toml      the file as run, overrides applied
      run.json             versions, config hash, git commit, seed, timings

Every file is written under a temporary name and renamed. A run is built in
a hidden staging folder beside its destination and moved into place only when
complete, so a crash or Ctrl-C never leaves a torn run, nor harms the run
that was there before.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import tomli_w

__all__ = ["RunWriter", "read_cases", "read_timeseries", "write_parquet"]


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_parquet(frame: pd.DataFrame, path: Path, units: dict[str, str]) -> None:
    """Write ``frame`` to ``path`` atomically, each column's unit in its field metadata.

    The unit map is also stored whole in the schema metadata (``ehcli.units``).
    """
    table = pa.Table.from_pandas(frame, preserve_index=False)
    fields = [field.with_metadata({"unit": units.get(field.name, "")}) for field in table.schema]
    metadata = dict(table.schema.metadata or {})
    metadata[b"ehcli.units"] = json.dumps(
        {name: units.get(name, "") for name in table.column_names}).encode()
    table = table.cast(pa.schema(fields, metadata=metadata))
    tmp = path.with_name(f".{path.name}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


class RunWriter:
    """Builds one run folder in a staging area and moves it into place at the end.

    Parameters
    ----------
    run_dir : Path
        Final destination, e.g. ``results/fig14-c2``.
    """

    def __init__(self, run_dir: Path):
        self.run_dir = Path(run_dir)
        self.run_dir.parent.mkdir(parents=True, exist_ok=True)
        self.staging = self.run_dir.parent / f".{self.run_dir.name}.partial-{os.getpid()}"
        if self.staging.exists():
            shutil.rmtree(self.staging)
        (self.staging / "timeseries").mkdir(parents=True)

    def write_timeseries(self, case: int, frame: pd.DataFrame, units: dict[str, str]) -> None:
        """Store one case's time series as ``timeseries/case-<id>.parquet``."""
        write_parquet(frame, self.staging / "timeseries" / f"case-{case:06d}.parquet", units)

    def finish(self, cases: pd.DataFrame, units: dict[str, str], experiment: dict,
               run_info: dict) -> Path:
        """Write the run's tables and move the folder into place; returns its path."""
        write_parquet(cases, self.staging / "cases.parquet", units)
        _atomic_write_bytes(self.staging / "experiment.toml", tomli_w.dumps(experiment).encode())
        _atomic_write_bytes(self.staging / "run.json",
                            (json.dumps(run_info, indent=2, default=str) + "\n").encode())
        old = None
        if self.run_dir.exists():
            old = self.run_dir.parent / f".{self.run_dir.name}.old-{os.getpid()}"
            os.replace(self.run_dir, old)
        os.replace(self.staging, self.run_dir)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
        return self.run_dir

    def abort(self) -> None:
        """Remove the staging folder; whatever was at the destination stays."""
        shutil.rmtree(self.staging, ignore_errors=True)


def read_cases(run_dir: str | Path) -> pd.DataFrame:
    """The ``cases.parquet`` table of a run."""
    return pd.read_parquet(Path(run_dir) / "cases.parquet")


def read_timeseries(run_dir: str | Path, case: int | None = None) -> pd.DataFrame:
    """One case's time series, or every stored case's (sorted by case and time)."""
    folder = Path(run_dir) / "timeseries"
    if case is not None:
        return pd.read_parquet(folder / f"case-{case:06d}.parquet")
    parts = sorted(folder.glob("case-*.parquet"))
    return pd.concat([pd.read_parquet(p) for p in parts], ignore_index=True)
