"""The paper's force controllers' laws, written once, as one per-case compiled kernel.

:func:`_force_law` is the law of C2 (eq. 26), C2ff (eq. 27), C1 (eq. 25) and
the full backstepping controller (eq. 22), with what they share
(:mod:`.common`: the velocity, the desired pressure of eq. 23 with the
friction feedforward, its adapted magnitude and the outer force loop). Both
loops run it: the compiled loop calls it for each case and sample, and the
controllers' numpy ``step`` (:class:`ForceLawController`) calls it over the
batch through :meth:`~ehcli.plugin.compiled.ControllerKernel.each_case`. A law changed
here changes both.

The params, state and out rows are laid out by name (:class:`.rows.Row`):
``P``, ``S``, ``O`` and ``IN`` (the loop's ``CONTROLLER_INPUTS``) are their
offsets, :func:`force_law_rows` fills them from a controller after its
``setup()``.

The friction model's estimate sits in the middle of the law (at the
feedforward's velocity, which the law computes first). The compiled loop
calls the model's ``estimate_kernel``; a numpy ``step`` runs the kernel in
two phases, the motion (``PHASE_MOTION``: the velocity and the feedforward's
velocity), then the model's Python ``estimate`` at them, then the rest
(``PHASE_LAW``), so a friction model with no compiled estimate still runs.
"""

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ehcli.api import (
    DESIRED_MOTION_STATES,
    DIFFERENTIATOR_STATES,
    LOWPASS_COEFFICIENTS,
    LOWPASS_STATES,
    CompiledStep,
    FrictionModel,
    Measurement,
    ReferenceSample,
    controller_kernel,
    desired_motion_step,
    differentiator_step,
    friction_estimate,
    lowpass_step,
    pack_lowpass,
)

from .common import ForceController
from .rows import INPUTS, Row, pack_inputs

__all__ = ["ForceLawController", "force_law_rows"]

#: The params row: the plant, the shared keys, each variant's own, the filters.
PARAMS = Row(
    "ForceLawParams",
    [
        *("A", "K", "tau", "m", "k", "b", "Ps", "eps", "lam", "dt", "rate"),
        *("variant", "velocity", "feedforward", "feedforward_velocity"),
        *("feedforward_lead", "friction_margin", "force_loop", "Ki"),
        *("adapts_friction", "friction_gain", "friction_min_speed", "friction_holdoff"),
        *("friction_min", "friction_max"),
        # C1, C2, C2ff: K̂a's law (eq. 24-27)
        *("K3", "rho_K", "Ka_min", "Ka_max", "k4"),
        # full (eq. 22): its gains and adaptation
        *("k3", "coupling", "adaptation", "gamma_a", "gamma_c", "a_min", "a_max"),
        ("velocity_lp", LOWPASS_COEFFICIENTS),
        ("pressure_lp", LOWPASS_COEFFICIENTS),
        ("force_lp", LOWPASS_COEFFICIENTS),
        ("spool_lp", LOWPASS_COEFFICIENTS),
    ],
)
#: The state row: filters, integrators, estimates, and what the phases hand over.
STATE = Row(
    "ForceLawState",
    [
        ("velocity", DIFFERENTIATOR_STATES),
        ("pressure", LOWPASS_STATES),
        ("force_x", LOWPASS_STATES),
        ("force_v", DIFFERENTIATOR_STATES),
        ("force_a", DIFFERENTIATOR_STATES),
        ("desired", DESIRED_MOTION_STATES),
        ("desired_v", DESIRED_MOTION_STATES),
        ("spool", DIFFERENTIATOR_STATES),
        # the outer loop's integral; the switched estimate (K̂a or â, eq. 24); ĉ
        *("integral", "switched_pos", "switched_neg", "c_hat"),
        # the full law's trapezoidal adaptation: started, the last rate
        *("adapting", "previous_rate"),
        # the adapted friction magnitude θ̂ (FrictionMagnitudeEstimate)
        *("friction_scale", "sliding", "direction"),
        # the phase; the velocities and the friction shapes at them
        *("phase", "v", "v_ff", "shape_ff", "shape_v"),
    ],
)
#: The out row: the command, then the signals (the first five always written; the
#: rest only where the variant's signals list them, as ``out`` ends at the last).
OUT = Row(
    "ForceLawOut",
    [
        *("u", "x3d", "force_hat", "switched_pos", "switched_neg", "extra", "c_hat"),
        *("friction_hat", "friction_observed", "friction_scale"),
    ],
)
IN, P, S, O = INPUTS.at, PARAMS.at, STATE.at, OUT.at

