"""The results store: the only code that knows a run folder's layout.

    results/<name>/
      cases.parquet        one row per case: case, status, error, varied keys, metrics
      timeseries/          case-<id>.parquet, one part per case
      experiment.toml      the file as run, overrides applied
      run.json             versions, config hash, git commit, seed, timings
      units.parquet        file, column, unit: the units of both tables, for SQL joins
    results/<name>.history/<started at>/   the earlier runs a rerun replaced

:class:`RunFolder` reads a finished run; :class:`RunWriter` builds one, holding
the folder's lock (:class:`RunLock`) while it writes.
Layer: imports nothing of ehcli but :mod:`ehcli.errors`.
"""

from ehcli.store.files import (
    atomic_write_bytes,
    move_into_place,
    open_locked_staging,
    open_staging,
    read_units,
    write_parquet,
)
from ehcli.store.folder import RunFolder, RunWriter, StoreError, history_folder, part_name
from ehcli.store.lock import FolderBusy, RunLock

__all__ = [
    "FolderBusy",
    "RunFolder",
    "RunLock",
    "RunWriter",
    "StoreError",
    "atomic_write_bytes",
    "move_into_place",
    "open_locked_staging",
    "open_staging",
    "history_folder",
    "part_name",
    "read_units",
    "write_parquet",
]
