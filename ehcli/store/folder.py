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
import shutil
import tomllib
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow.parquet as pq
import tomli_w

from ehcli.errors import UserError
from ehcli.store.files import atomic_write_bytes, read_units, real_folder, write_parquet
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


def _case_of(part: Path) -> int:
    return int(part.stem.split("-")[1])


class RunFolder:
    """A finished run in the store, read-only: its cases, time series, units, provenance.

    Parameters
    ----------
    path : str or Path
        The run's folder, e.g. ``results/fig14-c2``.

    Raises
    ------
    UserError
        When ``path`` is not a run folder (no ``cases.parquet``).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_dir() or not (self.path / CASES).is_file():
            raise UserError(
                f"{self.path}: not an ehcli run (no {CASES}); give a folder such "
                "as results/fig14-c2"
            )

    @property
    def name(self) -> str:
        """The folder's name."""
        return self.path.name

    def part(self, case: int) -> Path:
        """Path of case ``case``'s time series part (it may not exist)."""
        return self.path / TIMESERIES / part_name(case)

    def stored_cases(self) -> list[int]:
        """Ids of the cases whose time series are stored, ascending."""
        folder = self.path / TIMESERIES
        return sorted(_case_of(p) for p in folder.glob("case-*.parquet")) if folder.is_dir() else []

    def _checked_part(self, case: int) -> Path:
        part = self.part(case)
        if not part.is_file():
            stored = self.stored_cases()
            raise UserError(
                f"{self.path}: no time series stored for case {case} (stored: "
                f"{', '.join(map(str, stored[:20])) or 'none'})"
            )
        return part

    def read_cases(self) -> tuple[pd.DataFrame, dict[str, str]]:
        """``cases.parquet`` and the unit of each of its columns."""
        try:
            table = pq.read_table(self.path / CASES)
        except Exception as exc:  # a torn or foreign file: say so in one line
            raise UserError(f"{self.path}: cannot read {CASES}: {exc}") from None
        units = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in table.schema}
        return table.to_pandas(), units

    def read_case(
        self, case: int, columns: list[str] | None = None
    ) -> tuple[pd.DataFrame, dict[str, str]]:
        """One case's time series and the unit of each column."""
        part = self._checked_part(case)
        return pd.read_parquet(part, columns=columns), read_units(part)

    def signal_info(self, case: int) -> dict[str, dict[str, str]]:
        """Column -> its field metadata (``unit``, and ``group``/``label`` when declared)."""
        schema = pq.read_schema(self._checked_part(case))
        return {
            f.name: {k.decode(): v.decode() for k, v in (f.metadata or {}).items()} for f in schema
        }

    def read_timeseries(self) -> pd.DataFrame:
        """Every stored case's time series, sorted by case and time.

        One dataset (``pyarrow.dataset``): the parts share one schema, a
        signal a case does not have being null there.
        """
        import pyarrow.dataset as ds

        parts = [str(self.part(case)) for case in self.stored_cases()]
        if not parts:
            return pd.DataFrame()
        table = ds.dataset(parts, format="parquet").to_table()
        return table.to_pandas().sort_values(["case", "t"], kind="stable", ignore_index=True)

    def experiment(self) -> dict[str, Any]:
        """``experiment.toml``: the file as run, overrides applied."""
        try:
            return tomllib.loads((self.path / EXPERIMENT).read_text(encoding="utf-8"))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise UserError(f"{self.path}: cannot read {EXPERIMENT}: {exc}") from None

    def info(self) -> dict[str, Any]:
        """``run.json``: versions, hashes, timings."""
        try:
            return json.loads((self.path / INFO).read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise UserError(f"{self.path}: cannot read {INFO}: {exc}") from None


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
