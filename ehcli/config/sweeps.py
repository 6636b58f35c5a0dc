"""``[sweep]``: grid, zip, random draws and replicates, expanded lazily into points."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from typing import Any, Literal, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

__all__ = ["Distribution", "RandomTable", "SweepTable", "check_sweep_key"]


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid")


def check_sweep_key(key: str) -> None:
    if "." not in key:
        raise ValueError(f'key {key!r} must be dotted, like "controller.K3"')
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
    spread: float | None = Field(default=None, ge=0.0)
    relative: float | None = Field(default=None, ge=0.0)

    @model_validator(mode="after")
    def _one_spread(self) -> Self:
        if (self.spread is None) == (self.relative is None):
            raise ValueError(
                "give exactly one of spread (absolute) and relative (a fraction of the mean)"
            )
        if self.dist == "lognormal" and self.mean <= 0.0:
            raise ValueError("a lognormal needs a positive mean")
        return self

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """n values from the distribution."""
        if self.spread is not None:
            s = self.spread
        else:
            assert self.relative is not None  # _one_spread: exactly one of the two
            s = self.relative * abs(self.mean)
        if self.dist == "normal":
            return rng.normal(self.mean, s, n)
        if self.dist == "uniform":
            return rng.uniform(self.mean - s, self.mean + s, n)
        return self.mean * np.exp(rng.normal(0.0, s / self.mean, n))


class RandomTable(BaseModel):
    """``[sweep.random]``: ``n`` Monte Carlo draws with their own ``seed``."""

    model_config = ConfigDict(extra="allow")

    n: int = Field(ge=1, le=10_000_000)
    seed: int = Field(default=0, ge=0)

    def distributions(self) -> dict[str, Distribution]:
        """The keys to draw, validated."""
        out: dict[str, Distribution] = {}
        for key, spec in (self.model_extra or {}).items():
            check_sweep_key(key)
            if not isinstance(spec, dict):
                raise ValueError(
                    f"key {key!r}: expected a table such as "
                    '{ dist = "normal", mean = 1.0, relative = 0.1 }'
                )
            out[key] = Distribution.model_validate(spec)
        if not out:
            raise ValueError("name at least one key to draw")
        return out

    @model_validator(mode="after")
    def _check(self) -> Self:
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
    repeat: int = Field(default=1, ge=1, le=100_000)
    batch_size: int = Field(
        default=512,
        ge=1,
        le=100_000,
        description=("cases per batch; memory is about 1.5 MB per case per 10 s at 1 kHz"),
    )

    @field_validator("grid", "zip")
    @classmethod
    def _check_lists(cls, table: dict[str, list[Any]]) -> dict[str, list[Any]]:
        for key, values in table.items():
            check_sweep_key(key)
            if not values:
                raise ValueError(f"key {key!r} has an empty list")
        return table

    @model_validator(mode="after")
    def _check_zip(self) -> Self:
        lengths = {len(v) for v in self.zip.values()}
        if len(lengths) > 1:
            raise ValueError(f"[sweep] zip: the lists must be equally long (got {sorted(lengths)})")
        keys = (
            list(self.grid)
            + list(self.zip)
            + (list(self.random.distributions()) if self.random else [])
        )
        if len(keys) != len(set(keys)):
            raise ValueError("a key appears in more than one of grid, zip and random")
        return self

    def points(self) -> Iterator[tuple[dict[str, Any], int]]:
        """Every case's assignment {dotted key: value}, in case order, and its replicate."""
        grid = list(itertools.product(*self.grid.values())) if self.grid else [()]
        zipped = list(zip(*self.zip.values(), strict=True)) if self.zip else [()]
        draws: list[dict[str, float]] = [{}]
        if self.random is not None:
            rng = np.random.default_rng(np.random.SeedSequence(self.random.seed))
            columns = {
                k: d.draw(rng, self.random.n) for k, d in self.random.distributions().items()
            }
            draws = [{k: float(v[i]) for k, v in columns.items()} for i in range(self.random.n)]
        for g in grid:
            for z in zipped:
                for d in draws:
                    assignment = {
                        **dict(zip(self.grid, g, strict=True)),
                        **dict(zip(self.zip, z, strict=True)),
                        **d,
                    }
                    for replicate in range(self.repeat):
                        yield assignment, replicate
