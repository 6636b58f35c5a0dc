"""The tables of an experiment file, as pydantic models (one per ``[table]``)."""

from __future__ import annotations

import re
from typing import Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, create_model, field_validator, model_validator

from ehcli.config.identify import IdentifyTable
from ehcli.config.limits import MAX_SAMPLES
from ehcli.config.recording import ReplayTable
from ehcli.config.sweeps import SweepTable
from ehcli.plugin.plant_params import PLANT_PARAMETERS
from ehcli.plugin.waveforms import WaveformParams

__all__ = [
    "AUTO_TIMESERIES_CASES",
    "ESTIMATOR_PLANT_KEYS",
    "EstimatorPlantTable",
    "EstimatorTable",
    "ExperimentFile",
    "ExperimentTable",
    "FrictionTable",
    "MetricsTable",
    "OutputTable",
    "PlantTable",
    "PluginTable",
    "PluginsTable",
    "SensorsTable",
]

#: Strict values: a TOML boolean, string, integer or float as written (an
#: integer is taken for a float), never NaN or infinity.
STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


def _bounded(low: float, high: float, unit: str, *, open_low: bool) -> Any:
    """A plant parameter in ``(low, high]`` (or ``[low, high]``), said in its description."""
    text = f"{unit}, {'>' if open_low else '>='} {low:g} and <= {high:g}"
    if open_low:
        return Field(default=None, gt=low, le=high, description=text)
    return Field(default=None, ge=low, le=high, description=text)


class _Table(BaseModel):
    model_config = STRICT


class ExperimentTable(_Table):
    """``[experiment]``: what is run and how finely."""

    name: str = Field(
        pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$",
        max_length=120,
        description="run name; the store is results/<name>",
    )
    duration: float | None = Field(
        default=None,
        gt=0.0,
        le=1.0e5,
        description=(
            "s; required for a simulation, optional for a replay (default: the whole recording)"
        ),
    )
    sample_rate: float = Field(
        default=1000.0, ge=1.0, le=1.0e6, description="Hz, the controller's rate (1 to 1e6)"
    )
    substeps: int = Field(default=10, ge=1, le=10_000, description="plant RK4 steps per period")
    seed: int = Field(
        default=0, ge=0, le=2**63 - 1, description="seed of every case's random streams"
    )
    source: Literal["simulation", "replay", "driven"] = Field(
        default="simulation",
        description=(
            "simulation (closed loop), replay (the controller on a recording, open loop) or "
            "driven (the plant driven by a recording's command, ehcli.engine.driven)"
        ),
    )
    case_timeout: float | None = Field(
        default=None,
        gt=0.0,
        le=1.0e6,
        description=(
            "s; the wall time a batch's simulation may take (a case's, run alone): past it the "
            "batch's cases are rerun in parts and a case that still runs over fails as "
            "timed out (default: no limit; local executors only)"
        ),
    )


#: |x0| bounds: m, m/s, Pa, m.
_X0_BOUNDS = (10.0, 1e3, 1e10, 1.0)


