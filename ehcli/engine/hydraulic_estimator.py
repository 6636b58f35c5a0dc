"""The force estimate from the actuator's own model: an extended Kalman filter.

``[estimator] model = "hydraulic"`` (docs/model.md section 6). Where the
kinematic filters see the position only, this one runs the plant's equations
(docs/model.md section 1) with the command the valve was given, and corrects
them with every sensor: position, load pressure and (when measured) spool.
State, one row per case::

    s = [x, x', P_L, x_spool, d, theta+, theta-, F_c, sigma]

    x'       = v
    v'       = (-k x - b v + A P_L - F_f) / m,   F_f = d + F_c tanh(v / v_f) + sigma v
    P_L'     = -a v - lam P_L + theta c sqrt(max(Ps - sgn(x_spool) P_L, eps)) x_spool
               (theta, c: theta+ and c_pos for x_spool >= 0, theta- and c_neg below)
    x_spool' = (-x_spool + K sat(u)) / tau,            |x_spool| <= x4_max
    d' = w_d,  F_c' = w_F,  sigma' = w_sigma,  theta+-' = w_theta,  and w_P white on P_L'

The friction ``F_f`` is estimated with the motion: ``F_c`` the magnitude of a
Coulomb friction that reverses with the velocity over a width ``v_f`` [m/s]
(``friction_velocity``; steeper than the environment's damper, it holds the
mass still while the other forces are below F_c, as Karnopp's stick does),
``sigma`` a viscous coefficient [N s/m] (negative for a Stribeck drop), and
``d`` whatever force is left [N], each a random walk. ``theta+``, ``theta-``
are the ratios of the true flow gains (``c_pos``, ``c_neg``) to the model's:
the filter finds the valve's gains (and a wrong bulk modulus, which scales
the same flow) as the paper's switched adaptation does. The force on the
environment is

    F^ = A P^_L - F^_f = m a^ + k x^ + b v^,   a^ = (A P^_L - k x^ - b v^ - F^_f) / m

and ``friction_hat = F^_f`` is what it puts down to friction.

One step, at sample k with the command ``u_{k-1}`` held over the period before it:

- predict the state by the same fixed-step RK4 as the plant (``substeps`` a
  period, more when the friction's reversal is stiffer than a substep);
- predict the covariance ``P = Phi P Phi' + Q``, with ``Phi`` the transition
  of the equations linearised at the state the period starts from (the
  4th-order Taylor step of each substep, raised to the substeps) and
  ``Q = (Phi Qc Phi' + Qc) dt / 2``, ``Qc = diag(0, 0, q_P, 0, q_d, q_theta,
  q_theta, q_F, q_sigma)`` the noise densities (each key squared);
- update with each finite measurement in turn (position, pressure, spool;
  a NaN is skipped): ``K = P h / (h' P h + r)``, ``s += K (z - h' s)``,
  ``P = (I - K h') P (I - K h')' + r K K'`` (Joseph's form, written out).

The covariance and gain depend on the state, so every case carries its own;
a batch's cases are stepped by one compiled call, the same code the compiled
loop (:mod:`ehcli.engine.compiled_loop`) runs for each case, so both loops give
the same numbers.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numba as nb
import numpy as np

from ehcli.config.tables import ESTIMATOR_PLANT_KEYS, EstimatorTable, SensorsTable
from ehcli.plugin.plant_params import PLANT_PARAMETERS, PlantParams

__all__ = [
    "HYDRAULIC_OUTPUTS",
    "HYDRAULIC_STATES",
    "HydraulicEstimator",
    "hydraulic_plant",
    "hydraulic_settings",
    "hydraulic_step",
]

#: The filter's state, in order (docs/model.md section 6).
HYDRAULIC_STATES = ("x", "v", "p_load", "x_spool", "d", "theta_pos", "theta_neg", "F_c", "sigma")
#: What one step returns for each case, in order: the estimates and their units.
HYDRAULIC_OUTPUTS = {
    "x_hat": "m",
    "v_hat": "m/s",
    "a_hat": "m/s^2",
    "friction_hat": "N",
    "c_pos_hat": "Pa^0.5/(m s)",
    "c_neg_hat": "Pa^0.5/(m s)",
}
_NS = len(HYDRAULIC_STATES)
# columns of PlantParams.matrix (PLANT_PARAMETERS)
_M, _K, _B, _A, _PS, _AH, _LAM, _CP, _CN, _TAU, _KV, _UMAX, _X4MAX, _EPS = range(14)
# the settings row: measurement variances, noise densities, friction width, substeps, dt,
# and the viscous coefficient's noise density
_RX, _RP, _RS, _QP, _QD, _QT, _QF, _VF, _SUB, _DT, _QS = range(11)
_SETTINGS = 11
# the initial spreads (standard deviations) of what no sensor gives at the first sample
_V0, _D0, _THETA0, _F0, _S0 = 0.1, 100.0, 0.5, 100.0, 1000.0  # m/s, N, 1, N, N s/m
_WORK_ROWS = 6  # scratch matrices: J, M, term, product, Phi, power


@nb.njit(cache=True, inline="always")
def _derivatives(s, u, p, vf, out):
    """The model's right-hand side for the first four states (the others are constant)."""
    x, v, pl, xs = s[0], s[1], s[2], s[3]
    if xs >= 0.0:
        drop = p[_PS] - pl if xs > 0.0 else p[_PS]
        c = p[_CP] * s[5]
    else:
        drop = p[_PS] + pl
        c = p[_CN] * s[6]
    if drop < p[_EPS]:
        drop = p[_EPS]
    out[0] = v
    friction = s[4] + s[7] * np.tanh(v / vf) + s[8] * v
    out[1] = (-p[_K] * x - p[_B] * v + p[_A] * pl - friction) / p[_M]
    out[2] = -p[_AH] * v - p[_LAM] * pl + c * np.sqrt(drop) * xs
    out[3] = (-xs + p[_KV] * u) / p[_TAU]


