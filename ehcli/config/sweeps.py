"""``[sweep]``: grid, zip, random draws and replicates, expanded lazily into points.

The number of cases is a product of lengths (:meth:`SweepTable.count`);
case ``i``'s assignment is computed from ``i`` alone (:meth:`SweepTable.point`),
so that no sweep is expanded to be counted, validated or run. A sweep of
more than :data:`~ehcli.config.limits.MAX_CASES` cases is refused.

Monte Carlo draws are made by index (:func:`draw_column`): draw ``j`` of a
key comes from the key's own stream, seeded by ``[sweep.random] seed``, the
key's name and the block of :data:`DRAW_BLOCK` draws ``j`` falls in, so it
is the same whatever ``n`` is (a Monte Carlo that grows keeps its first
cases), and adding, removing or reordering other keys leaves it alone.
"""

from __future__ import annotations

import math
import zlib
from collections.abc import Iterator
from typing import Any, Literal, Self

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, field_validator, model_validator

from ehcli.config.limits import MAX_CASES

__all__ = [
    "DRAW_BLOCK",
    "Distribution",
    "RandomTable",
    "SweepTable",
    "check_sweep_key",
    "draw_column",
]

#: Draws made at a time from one seeded stream: draw ``j`` is element ``j % DRAW_BLOCK``
#: of block ``j // DRAW_BLOCK``, whose generator depends on the seed, the key and the
#: block alone (a block is always drawn whole, so ``n`` never shifts a draw).
DRAW_BLOCK = 1024


class _Table(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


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
        """``n`` values from the distribution, drawn from ``rng``; shape ``(n,)``."""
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


def _key_stream(key: str) -> int:
    """A key's stream number: the same for a name in every run and Python process."""
    return zlib.crc32(key.encode("utf-8"))


def draw_column(distribution: Distribution, seed: int, key: str, n: int) -> np.ndarray:
    """Draws ``0 .. n-1`` of ``key``, each a function of ``(seed, key, its index)`` only.

    Parameters
    ----------
    distribution : Distribution
    seed : int
        ``[sweep.random] seed``.
    key : str
        The dotted key drawn (its name seeds its own stream).
    n : int
        How many draws.

    Returns
    -------
    ndarray, shape (n,)
        Draw ``j`` is element ``j % DRAW_BLOCK`` of block ``j // DRAW_BLOCK``,
        drawn from ``default_rng(SeedSequence(seed, spawn_key=(stream, block)))``.
    """
    blocks = []
    for block in range(-(-n // DRAW_BLOCK)):
        sequence = np.random.SeedSequence(seed, spawn_key=(_key_stream(key), block))
        blocks.append(distribution.draw(np.random.default_rng(sequence), DRAW_BLOCK))
    return np.concatenate(blocks)[:n] if blocks else np.empty(0)


class RandomTable(BaseModel):
    """``[sweep.random]``: ``n`` Monte Carlo draws with their own ``seed``."""

    model_config = ConfigDict(extra="allow", strict=True, allow_inf_nan=False)

    n: int = Field(ge=1, le=10_000_000)
    seed: int = Field(default=0, ge=0, le=2**63 - 1)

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

    # factories written as lambdas: pydantic reads a factory's signature, and that of
    # a builtin (`dict`) is parsed by tokenize, whose regex compiles for 12 ms at start
    grid: dict[str, list[Any]] = Field(default_factory=lambda: {})
    zip: dict[str, list[Any]] = Field(default_factory=lambda: {})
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

    _draws: dict[str, np.ndarray] | None = PrivateAttr(default=None)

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
        count = self.count()
        if count > MAX_CASES:
            raise ValueError(
                f"[sweep]: {self.describe_count()} = {count:.3g} cases; at most "
                f"{MAX_CASES:.0e} (split it into several experiments, or sample it with "
                "[sweep.random])"
            )
        return self

    def dimensions(self) -> list[int]:
        """Sizes of the sweep's axes, slowest first: grid keys, zip, random, repeat."""
        sizes = [len(values) for values in self.grid.values()]
        sizes.append(len(next(iter(self.zip.values()))) if self.zip else 1)
        sizes.append(self.random.n if self.random is not None else 1)
        sizes.append(self.repeat)
        return sizes

    def count(self) -> int:
        """The number of cases, computed without expanding them."""
        return math.prod(self.dimensions())

    def describe_count(self) -> str:
        """How the count is made, e.g. ``grid 10 x 10 x random 1000 x repeat 4``."""
        parts = []
        if self.grid:
            parts.append("grid " + " x ".join(str(len(v)) for v in self.grid.values()))
        if self.zip:
            parts.append(f"zip {len(next(iter(self.zip.values())))}")
        if self.random is not None:
            parts.append(f"random {self.random.n}")
        if self.repeat > 1:
            parts.append(f"repeat {self.repeat}")
        return " x ".join(parts) or "1"

    def draws(self) -> dict[str, np.ndarray]:
        """Every random key's ``n`` draws, shape ``(n,)`` each (:func:`draw_column`; once)."""
        if self._draws is None:
            draws: dict[str, np.ndarray] = {}
            if self.random is not None:
                random = self.random
                draws = {
                    k: draw_column(d, random.seed, k, random.n)
                    for k, d in random.distributions().items()
                }
            self._draws = draws
        return self._draws

    def point(self, index: int) -> tuple[dict[str, Any], int]:
        """Case ``index``'s assignment {dotted key: value} and its replicate.

        The same as the ``index``-th of :meth:`points`: grid keys vary
        slowest (the last grid key fastest among them), then zip, then the
        random draws, then the replicates.
        """
        if not 0 <= index < self.count():
            raise IndexError(f"case {index} of {self.count()}")
        positions = []
        for size in reversed(self.dimensions()):
            index, position = divmod(index, size)
            positions.append(position)
        replicate, draw, zipped, *grid = positions
        assignment: dict[str, Any] = {
            key: values[i]
            for (key, values), i in zip(self.grid.items(), reversed(grid), strict=True)
        }
        assignment.update({key: values[zipped] for key, values in self.zip.items()})
        assignment.update({key: float(column[draw]) for key, column in self.draws().items()})
        return assignment, replicate

    def points(self) -> Iterator[tuple[dict[str, Any], int]]:
        """Every case's assignment {dotted key: value}, in case order, and its replicate."""
        for index in range(self.count()):
            yield self.point(index)

    def probes(self) -> list[int]:
        """Cases that together take every grid and zip value and each draw's extremes.

        What ``ehcli validate`` checks of a sweep too large to validate case
        by case: each value of each axis with the other axes at their first,
        each random key at its smallest and largest draw, and the last case.
        """
        sizes = self.dimensions()
        strides = [math.prod(sizes[i + 1 :]) for i in range(len(sizes))]
        chosen = {0, self.count() - 1}
        for axis, size in enumerate(sizes[:-2]):  # grid keys and zip
            chosen.update(p * strides[axis] for p in range(size))
        for column in self.draws().values():
            chosen.update(int(i) * strides[-2] for i in (np.argmin(column), np.argmax(column)))
        return sorted(chosen)
