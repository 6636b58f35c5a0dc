"""The ``[tune]`` table: what ``ehcli tune`` optimizes, over which conditions, and how.

    [tune]
    objective = "rms_error"      # any metric of cases.parquet
    direction = "minimize"       # or "maximize"
    aggregate = "mean"           # over scenarios x replicates: "mean", "worst" or "cvar"
    alpha = 0.25                 # cvar: the mean of the worst 25 % of them
    nominal_weight = 0.0         # w: w x the file as it is + (1 - w) x the aggregate
    replicates = 4               # noise seeds per candidate and scenario
    budget = 240                 # at most this many evaluations (candidates)
    population = 12              # candidates per generation (default: CMA-ES's 4 + 3 ln n)
    tolerance = 5e-3             # converged: no relative improvement beyond this ...
    patience = 10                # ... over this many generations
    seed = 1                     # of the optimizer
    sigma0 = 0.25                # initial step, as a fraction of each key's range
    digits = 4                   # significant digits of every value tried
    penalty = 1e6                # objective of a diverged, unstable or failed candidate
    experiment = "../fig10.toml" # optional: tune that file (this one then holds [tune] only)

    [tune.keys]                  # dotted keys of float settings, with their bounds
    "controller.k3" = { low = 100.0, high = 2000.0, scale = "log" }
    "controller.gamma_a" = { low = 1e5, high = 1e8, scale = "log", start = 1e6 }

    [[tune.scenarios]]           # override sets, each run for every candidate
    name = "karnopp"
    [[tune.scenarios]]
    name = "no-friction"
    "friction.model" = "none"

    [tune.conditions]            # more scenarios, compactly: grid x zip x random, as [sweep]
    grid = { "reference.frequency" = [0.5, 1.0, 2.0] }
    random = { n = 8, seed = 3, "plant.c_neg" = { dist = "uniform", mean = 6.5e9, spread = 1.5e9 } }

    [tune.validation]            # held out: never seen by the search, run after it on the
    replicates = 4               # best and on the file's values, with noise seeds of their own
    [tune.validation.random]
    n = 12
    seed = 9
    "reference.frequency" = { dist = "uniform", mean = 1.25, spread = 0.75 }

The scenarios of the search are ``scenarios`` (default: the file as it is)
crossed with the points of ``conditions``; those of the validation are its
own ``scenarios`` crossed with its points. Values are searched in a unit box
per key (``log10`` of the value for ``scale = "log"``), which makes one
``sigma0`` fit keys of any magnitude.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from ehcli.config.sweeps import RandomTable, SweepTable

__all__ = ["Conditions", "KeyRange", "TuneTable", "Validation", "describe_error"]

#: The name of the file-as-it-is scenario that ``nominal_weight`` adds.
NOMINAL = "nominal"
#: At most this many scenarios in the search or the validation.
MAX_SCENARIOS = 10_000
#: Tables whose keys neither a tuning nor a scenario may set.
_FIXED_TABLES = ("experiment", "sweep", "output", "replay", "tune", "metrics")


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class KeyRange(_Strict):
    """Bounds of one tuned key: ``low < high``, searched linearly or in log10."""

    low: float
    high: float
    scale: Literal["linear", "log"] = "linear"
    start: float | None = Field(
        None, description="initial mean (default: the file's value, else the middle of the range)"
    )

    @field_validator("low", "high", "start", mode="before")
    @classmethod
    def _number(cls, value):
        if isinstance(value, bool) or not isinstance(value, int | float | None):
            raise ValueError("must be a number")
        if value is not None and not math.isfinite(value):
            raise ValueError("must be finite")
        return None if value is None else float(value)

    @model_validator(mode="after")
    def _ordered(self):
        if not self.low < self.high:
            raise ValueError(
                f"low must be below high (got low = {self.low!r}, high = {self.high!r})"
            )
        if self.scale == "log" and self.low <= 0.0:
            raise ValueError(f'scale = "log" needs low > 0 (got {self.low!r})')
        if self.start is not None and not self.low <= self.start <= self.high:
            raise ValueError(f"start = {self.start!r} is outside [{self.low!r}, {self.high!r}]")
        return self

    def to_unit(self, value: float) -> float:
        """The value's coordinate in [0, 1]."""
        if self.scale == "log":
            return (math.log10(value) - math.log10(self.low)) / (
                math.log10(self.high) - math.log10(self.low)
            )
        return (value - self.low) / (self.high - self.low)

    def from_unit(self, z: float, digits: int) -> float:
        """The value at coordinate ``z`` (clipped to [0, 1]), to ``digits`` significant digits."""
        z = min(max(float(z), 0.0), 1.0)
        if self.scale == "log":
            value = 10.0 ** (
                math.log10(self.low) + z * (math.log10(self.high) - math.log10(self.low))
            )
        else:
            value = self.low + z * (self.high - self.low)
        value = float(f"{value:.{digits}g}")
        return min(max(value, self.low), self.high)


def _one_plain_scenario() -> list[dict[str, Any]]:
    """The default ``scenarios``: one, the experiment as it is."""
    return [{}]


