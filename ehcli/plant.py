"""The valve-controlled cylinder on a mass-spring-damper (MODEL.md section 1).

States, one row per case, shape ``(n, 4)``: ``x1`` piston position [m],
``x2`` velocity [m/s], ``x3`` load pressure P_L = P1 - P2 [Pa], ``x4`` spool
position [m]. Input: valve command ``u`` [V], held constant over a controller
period (zero-order hold).

    x1' = x2
    x2' = (-k x1 - b x2 + A x3 - F_f) / m
    x3' = -a x2 - lam x3 + c(x4) sqrt(max(Ps - sgn(x4) x3, eps)) x4
    x4' = (-x4 + K sat(u)) / tau,     |x4| <= x4_max

The substep loop (fixed-step RK4, friction inside it) is compiled with numba
and called once per controller period: numpy's per-call overhead would
otherwise be paid 40 times a period in a 10-substep RK4 (DESIGN.md).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

__all__ = [
    "PLANT_PARAMETERS",
    "PRESETS",
    "PlantParams",
    "advance",
    "equilibrium_state",
    "rhs_reference",
]

#: Plant parameter names, in the column order of :attr:`PlantParams.matrix`.
PLANT_PARAMETERS: tuple[str, ...] = (
    "m", "k", "b", "A", "Ps", "a", "lam", "c_pos", "c_neg",
    "tau", "K", "u_max", "x4_max", "eps",
)
_M, _K, _B, _A, _PS, _AH, _LAM, _CP, _CN, _TAU, _KV, _UMAX, _X4MAX, _EPS = range(14)

#: Units of the plant parameters, for documentation and Parquet metadata.
PLANT_UNITS: dict[str, str] = {
    "m": "kg", "k": "N/m", "b": "N s/m", "A": "m^2", "Ps": "Pa", "a": "N/m^3",
    "lam": "1/s", "c_pos": "Pa^0.5/(m s)", "c_neg": "Pa^0.5/(m s)", "tau": "s",
    "K": "m/V", "u_max": "V", "x4_max": "m", "eps": "Pa",
}

#: Parameter sets by name. ``alleyne2000``: the paper's Table 1 as restated in
#: MODEL.md section 7 (a and c with their reconstructed exponents), with a
#: D633-class valve: tau = 3 ms, K = 5e-5 m/V so that +-10 V commands +-0.5 mm.
PRESETS: dict[str, dict[str, float]] = {
    "alleyne2000": {
        "m": 24.0, "k": 16010.0, "b": 310.0, "A": 3.2673e-4, "Ps": 1.0344e7,
        "a": 1.513e10, "lam": 1.0, "c_pos": 8.0e9, "c_neg": 8.0e9,
        "tau": 3.0e-3, "K": 5.0e-5, "u_max": 10.0, "x4_max": 5.0e-4,
        # floor under the square root's argument, as the paper does when
        # Ps - sgn(x4) x3 is not positive (noise, transients)
        "eps": 10.0,
    },
}


@dataclass(frozen=True)
class PlantParams:
    """Plant parameters of a batch of cases, each an array of shape ``(n,)``.

    Attributes are the names of :data:`PLANT_PARAMETERS` (SI units, see
    :data:`PLANT_UNITS`); ``matrix`` holds them as columns, shape ``(n, 14)``,
    for the compiled loop.
    """

    matrix: np.ndarray

    @classmethod
    def from_cases(cls, cases: list[dict[str, float]]) -> PlantParams:
        """Stack one resolved parameter dict per case into a batch."""
        matrix = np.array([[case[name] for name in PLANT_PARAMETERS] for case in cases],
                          dtype=np.float64)
        return cls(np.ascontiguousarray(matrix))

    @property
    def n(self) -> int:
        """Number of cases."""
        return self.matrix.shape[0]

    def __getattr__(self, name: str) -> np.ndarray:
        try:
            column = PLANT_PARAMETERS.index(name)
        except ValueError:
            raise AttributeError(name) from None
        return self.matrix[:, column]

    def c_of(self, x_spool: np.ndarray) -> np.ndarray:
        """Flow gain c(x4) [Pa^0.5/(m s)]: ``c_pos`` for x4 >= 0, else ``c_neg``."""
        return np.where(x_spool >= 0.0, self.c_pos, self.c_neg)

    def pressure_drop_root(self, x_spool: np.ndarray, p_load: np.ndarray) -> np.ndarray:
        """``sqrt(max(Ps - sgn(x4) x3, eps))`` [Pa^0.5], the valve's orifice term."""
        drop = self.Ps - np.sign(x_spool) * p_load
        return np.sqrt(np.maximum(drop, self.eps))


