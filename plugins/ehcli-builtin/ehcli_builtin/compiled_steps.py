"""Compiled steps of the paper's controllers: the numpy ``step`` of
:mod:`.simplified` (C1, C2, C2ff) and :mod:`.pi`, one case at a time in numba.

Each kernel repeats its numpy twin's arithmetic in the same order, block by
block (:mod:`.common`'s desired pressure with the adapted friction magnitude
of ``ehcli.api.FrictionMagnitudeEstimate``, the switched K̂a of eq. 24, the
filters), so both give the same numbers; ``ehcli.api.check_compiled_step``
compares them (tests/test_compiled_loop.py, tests/test_friction_adaptation.py).
The params and state rows are laid out by the ``P_*`` and ``S_*`` offsets
below.
"""

from typing import Any

import numpy as np

from ehcli.api import (
    DESIRED_MOTION_STATES,
    DIFFERENTIATOR_STATES,
    LOWPASS_COEFFICIENTS,
    LOWPASS_STATES,
    CompiledStep,
    FrictionModel,
    controller_kernel,
    desired_motion_step,
    differentiator_step,
    friction_estimate,
    lowpass_step,
    pack_lowpass,
)

__all__ = ["pi_step", "velocity_cancellation_step"]

# CONTROLLER_INPUTS, by position
_X, _P, _XS, _XH, _VH, _AH, _FH, _HAS, _VT, _FD, _DFD = range(11)

# --- C1, C2, C2ff: params row --------------------------------------------------
(
    P_A, P_K, P_TAU, P_M, P_KS, P_B, P_DT, P_RATE, P_VELOCITY, P_FF, P_FF_MODE, P_FF_SCALE,
    P_FF_LEAD, P_FORCE_LOOP, P_KI, P_K3, P_RHO, P_KA_MIN, P_KA_MAX, P_VARIANT, P_K4,
    P_FR_ADAPT, P_FR_GAIN, P_FR_MIN_SPEED, P_FR_HOLDOFF, P_FR_MIN, P_FR_MAX, P_FR_MARGIN,
) = range(28)  # fmt: skip
P_VELOCITY_LP = 28
P_PRESSURE_LP = P_VELOCITY_LP + LOWPASS_COEFFICIENTS
P_FORCE_LP = P_PRESSURE_LP + LOWPASS_COEFFICIENTS
P_SPOOL_LP = P_FORCE_LP + LOWPASS_COEFFICIENTS
_P_WIDTH = P_SPOOL_LP + LOWPASS_COEFFICIENTS
# state row
S_VELOCITY = 0
S_PRESSURE = S_VELOCITY + DIFFERENTIATOR_STATES
S_FORCE_X = S_PRESSURE + LOWPASS_STATES
S_FORCE_V = S_FORCE_X + LOWPASS_STATES
S_FORCE_A = S_FORCE_V + DIFFERENTIATOR_STATES
S_DESIRED = S_FORCE_A + DIFFERENTIATOR_STATES
S_DESIRED_V = S_DESIRED + DESIRED_MOTION_STATES
S_SPOOL = S_DESIRED_V + DESIRED_MOTION_STATES
S_INTEGRAL = S_SPOOL + DIFFERENTIATOR_STATES
S_KA_POS = S_INTEGRAL + 1
S_KA_NEG = S_KA_POS + 1
S_FR_SCALE = S_KA_NEG + 1
S_FR_SLIDING = S_FR_SCALE + 1
S_FR_DIRECTION = S_FR_SLIDING + 1
_S_WIDTH = S_FR_DIRECTION + 1
# out slots
O_X3D, O_FORCE_HAT, O_KA_POS, O_KA_NEG, O_EXTRA = 1, 2, 3, 4, 5
O_FRICTION_HAT, O_FRICTION_OBSERVED, O_FRICTION_SCALE = 6, 7, 8

VELOCITY_CODES = {"butterworth": 0.0, "kalman": 1.0, "true": 2.0}
FEEDFORWARD_CODES = {"measured": 0.0, "desired": 1.0, "desired-sign": 2.0}
#: variant -> code: C2 (eq. 26), C2ff (eq. 27), C1 (eq. 25)
VARIANTS = {"c2": 0.0, "c2ff": 1.0, "c1": 2.0}
#: P_FF: the feedforward off, on through the model's estimate kernel, or on with a
#: model whose estimate is the contract's zero (no kernel to call)
FEEDFORWARD_OFF, FEEDFORWARD_KERNEL, FEEDFORWARD_ZERO = 0.0, 1.0, 2.0


