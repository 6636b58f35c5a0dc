"""The experiment file: parse, apply overrides, validate, expand the sweep.

Every table and key is validated by pydantic; any unknown key, wrong type or
out-of-range value becomes a :class:`~ehcli.errors.UserError` whose single
line names the file, the table and the key. Plugin tables (``[controller]``,
``[friction]``) are validated by the plugin's own ``Params``.
"""

from __future__ import annotations

import copy
import itertools
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from .errors import UserError
from .estimator import EstimatorTable
from .plant import PLANT_PARAMETERS, PRESETS
from .plugins import load_plugin
from .replay import Recording, ReplayTable, read_recording
from .signals import SignalParams

__all__ = [
    "Case",
    "Experiment",
    "ExperimentFile",
    "load_experiment",
    "parse_override",
    "resolved_plant",
]

Positive = Annotated[float, Field(gt=0.0)]
NonNegative = Annotated[float, Field(ge=0.0)]


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid")


class ExperimentTable(_Table):
    """``[experiment]``: what is run and how finely."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$", max_length=120,
                      description="run name; the store is results/<name>")
    duration: float | None = Field(None, gt=0.0, le=1.0e5, description=(
        "s; required for a simulation, optional for a replay (default: the whole recording)"))
    sample_rate: float = Field(1000.0, gt=0.0, le=1.0e6, description="controller rate, Hz")
    substeps: int = Field(10, ge=1, le=10_000, description="plant RK4 steps per period")
    seed: int = Field(0, ge=0, description="seed of every case's random streams")
    source: Literal["simulation", "replay"] = "simulation"


class PlantTable(_Table):
    """``[plant]``: a preset and any parameter overridden by its MODEL.md name."""

    preset: Literal["alleyne2000"] = "alleyne2000"
    m: Positive | None = None
    k: NonNegative | None = None
    b: NonNegative | None = None
    A: Positive | None = None
    Ps: Positive | None = None
    a: NonNegative | None = None
    lam: NonNegative | None = None
    c_pos: Positive | None = None
    c_neg: Positive | None = None
    tau: Positive | None = None
    K: Positive | None = None
    u_max: Positive | None = None
    x4_max: Positive | None = None
    eps: Positive | None = None
    x0: str | list[float] = Field("equilibrium", description=(
        "initial state: 'equilibrium' (at rest with the reference at t = 0), 'zero', "
        "or [x, v, p_load, x_spool] in m, m/s, Pa, m"))

    @field_validator("x0", mode="before")
    @classmethod
    def _check_x0(cls, value):
        if value in ("equilibrium", "zero"):
            return value
        if (isinstance(value, list) and len(value) == 4
                and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)):
            return [float(v) for v in value]
        raise ValueError("must be 'equilibrium', 'zero' or a list of 4 numbers "
                         "[x, v, p_load, x_spool]")


class PluginTable(BaseModel):
    """``[controller]`` or ``[friction]``: ``model`` plus the plugin's own keys."""

    model_config = ConfigDict(extra="allow")
    model: str


class FrictionTable(PluginTable):
    model: str = "none"


class SensorsTable(_Table):
    """``[sensors]``: Gaussian noise (standard deviations) and quantization steps."""

    position_noise: NonNegative = 0.0   # m
    pressure_noise: NonNegative = 0.0   # Pa
    spool_noise: NonNegative = 0.0      # m
    position_quantum: NonNegative = 0.0  # m, 0 = none
    pressure_quantum: NonNegative = 0.0  # Pa
    spool_quantum: NonNegative = 0.0     # m


class MetricsTable(_Table):
    """``[metrics]``: the window the metrics are taken over."""

    start: NonNegative = 0.0  # s


class OutputTable(_Table):
    """``[output]``: what the store keeps."""

    timeseries: Literal["all", "none"] = "all"


class SweepTable(_Table):
    """``[sweep]``: ``grid`` is a cartesian product over dotted keys.

    ``repeat`` runs every point that many times, each with its own random
    streams (a Monte Carlo over the sensor noise); the replicate number is
    recorded as ``sweep.replicate``.
    """

    grid: dict[str, list[Any]] = Field(default_factory=dict)
    repeat: int = Field(1, ge=1, le=100_000)

    @field_validator("grid")
    @classmethod
    def _check_grid(cls, grid):
        for key, values in grid.items():
            if "." not in key:
                raise ValueError(f"key {key!r} must be dotted, like \"controller.K3\"")
            if key.split(".")[0] in ("experiment", "sweep", "output", "replay"):
                raise ValueError(f"key {key!r}: [{key.split('.')[0]}] cannot be swept")
            if not values:
                raise ValueError(f"key {key!r} has an empty list")
        return grid


