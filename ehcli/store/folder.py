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
``ehcli run --resume`` finishes what the staging folder lacks. One run at
a time writes a folder: it holds the ``flock`` of ``.<name>.partial/lock``
(:mod:`ehcli.store.lock`) from before it reads the staging folder until
the finished folder is in place.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import tomli_w

from ehcli.errors import UserError
from ehcli.store.files import atomic_write_bytes, real_folder, write_parquet
from ehcli.store.reading import (
    damaged,
    read_json_object,
    read_schema,
    read_table,
    read_toml,
    require_columns,
)
from ehcli.store.schema import UNITS, unify_parts, write_units_table
from ehcli.store.staged import StagedFolder, StoreError, history_folder, oserror_line

__all__ = [
    "CASES",
    "EXPERIMENT",
    "INFO",
    "TIMESERIES",
    "RunFolder",
    "RunWriter",
    "StoreError",
    "history_folder",
    "part_name",
]

#: The files of a run folder.
CASES, TIMESERIES, EXPERIMENT, INFO = "cases.parquet", "timeseries", "experiment.toml", "run.json"


def part_name(case: int) -> str:
    """File name of case ``case``'s time series part: ``case-000042.parquet``."""
    return f"case-{case:06d}.parquet"


#: A time series part's name, its case's number in it (:func:`part_name`).
_PART = re.compile(r"case-(\d+)\.parquet")
#: Columns of cases.parquet that hold text (``recording`` and ``role``: an identification's
#: runs). Every other column without a dot in its name is a metric and holds numbers; one
#: with a dot is a swept key, of any type.
_TEXT_COLUMNS = ("run_id", "status", "error", "recording", "role")


class RunFolder:
    """A finished run in the store, read-only: its cases, time series, units, provenance.

    Every file is read through :mod:`ehcli.store.reading`: a damaged one
    (empty, torn, foreign, of another type, a folder where a file belongs,
    a stray ``case-*.parquet``) is a :class:`~ehcli.store.reading.DamagedStore`
    naming it, in one line.

    Parameters
    ----------
    path : str or Path
        The run's folder, e.g. ``results/fig14-c2``.

    Raises
    ------
    UserError
        When ``path`` is not a run folder (no ``cases.parquet``).
    DamagedStore
        When its ``cases.parquet`` is not one the store writes (its footer
        is read: the columns ``case`` and ``status``, numbers in the metrics).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_dir() or not os.path.lexists(self.path / CASES):
            raise UserError(
                f"{self.path}: not an ehcli run (no {CASES}); give a folder such "
                "as results/fig14-c2"
            )
        self._check_cases(read_schema(self.path / CASES))

    def _check_cases(self, schema: pa.Schema) -> None:
        kinds = {"case": "integer", "status": "text"}
        for name in schema.names:
            if name in _TEXT_COLUMNS:
                kinds.setdefault(name, "text")
            elif "." not in name:
                kinds.setdefault(name, "number")
        require_columns(self.path / CASES, schema, kinds)

    @property
    def name(self) -> str:
        """The folder's name."""
        return self.path.name

    def part(self, case: int) -> Path:
        """Path of case ``case``'s time series part (it may not exist)."""
        return self.path / TIMESERIES / part_name(case)

    def stored_cases(self) -> list[int]:
        """Ids of the cases whose time series are stored, ascending.

        Raises
        ------
        DamagedStore
            When ``timeseries`` is a file, or holds a ``case-*.parquet`` that is
            no part's name (``case-abc.parquet``).
        """
        folder = self.path / TIMESERIES
        if not folder.is_dir():
            if os.path.lexists(folder):
                raise damaged(folder, "a file, not a folder")
            return []
        found = []
        for part in folder.glob("case-*.parquet"):
            match = _PART.fullmatch(part.name)
            if match is None or part_name(int(match[1])) != part.name:
                raise damaged(
                    part,
                    "not a time series part (they are named case-NNNNNN.parquet)",
                    f"move it out of {folder}",
                )
            found.append(int(match[1]))
        return sorted(found)

    def _checked_part(self, case: int) -> tuple[Path, pa.Schema]:
        """Case ``case``'s part and its schema (``case`` and ``t`` in it)."""
        part = self.part(case)
        if not os.path.lexists(part):
            stored = self.stored_cases()
            raise UserError(
                f"{self.path}: no time series stored for case {case} (stored: "
                f"{', '.join(map(str, stored[:20])) or 'none'})"
            )
        schema = read_schema(part)
        require_columns(part, schema, {"case": "integer", "t": "number"})
        return part, schema

    def read_cases(self) -> tuple[pd.DataFrame, dict[str, str]]:
        """``cases.parquet`` and the unit of each of its columns.

        Raises
        ------
        DamagedStore
            When it is not a table of cases the store writes: torn, empty (no
            row), without ``case`` or ``status``, a metric not numbers, a case twice.
        """
        path = self.path / CASES
        table = read_table(path)
        self._check_cases(table.schema)
        units = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in table.schema}
        frame = table.to_pandas()
        if frame.empty:
            raise damaged(path, "holds no case (a run has one at least)")
        twice = frame["case"][frame["case"].duplicated()]
        if len(twice):
            raise damaged(path, f"case {twice.iloc[0]} is in it twice")
        return frame, units

    def read_case(
        self, case: int, columns: list[str] | None = None
    ) -> tuple[pd.DataFrame, dict[str, str]]:
        """One case's time series and the unit of each column of the part (read or not).

        Raises
        ------
        DamagedStore
            When its part is empty, torn, a folder or without ``case`` and ``t``.
        UserError
            When no part is stored for ``case``, or a column of ``columns`` is not in it.
        """
        part, schema = self._checked_part(case)
        table = read_table(part, columns)
        units = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in schema}
        return table.to_pandas(), units

    def signal_info(self, case: int) -> dict[str, dict[str, str]]:
        """Column -> its field metadata (``unit``, and ``group``/``label`` when declared)."""
        _, schema = self._checked_part(case)
        return {
            f.name: {k.decode(): v.decode() for k, v in (f.metadata or {}).items()} for f in schema
        }

    def read_timeseries(self) -> pd.DataFrame:
        """Every stored case's time series, sorted by case and time.

        One dataset (``pyarrow.dataset``): the parts share one schema, a
        signal a case does not have being null there.
        """
        import pyarrow.dataset as ds

        parts = [str(self._checked_part(case)[0]) for case in self.stored_cases()]
        if not parts:
            return pd.DataFrame()
        try:
            table = ds.dataset(parts, format="parquet").to_table()
        except (OSError, pa.ArrowException, ValueError):
            for case in self.stored_cases():  # the part that is torn, named
                read_table(self.part(case))
            raise
        return table.to_pandas().sort_values(["case", "t"], kind="stable", ignore_index=True)

    def experiment(self) -> dict[str, Any]:
        """``experiment.toml``: the file as run, overrides applied."""
        return read_toml(self.path / EXPERIMENT)

    def info(self) -> dict[str, Any]:
        """``run.json``: versions, hashes, timings (a DamagedStore when it is not an object)."""
        return read_json_object(self.path / INFO)


