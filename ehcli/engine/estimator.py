"""Force estimation without a load cell: F̂ = m x'' + k x + b x' (paper section 4).

The derivatives of the measured position come from a Kalman filter on a
kinematic model (filterpy), causal in the loop, with a Rauch-Tung-Striebel
smoother offline; or, as on the paper's rig, from numerical differentiation
through the 70 Hz Butterworth filter (causal), with its zero-phase version
(``filtfilt``) offline; or, with ``model = "hydraulic"``, from an extended
Kalman filter on the actuator's own equations that also reads the load
pressure, the spool and the command (:mod:`ehcli.engine.hydraulic_estimator`).

Models, state ``s`` of dimension d, measurement ``z = x + noise``:

- ``constant-acceleration``: s = [x, x', x''], d = 3
- ``constant-jerk``: s = [x, x', x'', x'''], d = 4

with filterpy's discrete white-noise process model
(``Q_discrete_white_noise(d, dt, var)``). ``var`` is given directly
(``process_noise``) or from a stated bandwidth f [Hz], the magnitude of the
filter's steady-state poles: a chain whose derivative of order d is driven
by white noise of density q = var/dt, measured with noise of density
r = R dt (variance R a sample), has poles of magnitude about
(q/r)^(1/(2d)) rad/s, so

    var = R (2 pi f)^(2d) dt^2

which puts them at f, to 1 %, at any sample rate (tests/test_estimator.py
measures them). Before ehcli 0.3 the formula had ``dt`` for ``dt^2``, which
put the poles at f dt^(-1/(2d)): an old value converts to the new as
f_new = f_old (1/dt)^(1/(2d)), 3.16 f at 1 kHz for constant-acceleration
(d = 3), 2.37 f for constant-jerk.

Batched over cases: cases that share the model and the noise levels share
the covariance and the gain, so those are computed once per group with
filterpy and only the states advance, in numpy, for the whole batch:

    s- = F s                   (predict)
    s  = s- + K_k (z - H s-)   (update, K_k the group's gain at sample k)

A missing measurement (NaN) is a predict-only step; it makes that case's
covariance its own, so from then on the case carries a private covariance,
propagated in numpy with the same (Joseph-form) equations as filterpy.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numba as nb
import numpy as np

from ehcli.config.tables import EstimatorTable, SensorsTable
from ehcli.engine.hydraulic_estimator import HydraulicEstimator
from ehcli.plugin.filters import ButterworthDerivatives
from ehcli.plugin.plant_params import PlantParams

if TYPE_CHECKING:
    from filterpy.kalman import KalmanFilter

    from ehcli.plugin.contracts import Measurement

__all__ = [
    "ButterworthEstimator",
    "Estimator",
    "HydraulicEstimator",
    "KalmanBank",
    "build_estimator",
    "kalman_predict",
    "kalman_update",
    "kinematic_model",
    "process_variance",
    "reference_filter",
]

_ORDER = {"constant-acceleration": 3, "constant-jerk": 4}
_CONVERGED = 1e-13  # relative change of the gain below which it counts as steady


def kinematic_model(order: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Transition matrix F (order x order) of the kinematic chain, and H (1 x order)."""
    F = np.eye(order)
    for power in range(1, order):
        F += np.diag(np.full(order - power, dt**power / np.prod(np.arange(1, power + 1))), power)
    H = np.zeros((1, order))
    H[0, 0] = 1.0
    return F, H


@nb.njit(cache=True, inline="always")
def kalman_predict(s, coefficients):
    """One case's prediction ``s- = F s``, in place: ``s_j <- s_j + sum_p c_p s_{j+p}``.

    ``s`` (d,) the state, ``coefficients`` (d,) ``c_p = dt^p / p!`` (F's upper
    diagonals, :attr:`KalmanBank.coefficients`). Ascending j reads the higher
    ``s_{j+p}`` before they are updated. The one prediction both loops run.
    """
    d = s.shape[0]
    for j in range(d):
        acc = s[j]
        for p in range(1, d - j):
            acc += coefficients[p] * s[j + p]
        s[j] = acc


