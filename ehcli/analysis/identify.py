"""`ehcli identify friction`: a friction model's parameters from position and pressure.

The paper's eq. 4, with the spring and damper of the environment:

    F_f = A p_load - m x'' - k x - b x'

with x, x', x'' the RTS-smoothed estimates of the measured position
(constant-acceleration Kalman filter, ehcli.engine.estimator). Sliding samples
(|x'| above a floor; stuck samples sit inside the stick band, off the curve)
are fitted by scipy's least squares to the chosen friction plugin's own
``estimate(v)`` (by default ``karnopp-stribeck``,

    F_f(v) = sgn(v) max(Fc, Fs - sigma_s |v|) + viscous v),

and the 95% confidence intervals come from the Jacobian at the solution,
cov = s^2 (J'J)^-1, s^2 the residual variance.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
from pydantic import BaseModel
from pydantic.fields import FieldInfo
from scipy.optimize import least_squares

from ehcli.config.tables import EstimatorTable
from ehcli.engine.estimator import KalmanBank
from ehcli.errors import UserError
from ehcli.plugin.contracts import FrictionModel, stack_params
from ehcli.plugin.motion import force_from_motion

__all__ = [
    "FrictionFit",
    "eq4_friction",
    "fit_friction",
    "scatter_figure",
]

#: Parameters no static fit can see: the stick band decides only whether the plant sticks.
NOT_IDENTIFIABLE = ("v_stick",)


def eq4_friction(
    t: np.ndarray,
    x: np.ndarray,
    p_load: np.ndarray,
    plant: dict[str, float],
    position_noise: float,
    bandwidth: float = 25.0,
) -> tuple[np.ndarray, np.ndarray]:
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
        Kalman bandwidth [Hz] (ehcli.engine.estimator).

    Returns
    -------
    velocity, friction : ndarray, shape (samples,)
        RTS-smoothed x' [m/s] and F_f by eq. 4 [N].
    """
    dt = float(t[1] - t[0])
    bank = KalmanBank(
        [EstimatorTable(bandwidth=bandwidth, smooth=True)],
        [position_noise],
        dt,
        t.size,
        keep_history=True,
    )
    for k in range(t.size):
        bank.step(np.array([x[k]]))
    s = bank.smooth()[:, 0]
    # eq. 4: F_f = A p_load - m x'' - k x - b x'
    environment = SimpleNamespace(m=plant["m"], k=plant["k"], b=plant["b"])
    friction = plant["A"] * p_load - force_from_motion(environment, s[:, 0], s[:, 1], s[:, 2])
    return s[:, 1], friction


@dataclass
class FrictionFit:
    """A friction model's parameters fitted to eq. 4 estimates, with 95% confidence half-widths."""

    model: str
    values: dict[str, float]  # every float parameter: fitted ones and the held ones
    fitted: list[str]  # the ones fitted
    held: dict[str, str]  # parameter -> why it was not fitted
    half_widths: dict[str, float]
    units: dict[str, str]
    samples: int
    rms_residual: float
    estimate: Callable[[np.ndarray], np.ndarray]  # v [m/s] -> friction [N] of the fitted model
    problem: str | None = None  # when the fitted values break the model's own rules

    def table(self) -> str:
        """The fit as aligned text: every column as wide as its widest cell."""
        rows = [("parameter", "value", "95% CI", "unit")]
        for name in self.fitted:
            value, half = self.values[name], self.half_widths[name]
            interval = f"{value - half:.4g} .. {value + half:.4g}"
            rows.append((name, f"{value:.4g}", interval, self.units.get(name, "")))
        for name, why in self.held.items():
            rows.append(
                (name, f"{self.values[name]:.4g}", f"held: {why}", self.units.get(name, ""))
            )
        from tabulate import tabulate

        table = tabulate(
            rows[1:],
            headers=rows[0],
            tablefmt="plain",
            colalign=("left", "right", "right", "left"),
            disable_numparse=True,
        )
        lines = table.splitlines()
        lines.append(
            f"{self.model}: {self.samples} sliding samples, rms residual {self.rms_residual:.3g} N"
        )
        if self.problem:
            lines.append(f"warning: the fitted values break the model's rules: {self.problem}")
        return "\n".join(lines)

    def toml(self) -> str:
        """A ``[friction]`` table ready for an experiment file (the fitted keys)."""
        import tomli_w

        table = {"model": self.model, **{k: float(f"{self.values[k]:.6g}") for k in self.fitted}}
        return tomli_w.dumps({"friction": table})


def _float_fields(params_cls: type[BaseModel]) -> dict[str, tuple[float, float]]:
    """Float parameters of a ``Params`` model with their bounds from its constraints."""
    import annotated_types as at

    fields = {}
    for name, info in params_cls.model_fields.items():
        if info.annotation is not float:
            continue
        low, high = -np.inf, np.inf
        for rule in info.metadata:
            if isinstance(rule, at.Ge | at.Gt):
                low = float(getattr(rule, "ge", getattr(rule, "gt", low)))
            if isinstance(rule, at.Le | at.Lt):
                high = float(getattr(rule, "le", getattr(rule, "lt", high)))
        fields[name] = (low, high)
    return fields


def _unit(info: FieldInfo) -> str:
    """The unit the built-ins write after the last comma of a Field's description."""
    text = info.description or ""
    return text.rsplit(", ", 1)[1] if ", " in text else ""