@nb.njit(cache=True, inline="always")
def _jacobian(s, p, vf, J):
    """d(s')/ds at ``s``, shape (9, 9)."""
    for i in range(_NS):
        for j in range(_NS):
            J[i, j] = 0.0
    v, pl, xs = s[1], s[2], s[3]
    slope = np.tanh(v / vf)
    m = p[_M]
    J[0, 1] = 1.0
    J[1, 0] = -p[_K] / m
    J[1, 1] = (-p[_B] - s[7] * (1.0 - slope * slope) / vf - s[8]) / m
    J[1, 2] = p[_A] / m
    J[1, 4] = -1.0 / m
    J[1, 7] = -slope / m
    J[1, 8] = -v / m
    if xs >= 0.0:
        drop, c0, theta, column = p[_PS] - pl, p[_CP], s[5], 5
    else:
        drop, c0, theta, column = p[_PS] + pl, p[_CN], s[6], 6
    J[2, 1] = -p[_AH]
    if drop > p[_EPS]:
        root = np.sqrt(drop)
        J[2, 2] = -p[_LAM] - theta * c0 * abs(xs) / (2.0 * root)
    else:
        root = np.sqrt(p[_EPS])
        J[2, 2] = -p[_LAM]
    J[2, 3] = theta * c0 * root
    J[2, column] = c0 * root * xs
    J[3, 3] = -1.0 / p[_TAU]


# Only the first four states have dynamics: J's rows from 4 on are zero, so every
# transition is [[A, B], [0, I]] and only its first four rows are computed
# (under a fifth of the products of full 9 x 9 matrices).
_DYN = 4


@nb.njit(cache=True, inline="always")
def _multiply_transitions(a, b, out):
    """out = a b for transitions [[A, B], [0, I]]: the first four rows (the rest is I)."""
    for i in range(_DYN):
        for j in range(_NS):
            acc = a[i, j] if j >= _DYN else 0.0
            for q in range(_DYN):
                acc += a[i, q] * b[q, j]
            out[i, j] = acc


@nb.njit(cache=True, inline="always")
def _copy_rows(a, out):
    for i in range(_DYN):
        for j in range(_NS):
            out[i, j] = a[i, j]


