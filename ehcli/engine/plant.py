"""The valve-controlled cylinder on a mass-spring-damper (docs/model.md section 1).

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
otherwise be paid 40 times a period in a 10-substep RK4 (docs/design.md section 5).
"""

from __future__ import annotations

import os
from collections.abc import Callable

# numba's OpenMP threads wait passively between the loop's periods: spinning,
# they take the CPU that other processes on a busy machine need, and a sweep
# on threads then runs many times slower than its share of the CPU (issue 13).
# Set before numba starts its thread pool; a user's own setting wins.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba as nb  # noqa: E402
import numpy as np  # noqa: E402
from numba.core.dispatcher import Dispatcher  # noqa: E402

from ehcli.engine.kernels import kernel_from_address  # noqa: E402

__all__ = ["PARALLEL_MIN_CASES", "advance", "advance_case", "advance_parallel"]

# column indices of PlantParams.matrix (ehcli.plugin.plant_params.PLANT_PARAMETERS)
_M, _K, _B, _A, _PS, _AH, _LAM, _CP, _CN, _TAU, _KV, _UMAX, _X4MAX, _EPS = range(14)


@nb.njit(cache=True, inline="always")
def _rhs(x1, x2, x3, x4, u, p, kernel, z_ptr, fp_ptr, work, work_ptr):
    """Right-hand side of the paper's eq. 3 (docs/model.md section 1) for one case (scalar code).

    Returns the derivatives of ``x1..x4``; the friction kernel leaves the
    friction force in ``work[0]``, its stick flag in ``work[1]`` and the
    derivatives of its own states in ``work[2:]``.
    """
    f_other = -p[_K] * x1 - p[_B] * x2 + p[_A] * x3
    kernel(x2, f_other, z_ptr, fp_ptr, work_ptr)
    if work[1] != 0.0:
        # Karnopp stick mode: friction balances the other forces and the
        # velocity is held at zero, so the mass does not creep
        v = 0.0
        dv = 0.0
    else:
        v = x2
        dv = (f_other - work[0]) / p[_M]
    # orifice flow: sqrt of the pressure drop across the open land, floored at eps
    if x4 >= 0.0:
        drop = p[_PS] - x3 if x4 > 0.0 else p[_PS]
        c = p[_CP]
    else:
        drop = p[_PS] + x3
        c = p[_CN]
    if drop < p[_EPS]:
        drop = p[_EPS]
    dp = -p[_AH] * v - p[_LAM] * x3 + c * np.sqrt(drop) * x4
    dspool = (-x4 + p[_KV] * u) / p[_TAU]
    return v, dv, dp, dspool


