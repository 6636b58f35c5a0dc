"""The ``[tune]`` table: what ``ehcli tune`` optimizes, and how.

    [tune]
    objective = "rms_error"      # any metric of cases.parquet
    direction = "minimize"       # or "maximize"
    aggregate = "mean"           # over scenarios: "mean" or "worst"
    replicates = 4               # noise seeds per candidate and scenario
    budget = 240                 # evaluations (candidates) in all
    population = 12              # candidates per generation (default: CMA-ES's 4 + 3 ln n)
    seed = 1                     # of the optimizer
    sigma0 = 0.25                # initial step, as a fraction of each key's range
    digits = 4                   # significant digits of every value tried
    penalty = 1e6                # objective of a diverged or failed candidate
    experiment = "../fig10.toml" # optional: tune that file (this one then holds [tune] only)

    [tune.keys]                  # dotted keys of float settings, with their bounds
    "controller.k3" = { low = 100.0, high = 2000.0, scale = "log" }
    "controller.gamma_a" = { low = 1e5, high = 1e8, scale = "log", start = 1e6 }

    [[tune.scenarios]]           # override sets, each run for every candidate
    name = "karnopp"
    [[tune.scenarios]]
    name = "no-friction"
    "friction.model" = "none"

Values are searched in a unit box per key (``log10`` of the value for
``scale = "log"``), which makes one ``sigma0`` fit keys of any magnitude.
"""

from __future__ import annotations

import math
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

__all__ = ["KeyRange", "TuneTable", "describe_error"]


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


class TuneTable(_Strict):
    """The ``[tune]`` table, validated."""

    keys: dict[str, KeyRange] = Field(min_length=1)
    objective: str = "rms_error"
    direction: Literal["minimize", "maximize"] = "minimize"
    aggregate: Literal["mean", "worst"] = "mean"
    replicates: int = Field(4, ge=1, le=1000)
    budget: int = Field(200, ge=2, le=1_000_000)
    population: int | None = Field(None, ge=2, le=10_000)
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
    experiment: str | None = None
    name: str | None = Field(None, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$", max_length=120)

    @field_validator("keys")
    @classmethod
    def _dotted(cls, keys):
        for key in keys:
            table = key.split(".")[0]
            if "." not in key:
                raise ValueError(f'key {key!r} must be dotted, like "controller.K3"')
            if table in ("experiment", "sweep", "output", "replay", "tune", "metrics"):
                raise ValueError(f"key {key!r}: [{table}] cannot be tuned")
        return keys

    @field_validator("scenarios")
    @classmethod
    def _scenarios(cls, scenarios):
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

    @property
    def scenario_names(self) -> list[str]:
        """Each scenario's name (``s<i>`` when it gives none)."""
        return [s.get("name", f"s{i}") for i, s in enumerate(self.scenarios)]

    def scenario_overrides(self, i: int) -> dict[str, Any]:
        """Scenario ``i``'s dotted keys and values."""
        return {k: v for k, v in self.scenarios[i].items() if k != "name"}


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
        return f"{where}: unknown key; allowed: {', '.join(TuneTable.model_fields)}"
    if first["type"] == "missing":
        return f"{where}: missing required key"
    message = first["msg"].removeprefix("Value error, ")
    return f"{where}: {message} (got {first['input']!r})"
