"""``exp-stribeck``: the exponential Stribeck curve (Armstrong-Hélouvry et al. 1994).

    F = sgn(v) (Fc + (Fs - Fc) exp(-(v / v_s)^2)) + sigma v

At rest the friction holds the mass up to Fs (Karnopp's stick band).
"""

import numpy as np
from pydantic import Field

from ehcli.plugin.contracts import FrictionModel, friction_kernel
from ehcli.plugin.friction_law import karnopp_stick

from .stribeck import BreakawayParams

__all__ = ["ExpStribeck", "stribeck_curve"]


def stribeck_curve(v, Fs, Fc, v_s):
    """``Fc + (Fs - Fc) exp(-(v / v_s)^2)`` [N]: the magnitude of the Stribeck curve."""
    return Fc + (Fs - Fc) * np.exp(-((v / v_s) ** 2))


@friction_kernel
def _exp_stribeck(v, f_other, z, params, out):
    Fs, Fc, v_s, sigma, v_stick = params[0], params[1], params[2], params[3], params[4]
    if karnopp_stick(v, f_other, Fs, v_stick, out):
        return
    ratio = v / v_s
    magnitude = Fc + (Fs - Fc) * np.exp(-ratio * ratio)
    out[0] = (magnitude if v > 0.0 else -magnitude) + sigma * v
    out[1] = 0.0


class ExpStribeck(FrictionModel):
    """Static exponential Stribeck friction with viscous friction and stiction."""

    class Params(BreakawayParams):
        v_s: float = Field(0.03, gt=0.0, description="Stribeck velocity, m/s")
        sigma: float = Field(0.0, ge=0.0, description="viscous coefficient, N s/m")
        v_stick: float = Field(1.0e-3, gt=0.0, description="stick band, m/s")

    kernel = _exp_stribeck

    def stick_band(self):
        return np.broadcast_to(self.params.v_stick, (self.n,)).astype(float)

    def kernel_params(self):
        p = self.params
        return np.column_stack([p.Fs, p.Fc, p.v_s, p.sigma, p.v_stick])

    def estimate(self, v):
        p = self.params
        return np.sign(v) * stribeck_curve(v, p.Fs, p.Fc, p.v_s) + p.sigma * v
