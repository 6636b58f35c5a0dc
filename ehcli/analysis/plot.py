"""`ehcli plot`: the paper's pictures from stored runs (matplotlib, headless).

Default layout, one panel each, time on the shared x axis: desired and
actual force (and the force estimate when the run has one); the force
error; the command u (and a replay's recorded command); the controller's
signals (adapted parameters), a panel per declared group. Several runs, or
several cases, overlay:

- one colour per series (a run's case) in every panel; a figure legend
  (its title names the keys) gives each series by the values that tell it
  apart, or, for many values of one numeric key, a colour bar;
- within a panel, a signal per line style, with a key of the styles; a
  panel drawing only some of the series lists those;
- estimates and measurements (F̂, meas.*, u recorded) thinner and under the
  true signals, the desired force dashed on top; cases not ok (their status
  in the legend) fainter and under the ok ones;
- a panel no series has data for is left out, and every stored case is
  drawn, up to :data:`MAX_SERIES`; beyond, an even selection, and the
  figure's note says which and how to pick others (``cases=``).

Sweep and Monte Carlo figures (metrics against parameters, from
cases.parquet) are :mod:`ehcli.analysis.sweep_plot`'s.
"""

from __future__ import annotations

import io
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402

from ehcli.analysis.compare import RunTable, read_run  # noqa: E402
from ehcli.errors import UserError  # noqa: E402
from ehcli.store import RunFolder, atomic_write_bytes  # noqa: E402

__all__ = [
    "MAX_SERIES",
    "TimeSeriesFigure",
    "default_panels",
    "format_value",
    "make_figure",
    "nothing_stored",
    "parse_window",
    "save_figure",
    "timeseries_figure",
]

#: Series (run, case) drawn when no case is chosen; beyond, an even selection and a note.
MAX_SERIES = 20
#: From this many values of one numeric key, the series are coloured on a scale (a colour bar).
COLOUR_SCALE_FROM = 7

_ESTIMATES = ("force_hat", "force_hat_smooth")
#: Signals that estimate or measure another: drawn thinner, fainter and under the truth.
_MEASURED = {*_ESTIMATES, "u_recorded", "x_hat", "v_hat", "a_hat"}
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
_STYLES = ("-", "--", ":", "-.")


#: A time window [s]: (t0, t1), None for an open end.
_Window = tuple[float | None, float | None]


@dataclass
class _Series:
    """One (run, case) to draw: its samples, their field metadata, its parameters."""

    run: RunTable
    case: int
    frame: pd.DataFrame
    info: dict[str, dict[str, str]]
    status: str
    parameters: dict[str, Any]
    label: str = ""
    color: Any = None


@dataclass
class TimeSeriesFigure:
    """What :func:`timeseries_figure` gives: the figure and its notes (also in the figure)."""

    figure: Figure
    notes: list[str] = field(default_factory=list)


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


def format_value(value: object) -> str:
    """A parameter's value, short: floats to 4 significant digits."""
    if isinstance(value, float | np.floating):
        return f"{float(value):.4g}"
    return str(value)