#: ``variant``: C2 (eq. 26), C2ff (eq. 27), C1 (eq. 25), the full law (eq. 22)
VARIANTS = {"c2": 0.0, "c2ff": 1.0, "c1": 2.0, "full": 3.0}
C2FF, C1, FULL = VARIANTS["c2ff"], VARIANTS["c1"], VARIANTS["full"]
#: ``velocity``: VelocitySource's
VELOCITY = {"butterworth": 0.0, "kalman": 1.0, "true": 2.0}
BUTTERWORTH, KALMAN = VELOCITY["butterworth"], VELOCITY["kalman"]
#: ``feedforward_velocity``
FEEDFORWARD_VELOCITY = {"measured": 0.0, "desired": 1.0, "desired-sign": 2.0}
MEASURED, DESIRED_SIGN = FEEDFORWARD_VELOCITY["measured"], FEEDFORWARD_VELOCITY["desired-sign"]
#: ``feedforward``: off, through the model's estimate kernel, or a model whose
#: estimate is the contract's zero (no kernel to call)
FEEDFORWARD_OFF, FEEDFORWARD_KERNEL, FEEDFORWARD_ZERO = 0.0, 1.0, 2.0
#: ``adaptation`` of the full law
ADAPTATION = {"none": 0.0, "switched-a": 1.0, "gradient-c": 2.0}
ADAPT_NONE, ADAPT_SWITCHED = ADAPTATION["none"], ADAPTATION["switched-a"]
#: ``phase``: the whole law (the compiled loop), the motion alone, the rest
PHASE_WHOLE, PHASE_MOTION, PHASE_LAW = 0.0, 1.0, 2.0


