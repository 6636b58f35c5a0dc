"""``alleyne-full``: the paper's Lyapunov backstepping force controller (eq. 5-12, 22-24).

With s = sqrt(max(Ps - sgn(x4) x3, eps)), e3 = x3 - x3d, e4 = x4 - x4d:

    x4d = (â x2 + lam x3 + x3d' - k3 e3) / (ĉ s)                         (eq. 22)
    u   = (tau/K) (x4/tau + x4d' - k4 e4 - (rho3/rho4) ĉ e3 s)
    V1' = -rho3 k3 e3^2 - rho4 k4 e4^2

Adaptation (``adaptation``):

- ``switched-a`` (eq. 22, 24): â' = -(rho3/rho_a) x2 e3, two estimates â+ (updated
  while x4 >= 0) and â- (while x4 < 0); ĉ fixed at its nominal value;
- ``gradient-c`` (Alleyne & Liu 1999b, the paper's Figs. 8-9): ĉ' = gamma_c e3 s x4,
  from V = V1 + (c - ĉ)^2 / (2 gamma_c); â fixed at its initial value;
- ``none``: both fixed.

x3d' is analytic, dF_d/dt / A (the friction feedforward is not differentiable
and is left out of it, as in the paper); x4d' is x4d differentiated through a
2nd-order Butterworth low-pass (the paper's 70 Hz). The estimates are
integrated by RK4 at the controller rate with the law's inputs linear across
the period; the law's right side does not depend on the estimate, so this is
the trapezoidal rule on the last two samples.

The law is :mod:`ehcli_builtin.force_law`'s kernel (variant ``full``), which
both loops run; this class holds its keys, signals and the blocks it is set
up from.
"""

from typing import Literal

import numpy as np
from pydantic import Field

from ehcli.api import CompiledStep, Differentiator, Signal, SwitchedEstimate

from .common import ForceController, ForceControllerParams
from .force_law import ForceLawController

__all__ = ["AlleyneFull"]


class AlleyneFull(ForceLawController):
    """Backstepping with switched adaptation on a, or gradient adaptation on c."""

    class Params(ForceControllerParams):
        k3: float = Field(300.0, gt=0.0, description="pressure-error rate, 1/s")
        k4: float = Field(500.0, gt=0.0, description="spool-error rate, 1/s")
        coupling: float = Field(1.0e-22, ge=0.0, description="rho3/rho4, m^2/Pa^2")
        adaptation: Literal["switched-a", "gradient-c", "none"] = "switched-a"
        gamma_a: float = Field(1.0e6, ge=0.0, description="rho3/rho_a, N/m^3 per (m/s Pa s)")
        a_pos0: float = Field(1.2e10, gt=0.0, description="initial â+ (x_spool >= 0), N/m^3")
        a_neg0: float = Field(1.2e10, gt=0.0, description="initial â- (x_spool < 0), N/m^3")
        a_min: float = Field(1.0e9, ge=0.0, description="projection floor of â, N/m^3")
        a_max: float = Field(1.0e11, gt=0.0, description="projection ceiling of â, N/m^3")
        gamma_c: float = Field(0.0, ge=0.0, description="gradient gain on c")
        c0: float = Field(
            0.0, ge=0.0, description="initial (or fixed) ĉ, Pa^0.5/(m s); 0 = the plant's c_pos"
        )
        derivative_cutoff: float = Field(70.0, gt=0.0, description="Hz, filter of x4d'")

    SIGNALS = {
        **ForceController.SIGNALS,
        "a_hat_pos": Signal("N/m^3", "adaptation", "â+"),
        "a_hat_neg": Signal("N/m^3", "adaptation", "â-"),
        "c_hat": Signal("Pa^0.5/(m s)", "adaptation-c", "ĉ"),
        "x4d": Signal("m", "spool", "x4d"),
    }
    CUTOFFS = (*ForceController.CUTOFFS, "derivative_cutoff")

    VARIANT = "full"

    def setup(self) -> None:
        super().setup()
        params, plant, n, dt = self.params, self.plant, self.n, self.dt
        self.a_hat = SwitchedEstimate(params.a_pos0, params.a_neg0, n)
        self.c_hat = np.where(params.c0 > 0.0, params.c0, plant.c_pos).astype(float)
        self.spool_rate = Differentiator(params.derivative_cutoff, 1.0 / dt, n)

    def compiled(self) -> CompiledStep | None:
        """The law for the compiled loop (:mod:`ehcli_builtin.force_law`)."""
        return self.compiled_step()
