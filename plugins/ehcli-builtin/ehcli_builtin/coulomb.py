"""``coulomb`` and ``coulomb-viscous``: constant friction, with viscous friction added.

    F = sgn(v) Fc                  (coulomb)
    F = sgn(v) Fc + viscous v      (coulomb-viscous)

At rest the friction holds the mass up to Fc (Karnopp's stick band), so the
mass neither chatters about zero velocity nor creeps.
"""

import numpy as np
from pydantic import Field

from ehcli.api import (
    StickBandParams,
    StickSlipFriction,
    friction_estimate_kernel,
    friction_kernel,
    karnopp_stick,
)

__all__ = ["Coulomb", "CoulombViscous"]


@friction_kernel
def _coulomb_viscous(
    v: float, f_other: float, z: np.ndarray, params: np.ndarray, out: np.ndarray
) -> None:
    Fc, viscous, v_stick = params[0], params[1], params[2]
    if karnopp_stick(v, f_other, Fc, v_stick, out):
        return
    out[0] = (Fc if v > 0.0 else -Fc) + viscous * v
    out[1] = 0.0


@friction_estimate_kernel
def _coulomb_viscous_estimate(v: float, params: np.ndarray) -> float:
    # CoulombViscous.estimate at one velocity: sgn(v) Fc + viscous v
    return np.sign(v) * params[0] + params[1] * v


class CoulombViscous(StickSlipFriction):
    """Coulomb plus viscous friction, ``sgn(v) Fc + viscous v``."""

    api_version = "2.1"

    class Params(StickBandParams):
        Fc: float = Field(131.0, ge=0.0, description="Coulomb force, N")
        viscous: float = Field(300.0, ge=0.0, description="viscous coefficient, N s/m")

    kernel = _coulomb_viscous
    estimate_kernel = _coulomb_viscous_estimate

    def _viscous(self) -> np.ndarray:
        return self.params.viscous

    def kernel_params(self) -> np.ndarray:
        p = self.params
        viscous = np.broadcast_to(self._viscous(), (self.n,))
        return np.column_stack([p.Fc, viscous, p.v_stick])

    def estimate(self, v: np.ndarray) -> np.ndarray:
        return np.sign(v) * self.params.Fc + self._viscous() * v


class Coulomb(CoulombViscous):
    """Coulomb friction, ``sgn(v) Fc``."""

    class Params(StickBandParams):
        Fc: float = Field(131.0, ge=0.0, description="Coulomb force, N")

    def _viscous(self) -> np.ndarray:
        return np.zeros(self.n)
