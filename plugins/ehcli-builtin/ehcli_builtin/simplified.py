"""``alleyne-c1``, ``alleyne-c2`` and ``alleyne-c2ff``: the paper's simplifications.

All keep the adaptive velocity-cancellation term ``K̂a x2`` (it cancels the
natural flow feedback -a x2, paper Fig. 16) and a pressure-error feedback
``-K3 e3``, with e3 = x3 - x3d and x3d from :mod:`ehcli_builtin.common`:

    C1   (eq. 25):  x4d = K̂a x2 - K3 e3,   u = (tau/K) (x4/tau + x4d' - k4 e4),  e4 = x4 - x4d
    C2   (eq. 26):  u = (K̂a x2 - K3 e3) / K               (valve dynamics ignored)
    C2ff (eq. 27):  u = (K̂a x2d - K3 e3) / K              (x2d: desired velocity, a priori)

with the switched adaptation of eq. 24:

    K̂a+' = -rho_K x2 e3  while x4 >= 0,   K̂a-' = -rho_K x2 e3  while x4 < 0.

The true cancelling gains are a / (c sqrt(Ps -+ P_L)): they differ by branch
even for a symmetric valve. Beyond the paper, the estimates are projected
onto [Ka_min, Ka_max]: a gradient law with friction, saturation and noise in
the loop can otherwise drift through zero, and a negative K̂a turns the
cancellation into positive velocity feedback.
"""

import numpy as np
from pydantic import Field

from ehcli.api import (
    CompiledStep,
    DesiredMotion,
    Differentiator,
    Measurement,
    ReferenceSample,
    Signal,
    SwitchedEstimate,
)

from .common import ForceController, ForceControllerParams
from .compiled_steps import velocity_cancellation_step

__all__ = ["AlleyneC1", "AlleyneC2", "AlleyneC2FF"]


class VelocityCancellationParams(ForceControllerParams):
    """Keys shared by C1 and C2."""

    K3: float = Field(2.0e-11, gt=0.0, description="pressure-error gain, m/Pa")
    rho_K: float = Field(5.0e-8, ge=0.0, description="adaptation gain, 1/(m Pa)")
    Ka_pos0: float = Field(6.0e-4, description="initial K̂a+ (x_spool >= 0), s")
    Ka_neg0: float = Field(4.5e-4, description="initial K̂a- (x_spool < 0), s")
    Ka_min: float = Field(0.0, ge=0.0, description="projection floor of K̂a, s")
    Ka_max: float = Field(2.0e-3, gt=0.0, description="projection ceiling of K̂a, s")


class VelocityCancellation(ForceController):
    """What C1 and C2 share: e3 and the switched K̂a."""

    Params = VelocityCancellationParams
    SIGNALS = {
        **ForceController.SIGNALS,
        "Ka_pos": Signal("s", "adaptation", "K̂a+"),
        "Ka_neg": Signal("s", "adaptation", "K̂a-"),
    }

    def setup(self) -> None:
        super().setup()
        params, n = self.params, self.n
        self.gain = SwitchedEstimate(params.Ka_pos0, params.Ka_neg0, n)

    def feedback_velocity(
        self, meas: Measurement, ref: ReferenceSample, v: np.ndarray
    ) -> np.ndarray:
        """The velocity the cancellation term multiplies: the measured one here."""
        return v

    def cancellation_and_error(
        self, meas: Measurement, ref: ReferenceSample
    ) -> tuple[np.ndarray, np.ndarray]:
        """``K̂a x2`` [m] and e3 [Pa] at this sample; then adapt K̂a (explicit Euler)."""
        p = self.params
        v = self.velocity(meas)
        e3 = self.pressure(meas) - self.desired_pressure(meas, ref, v)
        v_feedback = self.feedback_velocity(meas, ref, v)
        cancellation = self.gain.current(meas.x_spool) * v_feedback
        # switched gradient adaptation (eq. 24-26)
        self.gain.update(meas.x_spool, -p.rho_K * v_feedback * e3 * self.dt, p.Ka_min, p.Ka_max)
        return cancellation, e3

    def signals(self) -> dict[str, np.ndarray]:
        return {**super().signals(), "Ka_pos": self.gain.positive, "Ka_neg": self.gain.negative}


class AlleyneC2(VelocityCancellation):
    """C2 (eq. 26): ``u = (K̂a x2 - K3 e3) / K``, the valve's dynamics ignored."""

    #: which law the compiled step runs (ehcli_builtin.compiled_steps.VARIANTS)
    VARIANT = "c2"

    def step(self, t: float, meas: Measurement, ref: ReferenceSample) -> np.ndarray:
        cancellation, e3 = self.cancellation_and_error(meas, ref)
        return (cancellation - self.params.K3 * e3) / self.plant.K

    def compiled(self) -> CompiledStep | None:
        """The same law compiled (:mod:`ehcli_builtin.compiled_steps`)."""
        return velocity_cancellation_step(self, self.VARIANT)


class AlleyneC2FF(AlleyneC2):
    """C2 with feedforward velocity cancellation (eq. 27): the desired velocity x2d,
    from the desired force through the known environment m, k, b, replaces x2."""

    SIGNALS = {**AlleyneC2.SIGNALS, "x2d": Signal("m/s", "velocity", "x2d")}
    VARIANT = "c2ff"
    compiled = AlleyneC2.compiled  # its own: a subclass runs compiled only when it says so

    def setup(self) -> None:
        super().setup()
        plant, n, dt = self.plant, self.n, self.dt
        self.desired_velocity = DesiredMotion(plant.m, plant.k, plant.b, dt)
        self._x2d = np.zeros(n)

    def feedback_velocity(
        self, meas: Measurement, ref: ReferenceSample, v: np.ndarray
    ) -> np.ndarray:
        self._x2d = self.desired_velocity.step(ref.F_d, ref.dF_d)
        return self._x2d

    def signals(self) -> dict[str, np.ndarray]:
        return {**super().signals(), "x2d": self._x2d}


class AlleyneC1(VelocityCancellation):
    """C1 (eq. 25): desired spool position, then a spool-position loop through the valve model."""

    class Params(VelocityCancellationParams):
        k4: float = Field(600.0, gt=0.0, description="spool-error gain, 1/s")
        derivative_cutoff: float = Field(70.0, gt=0.0, description="Hz, filter of x4d'")

    SIGNALS = {**VelocityCancellation.SIGNALS, "x4d": Signal("m", "spool", "x4d")}
    CUTOFFS = (*ForceController.CUTOFFS, "derivative_cutoff")

    def setup(self) -> None:
        super().setup()
        params, n, dt = self.params, self.n, self.dt
        self.spool_rate = Differentiator(params.derivative_cutoff, 1.0 / dt, n)
        self._x4d = np.zeros(n)

    def compiled(self) -> CompiledStep | None:
        """The same law compiled (:mod:`ehcli_builtin.compiled_steps`)."""
        return velocity_cancellation_step(self, "c1")

    def step(self, t: float, meas: Measurement, ref: ReferenceSample) -> np.ndarray:
        cancellation, e3 = self.cancellation_and_error(meas, ref)
        x4d = cancellation - self.params.K3 * e3
        e4 = meas.x_spool - x4d
        tau = self.plant.tau
        self._x4d = x4d
        # u = (tau/K) (x4/tau + x4d' - k4 e4): cancels the valve lag, spool error decays at k4
        return (
            tau / self.plant.K * (meas.x_spool / tau + self.spool_rate(x4d) - self.params.k4 * e4)
        )

    def signals(self) -> dict[str, np.ndarray]:
        return {**super().signals(), "x4d": self._x4d}
