"""What an identification leaves: the fitted tables, the report, the figure, identify.json.

The run folder itself (``results/<name>/``, its lock, staging and history)
is the store's (:class:`ehcli.store.RunWriter`); the files here are added
to it before it is moved into place.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import pandas as pd

from ehcli.analysis.fit import FIT_CHANNELS
from ehcli.identify.bootstrap import Bootstrap
from ehcli.identify.problem import IdentifyProblem, Recorded
from ehcli.identify.search import Fit
from ehcli.identify.uncertainty import interval

if TYPE_CHECKING:  # matplotlib is imported when the figure is drawn
    from matplotlib.figure import Figure

__all__ = [
    "correlation_lines",
    "fit_figure",
    "fit_lines",
    "info",
    "parameters_frame",
    "parameter_lines",
    "plant_tables",
]


def _fmt(value: float) -> str:
    return "nan" if not math.isfinite(value) else f"{value:.6g}"


def parameters_frame(
    problem: IdentifyProblem, result: Fit, boot: Bootstrap | None = None
) -> pd.DataFrame:
    """One row per key: start, value, standard error, interval, status (fitted or held).

    Columns ``key, unit, file, start, value, se, low, high, status, note`` and,
    with a bootstrap, ``boot_se, boot_low, boot_high``; the values in each
    key's own unit (``unit``).
    """
    rows = []
    se_z = dict(zip(result.free, result.uncertainty.se, strict=True)) if result.uncertainty else {}
    keys = list(problem.keys)
    for j, key in enumerate(keys):
        bounds = problem.keys[key]
        row: dict[str, Any] = {
            "key": key,
            "unit": problem.units[key],
            "file": problem.file_values[key],
            "start": problem.starts[key],
            "value": result.values[key],
            "se": math.nan,
            "low": math.nan,
            "high": math.nan,
            "status": "held" if key in result.held else "fitted",
            "note": result.held.get(key, ""),
        }
        if key in se_z:
            estimate = interval(bounds, float(result.z[j]), float(se_z[key]), problem.table.level)
            row.update(se=estimate.se, low=estimate.low, high=estimate.high)
        if key in result.at_bound:
            row["note"] = f"at its {result.at_bound[key]} bound: widen the bounds"
        if boot is not None:
            row["boot_se"] = boot.se.get(key, math.nan)
            row["boot_low"] = boot.low.get(key, math.nan)
            row["boot_high"] = boot.high.get(key, math.nan)
        rows.append(row)
    return pd.DataFrame(rows)


def parameter_lines(problem: IdentifyProblem, frame: pd.DataFrame) -> list[str]:
    """The fit as an aligned table: key, start, value, se, interval, unit (or why held)."""
    from tabulate import tabulate

    level = f"{100 * problem.table.level:g}%"
    boot = "boot_low" in frame.columns
    headers = ["key", "start", "value", "se", f"{level} interval"]
    headers += [f"bootstrap {level}"] if boot else []
    headers += ["unit"]
    rows = []
    for row in frame.to_dict("records"):
        if row["status"] == "held":
            cells = [row["key"], _fmt(row["start"]), _fmt(row["value"]), "", f"held: {row['note']}"]
            cells += [""] if boot else []
        else:
            cells = [
                row["key"],
                _fmt(row["start"]),
                _fmt(row["value"]),
                f"{row['se']:.3g}",
                f"{row['low']:.6g} .. {row['high']:.6g}",
            ]
            if boot:
                cells.append(f"{row['boot_low']:.6g} .. {row['boot_high']:.6g}")
        rows.append([*cells, row["unit"]])
    text = tabulate(rows, headers=headers, tablefmt="plain", disable_numparse=True)
    lines = text.splitlines()
    lines += [
        f"note: {r['key']} {r['note']}" for r in frame.to_dict("records") if "bound" in r["note"]
    ]
    return lines


def correlation_lines(result: Fit, strong: float = 0.9) -> list[str]:
    """The correlation matrix of the fitted keys, and the pairs beyond ``strong``."""
    if result.uncertainty is None or len(result.free) < 2:
        return []
    correlation = result.uncertainty.correlation
    from tabulate import tabulate

    rows = [[key, *(f"{c:+.3f}" for c in correlation[i])] for i, key in enumerate(result.free)]
    lines = ["correlation:"]
    lines += [
        "  " + line
        for line in tabulate(
            rows, headers=["", *result.free], tablefmt="plain", disable_numparse=True
        ).splitlines()
    ]
    for i, a in enumerate(result.free):
        for j in range(i + 1, len(result.free)):
            if abs(correlation[i, j]) > strong:
                lines.append(
                    f"note: {a} and {result.free[j]} trade off (correlation "
                    f"{correlation[i, j]:+.3f}): the data pin their combination more than either"
                )
    return lines


def fit_lines(
    problem: IdentifyProblem,
    recordings: Sequence[Recorded],
    fitted_rows: Sequence[dict],
    start_rows: Sequence[dict],
) -> list[str]:
    """Per recording and channel: NRMSE and fit % of the fitted plant (and of the start)."""
    from tabulate import tabulate

    rows = []
    for recorded, row, before in zip(recordings, fitted_rows, start_rows, strict=True):
        for channel in problem.channels:
            unit = FIT_CHANNELS[channel][2]
            rows.append(
                [
                    recorded.label,
                    recorded.role,
                    channel,
                    f"{row.get(f'rmse_{channel}', math.nan):.4g} {unit}",
                    f"{row.get(f'nrmse_{channel}', math.nan):.4g}",
                    f"{row.get(f'fit_{channel}', math.nan):.2f} %",
                    f"{before.get(f'fit_{channel}', math.nan):.2f} %",
                ]
            )
    return tabulate(
        rows,
        headers=["recording", "role", "channel", "rmse", "NRMSE", "fit", "fit at start"],
        tablefmt="plain",
        disable_numparse=True,
    ).splitlines()


def plant_tables(problem: IdentifyProblem, result: Fit, header: str) -> str:
    """``[plant]`` (and ``[friction]``) with every key's value as fitted or held, as TOML.

    What ``ehcli run`` and ``ehcli tune`` take as they are: paste them into
    an experiment file (or let ``--write-tune`` do it).
    """
    import tomli_w

    config = problem.config
    plant: dict[str, Any] = {"preset": config.plant.preset}
    friction: dict[str, Any] = {}
    for key in problem.keys:
        table, name = key.split(".", 1)
        value = float(f"{result.values[key]:.10g}")
        if table == "plant":
            plant[name] = value
        else:
            friction[name] = value
    document: dict[str, Any] = {"plant": plant}
    if friction:
        document["friction"] = {"model": config.friction.model, **friction}
    held = [k for k in problem.keys if k in result.held]
    lines = [f"# {line}" for line in header.splitlines()]
    if held:
        lines.append(f"# held, not fitted (the data do not pin them): {', '.join(held)}")
    return "\n".join(lines) + "\n" + tomli_w.dumps(document)


def fit_figure(
    problem: IdentifyProblem,
    recordings: Sequence[Recorded],
    series: Sequence[pd.DataFrame],
    rows: Sequence[dict],
    most: int = 3,
) -> Figure:
    """Recorded against simulated, with the residuals, per channel and recording.

    Two rows of panels a channel (the channel, its residual), a column per
    recording (the first ``most``: the fitted ones, then the held-out).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = list(zip(recordings, series, rows, strict=True))[:most]
    channels = problem.channels
    fig, axes = plt.subplots(
        2 * len(channels),
        len(shown),
        figsize=(5.2 * len(shown), 2.3 * 2 * len(channels)),
        sharex="col",
        squeeze=False,
        layout="constrained",
        gridspec_kw={"height_ratios": [2.2, 1.0] * len(channels)},
    )
    for col, (recorded, frame, row) in enumerate(shown):
        t = frame["t"].to_numpy()
        for c, channel in enumerate(channels):
            simulated, recorded_column, unit = FIT_CHANNELS[channel]
            scale, shown_unit = (1e-6, "MPa") if unit == "Pa" else (1e3, "mm")
            y = frame[recorded_column].to_numpy()
            s = frame[simulated].to_numpy()
            top, bottom = axes[2 * c, col], axes[2 * c + 1, col]
            # the simulated line broad beneath the recorded one: both show where they agree
            top.plot(t, s * scale, color="C3", lw=1.6, alpha=0.8, label="simulated (fitted)")
            top.plot(t, y * scale, color="k", lw=0.4, label="recorded")
            top.set_ylabel(f"{channel} [{shown_unit}]")
            top.set_title(
                f"{recorded.label} ({recorded.role}): {channel}, fit "
                f"{row.get(f'fit_{channel}', math.nan):.2f} %",
                fontsize=9,
            )
            bottom.plot(t, (s - y) * scale, color="C0", lw=0.6)
            bottom.axvline(problem.table.start, color="0.7", lw=0.6, ls=":")
            bottom.set_ylabel(f"residual [{shown_unit}]", fontsize=8)
            for ax in (top, bottom):
                ax.grid(True, lw=0.3)
        axes[-1, col].set_xlabel("t [s]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="upper right", fontsize=8, ncols=2)
    fig.suptitle(f"{problem.name}: recorded against the fitted plant, driven by the recorded u")
    return fig


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def info(
    problem: IdentifyProblem,
    result: Fit,
    frame: pd.DataFrame,
    boot: Bootstrap | None,
    timings: dict[str, float],
) -> dict[str, Any]:
    """identify.json: the table, the keys as fitted, the uncertainty, the stages, timings."""
    uncertainty = result.uncertainty
    return {
        "identify": problem.table.model_dump(),
        "channels": problem.channels,
        "recordings": [
            {"file": str(r.path), "role": r.role, "samples": int(r.recording.t.size)}
            for r in [*problem.fitted, *problem.held_out]
        ],
        "weights": result.weights,
        "noise_estimated": result.noise,
        "parameters": [
            {k: (_finite(v) if isinstance(v, float) else v) for k, v in row.items()}
            for row in frame.to_dict("records")
        ],
        "held": result.held,
        "at_bound": result.at_bound,
        "correlation": (
            {
                "keys": result.free,
                "matrix": [[_finite(float(c)) for c in row] for row in uncertainty.correlation],
            }
            if uncertainty is not None
            else None
        ),
        "residual_variance": uncertainty.s2 if uncertainty is not None else None,
        "degrees_of_freedom": uncertainty.dof if uncertainty is not None else None,
        "cost": result.cost,
        "converged": result.converged,
        "stages": [
            {
                "name": s.name,
                "evaluations": s.evaluations,
                "cost": _finite(s.cost),
                "converged": s.converged,
                "message": s.message,
                "seconds": s.seconds,
            }
            for s in result.stages
        ],
        "bootstrap": (
            {
                "resamples": int(len(boot.values)),
                "iterations": boot.iterations,
                "converged": boot.converged,
            }
            if boot is not None
            else None
        ),
        "timings": timings,
    }
