"""An identification problem: the experiment, its ``[identify]`` table, the recordings.

``ehcli identify plant FILE`` reads an experiment file with a ``[replay]``
mapping (its ``source`` ``"driven"``, or ``"replay"``, taken as driven) and
an ``[identify]`` table (:mod:`ehcli.config.identify`), or the keys given
as options. Every candidate plant runs on every fitted recording as one
case of a driven run (:mod:`ehcli.engine.driven`); the recordings are read,
mapped and checked here, before anything runs: a channel that is not
recorded, a command beyond the plant's ``u_max`` (a scale slip), a window
past a recording's end, one line naming the file and the column.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import ValidationError

from ehcli.config import (
    Case,
    ExperimentFile,
    apply_overrides,
    build_case,
    read_toml,
    resolved_plant,
    validate_base,
)
from ehcli.config.identify import CHANNELS, IdentifyTable
from ehcli.config.recording import Recording, read_recording, require_command
from ehcli.errors import UserError
from ehcli.tune.spec import KeyRange

__all__ = ["DEFAULT_CHANNELS", "IdentifyProblem", "Recorded", "load_problem", "negated"]

#: Channels compared when ``[identify] channels`` is not given (those recorded).
DEFAULT_CHANNELS = ("x", "p_load")
#: A recorded command beyond this many times the plant's u_max is a scale slip.
COMMAND_SLACK = 1.5
#: ``--fit KEY`` without bounds: a decade either side of the file's value, in log10.
DEFAULT_DECADES = 1.0


@dataclass
class Recorded:
    """One recording of a fit: its file, resampled signals, and the base of its cases."""

    path: Path
    recording: Recording
    base: dict[str, Any]  # the driven experiment on this recording, without [identify]
    duration: float  # s
    role: Literal["fit", "held-out"]

    @property
    def label(self) -> str:
        """The file's name, for tables and figures."""
        return self.path.name


@dataclass
class IdentifyProblem:
    """What ``ehcli identify plant`` fits.

    Attributes
    ----------
    path : Path
        The experiment file.
    raw : dict
        The experiment as fitted (overrides and options applied), source ``"driven"``.
    config : ExperimentFile
    table : IdentifyTable
    keys : dict
        Dotted key -> its bounds and scale (:class:`~ehcli.tune.spec.KeyRange`).
    starts : dict
        Each key's start: its ``start``, else the file's value inside the
        bounds, else the middle of the range.
    file_values : dict
        Each key's value in the file (or the preset's, the plugin's default).
    units : dict
        Each key's SI unit.
    channels : list of str
        Compared channels (:data:`ehcli.config.identify.CHANNELS`).
    fitted, held_out : list of Recorded
    """

    path: Path
    raw: dict[str, Any]
    config: ExperimentFile
    table: IdentifyTable
    keys: dict[str, KeyRange]
    starts: dict[str, float]
    file_values: dict[str, float]
    units: dict[str, str]
    channels: list[str]
    fitted: list[Recorded]
    held_out: list[Recorded]

    @property
    def name(self) -> str:
        """The store's folder name: ``[identify] name``, else the experiment's."""
        return self.table.name or self.config.experiment.name

    @property
    def identity(self) -> str:
        """SHA-256 of the experiment and the identification as run."""
        canonical = json.dumps(self.raw, sort_keys=True, default=str)
        return hashlib.sha256(canonical.encode()).hexdigest()

    def values(self, unit_point: Sequence[float] | np.ndarray) -> dict[str, float]:
        """The keys' values at a point of the unit box (one coordinate a key, in order)."""
        return {
            key: bounds.from_unit(z, 17)
            for (key, bounds), z in zip(self.keys.items(), unit_point, strict=True)
        }

    def unit_point(self, values: dict[str, float]) -> np.ndarray:
        """The unit-box coordinates of the keys' ``values``."""
        return np.array([bounds.to_unit(values[key]) for key, bounds in self.keys.items()])

    def cases(
        self, candidates: Sequence[dict[str, float]], recorded: Recorded, first_index: int
    ) -> list[Case]:
        """One case per candidate on ``recorded``, ids from ``first_index`` on.

        Raises
        ------
        UserError
            When a candidate does not validate (the keys' bounds were checked
            at both ends when the problem was loaded, so this is rare).
        """
        return [
            build_case(
                recorded.base,
                first_index + c,
                values,
                f"{self.path}: [identify] candidate {c} on {recorded.label}",
                recorded.duration,
                {},
            )
            for c, values in enumerate(candidates)
        ]


def negated(recorded: Recorded) -> Recorded:
    """The same recording with its command's sign reversed (to test the sign)."""
    rec = recorded.recording
    signals = {**rec.signals, "u": -rec.signals["u"]}
    return Recorded(
        recorded.path,
        Recording(rec.path, rec.t, signals, rec.missing),
        recorded.base,
        recorded.duration,
        recorded.role,
    )


def _key_error(key: str, error: ValidationError) -> str:
    first = error.errors()[0]
    where = f'[identify] keys."{key}"'
    loc = ".".join(str(p) for p in first["loc"])
    if first["type"] == "extra_forbidden":
        return f"{where}: unknown key {loc!r}; allowed: {', '.join(KeyRange.model_fields)}"
    message = first["msg"].removeprefix("Value error, ")
    return f"{where}{' ' + loc if loc else ''}: {message}"


