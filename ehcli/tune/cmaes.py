"""pycma's CMA-ES in a unit box, seeded by the caller: what ``ehcli tune`` and ``ehcli
identify plant`` both search with.

The normal draws come from a generator owned by the search (``randn``), so a
search is reproducible from its seed and a resume can replay it through
``ask``/``tell``.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pycma is imported when a search starts
    from cma import CMAEvolutionStrategy

__all__ = ["default_population", "unit_box_cmaes"]


def default_population(dimension: int) -> int:
    """CMA-ES's own population for ``dimension`` keys: 4 + 3 ln n."""
    return 4 + int(3 * math.log(max(dimension, 1)))


def unit_box_cmaes(
    x0: Sequence[float], sigma0: float, seed: int, population: int, tolx: float
) -> CMAEvolutionStrategy:
    """A fresh CMA-ES over [0, 1]^n from ``x0``.

    Parameters
    ----------
    x0 : sequence of float
        The start, in the unit box.
    sigma0 : float
        The initial step, a fraction of the box.
    seed : int
        Of the search's own normal draws.
    population : int
        Candidates a generation.
    tolx : float
        Stop once the step is below this in the unit box (pycma's ``tolx``).
    """
    import cma

    rng = np.random.default_rng(np.random.SeedSequence(seed))
    options: dict[str, Any] = {
        "bounds": [0.0, 1.0],
        "seed": np.nan,
        "verbose": -9,
        "randn": lambda lam, n: rng.standard_normal((lam, n)),
        "popsize": population,
        "tolx": tolx,
        # a penalized, flat generation is no reason to stop
        "tolflatfitness": 10**6,
    }
    if len(x0) == 1:
        # pycma cannot cap the step of a one-dimensional problem at the bound range
        # (its diagonal scaling needs a dimension > 1); the box bounds it anyway
        options["maxstd"] = np.inf
    with warnings.catch_warnings():  # pycma warns about one-dimensional problems
        warnings.simplefilter("ignore")
        return cma.CMAEvolutionStrategy(list(x0), sigma0, options)