# fmt: off
@nb.njit(cache=True, inline="always")
def advance_case(i, state, fstate, u, params, fparams, kernel, stick_band, substeps, h, t_end,
                  alive, diverged_at, friction_out, z_all, zt_all, kz_all, work_all):
    # fmt: on
    """One case's period: RK4 substeps, stroke limit, stick mode, divergence check.

    The arguments are ``advance``'s, with ``h`` the substep [s] and the
    per-case scratch rows (separate arrays, not a tuple: numba's parallel loop
    mis-handles arrays written through a tuple).
    """
    nz = fstate.shape[1]
    if not alive[i]:
        return
    z, zt, kz, work = z_all[i], zt_all[i], kz_all[i], work_all[i]
    z_ptr, zt_ptr, work_ptr = z.ctypes, zt.ctypes, work.ctypes
    p = params[i]
    fp_ptr = fparams[i].ctypes
    umax = p[_UMAX]
    ui = min(max(u[i], -umax), umax)
    lim = p[_X4MAX]
    x1, x2, x3, x4 = state[i, 0], state[i, 1], state[i, 2], state[i, 3]
    for j in range(nz):
        z[j] = fstate[i, j]
    for _ in range(substeps):
        # classical RK4: y += h/6 (k1 + 2 k2 + 2 k3 + k4), stage s taken at
        # y + w_s k_{s-1} with w = 0, h/2, h/2, h; kz[0] sums the friction
        # states' weighted stages, kz[1] holds the last stage's derivatives
        d1 = d2 = d3 = d4 = 0.0
        s1 = s2 = s3 = s4 = 0.0
        for j in range(nz):
            kz[0, j] = 0.0
            kz[1, j] = 0.0
        for stage in range(4):
            w = 0.0 if stage == 0 else (h if stage == 3 else 0.5 * h)
            weight = 2.0 if stage == 1 or stage == 2 else 1.0
            for j in range(nz):
                zt[j] = z[j] + w * kz[1, j]
            d1, d2, d3, d4 = _rhs(
                x1 + w * d1,
                x2 + w * d2,
                x3 + w * d3,
                x4 + w * d4,
                ui,
                p,
                kernel,
                zt_ptr,
                fp_ptr,
                work,
                work_ptr,
            )
            s1 += weight * d1
            s2 += weight * d2
            s3 += weight * d3
            s4 += weight * d4
            for j in range(nz):
                kz[1, j] = work[2 + j]
                kz[0, j] += weight * work[2 + j]
        for j in range(nz):
            z[j] += h / 6.0 * kz[0, j]
        x1 += h / 6.0 * s1
        x2 += h / 6.0 * s2
        x3 += h / 6.0 * s3
        x4 += h / 6.0 * s4
        # stroke limit of the spool
        if x4 > lim:
            x4 = lim
        elif x4 < -lim:
            x4 = -lim
        if abs(x2) < stick_band[i]:
            # the stick mode holds the velocity at zero
            kernel(x2, -p[_K] * x1 - p[_B] * x2 + p[_A] * x3, z_ptr, fp_ptr, work_ptr)
            if work[1] != 0.0:
                x2 = 0.0
    _rhs(x1, x2, x3, x4, ui, p, kernel, z_ptr, fp_ptr, work, work_ptr)
    friction_out[i] = work[0]
    ok = np.abs(x3) <= 2.0 * p[_PS] and np.isfinite(x1) and np.isfinite(x2) and np.isfinite(x4)
    for j in range(nz):
        ok = ok and np.isfinite(z[j])
    if not ok:
        alive[i] = False
        diverged_at[i] = t_end
    state[i, 0], state[i, 1], state[i, 2], state[i, 3] = x1, x2, x3, x4
    for j in range(nz):
        fstate[i, j] = z[j]


def _make_advance(parallel: bool) -> Dispatcher[Callable[..., None]]:
    loop = nb.prange if parallel else range

    def advance(
        state,
        fstate,
        u,
        params,
        fparams,
        kernel_address,
        stick_band,
        substeps,
        dt,
        t_end,
        alive,
        diverged_at,
        friction_out,
    ):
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
            :data:`ehcli.api.FRICTION_KERNEL_SIGNATURE`.
        stick_band : ndarray, shape (n,)
            After a substep that ends with |v| below this speed [m/s], the
            kernel is asked again and, where it says "stick", the velocity is
            set to zero (0: the model has no stick mode).
        substeps : int
            RK4 steps per period.
        dt : float
            Controller period [s].
        t_end : float
            Time at the end of the period [s].
        alive : ndarray of bool, shape (n,)
            Cases to integrate; a case whose state becomes non-finite or leaves
            physical bounds (|p_load| > 2 Ps) is set False here and frozen.
        diverged_at : ndarray, shape (n,)
            Receives ``t_end`` for a case that diverges in this period.
        friction_out : ndarray, shape (n,)
            Receives the friction force [N] at the end of the period.
        """
        n = state.shape[0]
        nz = fstate.shape[1]
        h = dt / substeps
        # scratch rows, one per case (so that cases may run on parallel threads):
        # friction states, their stage values and derivatives, the kernel's output
        z_all = np.empty((n, max(nz, 1)))
        zt_all = np.empty((n, max(nz, 1)))
        kz_all = np.empty((n, 4, max(nz, 1)))
        work_all = np.empty((n, 2 + max(nz, 1)))
        # the intrinsic: jitted code calls it with the address alone
        kernel: Callable[..., None] = kernel_from_address(kernel_address)
        for i in loop(n):
            # fmt: off
            advance_case(i, state, fstate, u, params, fparams, kernel, stick_band, substeps,
                          h, t_end, alive, diverged_at, friction_out, z_all, zt_all, kz_all,
                          work_all)
            # fmt: on

    advance.__qualname__ = advance.__name__ = "advance_parallel" if parallel else "advance"
    return nb.njit(cache=True, parallel=parallel)(advance)


#: Integrate a batch over one period, case after case (see ``advance.__doc__``).
advance = _make_advance(parallel=False)
#: The same on numba's threads, one case per task.
advance_parallel = _make_advance(parallel=True)

#: Batches at least this large use the multi-threaded loop (below it, starting
#: threads costs more than it saves).
PARALLEL_MIN_CASES = 16
