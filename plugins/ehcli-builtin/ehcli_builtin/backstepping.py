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
"""

from typing import Literal

import numpy as np
from pydantic import Field

from ehcli.api import (
    Differentiator,
    Measurement,
    ReferenceSample,
    Signal,
    SwitchedEstimate,
)

from .common import ForceController, ForceControllerParams

__all__ = ["AlleyneFull"]


class AlleyneFull(ForceController):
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

    def setup(self) -> None:
        super().setup()
        params, plant, n, dt = self.params, self.plant, self.n, self.dt
        self.a_hat = SwitchedEstimate(params.a_pos0, params.a_neg0, n)
        self.c_hat = np.where(params.c0 > 0.0, params.c0, plant.c_pos).astype(float)
        self.spool_rate = Differentiator(params.derivative_cutoff, 1.0 / dt, n)
        self._previous_rate: np.ndarray | None = None
        self._x4d = np.zeros(n)

    def step(self, t: float, meas: Measurement, ref: ReferenceSample) -> np.ndarray:
        p, plant = self.params, self.plant
        v = self.velocity(meas)
        x3 = self.pressure(meas)
        x4 = meas.x_spool
        x3d = self.desired_pressure(meas, ref, v)
        dx3d = ref.dF_d / plant.A
        e3 = x3 - x3d
        s = np.sqrt(np.maximum(plant.Ps - np.sign(x4) * x3, plant.eps))
        a_hat = self.a_hat.current(x4)
        # eq. 22: desired spool position, then the spool loop through the valve model
        x4d = (a_hat * v + plant.lam * x3 + dx3d - p.k3 * e3) / (self.c_hat * s)
        e4 = x4 - x4d
        u = (
            plant.tau
            / plant.K
            * (x4 / plant.tau + self.spool_rate(x4d) - p.k4 * e4 - p.coupling * self.c_hat * e3 * s)
        )
        self._adapt(x4, v, e3, s)
        self._x4d = x4d
        return u

    def _adapt(self, x4: np.ndarray, v: np.ndarray, e3: np.ndarray, s: np.ndarray) -> None:
        p = self.params
        if p.adaptation == "switched-a":
            rate = -p.gamma_a * v * e3
        elif p.adaptation == "gradient-c":
            rate = p.gamma_c * e3 * s * x4
        else:
            return
        previous = rate if self._previous_rate is None else self._previous_rate
        increment = 0.5 * self.dt * (previous + rate)
        self._previous_rate = rate
        if p.adaptation == "switched-a":
            self.a_hat.update(x4, increment, p.a_min, p.a_max)
        else:
            self.c_hat = np.maximum(self.c_hat + increment, 1.0)

    def signals(self) -> dict[str, np.ndarray]:
        return {
            **super().signals(),
            "a_hat_pos": self.a_hat.positive,
            "a_hat_neg": self.a_hat.negative,
            "c_hat": self.c_hat,
            "x4d": self._x4d,
        }