@controller_kernel
def _force_law(
    t: float, inputs: Any, p: Any, s: Any, out: Any, estimate: int, friction_params: Any
) -> None:
    dt = p[P.dt]
    m, k, b = p[P.m], p[P.k], p[P.b]
    x_spool, F_d, dF_d = inputs[IN.x_spool], inputs[IN.F_d], inputs[IN.dF_d]
    feedforward = p[P.feedforward]
    if s[S.phase] != PHASE_LAW:
        # the velocity (VelocitySource)
        source = p[P.velocity]
        if source == BUTTERWORTH:
            v = differentiator_step(inputs[IN.x], p[P.rate], p, P.velocity_lp, s, S.velocity)
        elif source == KALMAN:
            v = inputs[IN.v_hat]
        else:
            v = inputs[IN.v_true]
        # the feedforward's velocity: v, or x2d(t + lead) ~ x2d + lead x2d'
        v_ff = v
        if feedforward != FEEDFORWARD_OFF and p[P.feedforward_velocity] != MEASURED:
            v_ff = desired_motion_step(F_d, dF_d, m, k, b, dt, s, S.desired)
            v_ff = v_ff + p[P.feedforward_lead] * s[S.desired + 3]
            if p[P.feedforward_velocity] == DESIRED_SIGN:
                v_ff = np.sign(v_ff) * np.abs(v)
        s[S.v], s[S.v_ff] = v, v_ff
        if s[S.phase] == PHASE_MOTION:
            return  # a numpy step evaluates the friction's shapes at v and v_ff
        # the friction model's shape at v_ff (feedforward) and at v (the adapted magnitude)
        s[S.shape_ff] = s[S.shape_v] = 0.0  # FEEDFORWARD_ZERO
        if feedforward == FEEDFORWARD_KERNEL:
            s[S.shape_ff] = friction_estimate(estimate, v_ff, friction_params)
            if p[P.adapts_friction] != 0.0:
                s[S.shape_v] = friction_estimate(estimate, v, friction_params)
    v, v_ff = s[S.v], s[S.v_ff]
    pressure = lowpass_step(inputs[IN.p_load], p, P.pressure_lp, s, S.pressure)
    # x3d = (F_d + kappa theta F^_f(v_ff) + Ki integral) / A  (eq. 23 and the outer loop)
    force = F_d
    friction_hat = 0.0
    if feedforward != FEEDFORWARD_OFF:
        friction_hat = p[P.friction_margin] * s[S.friction_scale] * s[S.shape_ff]
        force = force + friction_hat
    force_hat = 0.0
    if p[P.force_loop] != 0.0 or p[P.adapts_friction] != 0.0:
        if inputs[IN.has_estimator] != 0.0:
            force_hat = inputs[IN.force_hat]
        else:  # FilteredForceEstimate: F^ = m x'' + k x + b x' through one Butterworth
            x = inputs[IN.x]
            xv = differentiator_step(x, p[P.rate], p, P.force_lp, s, S.force_v)
            xf = lowpass_step(x, p, P.force_lp, s, S.force_x)
            xa = differentiator_step(xv, p[P.rate], p, P.force_lp, s, S.force_a)
            force_hat = m * xa + k * xf + b * xv
    if p[P.force_loop] != 0.0:
        force = force + p[P.Ki] * s[S.integral]
        s[S.integral] = s[S.integral] + (F_d - force_hat) * dt
    if p[P.adapts_friction] != 0.0:
        # FrictionMagnitudeEstimate.update: the observed friction A P_L - F^ against
        # the model's shape at the measured velocity, while sliding
        observed = p[P.A] * inputs[IN.p_load] - force_hat
        shape = s[S.shape_v]
        moving = np.abs(v) >= p[P.friction_min_speed]
        direction = np.sign(v) if moving else 0.0
        onward = moving and direction == s[S.direction]
        s[S.sliding] = s[S.sliding] + dt if onward else 0.0
        s[S.direction] = direction
        sliding = moving and s[S.sliding] >= p[P.friction_holdoff] and np.sign(v_ff) == direction
        scale = s[S.friction_scale]
        if sliding and shape != 0.0:
            ratio = np.minimum(np.maximum(observed / shape, p[P.friction_min]), p[P.friction_max])
            scale = scale + p[P.friction_gain] * (ratio - scale)
        s[S.friction_scale] = np.minimum(np.maximum(scale, p[P.friction_min]), p[P.friction_max])
        out[O.friction_hat] = friction_hat
        out[O.friction_observed] = observed
        out[O.friction_scale] = s[S.friction_scale]
    x3d = force / p[P.A]
    e3 = pressure - x3d
    out[O.x3d] = x3d
    out[O.force_hat] = force_hat
    variant = p[P.variant]
    if variant == FULL:
        # the full law (eq. 22), then â's (eq. 24) or ĉ's trapezoidal update
        # s = sqrt(max(Ps - sgn(x4) x3, eps)), x3 the filtered pressure; x3d' analytic, dF_d/dt / A
        root = np.sqrt(np.maximum(p[P.Ps] - np.sign(x_spool) * pressure, p[P.eps]))
        dx3d = dF_d / p[P.A]
        on_positive = x_spool >= 0.0
        a_hat = s[S.switched_pos] if on_positive else s[S.switched_neg]
        c_hat = s[S.c_hat]
        # x4d = (â x2 + lam x3 + x3d' - k3 e3) / (ĉ s)
        x4d = (a_hat * v + p[P.lam] * pressure + dx3d - p[P.k3] * e3) / (c_hat * root)
        e4 = x_spool - x4d
        tau = p[P.tau]
        rate = differentiator_step(x4d, p[P.rate], p, P.spool_lp, s, S.spool)
        # u = (tau/K) (x4/tau + x4d' - k4 e4 - (rho3/rho4) ĉ e3 s)
        coupling = p[P.coupling] * c_hat * e3 * root
        out[0] = tau / p[P.K] * (x_spool / tau + rate - p[P.k4] * e4 - coupling)
        adaptation = p[P.adaptation]
        if adaptation != ADAPT_NONE:
            # â' = -(rho3/rho_a) x2 e3, or ĉ' = gamma_c e3 s x4; the trapezoid on two samples
            if adaptation == ADAPT_SWITCHED:
                law = -p[P.gamma_a] * v * e3
            else:
                law = p[P.gamma_c] * e3 * root * x_spool
            previous = s[S.previous_rate] if s[S.adapting] != 0.0 else law
            increment = 0.5 * dt * (previous + law)
            s[S.adapting], s[S.previous_rate] = 1.0, law
            if adaptation == ADAPT_SWITCHED:
                positive = s[S.switched_pos] + (increment if on_positive else 0.0)
                negative = s[S.switched_neg] + (0.0 if on_positive else increment)
                s[S.switched_pos] = np.minimum(np.maximum(positive, p[P.a_min]), p[P.a_max])
                s[S.switched_neg] = np.minimum(np.maximum(negative, p[P.a_min]), p[P.a_max])
            else:
                s[S.c_hat] = np.maximum(c_hat + increment, 1.0)
        out[O.switched_pos] = s[S.switched_pos]
        out[O.switched_neg] = s[S.switched_neg]
        out[O.c_hat] = s[S.c_hat]
        out[O.extra] = x4d
        return
    # C2, C2ff, C1: K̂a x2 - K3 e3, with K̂a's switched law (eq. 24-27)
    if variant == C2FF:  # the desired velocity, a priori
        v_feedback = desired_motion_step(F_d, dF_d, m, k, b, dt, s, S.desired_v)
        out[O.extra] = v_feedback
    else:
        v_feedback = v
    # the switched estimate of the branch x4 is on (eq. 24), then its explicit Euler update
    on_positive = x_spool >= 0.0
    cancellation = (s[S.switched_pos] if on_positive else s[S.switched_neg]) * v_feedback
    increment = -p[P.rho_K] * v_feedback * e3 * dt
    positive = s[S.switched_pos] + (increment if on_positive else 0.0)
    negative = s[S.switched_neg] + (0.0 if on_positive else increment)
    s[S.switched_pos] = np.minimum(np.maximum(positive, p[P.Ka_min]), p[P.Ka_max])
    s[S.switched_neg] = np.minimum(np.maximum(negative, p[P.Ka_min]), p[P.Ka_max])
    if variant == C1:  # x4d, then the spool loop through the valve model
        x4d = cancellation - p[P.K3] * e3
        e4 = x_spool - x4d
        tau = p[P.tau]
        rate = differentiator_step(x4d, p[P.rate], p, P.spool_lp, s, S.spool)
        # u = (tau/K) (x4/tau + x4d' - k4 e4)
        out[0] = tau / p[P.K] * (x_spool / tau + rate - p[P.k4] * e4)
        out[O.extra] = x4d
    else:  # u = (K̂a x2 - K3 e3) / K
        out[0] = (cancellation - p[P.K3] * e3) / p[P.K]
    out[O.switched_pos] = s[S.switched_pos]
    out[O.switched_neg] = s[S.switched_neg]


