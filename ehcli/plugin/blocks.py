"""Building blocks that controller plugins share, on arrays of cases.

- :class:`VelocitySource`: the velocity a controller feeds back, by the
  paper's filtered numerical differentiation or the true (simulated) state.
- :class:`SwitchedEstimate`: the variable-structure adaptation of eq. 24,
  one estimate per sign of the spool position.
- :class:`DesiredMotion`: the environment's motion under the desired force,
  ``m x_d'' + b x_d' + k x_d = F_d``, computed from the reference alone.
- :class:`FrictionMagnitudeEstimate`: the on-line magnitude of a friction
  model's estimate, adapted from the friction the measurements show.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Literal

import numpy as np

from ehcli.plugin.contracts import Measurement
from ehcli.plugin.filters import ButterworthDerivatives, Differentiator
from ehcli.plugin.motion import force_from_motion

__all__ = [
    "VELOCITY_SOURCES",
    "DesiredMotion",
    "FilteredForceEstimate",
    "FrictionMagnitudeEstimate",
    "SwitchedEstimate",
    "VelocityName",
    "VelocitySource",
]

#: The velocity sources a controller may take, for its ``Params``.
VelocityName = Literal["butterworth", "kalman", "true"]
VELOCITY_SOURCES = ("butterworth", "kalman", "true")


class VelocitySource:
    """The velocity [m/s] fed back by a controller, shape ``(n,)`` per sample.

    Parameters
    ----------
    source : {"butterworth", "kalman", "true"}
        ``butterworth``: numerical differentiation of the measured position
        through a 2nd-order Butterworth low-pass (paper section 4);
        ``kalman``: the estimator's v_hat (``[estimator]``);
        ``true``: the simulated true velocity, for analysis only.
    cutoff : float or ndarray
        Low-pass cut-off [Hz] for ``butterworth``.
    sample_rate : float
        [Hz]
    n : int
        Number of cases.
    """

    def __init__(self, source: str, cutoff: float | np.ndarray, sample_rate: float, n: int) -> None:
        if source not in VELOCITY_SOURCES:
            raise ValueError(f"velocity {source!r}: must be one of {', '.join(VELOCITY_SOURCES)}")
        self.source = source
        self.differentiator = Differentiator(cutoff, sample_rate, n)

    def __call__(self, meas: Measurement) -> np.ndarray:
        """Velocity at this sample."""
        if self.source == "true":
            if meas.v_true is None:
                raise ValueError("velocity = 'true' needs a simulated plant (no true state here)")
            return meas.v_true
        if self.source == "kalman":
            if meas.v_hat is None:
                raise ValueError(
                    "velocity = 'kalman' needs an estimator: set [estimator] model "
                    '= "constant-acceleration" (it is "none")'
                )
            return meas.v_hat
        return self.differentiator(meas.x)


class SwitchedEstimate:
    """Two estimates of one parameter, switched on the sign of the spool (eq. 24).

    ``positive`` is updated while x4 >= 0 and frozen otherwise; ``negative``
    while x4 < 0. The controller uses the one of the current branch.

    Parameters
    ----------
    positive, negative : float or ndarray, shape (n,)
        Initial estimates.
    n : int
        Number of cases.
    """

    def __init__(self, positive: float | np.ndarray, negative: float | np.ndarray, n: int) -> None:
        self.positive = np.array(np.broadcast_to(positive, (n,)), dtype=float)
        self.negative = np.array(np.broadcast_to(negative, (n,)), dtype=float)

    def current(self, x_spool: np.ndarray) -> np.ndarray:
        """The estimate of the branch ``x_spool`` is on."""
        return np.where(x_spool >= 0.0, self.positive, self.negative)

    def update(
        self,
        x_spool: np.ndarray,
        increment: np.ndarray,
        lower: float | np.ndarray = -np.inf,
        upper: float | np.ndarray = np.inf,
    ) -> None:
        """Add ``increment`` to the estimate of the active branch only.

        The result is projected onto ``[lower, upper]`` (parameter projection).

        Parameters
        ----------
        x_spool : ndarray, shape (n,)
            Spool position [m]: its sign picks the branch.
        increment : ndarray, shape (n,)
            Change of the active branch's estimate.
        lower, upper : float or ndarray, shape (n,)
            Projection bounds (default: none).
        """
        on_positive = x_spool >= 0.0
        positive = self.positive + np.where(on_positive, increment, 0.0)
        negative = self.negative + np.where(on_positive, 0.0, increment)
        for estimate in (positive, negative):
            np.maximum(estimate, lower, out=estimate)
            np.minimum(estimate, upper, out=estimate)
        self.positive, self.negative = positive, negative


class DesiredMotion:
    """Motion of the known environment under the desired force.

    Integrates ``m x_d'' + b x_d' + k x_d = F_d`` by RK4 at the controller
    rate, with F_d interpolated linearly over the period from its value and
    derivative, starting at rest in equilibrium with the first F_d. Depends
    on the reference only, so it can be computed a priori (paper eq. 27).

    Parameters
    ----------
    m, k, b : ndarray, shape (n,)
        Environment mass [kg], stiffness [N/m], damping [N s/m].
    dt : float
        Controller period [s].
    """

    def __init__(self, m: np.ndarray, k: np.ndarray, b: np.ndarray, dt: float) -> None:
        self.m, self.k, self.b, self.dt = m, k, b, dt
        #: x_d [m] and x_d' [m/s] at the next sample (None before the first :meth:`step`).
        self.position: np.ndarray | None = None
        self.velocity: np.ndarray | None = None
        #: x_d'' [m/s^2] at the sample of the last :meth:`step` (0.0 before the first).
        self.acceleration: float | np.ndarray = 0.0

    def _accel(self, x: np.ndarray, v: np.ndarray, force: np.ndarray) -> np.ndarray:
        return (force - self.k * x - self.b * v) / self.m

    def step(self, F_d: np.ndarray, dF_d: np.ndarray) -> np.ndarray:
        """Desired velocity [m/s] at this sample; then advance one period."""
        x, v, h = self.position, self.velocity, self.dt
        if x is None or v is None:  # the first sample: at rest, in equilibrium with F_d
            safe_k = np.where(self.k > 0.0, self.k, 1.0)
            x = np.where(self.k > 0.0, F_d / safe_k, 0.0)
            v = np.zeros_like(x)
        velocity_now = v
        f_mid, f_end = F_d + 0.5 * h * dF_d, F_d + h * dF_d
        a1 = self._accel(x, v, F_d)
        self.acceleration = a1
        a2 = self._accel(x + 0.5 * h * v, v + 0.5 * h * a1, f_mid)
        a3 = self._accel(x + 0.5 * h * (v + 0.5 * h * a1), v + 0.5 * h * a2, f_mid)
        a4 = self._accel(x + h * (v + 0.5 * h * a2), v + h * a3, f_end)
        self.position = x + h * v + h * h / 6.0 * (a1 + a2 + a3)
        self.velocity = v + h / 6.0 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        return velocity_now


class FilteredForceEstimate:
    """The paper's force estimate without a load cell, by filtered differentiation.

    ``F̂ = m x'' + k x + b x'`` (paper section 4), with x low-passed and its
    derivatives taken through the same 2nd-order Butterworth filter.

    Parameters
    ----------
    m, k, b : ndarray, shape (n,)
        Environment mass [kg], stiffness [N/m], damping [N s/m].
    cutoff : float or ndarray
        Filter cut-off [Hz].
    sample_rate : float
        [Hz]
    n : int
        Number of cases.
    """

    def __init__(
        self,
        m: np.ndarray,
        k: np.ndarray,
        b: np.ndarray,
        cutoff: float | np.ndarray,
        sample_rate: float,
        n: int,
    ) -> None:
        self.environment = SimpleNamespace(m=m, k=k, b=b)
        self.motion = ButterworthDerivatives(cutoff, sample_rate, n)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Force estimate [N] from the measured position [m] at this sample."""
        return force_from_motion(self.environment, *self.motion(x))