@controller_kernel
def _velocity_cancellation(
    t: float, inputs: Any, p: Any, s: Any, out: Any, estimate: int, friction_params: Any
) -> None:
    dt = p[P_DT]
    m, k, b = p[P_M], p[P_KS], p[P_B]
    x_spool, F_d, dF_d = inputs[_XS], inputs[_FD], inputs[_DFD]
    # the velocity (VelocitySource)
    source = p[P_VELOCITY]
    if source == 0.0:
        v = differentiator_step(inputs[_X], p[P_RATE], p, P_VELOCITY_LP, s, S_VELOCITY)
    elif source == 1.0:
        v = inputs[_VH]
    else:
        v = inputs[_VT]
    pressure = lowpass_step(inputs[_P], p, P_PRESSURE_LP, s, S_PRESSURE)
    # x3d = (F_d + theta F^_f(v_ff) + Ki integral) / A  (eq. 23 and the outer loop)
    force = F_d
    friction_hat = 0.0
    v_ff = v
    if p[P_FF] != FEEDFORWARD_OFF:
        if p[P_FF_MODE] != 0.0:
            v_ff = desired_motion_step(F_d, dF_d, m, k, b, dt, s, S_DESIRED)
            v_ff = v_ff + p[P_FF_LEAD] * s[S_DESIRED + 3]
            if p[P_FF_MODE] == 2.0:
                v_ff = np.sign(v_ff) * np.abs(v)
        # theta: feedforward_scale, or its adapted value (FrictionMagnitudeEstimate)
        shape_ff = 0.0  # FEEDFORWARD_ZERO
        if p[P_FF] == FEEDFORWARD_KERNEL:
            shape_ff = friction_estimate(estimate, v_ff, friction_params)
        friction_hat = p[P_FR_MARGIN] * s[S_FR_SCALE] * shape_ff
        force = force + friction_hat
    force_hat = 0.0
    if p[P_FORCE_LOOP] != 0.0 or p[P_FR_ADAPT] != 0.0:
        if inputs[_HAS] != 0.0:
            force_hat = inputs[_FH]
        else:  # FilteredForceEstimate: F^ = m x'' + k x + b x' through one Butterworth
            x = inputs[_X]
            xv = differentiator_step(x, p[P_RATE], p, P_FORCE_LP, s, S_FORCE_V)
            xf = lowpass_step(x, p, P_FORCE_LP, s, S_FORCE_X)
            xa = differentiator_step(xv, p[P_RATE], p, P_FORCE_LP, s, S_FORCE_A)
            force_hat = m * xa + k * xf + b * xv
    if p[P_FORCE_LOOP] != 0.0:
        force = force + p[P_KI] * s[S_INTEGRAL]
        s[S_INTEGRAL] = s[S_INTEGRAL] + (F_d - force_hat) * dt
    if p[P_FR_ADAPT] != 0.0:
        # FrictionMagnitudeEstimate.update: the observed friction A P_L - F^ against
        # the model's shape at the measured velocity, while sliding
        observed = p[P_A] * inputs[_P] - force_hat
        shape = 0.0  # FEEDFORWARD_ZERO
        if p[P_FF] == FEEDFORWARD_KERNEL:
            shape = friction_estimate(estimate, v, friction_params)
        moving = np.abs(v) >= p[P_FR_MIN_SPEED]
        direction = np.sign(v) if moving else 0.0
        onward = moving and direction == s[S_FR_DIRECTION]
        s[S_FR_SLIDING] = s[S_FR_SLIDING] + dt if onward else 0.0
        s[S_FR_DIRECTION] = direction
        sliding = moving and s[S_FR_SLIDING] >= p[P_FR_HOLDOFF] and np.sign(v_ff) == direction
        scale = s[S_FR_SCALE]
        if sliding and shape != 0.0:
            ratio = np.minimum(np.maximum(observed / shape, p[P_FR_MIN]), p[P_FR_MAX])
            scale = scale + p[P_FR_GAIN] * (ratio - scale)
        s[S_FR_SCALE] = np.minimum(np.maximum(scale, p[P_FR_MIN]), p[P_FR_MAX])
        # (the slots exist only when the signals are recorded: CompiledStep.outputs)
        out[O_FRICTION_HAT] = friction_hat
        out[O_FRICTION_OBSERVED] = observed
        out[O_FRICTION_SCALE] = s[S_FR_SCALE]
    x3d = force / p[P_A]
    e3 = pressure - x3d
    variant = p[P_VARIANT]
    if variant == 1.0:  # C2ff: the desired velocity, a priori
        v_feedback = desired_motion_step(F_d, dF_d, m, k, b, dt, s, S_DESIRED_V)
        out[O_EXTRA] = v_feedback
    else:
        v_feedback = v
    # the switched estimate of the branch x4 is on (eq. 24), then its update
    on_positive = x_spool >= 0.0
    cancellation = (s[S_KA_POS] if on_positive else s[S_KA_NEG]) * v_feedback
    increment = -p[P_RHO] * v_feedback * e3 * dt
    positive = s[S_KA_POS] + (increment if on_positive else 0.0)
    negative = s[S_KA_NEG] + (0.0 if on_positive else increment)
    s[S_KA_POS] = np.minimum(np.maximum(positive, p[P_KA_MIN]), p[P_KA_MAX])
    s[S_KA_NEG] = np.minimum(np.maximum(negative, p[P_KA_MIN]), p[P_KA_MAX])
    if variant == 2.0:  # C1: x4d, then the spool loop through the valve model
        x4d = cancellation - p[P_K3] * e3
        e4 = x_spool - x4d
        tau = p[P_TAU]
        rate = differentiator_step(x4d, p[P_RATE], p, P_SPOOL_LP, s, S_SPOOL)
        out[0] = tau / p[P_K] * (x_spool / tau + rate - p[P_K4] * e4)
        out[O_EXTRA] = x4d
    else:
        out[0] = (cancellation - p[P_K3] * e3) / p[P_K]
    out[O_X3D] = x3d
    out[O_FORCE_HAT] = force_hat
    out[O_KA_POS] = s[S_KA_POS]
    out[O_KA_NEG] = s[S_KA_NEG]