@nb.njit(cache=True, inline="always")
def _transition(J, h, substeps, work):
    """Phi = M^substeps, M = sum_{o<=4} (h J)^o / o!; left in ``work[4]``."""
    M, term, product, Phi, power = work[1], work[2], work[3], work[4], work[5]
    for i in range(_NS):
        for j in range(_NS):
            identity = 1.0 if i == j else 0.0
            M[i, j] = identity
            Phi[i, j] = identity
            power[i, j] = identity
    for i in range(_DYN):
        for j in range(_NS):
            term[i, j] = h * J[i, j]
            M[i, j] += term[i, j]
    for order in range(2, 5):
        # term <- term J h / order: (h J)^order / order!
        for i in range(_DYN):
            for j in range(_NS):
                acc = 0.0
                for q in range(_DYN):
                    acc += term[i, q] * J[q, j]
                product[i, j] = acc
        for i in range(_DYN):
            for j in range(_NS):
                term[i, j] = product[i, j] * (h / order)
                M[i, j] += term[i, j]
    # binary powering: Phi = M^substeps
    _copy_rows(M, power)
    left = substeps
    while left > 0:
        if left & 1:
            _multiply_transitions(Phi, power, product)
            _copy_rows(product, Phi)
        left >>= 1
        if left > 0:
            _multiply_transitions(power, power, product)
            _copy_rows(product, power)


