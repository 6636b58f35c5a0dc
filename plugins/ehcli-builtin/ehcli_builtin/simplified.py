"""``alleyne-c1`` and ``alleyne-c2``: the paper's two simplifications (eq. 25, 26).

Both keep the adaptive velocity-cancellation term ``K̂a x2`` (it cancels the
natural flow feedback -a x2, paper Fig. 16) and a pressure-error feedback
``-K3 e3``, with e3 = x3 - x3d and x3d = (F_d + F̂_f) / A:

    C1:  x4d = K̂a x2 - K3 e3,   u = (tau/K) (x4/tau + x4d' - k4 e4),  e4 = x4 - x4d
    C2:  u = (K̂a x2 - K3 e3) / K              (valve dynamics ignored)

with the switched adaptation of eq. 24:

    K̂a+' = -rho_K x2 e3  while x4 >= 0,   K̂a-' = -rho_K x2 e3  while x4 < 0.

The true cancelling gains are a / (c sqrt(Ps -+ P_L)): they differ by branch
even for a symmetric valve. Beyond the paper, the estimates are projected
onto [Ka_min, Ka_max]: a gradient law with friction, saturation and noise in
the loop can otherwise drift through zero, and a negative K̂a turns the
cancellation into positive velocity feedback.
"""

from typing import Literal

import numpy as np
from pydantic import Field, field_validator

from ehcli.contracts import Controller, PluginParams
from ehcli.control import DesiredMotion, SwitchedEstimate, VelocitySource, check_velocity_source
from ehcli.filters import Differentiator, LowPass

__all__ = ["AlleyneC1", "AlleyneC2"]


class VelocityCancellationParams(PluginParams):
    """Keys shared by C1 and C2."""

    K3: float = Field(2.0e-11, gt=0.0, description="pressure-error gain, m/Pa")
    rho_K: float = Field(5.0e-8, ge=0.0, description="adaptation gain, 1/(m Pa)")
    Ka_pos0: float = Field(6.0e-4, description="initial K̂a+ (x_spool >= 0), s")
    Ka_neg0: float = Field(4.5e-4, description="initial K̂a- (x_spool < 0), s")
    Ka_min: float = Field(0.0, ge=0.0, description="projection floor of K̂a, s")
    Ka_max: float = Field(2.0e-3, gt=0.0, description="projection ceiling of K̂a, s")
    velocity: Literal["butterworth", "kalman", "true"] = "butterworth"
    velocity_cutoff: float = Field(150.0, gt=0.0, description="Hz")
    pressure_cutoff: float = Field(0.0, ge=0.0, description="Hz, 0 = unfiltered")
    friction_feedforward: bool = False
    feedforward_velocity: Literal["desired", "measured"] = Field(
        "measured", description="velocity the friction estimate of eq. 23 is taken at")

    @field_validator("velocity")
    @classmethod
    def _check_velocity(cls, value):
        return check_velocity_source(value)


class VelocityCancellation(Controller):
    """What C1 and C2 share: velocity, desired pressure, e3 and the switched K̂a."""

    Params = VelocityCancellationParams

    def __init__(self, params, plant, friction, n, dt):
        super().__init__(params, plant, friction, n, dt)
        rate = 1.0 / dt
        self.velocity = VelocitySource(params.velocity, params.velocity_cutoff, rate, n)
        self.pressure_filter = LowPass(params.pressure_cutoff, rate, n)
        self.gain = SwitchedEstimate(params.Ka_pos0, params.Ka_neg0, n)
        self.desired = DesiredMotion(plant.m, plant.k, plant.b, dt)
        self._x3d = np.zeros(n)

    def cancellation_and_error(self, meas, ref):
        """``K̂a x2`` [m] and e3 [Pa] at this sample; then adapt K̂a (explicit Euler)."""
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
        self._x3d = force / self.plant.A
        e3 = self.pressure_filter(meas.p_load) - self._x3d
        cancellation = self.gain.current(meas.x_spool) * v
        # switched gradient adaptation (eq. 24-26)
        self.gain.update(meas.x_spool, -p.rho_K * v * e3 * self.dt, p.Ka_min, p.Ka_max)
        return cancellation, e3

    def signals(self):
        return {"Ka_pos": self.gain.positive, "Ka_neg": self.gain.negative, "x3d": self._x3d}


class AlleyneC2(VelocityCancellation):
    """C2 (eq. 26): ``u = (K̂a x2 - K3 e3) / K``, the valve's dynamics ignored."""

    def step(self, t, meas, ref):
        cancellation, e3 = self.cancellation_and_error(meas, ref)
        return (cancellation - self.params.K3 * e3) / self.plant.K


class AlleyneC1(VelocityCancellation):
    """C1 (eq. 25): desired spool position, then a spool-position loop through the valve model."""

    class Params(VelocityCancellationParams):
        k4: float = Field(600.0, gt=0.0, description="spool-error gain, 1/s")
        derivative_cutoff: float = Field(70.0, gt=0.0, description="Hz, filter of x4d'")

    def __init__(self, params, plant, friction, n, dt):
        super().__init__(params, plant, friction, n, dt)
        self.spool_rate = Differentiator(params.derivative_cutoff, 1.0 / dt, n)
        self._x4d = np.zeros(n)

    def step(self, t, meas, ref):
        cancellation, e3 = self.cancellation_and_error(meas, ref)
        x4d = cancellation - self.params.K3 * e3
        e4 = meas.x_spool - x4d
        tau = self.plant.tau
        self._x4d = x4d
        # u = (tau/K) (x4/tau + x4d' - k4 e4): cancels the valve lag, spool error decays at k4
        return tau / self.plant.K * (meas.x_spool / tau + self.spool_rate(x4d)
                                     - self.params.k4 * e4)

    def signals(self):
        return {**super().signals(), "x4d": self._x4d}
