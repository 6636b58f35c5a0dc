"""The ``[identify]`` table: what ``ehcli identify plant`` fits to a rig's recordings.

    [identify]
    channels = ["x", "p_load"]     # compared: x, p_load, p1, p2, x_spool (default: x and p_load)
    weights = "noise"              # each channel's residual over its noise, or "range", or
                                   # { x = 1e-6, p_load = 2e4 } (SI, one per channel)
    start = 0.2                    # s: residuals from here on (past an initial transient)
    recordings = ["rig-2.parquet"] # more recordings, columns as [replay], fitted jointly
    held_out = ["rig-3.parquet"]   # recordings the fitted plant is checked on, never fitted
    method = "lsq"                 # least squares from the start; "cmaes+lsq": CMA-ES
                                   # generations as batches first (a poor start), or "cmaes"
    budget = 120                   # CMA-ES evaluations (whole generations)
    population = 8                 # candidates a generation (default 4 + 3 ln n)
    sigma0 = 0.2                   # CMA-ES's first step, a fraction of each key's range
    seed = 0                       # of CMA-ES
    iterations = 50                # least-squares evaluations at most
    bootstrap = 0                  # resamples over recording segments (0: none)
    segments = 10                  # segments a recording is cut into for the bootstrap
    level = 0.95                   # of the intervals
    name = "rig-plant"             # results/<name> (default: <experiment name>)

    [identify.keys]                # plant and friction keys, bounds as [tune.keys]
    "plant.c_pos" = { low = 2e9, high = 3e10, scale = "log" }
    "plant.tau" = { low = 1e-3, high = 1e-2, scale = "log", start = 3e-3 }

The bounds of each key are checked by ``ehcli identify plant`` with
``[tune.keys]``'s own rules (:class:`ehcli.tune.spec.KeyRange`); this module
checks the table's shape, which ``ehcli validate`` reports.
"""

from __future__ import annotations

from typing import Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

__all__ = ["CHANNELS", "IdentifyTable"]

#: Channels a fit may compare -> the recording's signal ([replay] key) they are read from.
CHANNELS: dict[str, str] = {
    "x": "position",
    "p_load": "p_load",
    "p1": "p1",
    "p2": "p2",
    "x_spool": "x_spool",
}

Channel = Literal["x", "p_load", "p1", "p2", "x_spool"]

#: Tables whose keys a fit may vary: the plant's and the friction model's.
FITTED_TABLES = ("plant", "friction")


def _path(value: str) -> str:
    if not value or "\0" in value or len(value) > 4096:
        raise ValueError("a recording's path: a non-empty string without NUL, at most 4096 long")
    return value


class IdentifyTable(BaseModel):
    """``[identify]``: keys to fit with their bounds, channels, recordings, search settings."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    keys: dict[str, dict[str, Any]] = Field(
        default_factory=lambda: {},
        description='plant and friction keys with bounds, as [tune.keys]: "plant.a" = '
        '{ low = 1e10, high = 2e10, scale = "log" }',
    )
    channels: list[Channel] | None = Field(
        default=None,
        min_length=1,
        description="recorded channels compared (default: x and p_load, those recorded)",
    )
    weights: Literal["noise", "range"] | dict[str, float] = Field(
        default="noise",
        description="each channel's residual divided by its noise (estimated), its range, "
        "or these values (SI)",
    )
    start: float = Field(0.0, ge=0.0, le=1e5, description="s: residuals from here on")
    recordings: list[str] = Field(
        default_factory=lambda: [],
        description="more recordings fitted jointly (the [replay] columns), relative to the file",
    )
    held_out: list[str] = Field(
        default_factory=lambda: [],
        description="recordings the fitted plant is checked on, never fitted",
    )
    method: Literal["lsq", "cmaes+lsq", "cmaes"] = Field(
        "lsq",
        description="lsq: least squares from the start; cmaes+lsq: CMA-ES first (a poor "
        "start), then least squares from its best and from the start; cmaes: CMA-ES alone",
    )
    budget: int = Field(120, ge=1, le=100_000, description="CMA-ES evaluations at most")
    population: int | None = Field(None, ge=2, le=1000)
    sigma0: float = Field(0.2, gt=0.0, le=0.3, description="CMA-ES's first step, of each range")
    seed: int = Field(0, ge=0, le=2**32 - 1)
    iterations: int = Field(50, ge=1, le=10_000, description="least-squares evaluations at most")
    bootstrap: int = Field(0, ge=0, le=10_000, description="resamples over segments (0: none)")
    segments: int = Field(10, ge=2, le=10_000, description="segments a recording is cut into")
    level: float = Field(0.95, gt=0.0, lt=1.0, description="of the intervals")
    name: str | None = Field(None, pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*$", max_length=120)

    @field_validator("keys")
    @classmethod
    def _fitted_keys(cls, keys: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
        for key in keys:
            table = key.split(".")[0]
            if "." not in key or table not in FITTED_TABLES:
                raise ValueError(
                    f'key {key!r}: fit plant or friction keys, like "plant.c_pos" or "friction.Fc"'
                )
        return keys

    @field_validator("recordings", "held_out")
    @classmethod
    def _paths(cls, paths: list[str]) -> list[str]:
        return [_path(p) for p in paths]

    @field_validator("weights")
    @classmethod
    def _weights(cls, weights: str | dict[str, float]) -> str | dict[str, float]:
        if isinstance(weights, dict):
            for channel, value in weights.items():
                if channel not in CHANNELS:
                    raise ValueError(f"{channel!r} is not a channel; one of {', '.join(CHANNELS)}")
                if isinstance(value, bool) or not value > 0.0:
                    raise ValueError(f"{channel} = {value!r}: a weight is a positive number (SI)")
        return weights

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        chosen = self.channels or []
        if len(set(chosen)) != len(chosen):
            raise ValueError(f"channels: each at most once (got {chosen})")
        if isinstance(self.weights, dict) and self.channels is not None:
            lacking = [c for c in self.channels if c not in self.weights]
            if lacking:
                raise ValueError(f"weights: give one for every channel ({', '.join(lacking)})")
        return self
