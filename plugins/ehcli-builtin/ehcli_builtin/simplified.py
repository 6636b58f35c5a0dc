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

The laws are :mod:`ehcli_builtin.force_law`'s kernel, which both loops run;
the classes here hold their keys, signals and the blocks it is set up from.
"""

from pydantic import Field

from ehcli.api import CompiledStep, Differentiator, Signal, SwitchedEstimate

from .common import ForceController, ForceControllerParams
from .force_law import ForceLawController

__all__ = ["AlleyneC1", "AlleyneC2", "AlleyneC2FF"]


class VelocityCancellationParams(ForceControllerParams):
    """Keys shared by C1 and C2."""

    K3: float = Field(2.0e-11, gt=0.0, description="pressure-error gain, m/Pa")
    rho_K: float = Field(5.0e-8, ge=0.0, description="adaptation gain, 1/(m Pa)")
    Ka_pos0: float = Field(6.0e-4, description="initial K̂a+ (x_spool >= 0), s")
    Ka_neg0: float = Field(4.5e-4, description="initial K̂a- (x_spool < 0), s")
    Ka_min: float = Field(0.0, ge=0.0, description="projection floor of K̂a, s")
    Ka_max: float = Field(2.0e-3, gt=0.0, description="projection ceiling of K̂a, s")


class VelocityCancellation(ForceLawController):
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


class AlleyneC2(VelocityCancellation):
    """C2 (eq. 26): ``u = (K̂a x2 - K3 e3) / K``, the valve's dynamics ignored."""

    VARIANT = "c2"

    def compiled(self) -> CompiledStep | None:
        """The law for the compiled loop (:mod:`ehcli_builtin.force_law`)."""
        return self.compiled_step()


class AlleyneC2FF(AlleyneC2):
    """C2 with feedforward velocity cancellation (eq. 27): the desired velocity x2d,
    from the desired force through the known environment m, k, b, replaces x2."""

    SIGNALS = {**AlleyneC2.SIGNALS, "x2d": Signal("m/s", "velocity", "x2d")}
    VARIANT = "c2ff"
    compiled = AlleyneC2.compiled  # its own: a subclass runs compiled only when it says so


class AlleyneC1(VelocityCancellation):
    """C1 (eq. 25): desired spool position, then a spool-position loop through the valve model."""

    class Params(VelocityCancellationParams):
        k4: float = Field(600.0, gt=0.0, description="spool-error gain, 1/s")
        derivative_cutoff: float = Field(70.0, gt=0.0, description="Hz, filter of x4d'")

    SIGNALS = {**VelocityCancellation.SIGNALS, "x4d": Signal("m", "spool", "x4d")}
    CUTOFFS = (*ForceController.CUTOFFS, "derivative_cutoff")
    VARIANT = "c1"

    def setup(self) -> None:
        super().setup()
        params, n, dt = self.params, self.n, self.dt
        self.spool_rate = Differentiator(params.derivative_cutoff, 1.0 / dt, n)

    def compiled(self) -> CompiledStep | None:
        """The law for the compiled loop (:mod:`ehcli_builtin.force_law`)."""
        return self.compiled_step()
