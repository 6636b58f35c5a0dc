"""The plant's parameters as a controller sees them: names, presets, a batch of them.

The model these parameters belong to is ``docs/model.md`` section 1; the
compiled plant is :mod:`ehcli.engine.plant`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PLANT_PARAMETERS", "PLANT_UNITS", "PRESETS", "PlantParams", "equilibrium_state"]

#: Plant parameter names, in the column order of :attr:`PlantParams.matrix`.
PLANT_PARAMETERS: tuple[str, ...] = (
    "m",
    "k",
    "b",
    "A",
    "Ps",
    "a",
    "lam",
    "c_pos",
    "c_neg",
    "tau",
    "K",
    "u_max",
    "x4_max",
    "eps",
)

#: SI unit of each plant parameter.
PLANT_UNITS: dict[str, str] = {
    "m": "kg",
    "k": "N/m",
    "b": "N s/m",
    "A": "m^2",
    "Ps": "Pa",
    "a": "Pa/m",
    "lam": "1/s",
    "c_pos": "Pa^0.5/(m s)",
    "c_neg": "Pa^0.5/(m s)",
    "tau": "s",
    "K": "m/V",
    "u_max": "V",
    "x4_max": "m",
    "eps": "Pa",
}

#: Parameter sets by name. ``alleyne2000``: the paper's Table 1 as restated in
#: docs/model.md section 7 (a and c with their reconstructed exponents), with a
#: D633-class valve: tau = 3 ms, K = 5e-5 m/V so that +-10 V commands +-0.5 mm.
PRESETS: dict[str, dict[str, float]] = {
    "alleyne2000": {
        "m": 24.0,
        "k": 16010.0,
        "b": 310.0,
        "A": 3.2673e-4,
        "Ps": 1.0344e7,
        "a": 1.513e10,
        "lam": 1.0,
        "c_pos": 8.0e9,
        "c_neg": 8.0e9,
        "tau": 3.0e-3,
        "K": 5.0e-5,
        "u_max": 10.0,
        "x4_max": 5.0e-4,
        # floor under the square root's argument, as the paper does when
        # Ps - sgn(x4) x3 is not positive (noise, transients)
        "eps": 10.0,
    },
}


class PlantParams:
    """Plant parameters of a batch of cases, each an array of shape ``(n,)``.

    Attributes are the names of :data:`PLANT_PARAMETERS` (SI units, see
    :data:`PLANT_UNITS`); ``matrix`` holds them as columns, shape ``(n, 14)``,
    for the compiled loop.
    """

    matrix: np.ndarray
    # one attribute per name of PLANT_PARAMETERS, set from the matrix's columns
    m: np.ndarray
    k: np.ndarray
    b: np.ndarray
    A: np.ndarray
    Ps: np.ndarray
    a: np.ndarray
    lam: np.ndarray
    c_pos: np.ndarray
    c_neg: np.ndarray
    tau: np.ndarray
    K: np.ndarray
    u_max: np.ndarray
    x4_max: np.ndarray
    eps: np.ndarray

    def __init__(self, matrix: np.ndarray) -> None:
        self.matrix = np.ascontiguousarray(matrix, dtype=np.float64)
        for column, name in enumerate(PLANT_PARAMETERS):
            setattr(self, name, self.matrix[:, column])

    @classmethod
    def from_cases(cls, cases: list[dict[str, float]]) -> PlantParams:
        """Stack one resolved parameter dict per case into a batch."""
        return cls(np.array([[case[name] for name in PLANT_PARAMETERS] for case in cases]))

    @property
    def n(self) -> int:
        """Number of cases."""
        return self.matrix.shape[0]


def equilibrium_state(plant: PlantParams, force: np.ndarray) -> np.ndarray:
    """State at rest in equilibrium with a constant force on the environment.

    With v = 0 and no friction load: ``A x3 = F``, ``k x1 = F`` (x1 = 0 when
    k = 0), and the spool open just enough to make up the leakage,
    ``lam x3 = c(x4) sqrt(Ps - sgn(x4) x3) x4``.

    Parameters
    ----------
    plant : PlantParams
        Batch of ``n`` cases.
    force : ndarray, shape (n,)
        Force on the environment [N].

    Returns
    -------
    ndarray, shape (n, 4)
        ``[x, v, p_load, x_spool]`` per case (SI units).
    """
    force = np.broadcast_to(np.asarray(force, dtype=float), (plant.n,))
    p_load = force / plant.A
    safe_k = np.where(plant.k > 0.0, plant.k, 1.0)
    position = np.where(plant.k > 0.0, force / safe_k, 0.0)
    c = np.where(p_load >= 0.0, plant.c_pos, plant.c_neg)
    root = np.sqrt(np.maximum(plant.Ps - np.abs(p_load), plant.eps))
    x_spool = plant.lam * p_load / (c * root)
    state = np.stack([position, np.zeros(plant.n), p_load, x_spool], axis=1)
    return np.ascontiguousarray(state)