@nb.njit(cache=True, inline="always")
def _predict(s, P, u, p, settings, work, vec):
    """One period: the state by RK4, the covariance through Phi."""
    vf, dt = settings[_VF], settings[_DT]
    substeps = int(settings[_SUB])
    # a friction reversal stiffer than a substep would make RK4 unstable: keep
    # h F_c / (v_f m) <= 1 with more substeps
    stiff = dt * abs(s[7]) / (vf * p[_M])
    if stiff > substeps:
        substeps = int(np.ceil(stiff))
    h = dt / substeps
    umax = p[_UMAX]
    ui = min(max(u, -umax), umax)
    J = work[0]
    _jacobian(s, p, vf, J)
    _transition(J, h, substeps, work)
    Phi, product = work[4], work[3]
    # the state: classical RK4 over the substeps, the spool held within its stroke
    k1, k2, k3, k4, trial = vec[0], vec[1], vec[2], vec[3], vec[4]
    for j in range(_DYN, _NS):
        trial[j] = s[j]
    for _ in range(substeps):
        _derivatives(s, ui, p, vf, k1)
        for j in range(_DYN):
            trial[j] = s[j] + 0.5 * h * k1[j]
        _derivatives(trial, ui, p, vf, k2)
        for j in range(_DYN):
            trial[j] = s[j] + 0.5 * h * k2[j]
        _derivatives(trial, ui, p, vf, k3)
        for j in range(_DYN):
            trial[j] = s[j] + h * k3[j]
        _derivatives(trial, ui, p, vf, k4)
        for j in range(_DYN):
            s[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
        lim = p[_X4MAX]
        if s[3] > lim:
            s[3] = lim
        elif s[3] < -lim:
            s[3] = -lim
    # P = Phi P Phi' + (Phi Qc Phi' + Qc) dt / 2, Qc diagonal
    q = vec[5]
    for j in range(_NS):
        q[j] = 0.0
    q[2], q[4], q[5], q[6], q[7], q[8] = (
        settings[_QP],
        settings[_QD],
        settings[_QT],
        settings[_QT],
        settings[_QF],
        settings[_QS],
    )
    # product = Phi P (its rows from 4 on are P's)
    for i in range(_NS):
        for j in range(_NS):
            if i >= _DYN:
                product[i, j] = P[i, j]
                continue
            acc = 0.0
            for r in range(_NS):
                acc += Phi[i, r] * P[r, j]
            product[i, j] = acc
    for i in range(_NS):
        for j in range(i, _NS):
            if j >= _DYN:  # Phi's row j is the unit row: (Phi P Phi')_ij = (Phi P)_ij
                acc = product[i, j]
                noise = Phi[i, j] * q[j]
            else:
                acc = 0.0
                noise = 0.0
                for r in range(_NS):
                    acc += product[i, r] * Phi[j, r]
                    noise += Phi[i, r] * q[r] * Phi[j, r]
            if i == j:
                noise += q[i]
            value = acc + 0.5 * dt * noise
            P[i, j] = value
            P[j, i] = value


@nb.njit(cache=True, inline="always")
def _update(s, P, z, index, r, gain, column):
    """Joseph's update with the scalar measurement z of state ``index`` (variance r);
    ``gain`` and ``column`` are scratch rows."""
    S = P[index, index] + r
    for i in range(_NS):
        gain[i] = P[i, index] / S
    innovation = z - s[index]
    for i in range(_NS):
        s[i] += gain[i] * innovation
    # (I - K h') P (I - K h')' + r K K' = P - K p' - p K' + (h'P h + r) K K', p = P h
    for i in range(_NS):
        column[i] = P[i, index]
    for i in range(_NS):
        for j in range(i, _NS):
            value = P[i, j] - gain[i] * column[j] - column[i] * gain[j] + S * gain[i] * gain[j]
            P[i, j] = value
            P[j, i] = value


@nb.njit(cache=True, inline="always")
def hydraulic_step(s, P, zx, zp, zs, u, first, p, settings, work, vec, out):
    """One case's step: predict with the held command ``u`` [V], update with the readings.

    Parameters
    ----------
    s : ndarray, shape (9,)
        The state (:data:`HYDRAULIC_STATES`), updated in place.
    P : ndarray, shape (9, 9)
        Its covariance, updated in place.
    zx, zp, zs : float
        Position [m], load pressure [Pa] and spool [m] readings (NaN: missing).
    u : float
        The command the valve was given over the period before this sample [V].
    first : bool
        The first sample: the state starts from the readings, nothing is predicted.
    p : ndarray, shape (14,)
        The model's plant parameters (:data:`PLANT_PARAMETERS`' order).
    settings : ndarray, shape (11,)
        :func:`hydraulic_settings`' row.
    work : ndarray, shape (6, 9, 9); vec : ndarray, shape (6, 9)
        Scratch.
    out : ndarray, shape (6,)
        Set to :data:`HYDRAULIC_OUTPUTS`.
    """
    if first:
        for i in range(_NS):
            s[i] = 0.0
            for j in range(_NS):
                P[i, j] = 0.0
        s[0] = 0.0 if np.isnan(zx) else zx
        s[2] = 0.0 if np.isnan(zp) else zp
        s[3] = 0.0 if np.isnan(zs) else zs
        s[5] = 1.0
        s[6] = 1.0
        P[0, 0] = 1.0 if np.isnan(zx) else settings[_RX]
        P[1, 1] = _V0 * _V0
        P[2, 2] = p[_PS] * p[_PS] if np.isnan(zp) else settings[_RP]
        P[3, 3] = p[_X4MAX] * p[_X4MAX] if np.isnan(zs) else settings[_RS]
        P[4, 4] = _D0 * _D0
        P[5, 5] = _THETA0 * _THETA0
        P[6, 6] = _THETA0 * _THETA0
        P[7, 7] = _F0 * _F0
        P[8, 8] = _S0 * _S0
    else:
        _predict(s, P, u, p, settings, work, vec)
        gain, column = vec[0], vec[1]
        if not np.isnan(zx):
            _update(s, P, zx, 0, settings[_RX], gain, column)
        if not np.isnan(zp):
            _update(s, P, zp, 2, settings[_RP], gain, column)
        if not np.isnan(zs):
            _update(s, P, zs, 3, settings[_RS], gain, column)
    friction = s[4] + s[7] * np.tanh(s[1] / settings[_VF]) + s[8] * s[1]
    out[0] = s[0]
    out[1] = s[1]
    out[2] = (p[_A] * s[2] - p[_K] * s[0] - p[_B] * s[1] - friction) / p[_M]
    out[3] = friction
    out[4] = s[5] * p[_CP]
    out[5] = s[6] * p[_CN]


@nb.njit(cache=True)
def _step_all(s, P, zx, zp, zs, u, first, plant, settings, out):
    """:func:`hydraulic_step` for every case of a batch (the numpy loop's call)."""
    work = np.empty((_WORK_ROWS, _NS, _NS))
    vec = np.empty((6, _NS))
    for i in range(s.shape[0]):
        hydraulic_step(
            s[i], P[i], zx[i], zp[i], zs[i], u[i], first, plant[i], settings[i], work, vec, out[i]
        )


def hydraulic_plant(tables: Sequence[EstimatorTable], plant: PlantParams) -> np.ndarray:
    """The model's plant parameters per case, shape (n, 14): the plant's, with
    ``[estimator.plant]``'s values in their place."""
    matrix = plant.matrix.copy()
    for i, table in enumerate(tables):
        for key in ESTIMATOR_PLANT_KEYS:
            value = getattr(table.plant, key)
            if value is not None:
                matrix[i, PLANT_PARAMETERS.index(key)] = value
    return np.ascontiguousarray(matrix)


def hydraulic_settings(
    tables: Sequence[EstimatorTable], sensors: Sequence[SensorsTable], dt: float, substeps: int
) -> np.ndarray:
    """The settings row of every case, shape (n, 11).

    The measurement variances are the sensors' (position: ``measurement_noise``
    when given), floored at 1 nm, 1 Pa and 1 nm so that a noiseless sensor
    still leaves the update well posed; the noise densities are the keys squared.
    """
    rows = []
    for table, sensor in zip(tables, sensors, strict=True):
        position = table.measurement_noise or sensor.position_noise
        rows.append(
            [
                max(position, 1e-9) ** 2,
                max(sensor.pressure_noise, 1.0) ** 2,
                max(sensor.spool_noise, 1e-9) ** 2,
                table.flow_noise**2,
                table.force_noise**2,
                table.flow_gain_noise**2,
                table.friction_noise**2,
                table.friction_velocity,
                float(substeps),
                dt,
                table.viscous_noise**2,
            ]
        )
    return np.ascontiguousarray(rows, dtype=np.float64)


class HydraulicEstimator:
    """The ``hydraulic`` extended Kalman filter for a batch of cases (module docstring).

    Parameters
    ----------
    tables : list of EstimatorTable
        One per case.
    sensors : list of SensorsTable
        One per case: the measurement noises.
    plant : PlantParams
        The batch's plant (the model takes it, with ``[estimator.plant]`` over it).
    dt : float
        Sample period [s].
    substeps : int
        RK4 steps a period (``[experiment] substeps``, as the plant).
    """

    #: estimates recorded a sample: :data:`HYDRAULIC_OUTPUTS`
    width = len(HYDRAULIC_OUTPUTS)

    def __init__(
        self,
        tables: Sequence[EstimatorTable],
        sensors: Sequence[SensorsTable],
        plant: PlantParams,
        dt: float,
        substeps: int,
    ) -> None:
        self.n = len(tables)
        self.dt = dt
        self.plant = hydraulic_plant(tables, plant)
        self.settings = hydraulic_settings(tables, sensors, dt, substeps)
        self.s = np.zeros((self.n, _NS))
        self.P = np.zeros((self.n, _NS, _NS))
        self.out = np.zeros((self.n, self.width))
        self.k = 0

    def step(self, zx: np.ndarray, zp: np.ndarray, zs: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Advance every case one sample.

        Parameters
        ----------
        zx, zp, zs : ndarray, shape (n,)
            Position [m], load pressure [Pa], spool [m] readings (NaN: missing).
        u : ndarray, shape (n,)
            The command held over the period before this sample [V].

        Returns
        -------
        ndarray, shape (n, 6)
            :data:`HYDRAULIC_OUTPUTS`: x, x', x'', friction_hat, c_pos_hat, c_neg_hat.
        """
        _step_all(
            self.s,
            self.P,
            _contiguous(zx),
            _contiguous(zp),
            _contiguous(zs),
            _contiguous(u),
            self.k == 0,
            self.plant,
            self.settings,
            self.out,
        )
        self.k += 1
        return self.out

    def update(self, meas: Any, u: np.ndarray) -> np.ndarray:
        """:meth:`step` on a :class:`~ehcli.plugin.contracts.Measurement`."""
        return self.step(meas.x, meas.p_load, meas.x_spool, u)


def _contiguous(values: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(values, dtype=np.float64)