def _check_scenarios(scenarios: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Named, dotted override sets with distinct names (ValueError else)."""
    if not scenarios:
        raise ValueError("give at least one scenario (an empty table is the file as it is)")
    names = []
    for i, scenario in enumerate(scenarios):
        name = scenario.get("name", f"s{i}")
        if not isinstance(name, str) or not name or "." in name:
            raise ValueError(f"scenarios[{i}] name: must be a non-empty string without dots")
        names.append(name)
        for key in scenario:
            if key != "name" and "." not in key:
                raise ValueError(
                    f"scenarios[{i}] key {key!r}: must be dotted, like "
                    '"friction.model" (or be the scenario\'s name)'
                )
    if len(set(names)) != len(names):
        raise ValueError(f"scenario names must differ (got {names})")
    return scenarios


class Conditions(_Strict):
    """``[tune.conditions]``: scenarios as the points of a grid x zip x random sample.

    The same tables as ``[sweep]`` (its ``grid``, ``zip`` and ``random``),
    expanded the same way; each point is one scenario.
    """

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    grid: dict[str, list[Any]] = Field(default_factory=lambda: {})
    zip: dict[str, list[Any]] = Field(default_factory=lambda: {})
    random: RandomTable | None = None

    _points: list[dict[str, Any]] = PrivateAttr(default_factory=list)

    @model_validator(mode="after")
    def _expand(self) -> Conditions:
        if not (self.grid or self.zip or self.random):
            raise ValueError("give a grid, zip or random table of dotted keys")
        for key in [*self.grid, *self.zip, *(self.random.distributions() if self.random else ())]:
            if key.split(".")[0] in _FIXED_TABLES:
                raise ValueError(
                    f"key {key!r}: [{key.split('.')[0]}] cannot vary between scenarios"
                )
        try:
            sweep = SweepTable(grid=self.grid, zip=self.zip, random=self.random)
        except ValidationError as exc:
            message = exc.errors()[0]["msg"].removeprefix("Value error, ")
            raise ValueError(message.replace("[sweep]", "the conditions")) from None
        if sweep.count() > MAX_SCENARIOS:
            raise ValueError(
                f"{sweep.describe_count()} = {sweep.count()} scenarios; at most {MAX_SCENARIOS}"
            )
        self._points = [assignment for assignment, _ in sweep.points()]
        return self

    @property
    def points(self) -> list[dict[str, Any]]:
        """Each point's dotted keys and values, in ``[sweep]``'s case order."""
        return self._points


class Validation(_Strict):
    """``[tune.validation]``: held-out scenarios, run after the search on the best and on
    the file's values (never seen by the search).

    Its ``scenarios`` (default: the file as it is) crossed with the points of
    ``grid``, ``zip`` and ``random`` (as :class:`Conditions`); ``replicates``
    noise seeds each (default: the search's), none of them a seed the
    search drew.
    """

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    scenarios: list[dict[str, Any]] = Field(default_factory=_one_plain_scenario)
    grid: dict[str, list[Any]] = Field(default_factory=lambda: {})
    zip: dict[str, list[Any]] = Field(default_factory=lambda: {})
    random: RandomTable | None = None
    replicates: int | None = Field(None, ge=1, le=1000)

    @field_validator("scenarios")
    @classmethod
    def _scenarios(cls, scenarios: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return _check_scenarios(scenarios)

    def conditions(self) -> Conditions | None:
        """The grid, zip and random tables as conditions (None when there are none)."""
        if not (self.grid or self.zip or self.random):
            return None
        return Conditions(grid=self.grid, zip=self.zip, random=self.random)


def crossed(
    scenarios: list[dict[str, Any]], conditions: Conditions | None, prefix: str
) -> list[tuple[str, dict[str, Any]]]:
    """(name, overrides) of every scenario crossed with every point of ``conditions``.

    A scenario's name is its own (``s<i>`` when it gives none); a point's is
    ``<prefix><j>``, after its scenario's (``karnopp-c3``) unless the
    scenarios are the one default.
    """
    named = [
        (scenario.get("name", f"s{i}"), {k: v for k, v in scenario.items() if k != "name"})
        for i, scenario in enumerate(scenarios)
    ]
    if conditions is None:
        return named
    plain = len(scenarios) == 1 and scenarios[0] == {}
    out = []
    for name, overrides in named:
        for j, point in enumerate(conditions.points):
            label = f"{prefix}{j}" if plain else f"{name}-{prefix}{j}"
            out.append((label, {**overrides, **point}))
    if len(out) > MAX_SCENARIOS:
        raise ValueError(f"{len(out)} scenarios; at most {MAX_SCENARIOS}")
    return out


class TuneTable(_Strict):
    """The ``[tune]`` table, validated."""

    keys: dict[str, KeyRange] = Field(min_length=1)
    objective: str = "rms_error"
    direction: Literal["minimize", "maximize"] = "minimize"
    aggregate: Literal["mean", "worst", "cvar"] = Field(
        "mean",
        description="over every scenario x replicate value: their mean, the worst, or the "
        "mean of the worst alpha share (CVaR)",
    )
    alpha: float = Field(
        0.25, gt=0.0, le=1.0, description="cvar: the share of the worst values averaged"
    )
    nominal_weight: float = Field(
        0.0,
        ge=0.0,
        le=1.0,
        description="weight w of the file as it is (an extra scenario, 'nominal'): the "
        "objective is w x its value + (1 - w) x the aggregate over the other scenarios",
    )
    replicates: int = Field(4, ge=1, le=1000)
    budget: int = Field(200, ge=1, le=1_000_000, description="at most this many evaluations")
    population: int | None = Field(None, ge=2, le=10_000)
    tolerance: float = Field(
        5e-3,
        ge=0.0,
        lt=1.0,
        description="converged: the best improved by no more than this share over "
        "`patience` generations (0: never)",
    )
    patience: int = Field(10, ge=1, le=100_000)
    seed: int = Field(0, ge=0, le=2**32 - 1)
    sigma0: float = Field(
        0.25,
        gt=0.0,
        le=0.3,
        description=(
            "initial step, a fraction of each key's range (at most 0.3: a third of the box)"
        ),
    )
    digits: int = Field(4, ge=1, le=17)
    penalty: float = Field(
        1.0e6,
        description="objective of a candidate that diverged or failed "
        '(for direction = "maximize": its negative)',
    )
    scenarios: list[dict[str, Any]] = Field(default_factory=_one_plain_scenario)
    conditions: Conditions | None = None
    validation: Validation | None = None
    experiment: str | None = None
    name: str | None = Field(None, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$", max_length=120)

    @field_validator("keys")
    @classmethod
    def _dotted(cls, keys):
        for key in keys:
            table = key.split(".")[0]
            if "." not in key:
                raise ValueError(f'key {key!r} must be dotted, like "controller.K3"')
            if table in _FIXED_TABLES:
                raise ValueError(f"key {key!r}: [{table}] cannot be tuned")
        return keys

    @field_validator("scenarios")
    @classmethod
    def _scenarios(cls, scenarios: list[dict[str, Any]]) -> list[dict[str, Any]]:
        return _check_scenarios(scenarios)

    _search: list[tuple[str, dict[str, Any]]] = PrivateAttr(default_factory=list)
    _held_out: list[tuple[str, dict[str, Any]]] = PrivateAttr(default_factory=list)

    @model_validator(mode="after")
    def _expand(self) -> TuneTable:
        self._search = crossed(self.scenarios, self.conditions, "c")
        if self.nominal_weight > 0.0:
            if self._search == [("s0", {})]:
                raise ValueError(
                    "nominal_weight: the file as it is is already the only scenario; give "
                    "[tune.conditions] or scenarios to weigh it against"
                )
            if NOMINAL in self.scenario_names:
                raise ValueError(f"nominal_weight: a scenario is already named {NOMINAL!r}")
            self._search = [(NOMINAL, {}), *self._search]
        if self.validation is not None:
            self._held_out = crossed(self.validation.scenarios, self.validation.conditions(), "v")
        return self

    @property
    def scenario_names(self) -> list[str]:
        """Each scenario's name (``s<i>`` when it gives none; ``c<j>`` for a condition;
        ``nominal`` first with ``nominal_weight``)."""
        return [name for name, _ in self._search]

    def scenario_overrides(self, i: int) -> dict[str, Any]:
        """Scenario ``i``'s dotted keys and values."""
        return self._search[i][1]

    @property
    def held_out(self) -> list[tuple[str, dict[str, Any]]]:
        """(name, overrides) of each validation scenario (empty: no validation)."""
        return self._held_out

    @property
    def validation_replicates(self) -> int:
        """Noise seeds per validation scenario."""
        chosen = self.validation.replicates if self.validation is not None else None
        return self.replicates if chosen is None else chosen

    def study(self) -> dict[str, Any]:
        """What the trials depend on: the table less when to stop and the validation.

        A resume must match it; so ``--resume`` with another budget, tolerance,
        patience or validation set continues the same study.
        """
        return self.model_dump(exclude={"budget", "tolerance", "patience", "validation"})


def describe_error(error: ValidationError) -> str:
    """One line for the first problem of a ``[tune]`` table: ``[tune] key: what``."""
    first = sorted(error.errors(), key=lambda e: e["type"] not in ("extra_forbidden", "missing"))[0]
    loc = ".".join(
        f'"{p}"' if "." in str(p) else str(p)
        for p in first["loc"]
        if not (isinstance(p, str) and "[" in p)
    )
    where = f"[tune] {loc}" if loc else "[tune]"
    if first["type"] == "extra_forbidden":
        # the fields of the table the key is in: [tune], or [tune.validation] / .conditions
        tables: dict[str, type[BaseModel]] = {"validation": Validation, "conditions": Conditions}
        table = tables.get(str(first["loc"][0]) if len(first["loc"]) > 1 else "", TuneTable)
        return f"{where}: unknown key; allowed: {', '.join(table.model_fields)}"
    if first["type"] == "missing":
        return f"{where}: missing required key"
    message = first["msg"].removeprefix("Value error, ")
    return f"{where}: {message} (got {first['input']!r})"