class PlantTable(_Table):
    """``[plant]``: a preset and any parameter overridden by its docs/model.md name."""

    preset: Literal["alleyne2000"] = "alleyne2000"
    # bounds: physically possible values, wide enough for any rig (the preset is
    # alleyne2000's); beyond them the plant's arithmetic overflows or stalls
    m: float | None = _bounded(0.0, 1e6, "kg", open_low=True)
    k: float | None = _bounded(0.0, 1e12, "N/m", open_low=False)
    b: float | None = _bounded(0.0, 1e9, "N s/m", open_low=False)
    A: float | None = _bounded(0.0, 10.0, "m^2", open_low=True)
    Ps: float | None = _bounded(0.0, 1e10, "Pa", open_low=True)
    a: float | None = _bounded(0.0, 1e16, "Pa/m", open_low=False)
    lam: float | None = _bounded(0.0, 1e6, "1/s", open_low=False)
    c_pos: float | None = _bounded(0.0, 1e16, "Pa^0.5/(m s)", open_low=True)
    c_neg: float | None = _bounded(0.0, 1e16, "Pa^0.5/(m s)", open_low=True)
    tau: float | None = _bounded(0.0, 100.0, "s", open_low=True)
    K: float | None = _bounded(0.0, 1.0, "m/V", open_low=True)
    u_max: float | None = _bounded(0.0, 1e6, "V", open_low=True)
    x4_max: float | None = _bounded(0.0, 1.0, "m", open_low=True)
    eps: float | None = _bounded(0.0, 1e10, "Pa", open_low=True)
    beta_scale: float = Field(
        default=1.0,
        gt=0.0,
        le=10.0,
        description="factor on the effective bulk modulus: a, lam, c_pos and c_neg scale "
        "with it (docs/model.md section 1), -",
    )
    x0: str | list[float] = Field(
        default="equilibrium",
        description=(
            "initial state: 'equilibrium' (at rest with the reference at t = 0), 'zero', "
            "'recording' (a driven run: at rest at the first recorded position and load "
            "pressure), or [x, v, p_load, x_spool] in m, m/s, Pa, m"
        ),
    )

    @field_validator("x0", mode="before")
    @classmethod
    def _check_x0(cls, value: Any) -> str | list[float]:
        if value in ("equilibrium", "zero", "recording"):
            return value
        if (
            isinstance(value, list)
            and len(value) == 4
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        ):
            if all(abs(v) <= b for v, b in zip(value, _X0_BOUNDS, strict=True)):
                return [float(v) for v in value]
            raise ValueError(
                "[x, v, p_load, x_spool] must be within +-"
                + ", +-".join(f"{b:g}" for b in _X0_BOUNDS)
                + " (m, m/s, Pa, m)"
            )
        raise ValueError(
            "must be 'equilibrium', 'zero', 'recording' (a driven run) or a list of 4 "
            "numbers [x, v, p_load, x_spool]"
        )


class PluginTable(BaseModel):
    """``[controller]`` or ``[friction]``: ``model`` plus the plugin's own keys."""

    model_config = ConfigDict(extra="allow", strict=True)
    model: str = Field(max_length=200)


class FrictionTable(PluginTable):
    model: str = Field(default="none", max_length=200)


class PluginsTable(_Table):
    """``[plugins]``: which distribution to take a name from when several offer it."""

    prefer: list[str] = Field(
        default_factory=lambda: [],  # not `list`: see sweeps.SweepTable
        description=(
            "distributions, first wins, for a model name that several installed distributions "
            'offer (or write the model as "dist:name")'
        ),
    )


class SensorsTable(_Table):
    """``[sensors]``: Gaussian noise (standard deviations) and quantization steps."""

    # a noise or step beyond a metre or a gigapascal is a unit slip, and squares overflow
    position_noise: float = Field(default=0.0, ge=0.0, le=1.0, description="m, <= 1")
    pressure_noise: float = Field(default=0.0, ge=0.0, le=1e9, description="Pa, <= 1e9")
    spool_noise: float = Field(default=0.0, ge=0.0, le=1.0, description="m, <= 1")
    position_quantum: float = Field(default=0.0, ge=0.0, le=1.0, description="m, 0 = none")
    pressure_quantum: float = Field(default=0.0, ge=0.0, le=1e9, description="Pa, 0 = none")
    spool_quantum: float = Field(default=0.0, ge=0.0, le=1.0, description="m, 0 = none")


class MetricsTable(_Table):
    """``[metrics]``: the window the metrics are taken over."""

    start: float = Field(default=0.0, ge=0.0, le=1e5, description="s, below the duration")
    settle: float = Field(
        default=0.0,
        ge=0.0,
        le=1e5,
        description=(
            "s, left out of settled_rms_error after each jump of a square or step reference"
        ),
    )


class OutputTable(_Table):
    """``[output]``: what the store keeps.

    ``timeseries``: ``"auto"`` (every case's when the experiment has at most
    100 cases, none beyond), ``"all"``, ``"none"``, ``"first N"``, or a list
    of case ids; ``every``: keep every k-th sample of a stored time series.
    """

    timeseries: str | list[int] = "auto"
    every: int = Field(
        default=1, ge=1, le=1_000_000, description="decimation of the stored time series"
    )

    @field_validator("timeseries")
    @classmethod
    def _check_timeseries(cls, value: str | list[int]) -> str | list[int]:
        if isinstance(value, list):
            if any(not isinstance(v, int) or v < 0 for v in value):
                raise ValueError("a list of case ids must hold non-negative integers")
            return value
        if value in ("auto", "all", "none"):
            return value
        if _first_count(value) is not None:
            return value
        raise ValueError(
            'must be "auto", "all", "none", "first N" (N in the digits 0-9) or a list of case ids'
        )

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
        count = _first_count(choice)
        assert count is not None  # the validator's check
        return case < count


