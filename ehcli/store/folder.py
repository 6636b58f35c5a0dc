"""The results store: one folder per run, Parquet inside.

    results/<name>/
      cases.parquet        one row per case: case, status, error, varied keys, metrics
      timeseries/          case-<id>.parquet, one part per case
      experiment.toml      the file as run, overrides applied
      run.json             versions, config hash, git commit, seed, timings

Every file is written under a temporary name and renamed. A run is built in
a hidden staging folder beside its destination (``.<name>.partial``), batch
by batch, and moved into place only when complete, so a crash or Ctrl-C
never leaves a torn run, nor harms the run that was there before; and
``ehcli run --resume`` finishes what the staging folder lacks.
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

__all__ = ["RunWriter", "atomic_write_bytes", "move_into_place", "read_timeseries", "write_parquet"]


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` under a temporary name, then rename it into place."""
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

    The staging folder, ``.<name>.partial`` beside the destination, holds the
    time series parts and one rows file per finished batch (written after
    the batch's parts, so a rows file means the batch is complete). An
    interrupted run leaves it behind; :meth:`done_rows` reads what it holds,
    so a resumed run runs only the rest.

    Parameters
    ----------
    run_dir : Path
        Final destination, e.g. ``results/fig14-c2``.
    config_hash : str
        Identity of the experiment as run: a resume must match it.
    resume : bool
        Keep a matching staging folder instead of starting afresh.
    """

    def __init__(self, run_dir: Path, config_hash: str, resume: bool = False):
        from ehcli.errors import UserError

        self.run_dir = Path(run_dir)
        self.run_dir.parent.mkdir(parents=True, exist_ok=True)
        self.staging = self.run_dir.parent / f".{self.run_dir.name}.partial"
        meta = self.staging / "meta.json"
        if self.staging.exists():
            same = meta.is_file() and json.loads(meta.read_text()).get("config_hash") == (
                config_hash)
            if resume and not same:
                raise UserError(f"--resume: {self.staging} was made from a different experiment "
                                "or overrides; run without --resume to start afresh")
            if not resume:
                shutil.rmtree(self.staging)
        self.resumed = self.staging.exists()
        (self.staging / "timeseries").mkdir(parents=True, exist_ok=True)
        (self.staging / "rows").mkdir(exist_ok=True)
        if not meta.is_file():
            atomic_write_bytes(meta, json.dumps({"config_hash": config_hash}).encode())

    @property
    def timeseries_dir(self) -> Path:
        """Where the time series parts go."""
        return self.staging / "timeseries"

    def done_rows(self) -> list[dict]:
        """Rows of the batches already committed (on a resume)."""
        rows = []
        for part in sorted((self.staging / "rows").glob("batch-*.parquet")):
            rows.extend(pd.read_parquet(part).to_dict("records"))
        return rows

    def commit_rows(self, rows: list[dict], units: dict[str, str]) -> None:
        """Record a finished batch's rows (after its time series parts)."""
        first = min(row["case"] for row in rows)
        write_parquet(pd.DataFrame(rows), self.staging / "rows" / f"batch-{first:09d}.parquet",
                      units)

    def finish(self, cases: pd.DataFrame, units: dict[str, str], experiment: dict,
               run_info: dict) -> Path:
        """Write the run's tables and move the folder into place; returns its path."""
        write_parquet(cases, self.staging / "cases.parquet", units)
        atomic_write_bytes(self.staging / "experiment.toml", tomli_w.dumps(experiment).encode())
        atomic_write_bytes(self.staging / "run.json",
                            (json.dumps(run_info, indent=2, default=str) + "\n").encode())
        shutil.rmtree(self.staging / "rows")
        (self.staging / "meta.json").unlink()
        return move_into_place(self.staging, self.run_dir)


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


def read_timeseries(run_dir: str | Path, case: int | None = None) -> pd.DataFrame:
    """One case's time series, or every stored case's (sorted by case and time)."""
    folder = Path(run_dir) / "timeseries"
    if case is not None:
        return pd.read_parquet(folder / f"case-{case:06d}.parquet")
    parts = sorted(folder.glob("case-*.parquet"))
    return pd.concat([pd.read_parquet(p) for p in parts], ignore_index=True)
