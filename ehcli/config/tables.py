"""The tables of an experiment file, as pydantic models (one per ``[table]``)."""

from __future__ import annotations

from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from ehcli.config.recording import ReplayTable
from ehcli.config.sweeps import SweepTable
from ehcli.plugin.waveforms import WaveformParams

__all__ = [
    "AUTO_TIMESERIES_CASES",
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

Positive = Annotated[float, Field(gt=0.0)]
NonNegative = Annotated[float, Field(ge=0.0)]


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid")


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
    sample_rate: float = Field(default=1000.0, gt=0.0, le=1.0e6, description="controller rate, Hz")
    substeps: int = Field(default=10, ge=1, le=10_000, description="plant RK4 steps per period")
    seed: int = Field(default=0, ge=0, description="seed of every case's random streams")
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
    x0: str | list[float] = Field(
        default="equilibrium",
        description=(
            "initial state: 'equilibrium' (at rest with the reference at t = 0), 'zero', "
            "or [x, v, p_load, x_spool] in m, m/s, Pa, m"
        ),
    )

    @field_validator("x0", mode="before")
    @classmethod
    def _check_x0(cls, value: Any) -> str | list[float]:
        if value in ("equilibrium", "zero"):
            return value
        if (
            isinstance(value, list)
            and len(value) == 4
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        ):
            return [float(v) for v in value]
        raise ValueError(
            "must be 'equilibrium', 'zero' or a list of 4 numbers [x, v, p_load, x_spool]"
        )


class PluginTable(BaseModel):
    """``[controller]`` or ``[friction]``: ``model`` plus the plugin's own keys."""

    model_config = ConfigDict(extra="allow")
    model: str


class FrictionTable(PluginTable):
    model: str = "none"


class PluginsTable(_Table):
    """``[plugins]``: which distribution to take a name from when several offer it."""

    prefer: list[str] = Field(
        default_factory=list,
        description=(
            "distributions, first wins, for a model name that several installed distributions "
            'offer (or write the model as "dist:name")'
        ),
    )


class SensorsTable(_Table):
    """``[sensors]``: Gaussian noise (standard deviations) and quantization steps."""

    position_noise: NonNegative = 0.0  # m
    pressure_noise: NonNegative = 0.0  # Pa
    spool_noise: NonNegative = 0.0  # m
    position_quantum: NonNegative = 0.0  # m, 0 = none
    pressure_quantum: NonNegative = 0.0  # Pa
    spool_quantum: NonNegative = 0.0  # m


class MetricsTable(_Table):
    """``[metrics]``: the window the metrics are taken over."""

    start: NonNegative = 0.0  # s
    settle: NonNegative = Field(
        default=0.0,
        description=(
            "s after each jump of a square or step reference left out of settled_rms_error"
        ),
    )


class OutputTable(_Table):
    """``[output]``: what the store keeps.

    ``timeseries``: ``"auto"`` (every case's when the experiment has at most
    100 cases, none beyond), ``"all"``, ``"none"``, ``"first N"``, or a list
    of case ids; ``every``: keep every k-th sample of a stored time series.
    """

    timeseries: str | list[int] = "auto"
    every: int = Field(default=1, ge=1, description="decimation of the stored time series")

    @field_validator("timeseries")
    @classmethod
    def _check_timeseries(cls, value: str | list[int]) -> str | list[int]:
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


class EstimatorTable(BaseModel):
    """``[estimator]``: how x, x', x'' and the force are estimated from the position."""

    model_config = ConfigDict(extra="forbid")

    model: Literal["constant-acceleration", "constant-jerk", "butterworth", "none"] = (
        "constant-acceleration"
    )
    bandwidth: float = Field(default=8.0, gt=0.0, description="Hz, sets the process noise")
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
        description=("m, standard deviation; default [sensors] position_noise"),
    )
    cutoff: float = Field(default=70.0, gt=0.0, description="Hz, for model = butterworth")
    smooth: bool = Field(default=False, description="also compute force_hat_smooth offline")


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

    @model_validator(mode="after")
    def _check_source(self) -> Self:
        source = self.experiment.source
        if source == "simulation" and self.experiment.duration is None:
            raise ValueError("[experiment] duration: missing required key (a simulation needs one)")
        if source == "replay" and self.replay is None:
            raise ValueError('[experiment] source = "replay" needs a [replay] table')
        if source == "simulation" and self.replay is not None:
            raise ValueError(
                '[replay] is given but [experiment] source is "simulation"; set source = "replay"'
            )
        return self