#: ``"first N"``: ASCII digits only (``str.isdigit`` takes "³", which ``int`` refuses, and
#: "٣", which it reads as 3).
_FIRST = re.compile(r"\s*first\s+([0-9]+)\s*", re.ASCII)


def _first_count(choice: str) -> int | None:
    """N of ``[output] timeseries = "first N"``; None when ``choice`` is not of that form."""
    found = _FIRST.fullmatch(choice)
    return None if found is None else int(found[1])


#: Up to this many cases, ``[output] timeseries = "auto"`` keeps every time series.
AUTO_TIMESERIES_CASES = 100


#: The plant parameters the ``hydraulic`` estimator's model may take apart from the
#: plant's (its force formula F = m x'' + k x + b x' keeps the plant's m, k, b, as
#: every estimate of ehcli does).
ESTIMATOR_PLANT_KEYS = tuple(key for key in PLANT_PARAMETERS if key not in ("m", "k", "b"))

#: ``[estimator.plant]``: the same fields (bounds, units) as :class:`PlantTable`'s.
EstimatorPlantTable = create_model(  # type: ignore[call-overload]
    "EstimatorPlantTable",
    __base__=_Table,
    __doc__=(
        "``[estimator.plant]``: the hydraulic model's parameters where they differ from "
        "the plant's (a model error on purpose)"
    ),
    **{
        key: (PlantTable.model_fields[key].annotation, PlantTable.model_fields[key])
        for key in ESTIMATOR_PLANT_KEYS
    },
)


def _hydraulic_noise(default: float, unit: str, what: str) -> Any:
    """A process noise of the hydraulic estimator: positive, below 1e12 of its unit."""
    return Field(default=default, gt=0.0, le=1e12, description=f"{unit}, {what} (hydraulic)")


class EstimatorTable(BaseModel):
    """``[estimator]``: how x, x', x'' and the force are estimated (docs/model.md section 6)."""

    model_config = STRICT

    model: Literal["constant-acceleration", "constant-jerk", "butterworth", "hydraulic", "none"] = (
        "constant-acceleration"
    )
    bandwidth: float = Field(
        default=25.0,
        gt=0.0,
        le=1e5,
        description="Hz, where the filter's steady-state poles are (sets the process noise)",
    )
    process_noise: float | None = Field(
        default=None,
        gt=0.0,
        description=(
            "variance of the highest derivative's increment per step (filterpy's var); "
            "overrides bandwidth"
        ),
    )
    measurement_noise: float | None = Field(
        default=None,
        gt=0.0,
        le=1.0,
        description=("m, standard deviation; default [sensors] position_noise"),
    )
    cutoff: float = Field(default=70.0, gt=0.0, description="Hz, for model = butterworth")
    smooth: bool = Field(default=False, description="also compute force_hat_smooth offline")
    # model = "hydraulic": an extended Kalman filter on the plant's own equations; its
    # process noises, each the square root of a noise density
    flow_noise: float = _hydraulic_noise(1.0e5, "Pa/s^0.5", "white noise on the pressure equation")
    force_noise: float = _hydraulic_noise(10.0, "N/s^0.5", "random walk of the unmodelled force d")
    friction_noise: float = _hydraulic_noise(
        1.0, "N/s^0.5", "random walk of the Coulomb friction's magnitude"
    )
    viscous_noise: float = _hydraulic_noise(
        10.0, "N s/m/s^0.5", "random walk of the friction's viscous coefficient"
    )
    flow_gain_noise: float = _hydraulic_noise(
        1.0e-3, "1/s^0.5", "random walk of the flow gains' ratios to the model's"
    )
    friction_velocity: float = Field(
        default=1.0e-3,
        gt=0.0,
        le=10.0,
        description="m/s, width of the Coulomb friction's reversal, F_c tanh(v / width)",
    )
    plant: EstimatorPlantTable = Field(  # type: ignore[valid-type]
        default_factory=EstimatorPlantTable,
        description="the hydraulic model's parameters where they differ from [plant]'s",
    )


#: Largest |offset| and |amplitude| of the reference [N]: the preset's force is 3.4 kN.
MAX_REFERENCE = 1e9


def _check_samples(table: ExperimentTable) -> None:
    """A simulated case has at least one sample and at most MAX_SAMPLES."""
    if table.duration is None:
        return
    samples = table.duration * table.sample_rate
    if samples > MAX_SAMPLES:
        raise ValueError(
            f"[experiment] duration: {table.duration:g} s at {table.sample_rate:g} Hz is "
            f"{samples:.3g} samples a case; at most {MAX_SAMPLES:.0e} (shorten it or lower "
            "sample_rate)"
        )
    if samples < 1.0:
        raise ValueError(
            f"[experiment] duration: {table.duration:g} s is shorter than one sample "
            f"period at {table.sample_rate:g} Hz"
        )


