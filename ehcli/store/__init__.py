"""The results store: the only code that knows a run folder's layout.

Layer: imports nothing of ehcli but :mod:`ehcli.errors`.
"""

from ehcli.store.folder import (
    RunWriter,
    atomic_write_bytes,
    move_into_place,
    read_timeseries,
    write_parquet,
)

__all__ = ["RunWriter", "atomic_write_bytes", "move_into_place", "read_timeseries",
           "write_parquet"]
