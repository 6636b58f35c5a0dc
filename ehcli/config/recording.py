"""A recording to replay: the ``[replay]`` table, read, mapped to SI, resampled.

A ``[replay]`` table names a file (CSV, TSV or Parquet) and maps its columns
to the signals a rig records, each with a ``scale`` and ``offset`` to SI
units (``SI = raw * scale + offset``):

    position [m], p_load [Pa] or p1 and p2 [Pa] (p_load = p1 - p2; the
    chambers are kept as well), x_spool [m], u [V] (the recorded valve
    command), force [N] (a load cell)

All optional except that position or a pressure must be there. Time comes
from a ``time`` column (scaled to s) or from the sample index and
``sample_rate``. The recording is resampled onto the controller's grid
``t_k = t_0 + k / sample_rate`` by linear interpolation between the two
nearest recorded samples; a grid point next to a missing (NaN or empty)
recorded value is missing too, and the estimator treats it as a
predict-only step. Replay runs open loop: the controller's commands are
recorded as ``u``, the recording's as ``u_recorded``. A driven run
(``source = "driven"``, :mod:`ehcli.engine.driven`) drives the simulated
plant with the recorded ``u`` instead.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ehcli.config.limits import MAX_RECORDING_BYTES, MAX_SAMPLES, clip
from ehcli.errors import UserError

if TYPE_CHECKING:  # pandas only when a recording is read: `ehcli validate` starts faster
    import pandas as pd

__all__ = [
    "MAX_SAMPLES",
    "RECORDED_CHANNELS",
    "SIGNALS",
    "ColumnMap",
    "Recording",
    "ReplayTable",
    "read_recording",
    "require_command",
]

#: Signals a recording may carry, with their SI units.
SIGNALS: dict[str, str] = {
    "position": "m",
    "p_load": "Pa",
    "p1": "Pa",
    "p2": "Pa",
    "x_spool": "m",
    "u": "V",
    "force": "N",
}


#: A recorded signal -> the column a driven run (ehcli.engine.driven) stores it as, beside
#: the simulated one.
RECORDED_CHANNELS: dict[str, str] = {
    "position": "x_recorded",
    "p_load": "p_load_recorded",
    "p1": "p1_recorded",
    "p2": "p2_recorded",
    "x_spool": "x_spool_recorded",
    "force": "force_recorded",
}

#: Strict values, as in every table (see :mod:`ehcli.config.tables`).
_STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class ColumnMap(BaseModel):
    """One recorded column and its conversion to SI: ``SI = raw * scale + offset``."""

    model_config = _STRICT

    column: str = Field(min_length=1, max_length=1000)
    scale: float = 1.0
    offset: float = 0.0


class ReplayTable(BaseModel):
    """``[replay]``: the recording and how its columns map to the rig's signals."""

    model_config = _STRICT

    file: str = Field(min_length=1, description="path, relative to the experiment file")
    delimiter: str | None = Field(
        default=None,
        min_length=1,
        max_length=8,
        description="for text files; default by the ending: .csv comma, .tsv/.txt tab",
    )
    time: ColumnMap | None = Field(default=None, description="time column, scaled to s")
    sample_rate: float | None = Field(
        default=None,
        gt=0.0,
        description=("Hz of the recording, when time comes from the sample index"),
    )
    position: ColumnMap | None = None
    p_load: ColumnMap | None = None
    p1: ColumnMap | None = None
    p2: ColumnMap | None = None
    x_spool: ColumnMap | None = None
    u: ColumnMap | None = None
    force: ColumnMap | None = None

    @field_validator("file")
    @classmethod
    def _check_file(cls, value: str) -> str:
        if "\0" in value:
            raise ValueError("a path cannot hold a NUL character")
        if len(value) > 4096 or any(len(part) > 255 for part in value.split("/")):
            raise ValueError(
                f"a path of {len(value)} characters; at most 4096, and 255 a folder or file name"
            )
        return value

    @model_validator(mode="after")
    def _check(self) -> Self:
        if not self.measures() and self.u is None:
            raise ValueError("map position or a pressure (p_load, or p1 and p2)")
        if (self.p1 is None) != (self.p2 is None):
            raise ValueError("p1 and p2 go together (p_load = p1 - p2)")
        if self.p_load is not None and self.p1 is not None:
            raise ValueError("give p_load or p1 and p2, not both")
        if (self.time is None) == (self.sample_rate is None):
            raise ValueError("give exactly one of time (a column) and sample_rate (Hz)")
        return self

    def measures(self) -> bool:
        """Whether a measurement is mapped (position or a pressure): what a replay needs.

        A driven run needs the command ``u`` alone.
        """
        return self.position is not None or self.p_load is not None or self.p1 is not None


@dataclass
class Recording:
    """A recording resampled onto the controller's grid; arrays of shape (samples,)."""

    path: Path
    t: np.ndarray
    signals: dict[str, np.ndarray]
    missing: dict[str, int] = field(default_factory=dict)

    @property
    def duration(self) -> float:
        """Span of the resampled grid [s]."""
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0


