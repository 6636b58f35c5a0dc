"""``exp-stribeck``: the exponential Stribeck curve (Armstrong-Hélouvry et al. 1994).

    F = sgn(v) g(v) + sigma v,    g(v) = Fc + (Fs - Fc) exp(-(v / v_s)^2)

At rest the friction holds the mass up to Fs (Karnopp's stick band).
"""

import numpy as np
from pydantic import Field

from ehcli.api import (
    StickBandParams,
    StickSlipFriction,
    friction_estimate_kernel,
    friction_kernel,
    karnopp_stick,
    stribeck_magnitude,
)

from .stribeck import BreakawayParams

__all__ = ["ExpStribeck"]


@friction_kernel
def _exp_stribeck(
    v: float, f_other: float, z: np.ndarray, params: np.ndarray, out: np.ndarray
) -> None:
    Fs, Fc, v_s, sigma, v_stick = params[0], params[1], params[2], params[3], params[4]
    if karnopp_stick(v, f_other, Fs, v_stick, out):
        return
    magnitude = stribeck_magnitude(v, Fs, Fc, v_s)
    out[0] = (magnitude if v > 0.0 else -magnitude) + sigma * v
    out[1] = 0.0


@friction_estimate_kernel
def _exp_stribeck_estimate(v: float, params: np.ndarray) -> float:
    # ExpStribeck.estimate at one velocity: sgn(v) g(v) + sigma v
    return np.sign(v) * stribeck_magnitude(v, params[0], params[1], params[2]) + params[3] * v


class ExpStribeck(StickSlipFriction):
    """Static exponential Stribeck friction with viscous friction and stiction."""

    api_version = "2.1"

    class Params(StickBandParams, BreakawayParams):
        v_s: float = Field(0.03, gt=0.0, description="Stribeck velocity, m/s")
        sigma: float = Field(0.0, ge=0.0, description="viscous coefficient, N s/m")

    kernel = _exp_stribeck
    estimate_kernel = _exp_stribeck_estimate
    KERNEL_PARAMS = ("Fs", "Fc", "v_s", "sigma", "v_stick")

    def estimate(self, v: np.ndarray) -> np.ndarray:
        p = self.params
        return np.sign(v) * stribeck_magnitude(v, p.Fs, p.Fc, p.v_s) + p.sigma * v
