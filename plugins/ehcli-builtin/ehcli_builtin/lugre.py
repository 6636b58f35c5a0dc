"""``lugre``: the LuGre dynamic friction model (Canudas de Wit et al. 1995).

A bristle deflection z [m], integrated by the plant's RK4 with the mechanical
states:

    z' = v - sigma0 |v| z / g(v)
    F  = sigma0 z + sigma1 z' + sigma2 v
    g(v) = Fc + (Fs - Fc) exp(-(v / v_s)^2)

Small forces deflect the bristles like a spring of stiffness sigma0
(presliding); in steady sliding F = sgn(v) g(v) + sigma2 v. No stick band is
needed: sticking is the bristles' own dynamics.
"""

import numpy as np
from pydantic import Field, field_validator

from ehcli.api import (
    FrictionModel,
    Signal,
    friction_estimate_kernel,
    friction_kernel,
    stribeck_magnitude,
)

from .stribeck import BreakawayParams

__all__ = ["LuGre"]


@friction_kernel
def _lugre(v: float, f_other: float, z: np.ndarray, params: np.ndarray, out: np.ndarray) -> None:
    Fs, Fc, v_s = params[0], params[1], params[2]
    sigma0, sigma1, sigma2 = params[3], params[4], params[5]
    g = stribeck_magnitude(v, Fs, Fc, v_s)
    dz = v - sigma0 * abs(v) * z[0] / g
    out[0] = sigma0 * z[0] + sigma1 * dz + sigma2 * v
    out[1] = 0.0
    out[2] = dz


@friction_estimate_kernel
def _lugre_estimate(v: float, params: np.ndarray) -> float:
    # LuGre.estimate at one velocity: sgn(v) g(v) + sigma2 v
    return np.sign(v) * stribeck_magnitude(v, params[0], params[1], params[2]) + params[5] * v


class LuGre(FrictionModel):
    """LuGre friction: bristle stiffness sigma0, bristle damping sigma1, viscous sigma2."""

    api_version = "2.1"

    class Params(BreakawayParams):
        v_s: float = Field(0.03, gt=0.0, description="Stribeck velocity, m/s")
        sigma0: float = Field(1.0e6, gt=0.0, description="bristle stiffness, N/m")
        sigma1: float = Field(2.0e3, ge=0.0, description="bristle damping, N s/m")
        sigma2: float = Field(0.0, ge=0.0, description="viscous coefficient, N s/m")

        @field_validator("Fc")
        @classmethod
        def _positive_coulomb(cls, value: float) -> float:
            if value <= 0.0:
                raise ValueError("must be greater than 0: g(v) divides the bristle dynamics")
            return value

    kernel = _lugre
    estimate_kernel = _lugre_estimate
    KERNEL_PARAMS = ("Fs", "Fc", "v_s", "sigma0", "sigma1", "sigma2")
    n_states = 1
    STATES = {"z": Signal("m", "bristle", "z")}

    def estimate(self, v: np.ndarray) -> np.ndarray:
        """Steady-state friction at ``v``: ``sgn(v) g(v) + sigma2 v``."""
        p = self.params
        return np.sign(v) * stribeck_magnitude(v, p.Fs, p.Fc, p.v_s) + p.sigma2 * v