def equilibrium_state(plant: PlantParams, force: np.ndarray) -> np.ndarray:
    """State at rest in equilibrium with a constant force on the environment.

    With v = 0 and no friction load: ``A x3 = F``, ``k x1 = F`` (x1 = 0 when
    k = 0), and the spool open just enough to make up the leakage,
    ``lam x3 = c(x4) sqrt(Ps - sgn(x4) x3) x4``.

    Parameters
    ----------
    plant : PlantParams
        Batch of ``n`` cases.
    force : ndarray, shape (n,)
        Force on the environment [N].

    Returns
    -------
    ndarray, shape (n, 4)
        ``[x, v, p_load, x_spool]`` per case (SI units).
    """
    force = np.broadcast_to(np.asarray(force, dtype=float), (plant.n,))
    p_load = force / plant.A
    safe_k = np.where(plant.k > 0.0, plant.k, 1.0)
    position = np.where(plant.k > 0.0, force / safe_k, 0.0)
    c = np.where(p_load >= 0.0, plant.c_pos, plant.c_neg)
    root = np.sqrt(np.maximum(plant.Ps - np.abs(p_load), plant.eps))
    x_spool = plant.lam * p_load / (c * root)
    state = np.stack([position, np.zeros(plant.n), p_load, x_spool], axis=1)
    return np.ascontiguousarray(state)


@nb.njit(cache=True, inline="always")
def _rhs(x, z, u, p, fp, kernel, work, dx):
    """Right-hand side of MODEL.md eq. 3 for one case (scalar code).

    ``work[0]`` receives the friction force, ``work[1]`` the stick flag,
    ``work[2:]`` the derivatives of the friction model's own states; ``dx``
    receives the derivatives of ``[x1, x2, x3, x4, z...]``.
    """
    x1, x2, x3, x4 = x[0], x[1], x[2], x[3]
    f_other = -p[_K] * x1 - p[_B] * x2 + p[_A] * x3
    kernel(x2, f_other, z.ctypes, fp.ctypes, work.ctypes)
    friction, stick = work[0], work[1]
    if stick != 0.0:
        # Karnopp stick mode: friction balances the other forces and the
        # velocity is held at zero, so the mass does not creep
        v = 0.0
        dx[1] = 0.0
    else:
        v = x2
        dx[1] = (f_other - friction) / p[_M]
    dx[0] = v
    # orifice flow: sqrt of the pressure drop across the open land, floored at eps
    drop = p[_PS] - np.sign(x4) * x3
    if drop < p[_EPS]:
        drop = p[_EPS]
    c = p[_CP] if x4 >= 0.0 else p[_CN]
    dx[2] = -p[_AH] * v - p[_LAM] * x3 + c * np.sqrt(drop) * x4
    dx[3] = (-x4 + p[_KV] * u) / p[_TAU]
    for j in range(z.shape[0]):
        dx[4 + j] = work[2 + j]