def _read_table(path: Path, delimiter: str | None) -> pd.DataFrame:
    import pandas as pd

    where = str(path)
    try:
        if not path.exists():
            raise UserError(f"{where}: no such file ([replay] file)")
        if path.is_dir():
            raise UserError(f"{where}: is a folder; [replay] file must name a recording")
        if not path.is_file():
            # a FIFO or a device (/dev/zero) would block or never end
            raise UserError(
                f"{where}: not a regular file; [replay] file must name a recording "
                "(CSV, TSV or Parquet)"
            )
        parquet = path.suffix.lower() == ".parquet"
        _check_size(path, parquet)
    except OSError as exc:
        raise UserError(f"{where}: cannot read ([replay] file): {exc.strerror}") from None
    try:
        # pandas warns (ParserWarning, DtypeWarning) on stderr: not in a one-line error
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if parquet:
                return pd.read_parquet(path)
            sep = delimiter or ("," if path.suffix.lower() == ".csv" else "\t")
            # the C engine takes a one-character separator only
            return pd.read_csv(path, sep=sep, engine="c" if len(sep) == 1 else "python")
    except pd.errors.EmptyDataError:
        raise UserError(f"{where}: the file is empty") from None
    except Exception as exc:
        message = " ".join(str(exc).split()) or type(exc).__name__
        raise UserError(f"{where}: cannot read it as a table: {clip(message, 200)}") from None


#: Bytes of a text recording looked at for a NUL before pandas reads it.
_TEXT_PROBE = 1 << 16


def _check_size(path: Path, parquet: bool) -> None:
    """Refuse a recording too large to read, or no text, before pandas reads it.

    The size is the file's (``stat``: a sparse file costs no disk and would
    cost gigabytes of memory), for Parquet its columns' decoded size as its
    footer says, at least 8 bytes a value (a compressed file may decode to
    much more than it holds); a text file's first bytes must hold no NUL.
    """
    where = str(path)
    size = path.stat().st_size
    what = f"{size / 2**20:.0f} MB"
    if parquet and size <= MAX_RECORDING_BYTES:
        import pyarrow.parquet as pq

        try:
            metadata = pq.read_metadata(path)
        except Exception:  # not Parquet at all: reading it says so in its own line
            return
        # its columns as encoded (dictionaries, run lengths), and 8 bytes a value decoded
        encoded = sum(metadata.row_group(i).total_byte_size for i in range(metadata.num_row_groups))
        size = max(encoded, 8 * metadata.num_rows * metadata.num_columns)
        what = f"{size / 2**20:.0f} MB decoded ({metadata.num_rows} rows)"
    if size > MAX_RECORDING_BYTES:
        raise UserError(
            f"{where}: {what}, larger than the {MAX_RECORDING_BYTES // 2**20} MB a recording "
            "may be ([replay] file); keep the span to replay, or fewer columns"
        )
    if parquet:
        return
    with path.open("rb") as handle:
        head = handle.read(_TEXT_PROBE)
    nul = head.find(b"\0")
    if nul >= 0:
        raise UserError(
            f"{where}: not a text table: a NUL byte at byte {nul} (binary data, or UTF-16 "
            "text); [replay] file must be CSV or TSV in UTF-8, or Parquet"
        )


#: What a column of these dtype kinds holds: never a physical signal's numbers.
_NOT_NUMBERS = {
    "M": "dates and times",
    "m": "durations",
    "b": "booleans",
}


def _numeric(frame: pd.DataFrame, mapping: ColumnMap, where: str, key: str) -> np.ndarray:
    if mapping.column not in frame.columns:
        shown = ", ".join(map(str, list(frame.columns)[:20]))
        raise UserError(
            f"{where}: [replay] {key}: no column {clip(repr(mapping.column))}; "
            f"the file has {clip(shown, 200)}"
        )
    raw = frame[mapping.column]
    import pandas as pd

    name = f"column {clip(repr(mapping.column))} ([replay] {key})"
    kind = getattr(raw.dtype, "kind", "O")
    if kind in _NOT_NUMBERS:
        unit = SIGNALS.get(key, "s")
        raise UserError(
            f"{where}: {name}: {_NOT_NUMBERS[kind]} ({raw.dtype}), not numbers; map a column "
            f"of numbers, in {unit} or with scale and offset to {unit}"
        )
    binary = raw.map(lambda v: isinstance(v, bytes | bytearray)) if raw.dtype == object else None
    if binary is not None and binary.any():
        row = int(np.argmax(binary.to_numpy()))
        raise UserError(
            f"{where}: {name}: binary data, not numbers, in data row {row + 1} "
            f"({clip(repr(raw.iloc[row]))})"
        )
    try:
        values = pd.to_numeric(raw, errors="coerce")
        bad = values.isna() & raw.notna() & (raw.astype(str).str.strip() != "")
    except (TypeError, ValueError) as exc:  # a nested or otherwise odd Parquet column
        raise UserError(
            f"{where}: {name}: not a column of numbers ({clip(str(exc), 80)})"
        ) from None
    if bad.any():
        row = int(np.argmax(bad.to_numpy()))
        raise UserError(
            f"{where}: {name}: non-numeric value {clip(repr(raw.iloc[row]))} in data row {row + 1}"
        )
    with np.errstate(over="ignore", invalid="ignore"):
        return values.to_numpy(dtype=float) * mapping.scale + mapping.offset