class RunWriter(StagedFolder):
    """Builds one run folder in a staging area and moves it into place at the end.

    The staging folder, ``.<name>.partial`` beside the destination, holds the
    time series parts and one rows file per finished batch (written after
    the batch's parts, so a rows file means the batch is complete). An
    interrupted run leaves it behind; :meth:`done_rows` reads what it holds,
    so a resumed run runs only the rest. The writer holds the folder's lock
    (``.<name>.partial/lock``) from its start to :meth:`finish` or
    :meth:`close`: a second run or a tuning to the same folder is refused
    meanwhile, and the lock of a run that died is taken over (:attr:`stale`
    says whose). See :class:`~ehcli.store.staged.StagedFolder`.

    Parameters
    ----------
    run_dir : Path
        Final destination, e.g. ``results/fig14-c2``.
    config_hash : str
        Identity of the experiment as run: a resume must match it.
    resume : bool
        Keep a matching staging folder instead of starting afresh.

    Raises
    ------
    UserError
        When another live run writes ``run_dir``, ``run_dir`` is the current
        folder or a folder of something else, a resume does not match, or
        the folder cannot be made (a read-only or missing place): all before
        anything is written.
    """

    KIND, MARKER, INFO = "run", CASES, INFO

    def __init__(self, run_dir: Path, config_hash: str, resume: bool = False) -> None:
        super().__init__(run_dir, config_hash, resume, "a different experiment or overrides")
        try:
            real_folder(self.staging / TIMESERIES, "the run's time series")
            real_folder(self.staging / "rows", "the run's finished batches")
        except UserError:
            self.close()
            raise
        except OSError as exc:
            self.close()
            raise UserError(
                f"--out {self.run_dir}: cannot write there: {oserror_line(exc)}"
            ) from None

    @property
    def run_dir(self) -> Path:
        """The run's destination folder."""
        return self.destination

    @property
    def timeseries_dir(self) -> Path:
        """Where the time series parts go."""
        return self.staging / TIMESERIES

    def done_rows(self) -> list[dict[str, Any]]:
        """Rows of the batches already committed (on a resume)."""
        rows = []
        for part in sorted((self.staging / "rows").glob("batch-*.parquet")):
            rows.extend(pd.read_parquet(part).to_dict("records"))
        return rows

    def commit_rows(self, rows: list[dict[str, Any]], units: dict[str, str]) -> None:
        """Record a finished batch's rows (after its time series parts).

        Raises
        ------
        StoreError
            When the file cannot be written (the batch is then not committed).
        """
        first = min(row["case"] for row in rows)
        try:
            write_parquet(
                pd.DataFrame(rows), self.staging / "rows" / f"batch-{first:09d}.parquet", units
            )
        except OSError as exc:
            raise StoreError(f"writing {self.staging}: {oserror_line(exc)}") from None

    def finish(
        self,
        cases: pd.DataFrame,
        units: dict[str, str],
        experiment: dict[str, Any],
        run_info: dict[str, Any],
    ) -> Path:
        """Write the run's tables and move the folder into place; returns its path.

        Raises
        ------
        StoreError
            When the filesystem fails; the staging folder is then kept whole
            for a resume (its rows files are removed only once the tables are
            written).
        """
        try:
            # one schema for every time-series part (a sweep over controllers records
            # different signals per case), and the units as a table beside
            series = unify_parts(self.staging / "timeseries")
            write_units_table(
                self.staging / UNITS, {c: units.get(c, "") for c in cases.columns}, series
            )
            write_parquet(cases, self.staging / CASES, units)
            atomic_write_bytes(self.staging / EXPERIMENT, tomli_w.dumps(experiment).encode())
            atomic_write_bytes(
                self.staging / INFO, (json.dumps(run_info, indent=2, default=str) + "\n").encode()
            )
            shutil.rmtree(self.staging / "rows")
            return self.move_into_place()
        except OSError as exc:
            raise StoreError(f"writing {self.run_dir}: {oserror_line(exc)}") from None