@nb.njit(cache=True)
def advance(state, fstate, u, params, fparams, kernel, stick_mode, substeps, dt, alive,
            friction_out):
    """Integrate every live case over one controller period, in place.

    Parameters
    ----------
    state : ndarray, shape (n, 4)
        ``[x, v, p_load, x_spool]``, updated in place.
    fstate : ndarray, shape (n, nz)
        The friction model's internal states (nz may be 0), updated in place.
    u : ndarray, shape (n,)
        Valve command [V], held over the period and saturated at +-u_max.
    params : ndarray, shape (n, 14)
        :attr:`PlantParams.matrix`.
    fparams : ndarray, shape (n, q)
        The friction model's kernel parameters.
    kernel : numba cfunc
        Friction force kernel of signature
        :data:`ehcli.contracts.FRICTION_KERNEL_SIGNATURE`.
    stick_mode : bool
        The model has a stick mode: after each substep the kernel is asked
        again and, where it says "stick", the velocity is set to zero.
    substeps : int
        RK4 steps per period.
    dt : float
        Controller period [s].
    alive : ndarray of bool, shape (n,)
        Cases to integrate; a case whose state becomes non-finite or leaves
        physical bounds (|p_load| > 2 Ps) is set False here and frozen.
    friction_out : ndarray, shape (n,)
        Receives the friction force [N] at the end of the period.
    """
    n = state.shape[0]
    nz = fstate.shape[1]
    m = 4 + nz
    h = dt / substeps
    y = np.empty(m)
    yt = np.empty(m)
    k1 = np.empty(m)
    k2 = np.empty(m)
    k3 = np.empty(m)
    k4 = np.empty(m)
    work = np.empty(2 + max(nz, 1))
    for i in range(n):
        if not alive[i]:
            continue
        p = params[i]
        fp = fparams[i]
        umax = p[_UMAX]
        ui = min(max(u[i], -umax), umax)
        for j in range(4):
            y[j] = state[i, j]
        for j in range(nz):
            y[4 + j] = fstate[i, j]
        for _ in range(substeps):
            # classical RK4: y += h/6 (k1 + 2 k2 + 2 k3 + k4)
            _rhs(y[:4], y[4:], ui, p, fp, kernel, work, k1)
            for j in range(m):
                yt[j] = y[j] + 0.5 * h * k1[j]
            _rhs(yt[:4], yt[4:], ui, p, fp, kernel, work, k2)
            for j in range(m):
                yt[j] = y[j] + 0.5 * h * k2[j]
            _rhs(yt[:4], yt[4:], ui, p, fp, kernel, work, k3)
            for j in range(m):
                yt[j] = y[j] + h * k3[j]
            _rhs(yt[:4], yt[4:], ui, p, fp, kernel, work, k4)
            for j in range(m):
                y[j] += h / 6.0 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
            # stroke limit of the spool
            lim = p[_X4MAX]
            if y[3] > lim:
                y[3] = lim
            elif y[3] < -lim:
                y[3] = -lim
            if stick_mode:
                # the stick mode holds the velocity at zero
                _rhs(y[:4], y[4:], ui, p, fp, kernel, work, k1)
                if work[1] != 0.0:
                    y[1] = 0.0
        _rhs(y[:4], y[4:], ui, p, fp, kernel, work, k1)
        friction_out[i] = work[0]
        ok = np.abs(y[2]) <= 2.0 * p[_PS]
        for j in range(m):
            ok = ok and np.isfinite(y[j])
        if not ok:
            alive[i] = False
        for j in range(4):
            state[i, j] = y[j]
        for j in range(nz):
            fstate[i, j] = y[4 + j]


def rhs_reference(t, y, u, plant_row, friction=lambda v, f_other: 0.0):
    """Plain-Python right-hand side for one case, for cross-checks with solve_ivp.

    Parameters
    ----------
    t : float
        Time [s] (unused: the plant is time-invariant).
    y : sequence of 4 floats
        ``[x, v, p_load, x_spool]``.
    u : float
        Valve command [V] (saturated here).
    plant_row : dict
        Parameter values by name.
    friction : callable
        ``friction(v, f_other) -> F_f`` [N]; no stick mode.
    """
    p = plant_row
    x1, x2, x3, x4 = y
    u = min(max(u, -p["u_max"]), p["u_max"])
    f_other = -p["k"] * x1 - p["b"] * x2 + p["A"] * x3
    drop = max(p["Ps"] - np.sign(x4) * x3, p["eps"])
    c = p["c_pos"] if x4 >= 0 else p["c_neg"]
    return [
        x2,
        (f_other - friction(x2, f_other)) / p["m"],
        -p["a"] * x2 - p["lam"] * x3 + c * np.sqrt(drop) * x4,
        (-x4 + p["K"] * u) / p["tau"],
    ]