def read_recording(
    table: ReplayTable, base: Path, sample_rate: float, duration: float | None = None
) -> Recording:
    """Read, map and resample a recording; a UserError names the file and column.

    Parameters
    ----------
    table : ReplayTable
    base : Path
        Folder of the experiment file (``file`` is relative to it).
    sample_rate : float
        The controller's rate [Hz]: the grid to resample onto.
    duration : float, optional
        Use at most this much of the recording [s].
    """
    path = (base / table.file).resolve() if not Path(table.file).is_absolute() else Path(table.file)
    where = str(path)
    frame = _read_table(path, table.delimiter)
    if len(frame) < 2:
        raise UserError(f"{where}: {len(frame)} data row(s); a replay needs at least two")
    if table.time is not None:
        t = _numeric(frame, table.time, where, "time")
        if np.isnan(t).any():
            raise UserError(
                f"{where}: column {table.time.column!r} ([replay] time): missing "
                "times; every row needs one"
            )
        steps = np.diff(t)
        if np.any(steps <= 0):
            row = int(np.argmax(steps <= 0)) + 2
            kind = "repeats" if steps[row - 2] == 0 else "goes backwards"
            raise UserError(
                f"{where}: column {table.time.column!r} ([replay] time): time "
                f"{kind} at data row {row}"
            )
    else:
        assert table.sample_rate is not None  # ReplayTable's check: time or sample_rate
        t = np.arange(len(frame)) / table.sample_rate
    raw: dict[str, np.ndarray] = {}
    for key in SIGNALS:
        mapping = getattr(table, key)
        if mapping is not None:
            raw[key] = _numeric(frame, mapping, where, key)
    if "p1" in raw:
        # the chambers are kept too: a driven run compares them (ehcli.engine.driven)
        raw["p_load"] = raw["p1"] - raw["p2"]
    if not np.all(np.isfinite(t)):
        raise UserError(f"{where}: [replay] time: non-finite times")
    end = t[-1] if duration is None else min(t[-1], t[0] + duration)
    samples = (end - t[0]) * sample_rate
    if samples > MAX_SAMPLES:
        name = table.time.column if table.time is not None else "the row index"
        raise UserError(
            f"{where}: [replay] time ({name}): the recording spans {end - t[0]:.4g} s, "
            f"{samples:.3g} samples at {sample_rate:g} Hz (at most {MAX_SAMPLES:.0e}); "
            "check the time column's scale"
        )
    if samples + 1e-9 < 1.0:
        name = (
            f"column {clip(repr(table.time.column))} ([replay] time)"
            if table.time is not None
            else f"[replay] sample_rate ({table.sample_rate:g} Hz)"
        )
        raise UserError(
            f"{where}: {name}: the recording spans {end - t[0]:.4g} s, less than one "
            f"sample period at {sample_rate:g} Hz ([experiment] sample_rate); check the "
            "time's scale (to s)"
        )
    # the same arithmetic as the loop's own clock (k * dt), so that grid points hit exactly
    grid = t[0] + np.arange(int(np.floor((end - t[0]) * sample_rate + 1e-9)) + 1) * (
        1.0 / sample_rate
    )
    signals: dict[str, np.ndarray] = {}
    missing: dict[str, int] = {}
    for key, values in raw.items():
        # a non-finite reading (inf, 1e309) is a missing one, like a blank cell
        values = np.where(np.isfinite(values), values, np.nan)
        # linear interpolation; np.interp carries a NaN neighbour into the result
        signals[key] = np.interp(grid, t, values)
        exact = np.searchsorted(t, grid)
        hit = (exact < t.size) & (t[np.minimum(exact, t.size - 1)] == grid)
        signals[key][hit] = values[exact[hit]]
        if key not in ("p1", "p2"):  # counted in p_load's
            missing[key] = int(np.isnan(signals[key]).sum())
    return Recording(path, grid - grid[0], signals, missing)


def require_command(recording: Recording, table: ReplayTable) -> None:
    """A driven run's recorded command: mapped, with at least one value (UserError else).

    A blank or non-finite sample holds the last value (:mod:`ehcli.engine.driven`).
    """
    where = str(recording.path)
    if table.u is None or "u" not in recording.signals:
        raise UserError(f"{where}: [replay] u: no command mapped; map the valve command's column")
    if not np.isfinite(recording.signals["u"]).any():
        raise UserError(
            f"{where}: column {clip(repr(table.u.column))} ([replay] u): no value; a driven "
            "run needs the recorded valve command"
        )
