"""`ehcli plot`: the paper's pictures from stored runs (matplotlib, headless).

Default layout, one panel each, time on the shared x axis: desired and
actual force (and the force estimate when the run has one); the force
error; the command u; the controller's signals (adapted parameters). Several
runs, or several cases, overlay with a legend.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from ehcli.analysis.compare import RunTable, read_run  # noqa: E402
from ehcli.errors import UserError  # noqa: E402
from ehcli.store import RunFolder  # noqa: E402

__all__ = ["default_panels", "make_figure", "parse_window", "save_figure"]

_ESTIMATES = ("force_hat", "force_hat_smooth")
_SKIP_SIGNALS = {"ctrl.x3d", "ctrl.x4d"}  # internal set-points: large, and not what one reads
#: Symbols of the core columns (the plugins' come with their signals' metadata).
_SYMBOLS = {
    "force": "F",
    "force_ref": "F_d",
    "force_hat": "F̂",
    "force_hat_smooth": "F̂ (smoothed)",
    "force error": "F_d - F",
    "u": "u",
    "u_recorded": "u (recorded)",
    "x": "x",
    "v": "v",
    "p_load": "P_L",
    "x_spool": "x_v",
    "friction": "F_f",
    "meas.x": "x (measured)",
    "meas.p_load": "P_L (measured)",
    "meas.x_spool": "x_v (measured)",
    "x_hat": "x̂",
    "v_hat": "v̂",
    "a_hat": "â",
}
#: Units drawn scaled: pressure in MPa rather than Pa (offsets of 1e6 are unreadable).
_SCALED = {"Pa": ("MPa", 1e-6), "m": ("mm", 1e3), "m/s": ("mm/s", 1e3)}
#: Legend entries shown in full; beyond, the first ones and how many more.
_LEGEND_ENTRIES = 6


#: A time window [s]: (t0, t1), None for an open end.
_Window = tuple[float | None, float | None]
#: A series to draw: its legend label, its samples, its columns' field metadata.
_Series = tuple[str, pd.DataFrame, dict[str, dict[str, str]]]


def parse_window(text: str | None) -> _Window:
    """``"T0:T1"`` -> (t0, t1) in s; either side may be empty."""
    if text is None:
        return None, None
    start, sep, end = text.partition(":")
    try:
        if not sep:
            raise ValueError
        return (float(start) if start else None, float(end) if end else None)
    except ValueError:
        raise UserError(f"--window {text!r}: expected T0:T1 in seconds, e.g. 2:5") from None


def default_panels(
    columns: Sequence[str], info: Mapping[str, Mapping[str, str]] | None = None
) -> list[list[str]]:
    """The paper's layout for the columns a run has.

    Parameters
    ----------
    columns : list of str
        The stored columns.
    info : dict, optional
        Column -> field metadata: the plugins' signals (``ctrl.*``,
        ``friction.*``) of one ``group`` share a panel; a signal without one
        gets its own.

    Returns
    -------
    list of list of str
        The columns of each panel, top to bottom.
    """
    info = info or {}
    panels = []
    force = [c for c in ("force_ref", "force", *_ESTIMATES) if c in columns]
    if force:
        panels.append(force)
    if "force" in columns and "force_ref" in columns:
        panels.append(["force error"])
    if "u" in columns:
        panels.append(["u"])
    groups: dict[str, list[str]] = {}
    for c in columns:
        if c.startswith(("ctrl.", "friction.")) and c not in _SKIP_SIGNALS:
            groups.setdefault(info.get(c, {}).get("group") or c, []).append(c)
    panels.extend(groups.values())
    return panels


def make_figure(
    runs: Sequence[str | Path],
    cases: Sequence[int] | None = None,
    signals: Sequence[str] | None = None,
    window: _Window = (None, None),
    panels: list[list[str]] | None = None,
) -> Figure:
    """Build the figure for run folders ``runs``.

    Parameters
    ----------
    runs : list of path
    cases : list of int, optional
        Cases to draw (default: every stored case of each run, at most 8).
    signals : list of str, optional
        Columns to draw, one panel each, instead of the default layout.
    window : (t0, t1)
        Time window [s]; None for either end.
    panels : list of list of str, optional
        Explicit layout: the columns of each panel (overrides ``signals``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    tables = [read_run(r) for r in runs]
    series: list[_Series] = []
    for run in tables:
        folder = RunFolder(run.path)
        stored = folder.stored_cases()
        wanted = cases if cases is not None else stored[:8]
        if not wanted:
            raise UserError(
                f'{run.path}: the run stored no time series ([output] timeseries = "none")'
            )
        for case in wanted:
            frame, _ = folder.read_case(case)
            described = folder.signal_info(case)
            if window[0] is not None:
                frame = frame[frame["t"] >= window[0]]
            if window[1] is not None:
                frame = frame[frame["t"] <= window[1]]
            if frame.empty:
                raise UserError(f"--window: no samples of {run.name} case {case} in it")
            series.append((_label(run, case, len(wanted) > 1), frame, described))
    columns = list(dict.fromkeys(c for _, f, _ in series for c in f.columns))
    if panels is not None:
        pass
    elif signals:
        missing = [s for s in signals if s not in columns and s != "force error"]
        if missing:
            raise UserError(
                f"--signals: no column {', '.join(missing)}; the runs have "
                f"{', '.join(c for c in columns if c not in ('case', 't'))}"
            )
        panels = [[s] for s in signals]
    else:
        panels = default_panels(columns, {k: v for _, _, d in series for k, v in d.items()})
    fig, axes = plt.subplots(
        len(panels),
        1,
        sharex=True,
        squeeze=False,
        figsize=(8.0, 2.2 * len(panels) + 0.6),
        layout="constrained",
    )
    starts = {_metrics_start(run) for run in tables}
    for ax, panel in zip(axes[:, 0], panels, strict=True):
        _draw_panel(ax, panel, series)
        for start in starts:
            if start is not None and start < max(f["t"].iloc[-1] for _, f, _ in series):
                # the metrics window (from [metrics] start): shaded behind the data
                ax.axvspan(
                    start, max(f["t"].iloc[-1] for _, f, _ in series), color="0.93", lw=0, zorder=0
                )
    axes[-1, 0].set_xlabel("t [s]")
    title = ", ".join(dict.fromkeys(r.name for r in tables))
    if any(start is not None for start in starts):
        title += "   (shaded: the metrics window)"
    fig.suptitle(title, fontsize=10)
    return fig


def _metrics_start(run: RunTable) -> float | None:
    """``[metrics] start`` [s] of a run (None when it has none)."""
    start = run.parameters.get("metrics.start")
    return float(start) if isinstance(start, int | float) else None


def _label(run: RunTable, case: int, several_cases: bool) -> str:
    """A series' legend: the run, and the case's swept values (or its number) when it has any."""
    row = run.cases[run.cases["case"] == case]
    values = ", ".join(f"{k}={_short(row.iloc[0][k])}" for k in run.varied) if len(row) else ""
    if values:
        return f"{run.name}: {values}"
    return f"{run.name}: case {case}" if several_cases else run.name


def _short(value: object) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def _draw_panel(ax: Axes, panel: list[str], series: list[_Series]) -> None:
    """One panel: a colour per line (series and signal), symbols and units on the axis."""
    styles = ["-", "--", ":", "-."]
    unit = ""
    symbols: dict[str, str] = {}
    drawn = [n for n in panel if n != "force_ref"]
    for j, (label, frame, described) in enumerate(series):
        for name in panel:
            if name == "force error":
                values, unit = frame["force_ref"] - frame["force"], "N"
            elif name in frame:
                values, unit = frame[name], described.get(name, {}).get("unit", "")
            else:
                continue
            symbols[name] = described.get(name, {}).get("label") or _SYMBOLS.get(name, name)
            shown_unit, scale = _SCALED.get(unit, (unit, 1.0))
            if name == "force_ref":
                if j > 0:
                    continue  # one desired force is enough: the runs share it
                ax.plot(frame["t"], values * scale, "--", lw=1.0, color="0.2", label="F_d")
                continue
            k = drawn.index(name)
            # measured and estimated force (any two signals of a panel) in colours of their own
            color = f"C{(j * len(drawn) + k) % 10}"
            estimate = name in _ESTIMATES  # noisy: thinner, and under the measured force
            ax.plot(
                frame["t"],
                values * scale,
                styles[k % len(styles)] if len(series) > 1 else "-",
                lw=0.6 if estimate else 0.9,
                alpha=0.75 if estimate else 1.0,
                zorder=1.5 if estimate else 2.5,
                color=color,
                label=f"{label}: {symbols[name]}" if len(drawn) > 1 else label,
            )
    shown_unit = _SCALED.get(unit, (unit, 1.0))[0]
    if len(panel) == 1 or "force" in panel:
        name = symbols.get(panel[0], panel[0]) if len(panel) == 1 else "force"
    else:  # a group of plugin signals: their symbols
        name = ", ".join(symbols.get(n, n) for n in panel)
    ax.set_ylabel(f"{name} [{shown_unit}]" if shown_unit else name)
    ax.grid(True, lw=0.3)
    _legend(ax)


def _legend(ax: Axes) -> None:
    """Outside the axes, on the right, so that it never covers data; a few entries at most."""
    handles, labels = ax.get_legend_handles_labels()
    if len(handles) < 2:
        return
    if len(handles) > _LEGEND_ENTRIES:
        more = len(handles) - (_LEGEND_ENTRIES - 1)
        handles = handles[: _LEGEND_ENTRIES - 1]
        labels = labels[: _LEGEND_ENTRIES - 1]
        (blank,) = ax.plot([], [], " ")
        handles.append(blank)
        labels.append(f"... and {more} more")
    ax.legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Save as PNG, SVG or PDF by the file's suffix (written under a temporary name)."""
    path = Path(path)
    if path.suffix.lower() not in (".png", ".svg", ".pdf"):
        raise UserError(f"-o {path}: the file must end in .png, .svg or .pdf")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path
