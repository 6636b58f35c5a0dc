"""The results store: the only code that knows a run folder's layout.

    results/<name>/
      cases.parquet        one row per case: case, status, error, varied keys, metrics
      timeseries/          case-<id>.parquet, one part per case
      experiment.toml      the file as run, overrides applied
      run.json             versions, config hash, git commit, seed, timings

:class:`RunFolder` reads a finished run; :class:`RunWriter` builds one.
Layer: imports nothing of ehcli but :mod:`ehcli.errors`.
"""

from ehcli.store.files import (
    atomic_write_bytes,
    move_into_place,
    open_staging,
    read_units,
    write_parquet,
)
from ehcli.store.folder import RunFolder, RunWriter, part_name

__all__ = [
    "RunFolder",
    "RunWriter",
    "atomic_write_bytes",
    "move_into_place",
    "open_staging",
    "part_name",
    "read_units",
    "write_parquet",
]