@nb.njit(cache=True, inline="always")
def kalman_update(s, gain, z):
    """One case's update on its gain, in place: ``s <- s + K (z - s_0)``; ``gain`` (d,)."""
    innovation = z - s[0]
    for j in range(s.shape[0]):
        s[j] += gain[j] * innovation


@nb.njit(cache=True)
def _shared_gain_step(s, gains, z, coefficients):
    """One predict-update step of every case on its shared gain; returns new states.

    :func:`kalman_predict` then :func:`kalman_update`, case by case: the same
    operations, in the same order, as the numpy path and the compiled loop,
    so that a case's numbers do not depend on its batch.
    """
    out = s.copy()
    for i in range(s.shape[0]):
        kalman_predict(out[i], coefficients)
        kalman_update(out[i], gains[i], z[i])
    return out


def _initial_covariance(order: int, R: float) -> np.ndarray:
    # position from the first measurement; generous spreads on the derivatives
    return np.diag([R, 0.1**2, 10.0**2, 1000.0**2][:order])


def process_variance(table: EstimatorTable, order: int, R: float, dt: float) -> float:
    if table.process_noise is not None:
        return table.process_noise
    omega = 2.0 * np.pi * table.bandwidth
    # var = R (2 pi f)^(2d) dt^2: steady-state poles at f (module docstring)
    return R * omega ** (2 * order) * dt**2


def reference_filter(order: int, dt: float, R: float, var: float) -> KalmanFilter:
    """A filterpy KalmanFilter set up exactly as one case of :class:`KalmanBank`."""
    # filterpy imports scipy.stats (a second): only where a Kalman filter runs
    from filterpy.common import Q_discrete_white_noise
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=order, dim_z=1)
    kf.F, kf.H = kinematic_model(order, dt)
    kf.R = np.array([[R]])
    kf.Q = Q_discrete_white_noise(order, dt=dt, var=var)
    kf.P = _initial_covariance(order, R)
    return kf


class _GainSequence:
    """One group's gains and covariances over time, from filterpy, until they settle."""

    def __init__(self, order: int, dt: float, R: float, var: float, samples: int) -> None:
        kf = reference_filter(order, dt, R, var)
        gains: list[np.ndarray] = []
        posterior: list[np.ndarray] = []
        kf.x = np.zeros((order, 1))
        for k in range(samples):
            if k > 0:
                kf.predict()
            kf.update(np.array([[0.0]]))  # gains do not depend on the data
            gains.append(kf.K[:, 0].copy())
            posterior.append(kf.P.copy())
            if k > 10 and np.all(
                np.abs(gains[-1] - gains[-2]) <= _CONVERGED * np.abs(gains[-1]) + 1e-300
            ):
                break
        self.gains = np.array(gains)  # (L, d)
        self.posterior = np.array(posterior)  # (L, d, d)
        self.Q = kf.Q.copy()
        self.R = R

    def at(self, k: int) -> int:
        """Index into the sequence for sample k (the last one once settled)."""
        return min(k, len(self.gains) - 1)


