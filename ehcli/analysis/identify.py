"""`ehcli identify friction`: Karnopp-Stribeck parameters from position and pressure.

The paper's eq. 4, with the spring and damper of the environment:

    F_f = A p_load - m x'' - k x - b x'

with x, x', x'' the RTS-smoothed estimates of the measured position
(constant-acceleration Kalman filter, ehcli.estimator). Sliding samples
(|x'| above a floor; stuck samples sit inside the stick band, off the curve)
are fitted by scipy's least squares to

    F_f(v) = sgn(v) max(Fc, Fs - sigma_s |v|) + viscous v

and the 95% confidence intervals come from the Jacobian at the solution,
cov = s^2 (J'J)^-1, s^2 the residual variance.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from scipy.optimize import least_squares

from ehcli.engine.estimator import EstimatorTable, KalmanBank
from ehcli.errors import UserError
from ehcli.plugin.motion import force_from_motion

__all__ = ["FrictionFit", "eq4_friction", "fit_karnopp_stribeck", "karnopp_curve"]

PARAMETERS = ("Fs", "Fc", "sigma_s", "viscous")
UNITS = {"Fs": "N", "Fc": "N", "sigma_s": "N s/m", "viscous": "N s/m"}


def karnopp_curve(v, Fs, Fc, sigma_s, viscous):
    """The slip law of ``karnopp-stribeck`` [N] at velocities v [m/s]."""
    return np.sign(v) * np.maximum(Fc, Fs - sigma_s * np.abs(v)) + viscous * v


def eq4_friction(t, x, p_load, plant: dict, position_noise: float, bandwidth: float = 8.0):
    """Velocity [m/s] and friction [N] by eq. 4 from measured position and pressure.

    Parameters
    ----------
    t : ndarray, shape (samples,)
        Time [s], uniform.
    x, p_load : ndarray, shape (samples,)
        Measured position [m] and load pressure [Pa] (NaN = missing).
    plant : dict
        ``A, m, k, b`` by name (SI).
    position_noise : float
        Standard deviation of the position measurement [m].
    bandwidth : float
        Kalman bandwidth [Hz] (ehcli.estimator).
    """
    dt = float(t[1] - t[0])
    bank = KalmanBank([EstimatorTable(bandwidth=bandwidth, smooth=True)], [position_noise], dt,
                      t.size, keep_history=True)
    for k in range(t.size):
        bank.step(np.array([x[k]]))
    s = bank.smooth()[:, 0]
    # eq. 4: F_f = A p_load - m x'' - k x - b x'
    environment = SimpleNamespace(m=plant["m"], k=plant["k"], b=plant["b"])
    friction = plant["A"] * p_load - force_from_motion(environment, s[:, 0], s[:, 1], s[:, 2])
    return s[:, 1], friction


@dataclass
class FrictionFit:
    """Fitted Karnopp-Stribeck parameters with 95% confidence half-widths."""

    values: dict[str, float]
    half_widths: dict[str, float]
    samples: int
    rms_residual: float

    def table(self) -> str:
        """The fit as aligned text."""
        lines = [f"{'parameter':<10} {'value':>12} {'95% CI':>22}  unit"]
        for name in PARAMETERS:
            value, half = self.values[name], self.half_widths[name]
            lines.append(f"{name:<10} {value:12.4g} {value - half:10.4g} .. {value + half:<9.4g}"
                         f"  {UNITS[name]}")
        lines.append(f"{self.samples} sliding samples, rms residual {self.rms_residual:.3g} N")
        return "\n".join(lines)

    def toml(self) -> str:
        """A ``[friction]`` table ready for an experiment file."""
        v = self.values
        return ("[friction]\nmodel = \"karnopp-stribeck\"\n"
                f"Fs = {max(v['Fs'], v['Fc']):.6g}\nFc = {v['Fc']:.6g}\n"
                f"sigma_s = {v['sigma_s']:.6g}\nviscous = {v['viscous']:.6g}\n")


def fit_karnopp_stribeck(velocity, friction, min_speed: float = 2e-3) -> FrictionFit:
    """Least-squares fit of the Karnopp-Stribeck slip law to sliding samples."""
    keep = np.isfinite(velocity) & np.isfinite(friction) & (np.abs(velocity) > min_speed)
    v, f = velocity[keep], friction[keep]
    if v.size < 20:
        raise UserError(f"only {v.size} sliding samples (|v| > {min_speed} m/s): the run does "
                        "not move enough to identify friction")
    fc0 = float(np.median(np.abs(f)))
    x0 = [1.3 * fc0, fc0, 10.0 * fc0, 0.0]

    def residuals(p):
        return karnopp_curve(v, *p) - f

    fit = least_squares(residuals, x0, bounds=([0, 0, 0, 0], [np.inf] * 4), method="trf")
    dof = max(v.size - len(PARAMETERS), 1)
    s2 = float(np.sum(fit.fun**2) / dof)
    try:
        cov = np.linalg.inv(fit.jac.T @ fit.jac) * s2
        half = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        half = np.full(len(PARAMETERS), np.inf)
    return FrictionFit(dict(zip(PARAMETERS, map(float, fit.x), strict=True)),
                       dict(zip(PARAMETERS, map(float, half), strict=True)), int(v.size),
                       float(np.sqrt(np.mean(fit.fun**2))))


def scatter_figure(velocity, friction, fit: FrictionFit, path: Path, min_speed: float):
    """The paper's Fig. 5: estimated friction against velocity, with the fitted law."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ehcli.analysis.plot import save_figure

    fig, ax = plt.subplots(figsize=(6.0, 4.0), layout="constrained")
    ax.plot(velocity, friction, ".", ms=1.5, alpha=0.4, color="0.4", label="eq. 4 estimate")
    grid = np.linspace(np.nanmin(velocity), np.nanmax(velocity), 800)
    grid = grid[np.abs(grid) > min_speed]
    ax.plot(grid, karnopp_curve(grid, *fit.values.values()), "C3", lw=1.5, label="fit")
    ax.set_xlabel("velocity [m/s]")
    ax.set_ylabel("friction [N]")
    ax.set_title("estimated friction-velocity relation")
    ax.legend(fontsize=8)
    ax.grid(True, lw=0.3)
    return save_figure(fig, path)