def _model_estimate(
    friction_cls: type[FrictionModel], values: dict[str, Any]
) -> Callable[[np.ndarray], np.ndarray]:
    """v -> friction [N] of ``friction_cls`` with ``values``, through its own ``estimate``."""
    params = friction_cls.Params.model_construct(**values)
    model = friction_cls(stack_params([params]), 1)
    return lambda v: np.asarray(model.estimate(np.asarray(v, dtype=float)[:, None]))[:, 0]


def fit_friction(
    model: str,
    friction_cls: type[FrictionModel],
    velocity: np.ndarray,
    friction: np.ndarray,
    min_speed: float = 2e-3,
    keys: Sequence[str] | None = None,
) -> FrictionFit:
    """Least-squares fit of a friction model's ``estimate`` to sliding samples.

    Parameters
    ----------
    model : str
        The friction plugin's name.
    friction_cls : type
        Its class; the fit calls its :meth:`~ehcli.api.FrictionModel.estimate`,
        so any static friction law can be identified.
    velocity, friction : ndarray, shape (samples,)
        From :func:`eq4_friction` [m/s], [N].
    min_speed : float
        Samples at or below this speed [m/s] (stuck or reversing) are left out.
    keys : list of str, optional
        Parameters to fit (default: every float parameter but the stick band).
        Others hold their defaults; so does any whose effect on the estimate
        is nil on these data (said in :attr:`FrictionFit.held`).

    Raises
    ------
    UserError
        Too few sliding samples, or an unknown key.
    """
    keep = np.isfinite(velocity) & np.isfinite(friction) & (np.abs(velocity) > min_speed)
    v, f = velocity[keep], friction[keep]
    if v.size < 20:
        raise UserError(
            f"only {v.size} sliding samples (|v| > {min_speed} m/s): the run does "
            "not move enough to identify friction"
        )
    bounds = _float_fields(friction_cls.Params)
    defaults = friction_cls.Params.model_construct().model_dump()
    chosen = list(keys) if keys else [k for k in bounds if k not in NOT_IDENTIFIABLE]
    unknown = [k for k in chosen if k not in bounds]
    if unknown:
        raise UserError(
            f"--fit {unknown[0]}: not a number parameter of friction {model!r}; it "
            f"has {', '.join(bounds)}"
        )
    held = {k: "not fitted" for k in bounds if k not in chosen}
    values = {k: float(defaults[k]) for k in bounds}

    def residuals(x: np.ndarray, names: list[str]) -> np.ndarray:
        return (
            _model_estimate(
                friction_cls, {**defaults, **values, **dict(zip(names, x, strict=True))}
            )(v)
            - f
        )

    # a parameter that does not move the estimate on these data cannot be identified
    x0 = np.array([values[k] for k in chosen])
    base = residuals(x0, chosen)
    for j, name in enumerate(list(chosen)):
        probe = x0.copy()
        probe[j] = probe[j] * 1.01 + 1e-6
        if np.allclose(residuals(probe, chosen), base, rtol=0.0, atol=1e-9):
            held[name] = "no effect on these data"
    chosen = [k for k in chosen if k not in held]
    if not chosen:
        raise UserError(
            f"friction {model!r}: none of its parameters moves the estimate on these data"
        )
    low = [bounds[k][0] for k in chosen]
    high = [bounds[k][1] for k in chosen]
    start = np.clip([values[k] for k in chosen], low, high)
    fit = least_squares(
        residuals, start, args=(chosen,), bounds=(low, high), method="trf", x_scale="jac"
    )
    values.update(zip(chosen, map(float, fit.x), strict=True))
    dof = max(v.size - len(chosen), 1)
    s2 = float(np.sum(fit.fun**2) / dof)
    try:
        cov = np.linalg.inv(fit.jac.T @ fit.jac) * s2
        half = 1.96 * np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        half = np.full(len(chosen), np.inf)
    problem = None
    try:
        friction_cls.Params.model_validate({**defaults, **values})
    except ValueError as exc:
        problem = str(exc).splitlines()[-1].strip()
    half_widths = dict(zip(chosen, map(float, half), strict=True))
    return FrictionFit(
        model,
        values,
        chosen,
        held,
        half_widths,
        {k: _unit(friction_cls.Params.model_fields[k]) for k in bounds},
        int(v.size),
        float(np.sqrt(np.mean(fit.fun**2))),
        _model_estimate(friction_cls, {**defaults, **values}),
        problem,
    )


def scatter_figure(
    velocity: np.ndarray, friction: np.ndarray, fit: FrictionFit, path: Path, min_speed: float
) -> Path:
    """The paper's Fig. 5: estimated friction against velocity, with the fitted law."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ehcli.analysis.plot import save_figure

    fig, ax = plt.subplots(figsize=(6.0, 4.0), layout="constrained")
    ax.plot(velocity, friction, ".", ms=1.5, alpha=0.4, color="0.4", label="eq. 4 estimate")
    grid = np.linspace(np.nanmin(velocity), np.nanmax(velocity), 800)
    grid = grid[np.abs(grid) > min_speed]
    ax.plot(grid, fit.estimate(grid), "C3", lw=1.5, label=f"fit: {fit.model}")
    ax.set_xlabel("velocity [m/s]")
    ax.set_ylabel("friction [N]")
    ax.set_title("estimated friction-velocity relation")
    ax.legend(fontsize=8)
    ax.grid(True, lw=0.3)
    return save_figure(fig, path)