class KalmanBank:
    """Kalman filters for a batch of cases, sharing gains within groups.

    Parameters
    ----------
    tables : list of EstimatorTable
        One per case (same model across the batch).
    position_noise : sequence of float
        [sensors] position_noise per case [m].
    dt : float
        Sample period [s].
    samples : int
        Length of the run (to size the stored history for smoothing).
    keep_history : bool
        Keep the filtered states and covariances for :meth:`smooth`.
    """

    def __init__(
        self,
        tables: Sequence[EstimatorTable],
        position_noise: Sequence[float],
        dt: float,
        samples: int,
        keep_history: bool = False,
    ) -> None:
        self.order = _ORDER[tables[0].model]
        self.dt = dt
        self.F, self.H = kinematic_model(self.order, dt)
        self.n = len(tables)
        sigma = [
            t.measurement_noise if t.measurement_noise is not None else max(s, 1e-9)
            for t, s in zip(tables, position_noise, strict=True)
        ]
        R = [float(s) ** 2 for s in sigma]
        var = [process_variance(t, self.order, r, dt) for t, r in zip(tables, R, strict=True)]
        keys = list(zip(R, var, strict=True))
        unique = list(dict.fromkeys(keys))
        self.groups = [_GainSequence(self.order, dt, r, q, samples) for r, q in unique]
        self.group_of = np.array([unique.index(key) for key in keys])
        self.R = np.array(R)
        self.Q = np.array([self.groups[g].Q for g in self.group_of])  # (n, d, d)
        self.s: np.ndarray | None = None  # (n, d), None before the first measurement
        self.k = 0
        self.private = np.zeros(self.n, dtype=bool)
        self.P_private = np.zeros((self.n, self.order, self.order))
        self._any_private = False
        self._fast_step: Callable[..., np.ndarray] | None = None
        #: F's first row, dt^p / p! for p = 0..d-1: ``s-_j = sum_p coefficients[p] s_{j+p}``
        self.coefficients = np.array([self.F[0, p] for p in range(self.order)])
        self._settled = max(len(g.gains) for g in self.groups) - 1
        self._steady_gains: np.ndarray | None = None
        self.keep_history = keep_history
        self.history_s: np.ndarray | None = (
            np.empty((samples, self.n, self.order)) if keep_history else None
        )
        # sample -> (mask, P copies) for cases gone private
        self.history_private_P: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _predict(self, s: np.ndarray) -> np.ndarray:
        """``F s`` for every case, elementwise (no BLAS), so that a case's numbers do not
        depend on how many cases share its batch: F[i, i+p] = dt^p / p!."""
        out = s.copy()
        for power in range(1, self.order):
            out[:, : self.order - power] += self.F[0, power] * s[:, power:]
        return out

    def _per_case(self, arrays_of_groups: list[np.ndarray], k: int) -> np.ndarray:
        """A per-group sequence's value at sample k, gathered for every case."""
        if len(self.groups) == 1:
            value = arrays_of_groups[0][self.groups[0].at(k)]
            return np.broadcast_to(value, (self.n, *value.shape))
        by_group = np.stack(
            [seq[group.at(k)] for seq, group in zip(arrays_of_groups, self.groups, strict=True)]
        )
        return by_group[self.group_of]

    def _gains(self, k: int) -> np.ndarray:
        """Every case's gain at sample k, shape (n, d); cached once all have settled."""
        if k >= self._settled:
            if self._steady_gains is None:
                self._steady_gains = np.ascontiguousarray(
                    self._per_case([g.gains for g in self.groups], k)
                )
            return self._steady_gains
        return self._per_case([g.gains for g in self.groups], k)

    def _shared_posterior(self, k: int) -> np.ndarray:
        return self._per_case([g.posterior for g in self.groups], k)

    #: estimates recorded a sample: x, x', x''
    width = 3

    def update(self, meas: Measurement, u: np.ndarray) -> np.ndarray:
        """:meth:`step` on the measured position; returns [x, x', x''], shape (n, 3)."""
        return self.step(meas.x)[:, :3]

    def step(self, z: np.ndarray) -> np.ndarray:
        """Advance with the position measurement z (shape (n,), NaN = missing).

        Returns the estimated state, shape (n, d): ``[x, x', x'', (x''')]``.
        """
        k = self.k
        if (
            self.s is not None
            and not self.keep_history
            and not self._any_private
            and not np.isnan(z.sum())
        ):
            # the common case: every case on its group's shared gain, nothing missing;
            # s- = F s, s = s- + K (z - H s-), compiled (one call instead of a dozen)
            z = np.ascontiguousarray(z, dtype=np.float64)  # the bound entry point's layout
            if self._fast_step is None:
                from ehcli.engine.kernels import bound_entry_point

                self._fast_step = bound_entry_point(
                    _shared_gain_step,
                    self.s,
                    np.ascontiguousarray(self._gains(k)),
                    z,
                    self.coefficients,
                )
            self.s = self._fast_step(
                self.s, np.ascontiguousarray(self._gains(k)), z, self.coefficients
            )
            self.k += 1
            return self.s
        missing = np.isnan(z)
        if self.s is None:
            self.s = np.zeros((self.n, self.order))
            self.s[:, 0] = np.where(missing, 0.0, z)
        else:
            self.s = self._predict(self.s)  # s- = F s
            if self.private.any():
                P = self.P_private[self.private]
                self.P_private[self.private] = (
                    self.F @ P @ self.F.T  # P- = F P F' + Q
                    + self.Q[self.private]
                )
        newly = missing & ~self.private
        if newly.any():
            # from here on these cases' covariance is their own
            prior = self._shared_prior(k) if k > 0 else self._initial(newly)
            self.P_private[newly] = prior[newly] if k > 0 else prior
            self.private |= newly
            self._any_private = True
        shared = ~self.private
        if shared.any():
            gains = self._gains(k)[shared]  # (m, d)
            innovation = z[shared] - self.s[shared, 0]  # y = z - H s-
            self.s[shared] += gains * innovation[:, None]  # s = s- + K y
        update = self.private & ~missing
        if update.any():
            P = self.P_private[update]  # (m, d, d)
            S = P[:, 0, 0] + self.R[update]  # S = H P H' + R
            K = P[:, :, 0] / S[:, None]  # K = P H' / S
            y = z[update] - self.s[update, 0]
            self.s[update] += K * y[:, None]
            I_KH = np.eye(self.order) - K[:, :, None] * self.H[None, :, :]
            # P = (I-KH) P (I-KH)' + K R K'  (stable form)
            self.P_private[update] = (
                I_KH @ P @ np.swapaxes(I_KH, 1, 2)
                + self.R[update, None, None] * K[:, :, None] * K[:, None, :]
            )
        if self.history_s is not None:  # keep_history
            self.history_s[k] = self.s
            if self.private.any():
                self.history_private_P[k] = (self.private.copy(), self.P_private.copy())
        self.k += 1
        return self.s

    def filled(self, samples: int, s: np.ndarray) -> None:
        """Take ``samples`` steps as done elsewhere: ``history_s`` filled, ``s`` (n, d) the last
        state (a compiled loop's), so that :meth:`smooth` runs on them."""
        self.k, self.s = samples, s

    def _initial(self, mask: np.ndarray) -> np.ndarray:
        return np.stack([_initial_covariance(self.order, r) for r in self.R[mask]])

    def _shared_prior(self, k: int) -> np.ndarray:
        return self.F @ self._shared_posterior(k - 1) @ self.F.T + self.Q

    def posterior_covariance(self, k: int) -> np.ndarray:
        """Filtered covariance of every case at sample k, shape (n, d, d)."""
        P = np.array(self._shared_posterior(k))
        if k in self.history_private_P:
            mask, private = self.history_private_P[k]
            P[mask] = private[mask]
        return P

    def smooth(self) -> np.ndarray:
        """RTS-smoothed states over the whole run, shape (samples, n, d).

        Backward pass, per case::

            C_k  = P_k F' (F P_k F' + Q)^-1
            s_k += C_k (s_{k+1} - F s_k)

        The gains C_k depend on the covariances only, shared within a group
        until a case goes private.
        """
        if self.history_s is None:
            raise RuntimeError("KalmanBank.smooth needs keep_history=True")
        xs = self.history_s[: self.k].copy()
        Ft = self.F.T
        for k in range(self.k - 2, -1, -1):
            P = self.posterior_covariance(k)  # (n, d, d)
            prior = self.F @ P @ Ft + self.Q
            C = P @ Ft @ np.linalg.inv(prior)
            xs[k] += np.einsum("nij,nj->ni", C, xs[k + 1] - xs[k] @ Ft)
        return xs