def default_panels(
    columns: Sequence[str], info: Mapping[str, Mapping[str, str]] | None = None
) -> list[list[str]]:
    """The paper's layout for the columns a run has.

    Parameters
    ----------
    columns : list of str
        The stored columns (those with data).
    info : dict, optional
        Column -> field metadata: the plugins' signals (``ctrl.*``,
        ``friction.*``) of one ``group`` and unit share a panel; a signal
        without a group gets its own.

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
    command = [c for c in ("u", "u_recorded") if c in columns]
    if command:
        panels.append(command)
    groups: dict[tuple[str, str], list[str]] = {}
    for c in columns:
        if c.startswith(("ctrl.", "friction.")) and c not in _SKIP_SIGNALS:
            meta = info.get(c, {})
            groups.setdefault((meta.get("group") or c, meta.get("unit", "")), []).append(c)
    panels.extend(groups.values())
    return panels


def nothing_stored(folder: RunFolder, cases: int) -> str:
    """Why a run has no time series, after what its file said, and what to do instead."""
    output = folder.experiment().get("output", {})
    setting = output.get("timeseries", "auto") if isinstance(output, dict) else "auto"
    from ehcli.config.tables import AUTO_TIMESERIES_CASES

    if setting == "auto" and cases > AUTO_TIMESERIES_CASES:
        why = (
            f'[output] timeseries = "auto" keeps them up to {AUTO_TIMESERIES_CASES} cases '
            f"and the run has {cases}"
        )
    else:
        why = f"[output] timeseries = {json.dumps(setting)}"
    return (
        f"{folder.path}: the run stored no time series ({why}); `ehcli plot {folder.path} "
        "--kind sweep` draws its metrics, or rerun it with "
        "--set 'output.timeseries=\"first 5\"' to keep some"
    )


def make_figure(
    runs: Sequence[str | Path],
    cases: Sequence[int] | None = None,
    signals: Sequence[str] | None = None,
    window: _Window = (None, None),
    panels: list[list[str]] | None = None,
) -> Figure:
    """The time-series figure of run folders ``runs`` (:func:`timeseries_figure`'s figure)."""
    return timeseries_figure(runs, cases, signals, window, panels).figure


def timeseries_figure(
    runs: Sequence[str | Path],
    cases: Sequence[int] | None = None,
    signals: Sequence[str] | None = None,
    window: _Window = (None, None),
    panels: list[list[str]] | None = None,
    max_series: int = MAX_SERIES,
) -> TimeSeriesFigure:
    """Build the time-series figure for run folders ``runs``.

    Parameters
    ----------
    runs : list of path
    cases : list of int, optional
        Cases to draw, in each run (default: every stored case, at most
        ``max_series`` in all: beyond, an even selection, said in a note).
    signals : list of str, optional
        Columns to draw, one panel each, instead of the default layout.
    window : (t0, t1)
        Time window [s]; None for either end.
    panels : list of list of str, optional
        Explicit layout: the columns of each panel (overrides ``signals``).
    max_series : int
        Most series drawn when ``cases`` is not given.

    Returns
    -------
    TimeSeriesFigure
        The figure, and its notes (cases left out, cases not stored,
        panels without data), which the figure also shows under its axes.
    """
    tables = [read_run(r) for r in runs]
    chosen, notes = _choose(tables, cases, max_series)
    series = [_read(run, case, window) for run, case in chosen]
    title = _label_series(series)
    scale = _colour(series)
    columns = list(dict.fromkeys(c for s in series for c in s.frame.columns if _has_data(s, c)))
    if "force" in columns and "force_ref" in columns:
        columns.append("force error")
    if panels is None and signals:
        everything = {c for s in series for c in s.frame.columns}
        missing = [s for s in signals if s not in everything and s != "force error"]
        if missing:
            raise UserError(
                f"--signals: no column {', '.join(missing)}; the runs have "
                f"{', '.join(c for c in everything if c not in ('case', 't'))}"
            )
        panels = [[s] for s in signals]
    elif panels is None:
        info = {k: v for s in series for k, v in s.info.items()}
        panels = default_panels(columns, info)
    empty = [p for p in panels if not any(c in columns for c in p if c != "force_ref")]
    if empty:
        notes.append(
            "not drawn, no data in these cases: "
            + ", ".join("/".join(_SYMBOLS.get(c, c) for c in p) for p in empty)
        )
    panels = [p for p in panels if p not in empty]
    if not panels:
        raise UserError(
            f"{', '.join(r.name for r in tables)}: no data to draw in "
            f"{', '.join(c for p in empty for c in p)} for these cases"
        )
    fig, axes = plt.subplots(
        len(panels),
        1,
        sharex=True,
        squeeze=False,
        figsize=(8.6, 2.1 * len(panels) + 0.9),
        layout="constrained",
    )
    begin = min(float(s.frame["t"].iloc[0]) for s in series)
    end = max(float(s.frame["t"].iloc[-1]) for s in series)
    starts = {_metrics_start(run) for run in tables}
    every = set(range(len(series)))
    for ax, panel in zip(axes[:, 0], panels, strict=True):
        drawn = _draw_panel(ax, panel, series)
        _panel_legend(ax, panel, series, drawn if drawn != every and scale is None else set())
        for start in starts:
            if start is not None and start < end:
                # the metrics window (from [metrics] start): shaded behind the data, within it
                ax.axvspan(max(start, begin), end, color="0.93", lw=0, zorder=0)
    axes[-1, 0].set_xlabel("t [s]")
    if scale is not None:
        fig.colorbar(scale[0], ax=axes[:, 0].tolist(), label=scale[1], pad=0.01, aspect=40)
    elif len(series) > 1:
        handles = [Line2D([], [], color=s.color, lw=1.5) for s in series]
        fig.legend(
            handles,
            [s.label for s in series],
            title=title,
            loc="outside right upper",
            fontsize=7,
            title_fontsize=7,
        )
    off = [s for s in series if s.status != "ok"]
    if off and scale is not None:
        notes.append("not ok: " + ", ".join(f"{s.label} ({s.status})" for s in off))
    heading = ", ".join(dict.fromkeys(r.name for r in tables))
    if any(start is not None for start in starts):
        heading += "   (shaded: the metrics window)"
    fig.suptitle(heading, fontsize=10)
    if notes:
        fig.supxlabel("\n".join(notes), x=0.01, ha="left", fontsize=7, color="0.25")
    return TimeSeriesFigure(fig, notes)


def _choose(
    tables: list[RunTable], cases: Sequence[int] | None, max_series: int
) -> tuple[list[tuple[RunTable, int]], list[str]]:
    """The (run, case) pairs to draw, and notes on what was left out or not stored."""
    chosen: list[tuple[RunTable, int]] = []
    notes = []
    for run in tables:
        folder = RunFolder(run.path)
        stored = folder.stored_cases()
        if not stored:
            raise UserError(nothing_stored(folder, len(run.cases)))
        if cases is not None:
            chosen += [(run, c) for c in cases]
            continue
        chosen += [(run, c) for c in stored]
        if len(stored) < len(run.cases):
            setting = folder.experiment().get("output", {}).get("timeseries", "auto")
            notes.append(
                f"{run.name}: time series stored for {len(stored)} of {len(run.cases)} cases "
                f"([output] timeseries = {json.dumps(setting)})"
            )
    if cases is None and len(chosen) > max_series:
        picked = sorted(set(np.linspace(0, len(chosen) - 1, max_series).round().astype(int)))
        kept = [chosen[i] for i in picked]
        notes.append(
            f"drawn: {len(kept)} of {len(chosen)} stored cases, evenly spread "
            f"({_case_list(kept)}); choose others with --case N (repeatable)"
        )
        chosen = kept
    return chosen, notes


def _case_list(pairs: list[tuple[RunTable, int]], limit: int = 90) -> str:
    """``"cases 0, 3, 6, ... of sweep"``: the drawn cases of each run, cut to ``limit``."""
    by_run: dict[str, list[int]] = {}
    for run, case in pairs:
        by_run.setdefault(run.name, []).append(case)
    parts = []
    for name, ids in by_run.items():
        text = ", ".join(map(str, ids))
        if len(text) > limit:
            text = text[: text.rfind(",", 0, limit)] + f", ..., {ids[-1]}"
        parts.append(f"{name} cases {text}" if len(by_run) > 1 else f"cases {text}")
    return "; ".join(parts)


def _read(run: RunTable, case: int, window: _Window) -> _Series:
    """One case's time series in ``window``, with its status and parameters."""
    folder = RunFolder(run.path)
    frame, _ = folder.read_case(case)
    described = folder.signal_info(case)
    if window[0] is not None:
        frame = frame[frame["t"] >= window[0]]
    if window[1] is not None:
        frame = frame[frame["t"] <= window[1]]
    if frame.empty:
        raise UserError(f"--window: no samples of {run.name} case {case} in it")
    row = run.cases[run.cases["case"] == case]
    record = row.iloc[0].to_dict() if len(row) else {}
    status = str(record.get("status", "ok"))
    parameters = {**run.parameters, **{k: record.get(k) for k in run.varied}}
    return _Series(run, case, frame, described, status, parameters)


def _has_data(series: _Series, column: str) -> bool:
    """Whether a column holds a finite sample (a signal a case lacks is null there)."""
    if column in ("case", "t"):
        return False
    values = series.frame[column]
    return bool(pd.api.types.is_numeric_dtype(values) and np.isfinite(values.to_numpy()).any())


def _identity(value: object) -> str:
    return json.dumps(value, default=str, sort_keys=True)


def _label_series(series: list[_Series]) -> str:
    """Give each series a short label (the values telling it apart); returns their keys.

    The keys are the swept or overridden ones whose values differ between the
    series, with the run's name first when there are several runs; when
    those leave two series alike, the other parameters that differ (as
    compare shows them), then the case number.
    """
    runs = list(dict.fromkeys(s.run.name for s in series))
    swept = list(dict.fromkeys(k for s in series for k in s.run.varied))
    keys = [k for k in swept if len({_identity(s.parameters.get(k)) for s in series}) > 1]
    names = (["run"] if len(runs) > 1 else []) + [
        "replicate" if k == "sweep.replicate" else k for k in keys
    ]

    def values(s: _Series, chosen: list[str]) -> list[str]:
        out = [s.run.name] if len(runs) > 1 else []
        return out + [format_value(s.parameters.get(k)) for k in chosen]

    if len({tuple(values(s, keys)) for s in series}) < len(series):
        others = list(dict.fromkeys(k for s in series for k in s.parameters if k not in keys))
        differ = [k for k in others if len({_identity(s.parameters.get(k)) for s in series}) > 1]
        keys, names = keys + differ[:2], names + differ[:2]
    duplicate = len({tuple(values(s, keys)) for s in series}) < len(series)
    for s in series:
        parts = values(s, keys)
        if len(series) == 1:
            parts = [s.run.name]
        elif duplicate or not parts:
            parts.append(f"case {s.case}")
        s.label = ", ".join(parts) + ("" if s.status == "ok" else f" ({s.status})")
    if duplicate or (not keys and len(runs) == 1 and len(series) > 1):
        names.append("case")
    units = {k: u for s in series for k, u in s.run.units.items() if u}
    return ", ".join(f"{n} [{units[n]}]" if n in units else n for n in names)


def _colour(series: list[_Series]) -> tuple[Any, str] | None:
    """Set each series' colour; returns (mappable, label) when they go on a colour scale.

    A scale when the series differ in one numeric key only and in many values
    (:data:`COLOUR_SCALE_FROM`), else a colour each from tab10 (tab20 beyond
    ten series, then cycling).
    """
    runs = {s.run.name for s in series}
    swept = list(dict.fromkeys(k for s in series for k in s.run.varied if k != "sweep.replicate"))
    keys = [k for k in swept if len({_identity(s.parameters.get(k)) for s in series}) > 1]
    if len(runs) == 1 and len(keys) == 1:
        values = [s.parameters.get(keys[0]) for s in series]
        numeric = all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
        if numeric and len(set(values)) >= COLOUR_SCALE_FROM:
            from matplotlib import cm, colors

            array = np.asarray(values, dtype=float)
            low, high = float(array.min()), float(array.max())
            norm = (
                colors.LogNorm(low, high)
                if low > 0 and high / low >= 10
                else colors.Normalize(low, high)
            )
            mappable = cm.ScalarMappable(norm=norm, cmap="viridis")
            for s, v in zip(series, array, strict=True):
                s.color = mappable.to_rgba(v)
            unit = next((s.run.units.get(keys[0]) for s in series if s.run.units.get(keys[0])), "")
            return mappable, f"{keys[0]} [{unit}]" if unit else keys[0]
    palette = plt.get_cmap("tab10" if len(series) <= 10 else "tab20")
    for i, s in enumerate(series):
        s.color = palette(i % palette.N)
    return None


def _metrics_start(run: RunTable) -> float | None:
    """``[metrics] start`` [s] of a run (None when it has none)."""
    start = run.parameters.get("metrics.start")
    return float(start) if isinstance(start, int | float) else None


def _values(series: _Series, name: str) -> tuple[pd.Series | None, str]:
    """A panel column's samples in a series (None when it has none) and their unit."""
    frame = series.frame
    if name == "force error":
        if "force" not in frame or "force_ref" not in frame:
            return None, "N"
        values, unit = frame["force_ref"] - frame["force"], "N"
    elif name in frame:
        values, unit = frame[name], series.info.get(name, {}).get("unit", "")
    else:
        return None, ""
    if not (pd.api.types.is_numeric_dtype(values) and np.isfinite(values.to_numpy()).any()):
        return None, unit
    return values, unit


def _symbol(name: str, series: list[_Series]) -> str:
    for s in series:
        label = s.info.get(name, {}).get("label")
        if label:
            return label
    return _SYMBOLS.get(name, name)


def _is_measured(name: str) -> bool:
    """An estimate or a measurement of another signal (F̂, meas.*, u recorded)."""
    return name in _MEASURED or name.startswith("meas.")


def _signal_colour(series: _Series, name: str, signals: list[str], count: int) -> Any:
    """The series' colour; when it is alone, a colour per signal (F against F̂, u against
    the recorded u), which line styles alone tell apart badly."""
    return series.color if count > 1 else f"C{signals.index(name) % 10}"


def _draw_panel(ax: Axes, panel: list[str], series: list[_Series]) -> set[int]:
    """One panel: each series in its colour, a line style per signal; returns the series drawn.

    Estimates and measurements go under the true signals; the desired force
    is dashed on top, once when the series share it.
    """
    signals = [n for n in panel if n != "force_ref"]
    # an estimate is faded only where it would hide the true signal it estimates
    beside_truth = any(
        not _is_measured(n) and any(_values(s, n)[0] is not None for s in series) for n in signals
    )
    unit = ""
    drawn: set[int] = set()
    references: list[np.ndarray] = []
    for j, s in enumerate(series):
        for name in panel:
            values, unit_here = _values(s, name)
            if values is None:
                continue
            unit = unit_here or unit
            shown, scale = _SCALED.get(unit_here, (unit_here, 1.0))
            if name == "force_ref":
                samples = values.to_numpy()
                if any(len(r) == len(samples) and np.array_equal(r, samples) for r in references):
                    continue  # the series share it: one line is enough
                references.append(samples)
                ax.plot(
                    s.frame["t"],
                    values * scale,
                    "--",
                    lw=0.9,
                    color="0.15",
                    zorder=3.5,
                    label="_",
                    gid=f"{s.run.name}/{s.case}/{name}",
                )
                continue
            measured = beside_truth and _is_measured(name)
            # a case not ok (diverged, unstable, ...) under the ok ones, which it would hide
            ok = s.status == "ok"
            ax.plot(
                s.frame["t"],
                values * scale,
                _STYLES[signals.index(name) % len(_STYLES)],
                lw=(0.6 if measured else 1.0) * (1.0 if ok else 0.8),
                alpha=(0.55 if measured else 1.0) * (1.0 if ok else 0.6),
                zorder=(1.5 if measured else 2.5) - (0.0 if ok else 1.0),
                color=_signal_colour(s, name, signals, len(series)),
                label="_",
                gid=f"{s.run.name}/{s.case}/{name}",  # what it is, for readers of the figure
            )
            drawn.add(j)
    shown_unit = _SCALED.get(unit, (unit, 1.0))[0]
    if len(panel) == 1 or "force" in panel or set(panel) <= {"force_ref", *_ESTIMATES}:
        name = _symbol(panel[0], series) if len(panel) == 1 else "force"
    elif panel[0] == "u":
        name = "u"
    else:  # a group of plugin signals: their symbols
        name = ", ".join(_symbol(n, series) for n in panel)
    ax.set_ylabel(f"{name} [{shown_unit}]" if shown_unit else name)
    ax.grid(True, lw=0.3)
    return drawn


def _panel_legend(ax: Axes, panel: list[str], series: list[_Series], subset: set[int]) -> None:
    """The panel's own key, outside on the right: its signals' line styles when it draws
    several, and the series it draws when not all of them."""
    signals = [n for n in panel if n != "force_ref"]
    present = [
        n for n in panel if any(_values(s, n)[0] is not None for s in series) or n == "force_ref"
    ]
    handles: list[Line2D] = []
    labels: list[str] = []
    if len(present) > 1:
        for name in present:
            if name == "force_ref":
                handles.append(Line2D([], [], ls="--", lw=0.9, color="0.15"))
            else:
                measured = _is_measured(name)
                style = _STYLES[signals.index(name) % len(_STYLES)]
                colour = "0.35" if len(series) > 1 else f"C{signals.index(name) % 10}"
                handles.append(Line2D([], [], ls=style, lw=0.8 if measured else 1.2, color=colour))
            labels.append(_symbol(name, series))
    for j in sorted(subset):
        handles.append(Line2D([], [], color=series[j].color, lw=1.5))
        labels.append(series[j].label)
    if handles:
        ax.legend(handles, labels, fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def save_figure(fig: Figure, path: str | Path) -> Path:
    """Save as PNG, SVG or PDF by the file's suffix (written under a temporary name)."""
    path = Path(path)
    if path.suffix.lower() not in (".png", ".svg", ".pdf"):
        raise UserError(f"-o {path}: the file must end in .png, .svg or .pdf")
    path.parent.mkdir(parents=True, exist_ok=True)
    buffer = io.BytesIO()
    fig.savefig(buffer, format=path.suffix.lower()[1:], dpi=120)
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())  # a temporary of its own, never a link's
    return path