def _file_value(case: Case, key: str) -> Any:
    """The value ``key`` has in a validated case (the preset's or the plugin's default)."""
    table, name = key.split(".", 1)
    if table == "plant":  # a parameter by its docs/model.md name, else a key such as beta_scale
        return resolved_plant(case.config.plant).get(name, getattr(case.config.plant, name, None))
    return getattr(case.friction_params, name, None)


def _with_options(
    raw: dict[str, Any], fit: Sequence[str], channels: Sequence[str], bootstrap: int | None
) -> None:
    """The command line's ``--fit``, ``--channels`` and ``--bootstrap`` into ``[identify]``."""
    table = raw.setdefault("identify", {})
    if not isinstance(table, dict):
        return  # validation says what is wrong with it
    if fit:
        given = table.get("keys")
        keys: dict[str, Any] = given if isinstance(given, dict) else {}
        table["keys"] = {key: keys.get(key, {}) for key in fit}
    if channels:
        table["channels"] = list(channels)
    if bootstrap is not None:
        table["bootstrap"] = bootstrap


def _base(raw: dict[str, Any], start: float) -> dict[str, Any]:
    """What every candidate case starts from: the driven experiment, no [identify]."""
    base = copy.deepcopy(raw)
    for table in ("identify", "sweep", "tune"):
        base.pop(table, None)
    base.setdefault("metrics", {})["start"] = start
    # the simulated sensors are not compared (the true states are): no noise to draw
    base.pop("sensors", None)
    return base


def load_problem(
    path: str | Path,
    overrides: Sequence[str] = (),
    fit: Sequence[str] = (),
    channels: Sequence[str] = (),
    bootstrap: int | None = None,
) -> IdentifyProblem:
    """Read and check an identification: the experiment, ``[identify]``, the recordings.

    Parameters
    ----------
    path : str or Path
        An experiment file with a ``[replay]`` mapping (the valve command ``u``
        and the measured channels).
    overrides : sequence of str
        ``--set dotted.key=value`` (``identify.*`` keys change the table).
    fit : sequence of str
        ``--fit``: the keys to fit (bounds from ``[identify.keys]``, else a
        decade either side of the file's value, in log10).
    channels : sequence of str
        ``--channels``: the compared channels.
    bootstrap : int, optional
        ``--bootstrap``: resamples over recording segments.

    Raises
    ------
    UserError
        One line naming the file, the key or the recording's column.
    """
    path = Path(path)
    raw = read_toml(path)
    apply_overrides(raw, overrides, str(path))
    found = raw.get("experiment")
    experiment: dict[str, Any] = found if isinstance(found, dict) else {}
    source = experiment.get("source", "simulation")
    if source not in ("driven", "replay") or not isinstance(raw.get("replay"), dict):
        raise UserError(
            f"{path}: [replay]: identify plant fits a recording; map its command and "
            'measurements in a [replay] table (and set [experiment] source = "driven")'
        )
    sweep = raw.get("sweep")
    if isinstance(sweep, dict) and any(k in sweep for k in ("grid", "zip", "random", "repeat")):
        raise UserError(f"{path}: [sweep]: an identification runs no sweep; remove it")
    experiment["source"] = "driven"
    _with_options(raw, fit, channels, bootstrap)
    config, _, main_recording, duration = validate_base(raw, path)
    table = config.identify
    assert table is not None  # _with_options made one
    assert config.replay is not None and main_recording is not None  # a driven run has them
    if not table.keys:
        raise UserError(
            f"{path}: [identify] keys: none to fit; add [identify.keys] "
            '"plant.c_pos" = { low = 2e9, high = 2e10, scale = "log" }, or --fit plant.c_pos'
        )
    base_dir = path.resolve().parent
    rate = config.experiment.sample_rate

    def recorded(file: str | None, role: Literal["fit", "held-out"]) -> Recorded:
        if file is None:
            recording, span = main_recording, duration
        else:
            table_r = config.replay.model_copy(update={"file": file})  # type: ignore[union-attr]
            key = "recordings" if role == "fit" else "held_out"
            try:
                recording = read_recording(table_r, base_dir, rate, config.experiment.duration)
                require_command(recording, table_r)
            except UserError as exc:  # the recording's own line, with the key that names it
                raise UserError(f"{path}: [identify] {key}: {exc}") from None
            span = recording.duration
        base = _base(raw, table.start)
        base["replay"]["file"] = str(recording.path)
        return Recorded(recording.path, recording, base, span, role)

    fitted = [recorded(None, "fit"), *(recorded(f, "fit") for f in table.recordings)]
    held_out = [recorded(f, "held-out") for f in table.held_out]
    for item in [*fitted, *held_out]:
        if table.start >= item.duration:
            raise UserError(
                f"{item.path}: [identify] start = {table.start:g} s: the recording lasts "
                f"{item.duration:.4g} s; start the residuals inside it"
            )
    problem = IdentifyProblem(path, raw, config, table, {}, {}, {}, {}, [], fitted, held_out)
    _check_keys(problem)
    problem.channels = _check_channels(problem)
    for item in [*fitted, *held_out]:
        _check_recording(problem, item)
    return problem