class ButterworthEstimator:
    """The paper's way: x, x', x'' by filtered numerical differentiation (causal).

    Offline, :meth:`smooth` differentiates the recorded position with the
    same filter run forwards and backwards (``scipy.signal.filtfilt``).
    """

    def __init__(
        self,
        tables: Sequence[EstimatorTable],
        dt: float,
        samples: int,
        keep_history: bool = False,
    ) -> None:
        n = len(tables)
        cutoff = np.array([t.cutoff for t in tables])
        rate = 1.0 / dt
        self.dt = dt
        self.cutoff = cutoff
        self.motion = ButterworthDerivatives(cutoff, rate, n)
        self.history_z: np.ndarray | None = np.empty((samples, n)) if keep_history else None
        self.k = 0

    #: estimates recorded a sample: x, x', x''
    width = 3

    def update(self, meas: Measurement, u: np.ndarray) -> np.ndarray:
        """:meth:`step` on the measured position; returns [x, x', x''], shape (n, 3)."""
        return self.step(meas.x)

    def step(self, z: np.ndarray) -> np.ndarray:
        """Estimated [x, x', x''] at this sample, shape (n, 3)."""
        if self.history_z is not None:
            self.history_z[self.k] = z
        self.k += 1
        return np.stack(self.motion(z), axis=1)

    def filled(self, samples: int) -> None:
        """Take ``samples`` steps as done elsewhere (``history_z`` filled), for :meth:`smooth`."""
        self.k = samples

    def smooth(self) -> np.ndarray:
        """Zero-phase [x, x', x''] over the run, shape (samples, n, 3)."""
        if self.history_z is None:
            raise RuntimeError("ButterworthEstimator.smooth needs keep_history=True")
        from scipy import signal  # here: scipy.signal takes a second to import

        z = self.history_z[: self.k]
        out = np.empty((z.shape[0], z.shape[1], 3))
        for i in range(z.shape[1]):
            b, a = signal.butter(2, self.cutoff[i], fs=1.0 / self.dt)
            x = signal.filtfilt(b, a, z[:, i])
            v = signal.filtfilt(b, a, np.gradient(z[:, i], self.dt))
            out[:, i] = np.column_stack([x, v, signal.filtfilt(b, a, np.gradient(v, self.dt))])
        return out


#: Any of the estimators: ``update(meas, u)`` gives the sample's estimates, ``width`` wide.
Estimator = KalmanBank | ButterworthEstimator | HydraulicEstimator


def build_estimator(
    tables: Sequence[EstimatorTable],
    sensors: Sequence[SensorsTable],
    plant: PlantParams,
    dt: float,
    samples: int,
    substeps: int,
) -> Estimator | None:
    """The estimator for a batch (None when ``model = "none"``).

    Parameters
    ----------
    tables, sensors : list of EstimatorTable, list of SensorsTable
        One of each per case (the same model across the batch).
    plant : PlantParams
        The batch's plant (the hydraulic model's parameters).
    dt : float
        Sample period [s].
    samples : int
        Length of the run [samples].
    substeps : int
        ``[experiment] substeps``: the hydraulic model's RK4 steps a period.
    """
    model = tables[0].model
    keep = any(t.smooth for t in tables)
    if model == "none":
        return None
    if model == "butterworth":
        return ButterworthEstimator(tables, dt, samples, keep)
    if model == "hydraulic":
        return HydraulicEstimator(tables, sensors, plant, dt, substeps)
    return KalmanBank(tables, [s.position_noise for s in sensors], dt, samples, keep)