def _column(value: Any, n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(value, dtype=float), (n,))


def _feedforward_code(controller: Any) -> float | None:
    """P_FF for a controller after its ``setup()``; None when the feedforward is on
    and the friction model has no ``estimate_kernel`` (but an estimate of its own)."""
    if not controller.params.friction_feedforward:
        return FEEDFORWARD_OFF
    friction = type(controller.friction)
    if getattr(friction, "estimate_kernel", None) is not None:
        return FEEDFORWARD_KERNEL
    # the contract's own estimate is zero at every velocity: nothing to call
    return FEEDFORWARD_ZERO if friction.estimate is FrictionModel.estimate else None


def velocity_cancellation_step(controller: Any, variant: str) -> CompiledStep | None:
    """The compiled step of a C1, C2 or C2ff controller after its ``setup()``.

    None when friction feedforward is on and the friction model has no
    ``estimate_kernel`` (the numpy step then runs).
    """
    params, plant, n = controller.params, controller.plant, controller.n
    feedforward = _feedforward_code(controller)
    if feedforward is None:
        return None
    rate = 1.0 / controller.dt
    magnitude = controller.friction_magnitude
    columns = np.zeros((n, _P_WIDTH))
    scalars = {
        P_A: plant.A, P_K: plant.K, P_TAU: plant.tau, P_M: plant.m, P_KS: plant.k, P_B: plant.b,
        P_DT: controller.dt, P_RATE: rate,
        P_VELOCITY: VELOCITY_CODES[params.velocity],
        P_FF: feedforward,
        P_FF_MODE: FEEDFORWARD_CODES[params.feedforward_velocity],
        # feedforward_scale: where the state's S_FR_SCALE starts
        P_FF_SCALE: params.feedforward_scale, P_FF_LEAD: params.feedforward_lead,
        P_FORCE_LOOP: float(controller.force_loop), P_KI: params.force_loop_Ki,
        P_K3: params.K3, P_RHO: params.rho_K, P_KA_MIN: params.Ka_min, P_KA_MAX: params.Ka_max,
        P_VARIANT: VARIANTS[variant], P_K4: getattr(params, "k4", 0.0),
        P_FR_ADAPT: float(controller.adapts_friction), P_FR_GAIN: magnitude.gain,
        P_FR_MIN_SPEED: magnitude.min_speed, P_FR_HOLDOFF: magnitude.holdoff,
        P_FR_MIN: magnitude.lower,
        P_FR_MAX: magnitude.upper, P_FR_MARGIN: params.friction_margin,
    }  # fmt: skip
    for at, value in scalars.items():
        columns[:, at] = _column(value, n)
    filters = {
        P_VELOCITY_LP: controller.velocity.differentiator.lowpass,
        P_PRESSURE_LP: controller.pressure_filter,
        P_FORCE_LP: controller.force_estimate.motion.position,
        P_SPOOL_LP: getattr(controller, "spool_rate", controller.velocity.differentiator).lowpass,
    }
    for at, lowpass in filters.items():
        columns[:, at : at + LOWPASS_COEFFICIENTS] = pack_lowpass(lowpass)
    state = np.zeros((n, _S_WIDTH))
    state[:, S_KA_POS] = controller.gain.positive
    state[:, S_KA_NEG] = controller.gain.negative
    state[:, S_FR_SCALE] = magnitude.scale
    signals = [("x3d", O_X3D)]
    if controller.force_loop:
        signals.append(("force_hat", O_FORCE_HAT))
    if controller.adapts_friction:
        signals += [
            ("friction_hat", O_FRICTION_HAT),
            ("friction_observed", O_FRICTION_OBSERVED),
            ("friction_scale", O_FRICTION_SCALE),
        ]
    signals += [("Ka_pos", O_KA_POS), ("Ka_neg", O_KA_NEG)]
    if variant == "c2ff":
        signals.append(("x2d", O_EXTRA))
    elif variant == "c1":
        signals.append(("x4d", O_EXTRA))
    return CompiledStep(_velocity_cancellation, columns, state, tuple(signals))


