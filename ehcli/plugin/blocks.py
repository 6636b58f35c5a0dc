"""Building blocks that controller plugins share, on arrays of cases.

- :class:`VelocitySource`: the velocity a controller feeds back, by the
  paper's filtered numerical differentiation or the true (simulated) state.
- :class:`SwitchedEstimate`: the variable-structure adaptation of eq. 24,
  one estimate per sign of the spool position.
- :class:`DesiredMotion`: the environment's motion under the desired force,
  ``m x_d'' + b x_d' + k x_d = F_d``, computed from the reference alone.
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