def _check_keys(problem: IdentifyProblem) -> None:
    """Every key a float setting of the plant or the friction model, valid at both bounds."""
    where = str(problem.path)
    first = problem.fitted[0]
    plain = build_case(first.base, 0, {}, where, first.duration)
    for key, given in problem.table.keys.items():
        current = _file_value(plain, key)
        if isinstance(current, bool) or not isinstance(current, float):
            raise UserError(
                f'{where}: [identify] keys."{key}": not a number setting of the plant or the '
                f"friction model {problem.config.friction.model!r} (it is {current!r})"
            )
        if not given:  # --fit without bounds: a decade either side, in log10
            if current <= 0.0:
                raise UserError(
                    f'{where}: [identify] keys."{key}": give its bounds (its value is '
                    f"{current!r}, no decade either side of it): "
                    f'"{key}" = {{ low = ..., high = ... }}'
                )
            scale = 10.0**DEFAULT_DECADES
            given = {"low": current / scale, "high": current * scale, "scale": "log"}
        try:
            bounds = KeyRange.model_validate(given)
        except ValidationError as exc:
            raise UserError(f"{where}: {_key_error(key, exc)}") from None
        for value in (bounds.low, bounds.high):
            case = build_case(
                first.base,
                0,
                {key: value},
                f'{where}: [identify] keys."{key}" = {value!r}',
                first.duration,
            )
            if not isinstance(_file_value(case, key), float):
                raise UserError(f'{where}: [identify] keys."{key}": not a number setting')
        inside = bounds.low <= current <= bounds.high
        problem.keys[key] = bounds
        problem.file_values[key] = current
        problem.starts[key] = (
            bounds.start
            if bounds.start is not None
            else (current if inside else bounds.from_unit(0.5, 17))
        )
        problem.units[key] = _unit_of(plain, key)


def _unit_of(case: Case, key: str) -> str:
    from ehcli.plugin.plant_params import PLANT_UNITS

    table, name = key.split(".", 1)
    if table == "plant":
        return PLANT_UNITS.get(name, "")
    info = type(case.friction_params).model_fields.get(name)
    text = (info.description or "") if info is not None else ""
    return text.rsplit(", ", 1)[1] if ", " in text else ""


def _check_channels(problem: IdentifyProblem) -> list[str]:
    """The compared channels, each recorded in every fitted and held-out recording."""
    table = problem.table
    signals = problem.fitted[0].recording.signals
    chosen: list[str] = (
        [str(c) for c in table.channels]
        if table.channels
        else [c for c in DEFAULT_CHANNELS if CHANNELS[c] in signals]
    )
    if not chosen:
        raise UserError(
            f"{problem.path}: [replay]: neither position nor a pressure is mapped; identify "
            "plant compares the simulated channels with recorded ones"
        )
    for item in [*problem.fitted, *problem.held_out]:
        for channel in chosen:
            if CHANNELS[channel] not in item.recording.signals:
                hint = "p1 and p2" if channel in ("p1", "p2") else CHANNELS[channel]
                raise UserError(
                    f"{item.path}: [identify] channels: {channel} is not recorded; map "
                    f"[replay] {hint}, or leave {channel} out of the channels"
                )
    if isinstance(table.weights, dict):
        lacking = [c for c in chosen if c not in table.weights]
        if lacking:
            raise UserError(
                f"{problem.path}: [identify] weights: give one for every channel "
                f"({', '.join(lacking)})"
            )
    return chosen


def _check_recording(problem: IdentifyProblem, item: Recorded) -> None:
    """The command within the plant's range; the window inside the recording, with samples."""
    replay = problem.config.replay
    assert replay is not None and replay.u is not None  # ExperimentFile's check
    column = f"column {replay.u.column!r} ([replay] u)"
    u = item.recording.signals["u"]
    peak = float(np.nanmax(np.abs(u)))
    u_max = resolved_plant(problem.config.plant)["u_max"]
    if peak > COMMAND_SLACK * u_max:
        raise UserError(
            f"{item.path}: {column}: the command peaks at {peak:.4g} V, beyond the plant's "
            f"u_max = {u_max:g} V ([plant] u_max): check the column's scale ([replay] u scale)"
        )
    start = problem.table.start
    t = item.recording.t
    least = max(10 * len(problem.keys), 20)
    for channel in problem.channels:
        values = item.recording.signals[CHANNELS[channel]]
        count = int(np.sum((t >= start) & np.isfinite(values)))
        if count < least:
            raise UserError(
                f"{item.path}: [replay] {CHANNELS[channel]}: {count} recorded sample(s) "
                f"from {start:g} s on; fitting {len(problem.keys)} key(s) needs at least "
                f"{least}: too short a recording"
            )
    if not math.isfinite(peak) or peak == 0.0:
        raise UserError(
            f"{item.path}: {column}: the command is zero throughout: nothing drives the "
            "plant; record the rig under a varying command"
        )