class ExperimentFile(_Table):
    """The whole experiment file."""

    experiment: ExperimentTable
    plant: PlantTable = Field(default_factory=PlantTable)
    friction: FrictionTable = Field(default_factory=FrictionTable)
    sensors: SensorsTable = Field(default_factory=SensorsTable)
    estimator: EstimatorTable = Field(default_factory=EstimatorTable)
    reference: SignalParams = Field(default_factory=SignalParams)
    controller: PluginTable
    metrics: MetricsTable = Field(default_factory=MetricsTable)
    output: OutputTable = Field(default_factory=OutputTable)
    sweep: SweepTable = Field(default_factory=SweepTable)
    replay: ReplayTable | None = None

    @model_validator(mode="after")
    def _check_source(self):
        source = self.experiment.source
        if source == "simulation" and self.experiment.duration is None:
            raise ValueError("[experiment] duration: missing required key (a simulation "
                             "needs one)")
        if source == "replay" and self.replay is None:
            raise ValueError("[experiment] source = \"replay\" needs a [replay] table")
        if source == "simulation" and self.replay is not None:
            raise ValueError("[replay] is given but [experiment] source is \"simulation\"; "
                             "set source = \"replay\"")
        return self


@dataclass
class Case:
    """One case of an experiment: its validated configuration and plugin parameters."""

    index: int
    values: dict[str, Any]          # dotted key -> value, for every swept or overridden key
    config: ExperimentFile
    controller_cls: type
    controller_params: BaseModel
    friction_cls: type
    friction_params: BaseModel


@dataclass
class Experiment:
    """A loaded experiment file, with its overrides applied and its sweep expanded."""

    path: Path
    raw: dict[str, Any]             # the file as run (overrides applied)
    config: ExperimentFile          # the file without its sweep
    cases: list[Case] = field(default_factory=list)
    varied_keys: list[str] = field(default_factory=list)
    recording: Recording | None = None   # the replayed recording, when source = "replay"


def resolved_plant(plant: PlantTable) -> dict[str, float]:
    """The preset's parameters with the table's overrides, by MODEL.md name."""
    values = dict(PRESETS[plant.preset])
    for name in PLANT_PARAMETERS:
        override = getattr(plant, name)
        if override is not None:
            values[name] = float(override)
    return values


