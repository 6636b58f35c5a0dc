"""The results store: the only code that knows a run folder's layout.

    results/<name>/
      cases.parquet        one row per case: case, status, error, varied keys, metrics
      timeseries/          case-<id>.parquet, one part per case
      experiment.toml      the file as run, overrides applied
      run.json             versions, config hash, git commit, seed, timings
      units.parquet        file, column, unit: the units of both tables, for SQL joins
    results/<name>.history/<started at>/   the earlier runs a rerun replaced

    results/<tuning>/      trials.parquet, validation.parquet, best.toml,
                           convergence.png, tune.json (ehcli.store.tuning)

:class:`RunFolder` reads a finished run; :class:`RunWriter` builds one and
:class:`TuneWriter` a tuning, both through :class:`StagedFolder`: the
folder's lock (:class:`RunLock`) held while it writes, a staging folder
moved into place whole, the folder it replaces kept in the history.
Layer: imports nothing of ehcli but :mod:`ehcli.errors`.
"""

from ehcli.store.files import (
    atomic_write_bytes,
    move_into_place,
    open_locked_staging,
    read_units,
    write_parquet,
)
from ehcli.store.folder import RunFolder, RunWriter, part_name
from ehcli.store.lock import FolderBusy, RunLock
from ehcli.store.reading import DamagedStore
from ehcli.store.staged import StagedFolder, StoreError, history_folder
from ehcli.store.tuning import TuneWriter

__all__ = [
    "DamagedStore",
    "FolderBusy",
    "RunFolder",
    "RunLock",
    "RunWriter",
    "StagedFolder",
    "StoreError",
    "TuneWriter",
    "atomic_write_bytes",
    "move_into_place",
    "open_locked_staging",
    "history_folder",
    "part_name",
    "read_units",
    "write_parquet",
]
