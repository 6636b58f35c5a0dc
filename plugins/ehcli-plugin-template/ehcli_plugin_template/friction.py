"""``template-tanh``: a smooth Coulomb law with viscous friction, F = Fc tanh(v / v_s) + b v.

No stick mode and no internal state: the simplest kernel the plant can take.
"""

import numpy as np
from pydantic import Field

from ehcli.api import FrictionModel, PluginParams, friction_kernel

__all__ = ["TanhFriction"]


@friction_kernel
def _tanh_kernel(
    v: float, f_other: float, z: np.ndarray, params: np.ndarray, out: np.ndarray
) -> None:
    # params: one row of kernel_params(); out[0] friction [N], out[1] stick flag
    out[0] = params[0] * np.tanh(v / params[1]) + params[2] * v
    out[1] = 0.0


class TanhFriction(FrictionModel):
    """Smooth Coulomb plus viscous friction."""

    api_version = "2.0"

    class Params(PluginParams):
        Fc: float = Field(default=100.0, ge=0.0, description="Coulomb force, N")
        v_s: float = Field(default=0.005, gt=0.0, description="smoothing velocity, m/s")
        viscous: float = Field(default=200.0, ge=0.0, description="N s/m")

    kernel = _tanh_kernel

    def kernel_params(self) -> np.ndarray:
        p = self.params
        return np.column_stack([p.Fc, p.v_s, p.viscous])

    def estimate(self, v: np.ndarray) -> np.ndarray:
        p = self.params
        return p.Fc * np.tanh(v / p.v_s) + p.viscous * v