# --- PI: params row, state row --------------------------------------------------
_PI_A, _PI_KP, _PI_KI, _PI_UMAX, _PI_DT, _PI_LP = 0, 1, 2, 3, 4, 5
_PI_WIDTH = _PI_LP + LOWPASS_COEFFICIENTS
_PI_S_LP, _PI_S_INTEGRAL = 0, LOWPASS_STATES


@controller_kernel
def _pi(
    t: float, inputs: Any, p: Any, s: Any, out: Any, estimate: int, friction_params: Any
) -> None:
    # e = F_d - A p_load (filtered),  u = Kp e + Ki integral
    error = inputs[_FD] - p[_PI_A] * lowpass_step(inputs[_P], p, _PI_LP, s, _PI_S_LP)
    u = p[_PI_KP] * error + p[_PI_KI] * s[_PI_S_INTEGRAL]
    u_max = p[_PI_UMAX]
    winding_up = (u >= u_max and error > 0.0) or (u <= -u_max and error < 0.0)
    # conditional integration: frozen while saturated in the winding direction
    s[_PI_S_INTEGRAL] = s[_PI_S_INTEGRAL] + (0.0 if winding_up else error * p[_PI_DT])
    out[0] = u
    out[1] = error
    out[2] = s[_PI_S_INTEGRAL]


def pi_step(controller: Any) -> CompiledStep:
    """The compiled step of a ``pi`` controller after its ``setup()``."""
    params, plant, n = controller.params, controller.plant, controller.n
    columns = np.zeros((n, _PI_WIDTH))
    for at, value in {
        _PI_A: plant.A,
        _PI_KP: params.Kp,
        _PI_KI: params.Ki,
        _PI_UMAX: plant.u_max,
        _PI_DT: controller.dt,
    }.items():
        columns[:, at] = _column(value, n)
    columns[:, _PI_LP : _PI_LP + LOWPASS_COEFFICIENTS] = pack_lowpass(controller.pressure_filter)
    state = np.zeros((n, _PI_S_INTEGRAL + 1))
    return CompiledStep(_pi, columns, state, (("error", 1), ("integral", 2)))