def _feedforward_code(controller: ForceController) -> float:
    """``feedforward`` for a controller: off, through the model's estimate kernel, or zero."""
    if not controller.params.friction_feedforward:
        return FEEDFORWARD_OFF
    friction = type(controller.friction)
    if getattr(friction, "estimate_kernel", None) is not None:
        return FEEDFORWARD_KERNEL
    # the contract's own estimate is zero at every velocity: nothing to call; any other
    # estimate without a kernel runs in the numpy step alone (compiled() is None)
    return FEEDFORWARD_ZERO


def _compiles(controller: ForceController) -> bool:
    """Whether the compiled loop can run the law: the feedforward's estimate compiled too."""
    if not controller.params.friction_feedforward:
        return True
    friction = type(controller.friction)
    return (
        getattr(friction, "estimate_kernel", None) is not None
        or friction.estimate is FrictionModel.estimate
    )


@dataclass
class ForceLawRows:
    """A batch's rows for :func:`_force_law` (:func:`force_law_rows`)."""

    params: np.ndarray  # (n, PARAMS.width)
    state: np.ndarray  # (n, STATE.width), the initial state
    signals: tuple[tuple[str, int], ...]  # name, out slot: signals()'s, in its order


def _variant_values(controller: Any, variant: str) -> dict[str, Any]:
    """The params of the variant's own law, and its switched estimate's initial values."""
    params, plant = controller.params, controller.plant
    if variant == "full":
        return {
            "Ps": plant.Ps,
            "eps": plant.eps,
            "lam": plant.lam,
            "k3": params.k3,
            "k4": params.k4,
            "coupling": params.coupling,
            "adaptation": ADAPTATION[params.adaptation],
            "gamma_a": params.gamma_a,
            "gamma_c": params.gamma_c,
            "a_min": params.a_min,
            "a_max": params.a_max,
            "spool_lp": pack_lowpass(controller.spool_rate.lowpass),
        }
    return {
        "K3": params.K3,
        "rho_K": params.rho_K,
        "Ka_min": params.Ka_min,
        "Ka_max": params.Ka_max,
        "k4": getattr(params, "k4", 0.0),
        "spool_lp": pack_lowpass(
            getattr(controller, "spool_rate", controller.velocity.differentiator).lowpass
        ),
    }


def _signals(controller: Any, variant: str) -> tuple[tuple[str, int], ...]:
    """signals()'s names and out slots, in its order (the shared ones first)."""
    signals = [("x3d", O.x3d)]
    if controller.force_loop:
        signals.append(("force_hat", O.force_hat))
    if controller.adapts_friction:
        signals += [
            ("friction_hat", O.friction_hat),
            ("friction_observed", O.friction_observed),
            ("friction_scale", O.friction_scale),
        ]
    if variant == "full":
        signals += [
            ("a_hat_pos", O.switched_pos),
            ("a_hat_neg", O.switched_neg),
            ("c_hat", O.c_hat),
            ("x4d", O.extra),
        ]
        return tuple(signals)
    signals += [("Ka_pos", O.switched_pos), ("Ka_neg", O.switched_neg)]
    if variant in ("c2ff", "c1"):
        signals.append(("x2d" if variant == "c2ff" else "x4d", O.extra))
    return tuple(signals)


