"""``karnopp-stribeck``: Karnopp stick-slip, a linear Stribeck drop (docs/model.md section 2)."""

import numpy as np
from pydantic import Field

from ehcli.api import (
    StickBandParams,
    StickSlipFriction,
    friction_estimate_kernel,
    friction_kernel,
    karnopp_stick,
)

from .stribeck import BreakawayParams

__all__ = ["KarnoppStribeck"]


@friction_kernel
def _karnopp(v: float, f_other: float, z: np.ndarray, params: np.ndarray, out: np.ndarray) -> None:
    Fs, Fc, sigma_s = params[0], params[1], params[2]
    v_s, v_stick, viscous = params[3], params[4], params[5]
    if karnopp_stick(v, f_other, Fs, v_stick, out):
        return
    speed = abs(v)
    # slip: F = sgn(v) max(Fc, Fs - sigma_s |v|) inside the Stribeck range, sgn(v) Fc beyond
    magnitude = max(Fc, Fs - sigma_s * speed) if speed <= v_s else Fc
    out[0] = (magnitude if v > 0.0 else -magnitude) + viscous * v
    out[1] = 0.0


@friction_estimate_kernel
def _karnopp_estimate(v: float, params: np.ndarray) -> float:
    # KarnoppStribeck.estimate at one velocity, the same arithmetic
    Fs, Fc, sigma_s, v_s, viscous = params[0], params[1], params[2], params[3], params[5]
    speed = np.abs(v)
    magnitude = np.maximum(Fc, Fs - sigma_s * speed) if speed <= v_s else Fc
    return np.sign(v) * magnitude + viscous * v


class KarnoppStribeck(StickSlipFriction):
    """Karnopp (1985) stick-slip friction with a linear Stribeck effect.

    Stick while ``|v| < v_stick`` and the other forces stay within ``Fs``
    (velocity held at zero); slip with ``sgn(v) max(Fc, Fs - sigma_s |v|)``
    for ``|v| <= v_s`` and ``sgn(v) Fc`` beyond, plus ``viscous v``.
    Defaults: the paper's Table 1 III.
    """

    api_version = "2.1"

    class Params(StickBandParams, BreakawayParams):
        sigma_s: float = Field(1144.0, ge=0.0, description="Stribeck slope, N s/m")
        v_s: float = Field(0.1, gt=0.0, description="Stribeck velocity range, m/s")
        viscous: float = Field(0.0, ge=0.0, description="viscous coefficient, N s/m")

    kernel = _karnopp
    estimate_kernel = _karnopp_estimate
    KERNEL_PARAMS = ("Fs", "Fc", "sigma_s", "v_s", "v_stick", "viscous")

    def estimate(self, v: np.ndarray) -> np.ndarray:
        """Slip friction at ``v`` [m/s], no stick band: ``sgn(v) max(Fc, Fs - sigma_s |v|)``."""
        p = self.params
        speed = np.abs(v)
        magnitude = np.where(speed <= p.v_s, np.maximum(p.Fc, p.Fs - p.sigma_s * speed), p.Fc)
        return np.sign(v) * magnitude + p.viscous * v