def parse_override(text: str) -> tuple[str, Any]:
    """Parse ``--set dotted.key=value``: the value as TOML, else as a string."""
    key, sep, value = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise UserError(f"--set {text!r}: expected dotted.key=value, e.g. --set plant.c_neg=6e9")
    if "." not in key:
        raise UserError(f"--set {text!r}: the key must name its table, e.g. controller.{key}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    return key, parsed


def _set_dotted(raw: dict, key: str, value: Any, where: str) -> None:
    node = raw
    parts = key.split(".")
    for part in parts[:-1]:
        child = node.setdefault(part, {})
        if not isinstance(child, dict):
            raise UserError(f"{where}: {key}: {part!r} is not a table")
        node = child
    node[parts[-1]] = value


def _allowed_keys(model: type[BaseModel], loc: tuple) -> list[str]:
    for part in loc:
        info = model.model_fields.get(part)
        annotation = getattr(info, "annotation", None)
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            model = annotation
        else:
            break
    return list(model.model_fields)


def _describe(error: ValidationError, model: type[BaseModel], prefix: tuple = ()) -> str:
    """One line for the first error: ``[table] key: what is wrong``."""
    # an unknown or missing key says more than a bad value: report it first
    errors = sorted(error.errors(), key=lambda e: e["type"] not in ("extra_forbidden", "missing"))
    first = errors[0]
    # union members add tags such as "list[float]" to the location: drop them
    loc = prefix + tuple(p for p in first["loc"] if not (isinstance(p, str) and "[" in p))
    kind = first["type"]
    if len(loc) == 1:
        if kind == "extra_forbidden":
            return f"unknown table [{loc[0]}]; allowed: {', '.join(model.model_fields)}"
        if kind == "missing":
            return f"missing table [{loc[0]}]"
    key = ".".join(str(p) for p in loc[1:])
    if not loc:  # a check across tables: its message names them
        return first["msg"].removeprefix("Value error, ")
    where = f"[{loc[0]}] {key}" if key else f"[{loc[0]}]"
    if kind == "extra_forbidden":
        allowed = ", ".join(_allowed_keys(model, loc[:-1])) or "none"
        return f"{where}: unknown key; allowed: {allowed}"
    if kind == "missing":
        return f"{where}: missing required key"
    message = first["msg"].removeprefix("Value error, ")
    return f"{where}: {message} (got {first['input']!r})"


def _validate(raw: dict, where: str) -> ExperimentFile:
    try:
        return ExperimentFile.model_validate(raw)
    except ValidationError as exc:
        raise UserError(f"{where}: {_describe(exc, ExperimentFile)}") from None


def _plugin_params(kind: str, table: PluginTable, where: str):
    """The plugin class and its validated parameters.

    Keys of the table apply to the chosen model. A subtable named after a
    model (``[friction.lugre]``) holds keys for that model only: used when it
    is chosen, validated against it either way, so that a sweep over
    ``friction.model`` can carry every model's parameters in one file.
    """
    cls = load_plugin(kind, table.model, f"{where}: [{kind}] model")
    extras = dict(table.model_extra or {})
    keys = {key: value for key, value in extras.items() if not isinstance(value, dict)}
    for name, subtable in extras.items():
        if not isinstance(subtable, dict):
            continue
        sub_cls = load_plugin(kind, name, f"{where}: [{kind}.{name}] (a subtable must name a "
                                          f"{kind} model)")
        try:
            sub_cls.Params.model_validate({**keys, **subtable} if name == table.model
                                          else subtable)
        except ValidationError as exc:
            raise UserError(f"{where}: {_describe(exc, sub_cls.Params, (f'{kind}.{name}',))}"
                            ) from None
        if name == table.model:
            keys.update(subtable)
    try:
        return cls, cls.Params.model_validate(keys)
    except ValidationError as exc:
        raise UserError(f"{where}: {_describe(exc, cls.Params, (kind,))}") from None


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, or a UserError naming it and the problem."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise UserError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UserError(f"{path}: cannot read: {exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise UserError(f"{path}: invalid TOML: {exc}") from None


def load_experiment(path: str | Path, overrides: list[str] = ()) -> Experiment:
    """Load, override, validate and expand an experiment file.

    Parameters
    ----------
    path : str or Path
        The experiment file (TOML).
    overrides : list of str
        ``dotted.key=value`` strings, applied in order before validation.

    Returns
    -------
    Experiment
        With one :class:`Case` per point of the sweep, each fully validated.

    Raises
    ------
    UserError
        For any problem with the file, an override or a case.
    """
    path = Path(path)
    where = str(path)
    raw = read_toml(path)
    override_values: dict[str, Any] = {}
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(raw, key, value, f"{where}: --set")
        if not key.startswith("sweep."):  # the sweep's own keys shape the cases instead
            override_values[key] = value
    base = copy.deepcopy(raw)
    base.pop("sweep", None)
    config = _validate(raw, where)
    _validate(base, where)
    recording = None
    if config.experiment.source == "replay":
        recording = read_recording(config.replay, path.resolve().parent,
                                   config.experiment.sample_rate, config.experiment.duration)
    duration = recording.duration if recording is not None else config.experiment.duration
    grid = config.sweep.grid
    keys = list(grid)
    repeat = config.sweep.repeat
    experiment = Experiment(path, raw, config, recording=recording,
                            varied_keys=list(override_values) + [k for k in keys
                                                                 if k not in override_values]
                            + (["sweep.replicate"] if repeat > 1 else []))
    points = itertools.product(itertools.product(*grid.values()), range(repeat))
    for index, (combination, replicate) in enumerate(points):
        case_raw = copy.deepcopy(base)
        assignment = dict(zip(keys, combination, strict=True))
        for key, value in assignment.items():
            _set_dotted(case_raw, key, value, f"{where}: [sweep] grid")
        label = where if not assignment else (
            f"{where}: case {index} (" + ", ".join(f"{k}={v!r}" for k, v in assignment.items())
            + ")")
        case_config = _validate(case_raw, label)
        if case_config.metrics.start >= duration:
            raise UserError(f"{label}: [metrics] start: must be below the duration, {duration:g} s "
                            f"(got {case_config.metrics.start!r})")
        controller_cls, controller_params = _plugin_params("controller",
                                                           case_config.controller, label)
        friction_cls, friction_params = _plugin_params("friction", case_config.friction, label)
        if (getattr(controller_params, "velocity", None) == "kalman"
                and case_config.estimator.model == "none"):
            raise UserError(f"{label}: [controller] velocity: 'kalman' takes the estimator's "
                            "velocity, but [estimator] model is \"none\"; set it to "
                            "\"constant-acceleration\"")
        replicate_column = {"sweep.replicate": replicate} if repeat > 1 else {}
        experiment.cases.append(Case(index, {**override_values, **assignment,
                                             **replicate_column}, case_config,
                                     controller_cls, controller_params,
                                     friction_cls, friction_params))
    return experiment
