"""``alleyne-c2``: the paper's second simplification (eq. 26).

    u = (K̂a x2 - K3 e3) / K,     e3 = x3 - x3d,   x3d = (F_d + F̂_f) / A

a velocity-cancellation feedback (cancels the natural flow feedback -a x2,
paper Fig. 16) plus a pressure-error feedback, with the switched adaptation

    K̂a+' = -rho_K x2 e3  while x4 >= 0,   K̂a-' = -rho_K x2 e3  while x4 < 0.

Beyond the paper, the estimates are projected onto [Ka_min, Ka_max]: a
gradient law with friction, saturation and noise in the loop can otherwise
drift through zero, and a negative K̂a turns the cancellation into positive
velocity feedback.

The true cancelling gains are a / (c sqrt(Ps -+ P_L)): they differ by branch
even for a symmetric valve.
"""

from typing import Literal

import numpy as np
from pydantic import Field, field_validator

from ehcli.contracts import Controller, PluginParams
from ehcli.control import DesiredMotion, SwitchedEstimate, VelocitySource, check_velocity_source
from ehcli.filters import LowPass

__all__ = ["AlleyneC2"]


class AlleyneC2(Controller):
    """Adaptive velocity-cancellation feedback plus pressure-error feedback (eq. 26)."""

    class Params(PluginParams):
        K3: float = Field(6.0e-12, gt=0.0, description="pressure-error gain, m/Pa")
        rho_K: float = Field(5.0e-7, ge=0.0, description="adaptation gain, 1/(m Pa)")
        Ka_pos0: float = Field(7.0e-4, description="initial K̂a+ (x_spool >= 0), s")
        Ka_neg0: float = Field(7.0e-4, description="initial K̂a- (x_spool < 0), s")
        Ka_min: float = Field(0.0, ge=0.0, description="projection floor of K̂a, s")
        Ka_max: float = Field(2.0e-3, gt=0.0, description="projection ceiling of K̂a, s")
        velocity: Literal["butterworth", "kalman", "true"] = "butterworth"
        velocity_cutoff: float = Field(70.0, gt=0.0, description="Hz")
        pressure_cutoff: float = Field(70.0, ge=0.0, description="Hz, 0 = unfiltered")
        friction_feedforward: bool = False
        feedforward_velocity: Literal["desired", "measured"] = Field(
            "desired", description="velocity the friction estimate of eq. 23 is taken at")

        @field_validator("velocity")
        @classmethod
        def _check_velocity(cls, value):
            return check_velocity_source(value)

    def __init__(self, params, plant, friction, n, dt):
        super().__init__(params, plant, friction, n, dt)
        rate = 1.0 / dt
        self.velocity = VelocitySource(params.velocity, params.velocity_cutoff, rate, n)
        self.pressure_filter = LowPass(params.pressure_cutoff, rate, n)
        self.gain = SwitchedEstimate(params.Ka_pos0, params.Ka_neg0, n)
        self.desired = DesiredMotion(plant.m, plant.k, plant.b, dt)
        self._x3d = np.zeros(n)

    def step(self, t, meas, ref):
        p = self.params
        v = self.velocity(meas)
        force = ref.F_d
        if p.friction_feedforward:
            # eq. 23: x3d = (F_d + F̂_f) / A
            if p.feedforward_velocity == "desired":
                v_ff = self.desired.step(ref.F_d, ref.dF_d)
            else:
                v_ff = v
            force = force + self.friction.estimate(v_ff)
        x3d = force / self.plant.A
        e3 = self.pressure_filter(meas.p_load) - x3d
        Ka = self.gain.current(meas.x_spool)
        u = (Ka * v - p.K3 * e3) / self.plant.K
        # switched gradient adaptation (eq. 26), explicit Euler at the sample rate
        self.gain.update(meas.x_spool, -p.rho_K * v * e3 * self.dt, p.Ka_min, p.Ka_max)
        self._x3d = x3d
        return u

    def signals(self):
        return {"Ka_pos": self.gain.positive, "Ka_neg": self.gain.negative,
                "x3d": self._x3d}