class FrictionMagnitudeEstimate:
    """The magnitude θ̂ of a friction model's shape, adapted on-line from the observed friction.

    The friction feedforward is ``F̂_f = θ̂ φ(v_ff)``, φ the friction model's
    own estimate. The friction acting on the mass shows in the measurements
    as ``y = A P_L − F̂`` (the pressure force less the force the motion
    implies, the paper's eq. 4), so while the mass slides, ``y ≈ θ φ(v)`` for
    the true magnitude θ, and θ̂ follows the normalized gradient law

        θ̂' = λ φ (r φ − θ̂ φ) / φ² = λ (r − θ̂),   r = clip(y / φ, lower, upper),

    while the mass slides (below), θ̂' = 0 otherwise, θ̂ projected onto
    ``[lower, upper]``. With ``V = (θ − θ̂)² / 2`` and ``y = θ φ + n`` (n the
    observation's error), ``V' = −λ θ̃ (r − θ̂)``: without error V decays at
    2λ, with it θ̃ enters the ball ``|θ̃| <= max|n / φ|``; when θ lies in the
    bounds, clipping r and projecting θ̂ bring both closer to θ, so neither
    increases V. Between samples the law is integrated exactly with r held
    (``θ̂ += (1 − exp(−λ dt)) (r − θ̂)``), stable at any rate and period.

    "Slides" is: ``|v| >= v_min`` (below, the mass may stick and the model's
    shape does not hold), one way for ``holdoff`` seconds already, and the
    feedforward's velocity ``v_ff`` of the same sign as v. Around a reversal
    the friction steps and the force estimate F̂ (a filter of the measured
    position) lags the step in acceleration, so ``y`` is off by tens of
    newtons: from when the reference has turned (v_ff's sign, ahead of the
    mass) until the mass has slid the new way for the hold-off.

    Parameters
    ----------
    initial : float or ndarray, shape (n,)
        θ̂ at the start [-] (the magnitude the feedforward assumes).
    rate : float or ndarray, shape (n,)
        λ [1/s]; 0 freezes θ̂.
    min_speed : float or ndarray, shape (n,)
        v_min [m/s].
    holdoff : float or ndarray, shape (n,)
        [s] of sliding one way before θ̂ adapts.
    lower, upper : float or ndarray, shape (n,)
        Bounds of θ̂ and of each sample's ratio r [-].
    dt : float
        Controller period [s].
    n : int
        Number of cases.
    """

    def __init__(
        self,
        initial: float | np.ndarray,
        rate: float | np.ndarray,
        min_speed: float | np.ndarray,
        holdoff: float | np.ndarray,
        lower: float | np.ndarray,
        upper: float | np.ndarray,
        dt: float,
        n: int,
    ) -> None:
        #: θ̂ [-], shape (n,)
        self.scale = np.array(np.broadcast_to(initial, (n,)), dtype=float)
        #: 1 − exp(−λ dt): the share of the gap closed a sample, shape (n,)
        self.gain = np.array(np.broadcast_to(1.0 - np.exp(-np.asarray(rate) * dt), (n,)))
        self.min_speed, self.holdoff, self.lower, self.upper = (
            np.broadcast_to(np.asarray(value, dtype=float), (n,))
            for value in (min_speed, holdoff, lower, upper)
        )
        self.dt = dt
        #: [s] slid one way at |v| >= v_min so far, shape (n,)
        self.sliding_time = np.zeros(n)
        #: sgn(v) of the last sample, 0 when it was below v_min, shape (n,)
        self.direction = np.zeros(n)

    def update(
        self, observed: np.ndarray, shape: np.ndarray, v: np.ndarray, v_ff: np.ndarray
    ) -> None:
        """Advance θ̂ one sample.

        Parameters
        ----------
        observed : ndarray, shape (n,)
            The friction the measurements show, ``A P_L − F̂`` [N].
        shape : ndarray, shape (n,)
            φ(v): the friction model's estimate at the measured velocity [N].
        v : ndarray, shape (n,)
            The measured velocity [m/s].
        v_ff : ndarray, shape (n,)
            The velocity the feedforward is taken at [m/s] (v itself, or the
            desired velocity).
        """
        moving = np.abs(v) >= self.min_speed
        direction = np.where(moving, np.sign(v), 0.0)
        onward = moving & (direction == self.direction)
        self.sliding_time = np.where(onward, self.sliding_time + self.dt, 0.0)
        self.direction = direction
        sliding = moving & (self.sliding_time >= self.holdoff) & (np.sign(v_ff) == direction)
        adapting = sliding & (shape != 0.0)
        ratio = observed / np.where(adapting, shape, 1.0)
        ratio = np.minimum(np.maximum(ratio, self.lower), self.upper)
        adapted = np.where(adapting, self.scale + self.gain * (ratio - self.scale), self.scale)
        self.scale = np.minimum(np.maximum(adapted, self.lower), self.upper)
