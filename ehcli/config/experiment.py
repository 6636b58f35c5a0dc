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

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from ehcli.engine.estimator import EstimatorTable
from ehcli.engine.replay import Recording, ReplayTable, read_recording
from ehcli.errors import UserError
from ehcli.plugin.plant_params import PLANT_PARAMETERS, PRESETS
from ehcli.plugin.registry import load_plugin
from ehcli.plugin.waveforms import WaveformParams

__all__ = [
    "Case",
    "Experiment",
    "apply_overrides",
    "build_case",
    "ExperimentFile",
    "load_experiment",
    "parse_override",
    "resolved_plant",
    "validate_base",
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
    """``[plant]``: a preset and any parameter overridden by its docs/model.md name."""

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
    settle: NonNegative = Field(0.0, description=(
        "s after each jump of a square or step reference left out of settled_rms_error"))


class OutputTable(_Table):
    """``[output]``: what the store keeps.

    ``timeseries``: ``"auto"`` (every case's when the experiment has at most
    100 cases, none beyond), ``"all"``, ``"none"``, ``"first N"``, or a list
    of case ids; ``every``: keep every k-th sample of a stored time series.
    """

    timeseries: str | list[int] = "auto"
    every: int = Field(1, ge=1, description="decimation of the stored time series")

    @field_validator("timeseries")
    @classmethod
    def _check_timeseries(cls, value):
        if isinstance(value, list):
            if any(not isinstance(v, int) or v < 0 for v in value):
                raise ValueError("a list of case ids must hold non-negative integers")
            return value
        if value in ("auto", "all", "none"):
            return value
        words = value.split()
        if len(words) == 2 and words[0] == "first" and words[1].isdigit():
            return value
        raise ValueError('must be "auto", "all", "none", "first N" or a list of case ids')

    def stores(self, case: int, total: int) -> bool:
        """Whether case ``case`` of ``total`` keeps its time series."""
        choice = self.timeseries
        if isinstance(choice, list):
            return case in choice
        if choice == "auto":
            return total <= AUTO_TIMESERIES_CASES
        if choice == "all":
            return True
        if choice == "none":
            return False
        return case < int(choice.split()[1])


#: Up to this many cases, ``[output] timeseries = "auto"`` keeps every time series.
AUTO_TIMESERIES_CASES = 100


def _check_sweep_key(key: str) -> None:
    if "." not in key:
        raise ValueError(f"key {key!r} must be dotted, like \"controller.K3\"")
    if key.split(".")[0] in ("experiment", "sweep", "output", "replay"):
        raise ValueError(f"key {key!r}: [{key.split('.')[0]}] cannot be swept")


class Distribution(_Table):
    """One key of ``[sweep.random]``: a distribution around ``mean``.

    ``normal``: N(mean, s^2); ``uniform``: U(mean - s, mean + s); ``lognormal``:
    mean * exp(N(0, (s/mean)^2)); s is ``spread`` (absolute) or
    ``relative`` * |mean|.
    """

    dist: Literal["normal", "uniform", "lognormal"]
    mean: float
    spread: float | None = Field(None, ge=0.0)
    relative: float | None = Field(None, ge=0.0)

    @model_validator(mode="after")
    def _one_spread(self):
        if (self.spread is None) == (self.relative is None):
            raise ValueError("give exactly one of spread (absolute) and relative (a fraction "
                             "of the mean)")
        if self.dist == "lognormal" and self.mean <= 0.0:
            raise ValueError("a lognormal needs a positive mean")
        return self

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n values from the distribution."""
        s = self.spread if self.spread is not None else self.relative * abs(self.mean)
        if self.dist == "normal":
            return rng.normal(self.mean, s, n)
        if self.dist == "uniform":
            return rng.uniform(self.mean - s, self.mean + s, n)
        return self.mean * np.exp(rng.normal(0.0, s / self.mean, n))


class RandomTable(BaseModel):
    """``[sweep.random]``: ``n`` Monte Carlo draws with their own ``seed``."""

    model_config = ConfigDict(extra="allow")

    n: int = Field(ge=1, le=10_000_000)
    seed: int = Field(0, ge=0)

    def distributions(self) -> dict[str, Distribution]:
        """The keys to draw, validated."""
        out = {}
        for key, spec in (self.model_extra or {}).items():
            _check_sweep_key(key)
            if not isinstance(spec, dict):
                raise ValueError(f"key {key!r}: expected a table such as "
                                 "{ dist = \"normal\", mean = 1.0, relative = 0.1 }")
            out[key] = Distribution.model_validate(spec)
        if not out:
            raise ValueError("name at least one key to draw")
        return out

    @model_validator(mode="after")
    def _check(self):
        self.distributions()
        return self


class SweepTable(_Table):
    """``[sweep]``: the cases of an experiment.

    ``grid`` is a cartesian product over dotted keys; ``zip`` advances lists
    of equal length together; ``random`` draws ``n`` Monte Carlo samples;
    they combine as grid x zip x random. ``repeat`` runs every point that many
    times, each with its own random streams (a Monte Carlo over the sensor
    noise; column ``sweep.replicate``). ``batch_size`` caps a batch.
    """

    grid: dict[str, list[Any]] = Field(default_factory=dict)
    zip: dict[str, list[Any]] = Field(default_factory=dict)
    random: RandomTable | None = None
    repeat: int = Field(1, ge=1, le=100_000)
    batch_size: int = Field(512, ge=1, le=100_000, description=(
        "cases per batch; memory is about 1.5 MB per case per 10 s at 1 kHz"))

    @field_validator("grid", "zip")
    @classmethod
    def _check_lists(cls, table):
        for key, values in table.items():
            _check_sweep_key(key)
            if not values:
                raise ValueError(f"key {key!r} has an empty list")
        return table

    @model_validator(mode="after")
    def _check_zip(self):
        lengths = {len(v) for v in self.zip.values()}
        if len(lengths) > 1:
            raise ValueError(f"[sweep] zip: the lists must be equally long (got {sorted(lengths)})")
        keys = list(self.grid) + list(self.zip) + (
            list(self.random.distributions()) if self.random else [])
        if len(keys) != len(set(keys)):
            raise ValueError("a key appears in more than one of grid, zip and random")
        return self

    def points(self):
        """Every case's assignment {dotted key: value}, in case order, and its replicate."""
        grid = list(itertools.product(*self.grid.values())) if self.grid else [()]
        zipped = list(zip(*self.zip.values(), strict=True)) if self.zip else [()]
        draws = [{}]
        if self.random is not None:
            rng = np.random.default_rng(np.random.SeedSequence(self.random.seed))
            columns = {k: d.draw(rng, self.random.n)
                       for k, d in self.random.distributions().items()}
            draws = [{k: float(v[i]) for k, v in columns.items()}
                     for i in range(self.random.n)]
        for g in grid:
            for z in zipped:
                for d in draws:
                    assignment = {**dict(zip(self.grid, g, strict=True)),
                                  **dict(zip(self.zip, z, strict=True)), **d}
                    for replicate in range(self.repeat):
                        yield assignment, replicate


class ExperimentFile(_Table):
    """The whole experiment file."""

    experiment: ExperimentTable
    plant: PlantTable = Field(default_factory=PlantTable)
    friction: FrictionTable = Field(default_factory=FrictionTable)
    sensors: SensorsTable = Field(default_factory=SensorsTable)
    estimator: EstimatorTable = Field(default_factory=EstimatorTable)
    reference: WaveformParams = Field(default_factory=WaveformParams)
    controller: PluginTable
    metrics: MetricsTable = Field(default_factory=MetricsTable)
    output: OutputTable = Field(default_factory=OutputTable)
    sweep: SweepTable = Field(default_factory=SweepTable)
    replay: ReplayTable | None = None
    tune: dict[str, Any] | None = Field(None, description=(
        "what `ehcli tune` optimizes (validated by ehcli.tune.spec); `ehcli run` ignores it"))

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
    #: Key of the case's random streams (default: its index). Cases that share it
    #: see the same sensor noise: ``ehcli tune`` gives every candidate the same
    #: replicates (common random numbers), so candidates differ by their gains only.
    stream: int | None = None

    @property
    def stream_key(self) -> int:
        """The key its random streams are drawn from."""
        return self.index if self.stream is None else self.stream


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
    """The preset's parameters with the table's overrides, by docs/model.md name."""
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


def apply_overrides(raw: dict[str, Any], overrides, where: str) -> dict[str, Any]:
    """Apply ``--set dotted.key=value`` strings to ``raw`` in place.

    Returns the overridden keys and values, less the sweep's own keys (which
    shape the cases instead of being recorded as a case's value).
    """
    values: dict[str, Any] = {}
    for text in overrides:
        key, value = parse_override(text)
        _set_dotted(raw, key, value, f"{where}: --set")
        if not key.startswith("sweep."):
            values[key] = value
    return values


def validate_base(raw: dict[str, Any], path: Path):
    """Validate an experiment as parsed; read its recording for a replay.

    Returns
    -------
    config : ExperimentFile
        The whole file, validated.
    base : dict
        ``raw`` without ``[sweep]`` and ``[tune]``: what every case starts from.
    recording : Recording or None
    duration : float
        Of every case [s].
    """
    where = str(path)
    base = copy.deepcopy(raw)
    base.pop("sweep", None)
    base.pop("tune", None)
    config = _validate(raw, where)
    _validate(base, where)
    recording = None
    if config.experiment.source == "replay":
        recording = read_recording(config.replay, path.resolve().parent,
                                   config.experiment.sample_rate, config.experiment.duration)
    duration = recording.duration if recording is not None else config.experiment.duration
    return config, base, recording, duration


def build_case(base: dict[str, Any], index: int, assignment: dict[str, Any], label: str,
               duration: float, values: dict[str, Any] | None = None,
               stream: int | None = None) -> Case:
    """One validated case: ``base`` (an experiment without its sweep) with ``assignment`` set.

    Parameters
    ----------
    base : dict
        The experiment file as parsed, without ``[sweep]`` and ``[tune]``.
    index : int
        The case's id in its run.
    assignment : dict
        Dotted key -> value, set on a copy of ``base`` before validation.
    label : str
        Names the case in error messages (the file, and the assignment).
    duration : float
        The run's duration [s] (a replay's is its recording's).
    values : dict, optional
        What the case records as its varied keys (default: ``assignment``).
    stream : int, optional
        Key of its random streams (default: ``index``).

    Raises
    ------
    UserError
        When the case does not validate.
    """
    case_raw = copy.deepcopy(base)
    for key, value in assignment.items():
        _set_dotted(case_raw, key, value, f"{label}: [sweep] grid")
    case_config = _validate(case_raw, label)
    if case_config.metrics.start >= duration:
        raise UserError(f"{label}: [metrics] start: must be below the duration, {duration:g} s "
                        f"(got {case_config.metrics.start!r})")
    controller_cls, controller_params = _plugin_params("controller", case_config.controller,
                                                       label)
    friction_cls, friction_params = _plugin_params("friction", case_config.friction, label)
    if (getattr(controller_params, "velocity", None) == "kalman"
            and case_config.estimator.model == "none"):
        raise UserError(f"{label}: [controller] velocity: 'kalman' takes the estimator's "
                        "velocity, but [estimator] model is \"none\"; set it to "
                        "\"constant-acceleration\"")
    return Case(index, dict(assignment) if values is None else values, case_config,
                controller_cls, controller_params, friction_cls, friction_params, stream)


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
    raw = read_toml(path)
    override_values = apply_overrides(raw, overrides, str(path))
    config, base, recording, duration = validate_base(raw, path)
    where = str(path)
    sweep = config.sweep
    keys = list(sweep.grid) + list(sweep.zip) + (
        list(sweep.random.distributions()) if sweep.random else [])
    repeat = sweep.repeat
    experiment = Experiment(path, raw, config, recording=recording,
                            varied_keys=list(override_values) + [k for k in keys
                                                                 if k not in override_values]
                            + (["sweep.replicate"] if repeat > 1 else []))
    for index, (assignment, replicate) in enumerate(sweep.points()):
        label = where if not assignment else (
            f"{where}: case {index} (" + ", ".join(f"{k}={v!r}" for k, v in assignment.items())
            + ")")
        replicate_column = {"sweep.replicate": replicate} if repeat > 1 else {}
        experiment.cases.append(build_case(base, index, assignment, label, duration,
                                           {**override_values, **assignment,
                                            **replicate_column}))
    return experiment
