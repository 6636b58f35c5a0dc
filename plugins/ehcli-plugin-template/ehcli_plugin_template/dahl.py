"""``template-dahl``: Dahl's friction model, a friction model with an internal state.

One state, the presliding deflection z [m], integrated by the plant's RK4
with the mechanical states (Dahl 1968, with the exponent 1):

    z' = v (1 - sigma z sgn(v) / Fc) = v - sigma |v| z / Fc
    F  = sigma z + b v

A small force deflects z like a spring of stiffness sigma (presliding); in
steady sliding z = sgn(v) Fc / sigma, so F = sgn(v) Fc + b v. There is no
stick mode: sticking is the state's own dynamics.

What a stateful model declares: ``n_states`` (how many states the plant
integrates), ``STATES`` (their names and units: recorded as
``friction.<name>``), ``initial_states()`` (default zeros), and a kernel that
writes each state's derivative to ``out[2 + j]``. Optionally (plugin API
2.1), ``estimate_kernel``: ``estimate()`` at one velocity, compiled, which a
controller's compiled step calls for its friction feedforward.
"""

import numpy as np
from pydantic import Field

from ehcli.api import (
    FrictionModel,
    PluginParams,
    Signal,
    friction_estimate_kernel,
    friction_kernel,
)

__all__ = ["DahlFriction"]


@friction_kernel
def _dahl_kernel(
    v: float, f_other: float, z: np.ndarray, params: np.ndarray, out: np.ndarray
) -> None:
    # params: one row of kernel_params(), in KERNEL_PARAMS' order; z: this case's states
    Fc, viscous, sigma = params[0], params[1], params[2]
    dz = v - sigma * abs(v) * z[0] / Fc
    out[0] = sigma * z[0] + viscous * v  # friction force [N], opposing motion
    out[1] = 0.0  # never "stick": the state does it
    out[2] = dz  # dz/dt, integrated by the plant


@friction_estimate_kernel
def _dahl_estimate(v: float, params: np.ndarray) -> float:
    # estimate() for one velocity, with its arithmetic: the same numbers to the bit
    Fc, viscous = params[0], params[1]
    sign = 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)
    return sign * Fc + viscous * v


class DahlFriction(FrictionModel):
    """Dahl friction: presliding stiffness sigma, Coulomb force Fc, viscous b."""

    # the plugin API this class is written for (2.1: estimate_kernel)
    api_version = "2.1"

    class Params(PluginParams):
        Fc: float = Field(default=100.0, gt=0.0, description="Coulomb force, N")
        sigma: float = Field(default=2.0e5, gt=0.0, description="presliding stiffness, N/m")
        viscous: float = Field(default=200.0, ge=0.0, description="viscous coefficient, N s/m")

    kernel = _dahl_kernel
    estimate_kernel = _dahl_estimate
    # the fields the kernels read, as the columns of kernel_params() (params[0], ...)
    KERNEL_PARAMS = ("Fc", "viscous", "sigma")
    n_states = 1
    STATES = {"z": Signal("m", group="presliding", label="z")}

    def estimate(self, v: np.ndarray) -> np.ndarray:
        """Steady sliding friction at ``v`` [m/s]: ``sgn(v) Fc + b v`` [N]."""
        p = self.params
        return np.sign(v) * p.Fc + p.viscous * v