def _check_reference(reference: WaveformParams, sample_rate: float) -> None:
    """The reference's keys bounded and its frequency below Nyquist.

    The checks live here because :class:`WaveformParams` belongs to the
    plugin layer (an open-loop controller's command has the same keys).
    """
    nyquist = sample_rate / 2.0
    if reference.kind in ("sine", "square") and reference.frequency >= nyquist:
        raise ValueError(
            f"[reference] frequency: must be below the Nyquist frequency, {nyquist:g} Hz "
            f"at sample_rate {sample_rate:g} Hz (got {reference.frequency!r})"
        )
    if reference.frequency > 1e6:
        raise ValueError(f"[reference] frequency: at most 1e6 Hz (got {reference.frequency!r})")
    for key in ("offset", "amplitude"):
        value = getattr(reference, key)
        if abs(value) > MAX_REFERENCE:
            raise ValueError(
                f"[reference] {key}: must be within +-{MAX_REFERENCE:.0e} N (got {value!r})"
            )
    if reference.start > 1e5:
        raise ValueError(
            f"[reference] start: at most 1e5 s, the longest duration (got {reference.start!r})"
        )


class ExperimentFile(_Table):
    """The whole experiment file."""

    experiment: ExperimentTable
    plant: PlantTable = Field(default_factory=PlantTable)
    friction: FrictionTable = Field(default_factory=FrictionTable)
    sensors: SensorsTable = Field(default_factory=SensorsTable)
    estimator: EstimatorTable = Field(default_factory=EstimatorTable)
    reference: WaveformParams = Field(default_factory=WaveformParams)
    controller: PluginTable
    plugins: PluginsTable = Field(default_factory=PluginsTable)
    metrics: MetricsTable = Field(default_factory=MetricsTable)
    output: OutputTable = Field(default_factory=OutputTable)
    sweep: SweepTable = Field(default_factory=SweepTable)
    replay: ReplayTable | None = None
    tune: dict[str, Any] | None = Field(
        default=None,
        description=(
            "what `ehcli tune` optimizes (validated by ehcli.tune.spec); `ehcli run` ignores it"
        ),
    )
    identify: IdentifyTable | None = Field(
        default=None,
        description="what `ehcli identify plant` fits (ehcli.config.identify); `ehcli run` "
        "ignores it",
    )

    @model_validator(mode="before")
    @classmethod
    def _driven_runs_no_controller(cls, data: Any) -> Any:
        """A driven run's command is the recording's: its [controller] may be left out.

        (Also for a source that is no source at all: its own error is the one to say.)
        """
        if isinstance(data, dict) and "controller" not in data:
            experiment = data.get("experiment")
            source = (
                experiment.get("source", "simulation") if isinstance(experiment, dict) else None
            )
            if source is not None and source not in ("simulation", "replay"):
                return {**data, "controller": {"model": "open-loop"}}
        return data

    @model_validator(mode="after")
    def _check_source(self) -> Self:
        source = self.experiment.source
        if source == "simulation" and self.experiment.duration is None:
            raise ValueError("[experiment] duration: missing required key (a simulation needs one)")
        _check_samples(self.experiment)
        _check_reference(self.reference, self.experiment.sample_rate)
        if source != "simulation" and self.replay is None:
            raise ValueError(f'[experiment] source = "{source}" needs a [replay] table')
        if source == "simulation" and self.replay is not None:
            raise ValueError(
                '[replay] is given but [experiment] source is "simulation"; set source = '
                '"replay" (or "driven")'
            )
        if source == "replay" and self.replay is not None and not self.replay.measures():
            raise ValueError("[replay]: map position or a pressure (p_load, or p1 and p2)")
        if source == "driven" and self.replay is not None and self.replay.u is None:
            raise ValueError(
                '[replay] u: missing; source = "driven" drives the plant with the recorded '
                'valve command: map it, e.g. u = { column = "valve_V" }'
            )
        if self.plant.x0 == "recording" and source != "driven":
            raise ValueError(
                '[plant] x0: "recording" starts a driven run at its first recorded '
                f'sample; with source = "{source}" use "equilibrium", "zero" or a list'
            )
        return self