def force_law_rows(controller: Any, variant: str) -> ForceLawRows:
    """The params and initial state of a controller of ``variant`` after its ``setup()``.

    Parameters
    ----------
    controller : ForceController
        Its blocks (filters, the switched estimate, the friction magnitude)
        give the coefficients and the initial values.
    variant : {"c2", "c2ff", "c1", "full"}
    """
    params, plant, n, dt = controller.params, controller.plant, controller.n, controller.dt
    magnitude = controller.friction_magnitude
    values = {
        **dict(A=plant.A, K=plant.K, tau=plant.tau, m=plant.m, k=plant.k, b=plant.b),
        "dt": dt,
        "rate": 1.0 / dt,
        "variant": VARIANTS[variant],
        "velocity": VELOCITY[params.velocity],
        "feedforward": _feedforward_code(controller),
        "feedforward_velocity": FEEDFORWARD_VELOCITY[params.feedforward_velocity],
        "feedforward_lead": params.feedforward_lead,
        "friction_margin": params.friction_margin,
        "force_loop": float(controller.force_loop),
        "Ki": params.force_loop_Ki,
        "adapts_friction": float(controller.adapts_friction),
        "friction_gain": magnitude.gain,
        "friction_min_speed": magnitude.min_speed,
        "friction_holdoff": magnitude.holdoff,
        "friction_min": magnitude.lower,
        "friction_max": magnitude.upper,
        "velocity_lp": pack_lowpass(controller.velocity.differentiator.lowpass),
        "pressure_lp": pack_lowpass(controller.pressure_filter),
        "force_lp": pack_lowpass(controller.force_estimate.motion.position),
        **_variant_values(controller, variant),
    }
    switched = controller.a_hat if variant == "full" else controller.gain
    state = {
        "switched_pos": switched.positive,
        "switched_neg": switched.negative,
        # feedforward_scale: where the adapted magnitude starts
        "friction_scale": magnitude.scale,
        "c_hat": getattr(controller, "c_hat", 0.0),
    }
    return ForceLawRows(PARAMS.pack(n, values), STATE.pack(n, state), _signals(controller, variant))


class ForceLawController(ForceController):
    """A paper's force controller whose ``step`` runs :func:`_force_law` over the batch.

    Subclasses set :attr:`VARIANT` and build their blocks in ``setup()``; the
    rows are packed from them on the first step (or ``compiled()``).
    """

    #: which law of :func:`_force_law` (a key of VARIANTS)
    VARIANT: ClassVar[str]

    def setup(self) -> None:
        super().setup()
        self._rows: ForceLawRows | None = None
        self._inputs = np.zeros((self.n, INPUTS.width))
        self._out = np.zeros((self.n, OUT.width))

    def _law(self) -> ForceLawRows:
        if self._rows is None:
            self._rows = force_law_rows(self, self.VARIANT)
            self._state = self._rows.state.copy()
        return self._rows

    def step(self, t: float, meas: Measurement, ref: ReferenceSample) -> np.ndarray:
        rows = self._law()
        if self.params.velocity != "butterworth":
            self.velocity(meas)  # raises, saying why, when the measurement lacks it
        inputs, state, out = pack_inputs(meas, ref, self._inputs), self._state, self._out
        # the motion, the friction's shapes at its velocities in numpy, then the law
        state[:, S.phase] = PHASE_MOTION
        _force_law.each_case(t, inputs, rows.params, state, out)
        if self.params.friction_feedforward:
            state[:, S.shape_ff] = self.friction.estimate(state[:, S.v_ff].copy())
            if self.adapts_friction:
                state[:, S.shape_v] = self.friction.estimate(state[:, S.v].copy())
        state[:, S.phase] = PHASE_LAW
        _force_law.each_case(t, inputs, rows.params, state, out)
        return out[:, 0].copy()

    def signals(self) -> dict[str, np.ndarray]:
        return {name: self._out[:, slot].copy() for name, slot in self._law().signals}

    def compiled_step(self) -> CompiledStep | None:
        """The same law for the compiled loop; None when the friction's estimate is not compiled."""
        if not _compiles(self):
            return None
        rows = self._law()
        return CompiledStep(_force_law, rows.params.copy(), rows.state.copy(), rows.signals)
