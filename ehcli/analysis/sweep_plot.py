"""Sweep and Monte Carlo figures: a metric against the parameters, from cases.parquet alone.

The runs' cases are read as one table with its keys
(:mod:`ehcli.analysis.sweep_table`): the swept parameters, ``run`` for
several runs; ``sweep.replicate`` is what a point's statistics are over.

- **Grid** (``[sweep] grid`` or ``zip``): the metric against a key (``x``),
  mean ± sd over the ok cases of each point (a band; each case a dot), a
  line per value of a second key (``by``), or a heat map of the mean over
  two keys. A text key (a plugin's name) is drawn at evenly spaced ticks
  with error bars instead of a band.
- **Monte Carlo** (``[sweep.random]``): a histogram (or ECDF) of the metric
  with its mean and 5-95 % range, and its scatter against each drawn key
  with the correlation; replicates alone (``repeat`` without a sweep) give
  the histogram only.

Cases whose status is not ``ok`` (failed, diverged, unstable, ...) are left
out of every statistic and drawn apart as red crosses (at their value, or
on the axis when it is NaN); the figure's note counts them by status.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.transforms import blended_transform_factory  # noqa: E402

from ehcli.analysis.plot import format_value  # noqa: E402
from ehcli.analysis.sweep_table import (  # noqa: E402
    REPLICATE,
    SweepTable,
    is_numeric,
    ordered_values,
    point_statistics,
    read_sweep,
)
from ehcli.errors import UserError  # noqa: E402

__all__ = ["DEFAULT_METRIC", "SweepFigure", "sweep_figure"]

DEFAULT_METRIC = "rms_error"
#: A key with more values than this is a heat map's axis rather than a line each.
MAX_LINES = 6
#: Random keys scattered against by default (``x`` picks another).
MAX_SCATTERS = 4
#: Points with at most this many cases show each case as a dot.
MAX_DOTS = 30
_NOT_OK = "tab:red"


@dataclass
class SweepFigure:
    """What :func:`sweep_figure` gives: the figure, its caption (drawn under it), its kind.

    ``notes`` are the caption's lines worth telling on a terminal: keys
    pooled, cases not ok.
    """

    figure: Figure
    caption: list[str]
    kind: str  # "lines", "heatmap" or "montecarlo"

    @property
    def notes(self) -> list[str]:
        return [line for line in self.caption if line.startswith(("pooled", "not ok"))]


def _label(name: str, units: dict[str, str]) -> str:
    unit = units.get(name, "")
    return f"{name} [{unit}]" if unit else name


def _log_scale(values: pd.Series) -> bool:
    """Log axis for positive values spread over a decade or more, or spaced geometrically."""
    if not is_numeric(values):
        return False
    v = np.unique(values.dropna().to_numpy(dtype=float))
    if len(v) < 3 or v[0] <= 0:
        return False
    if v[-1] / v[0] >= 10:
        return True
    linear, geometric = np.diff(v), np.diff(np.log(v))
    geometric_steps = np.std(geometric) / np.mean(geometric) < np.std(linear) / np.mean(linear)
    return bool(v[-1] / v[0] >= 4 and geometric_steps)


def sweep_figure(
    runs: Sequence[str | Path],
    metrics: Sequence[str] | None = None,
    x: str | None = None,
    by: str | None = None,
    style: str = "auto",
    ecdf: bool = False,
) -> SweepFigure:
    """The figure of a sweep or a Monte Carlo, from the runs' cases.parquet.

    Parameters
    ----------
    runs : list of path
        Run folders; several are read as one table, ``run`` a key.
    metrics : list of str, optional
        Metrics of cases.parquet, a row of panels each (default
        :data:`DEFAULT_METRIC`, else the first metric).
    x : str, optional
        The key on the x axis (default: the numeric grid key with the most
        values, else a text one); a drawn key makes it a Monte Carlo scatter
        against that key alone.
    by : str, optional
        A line per value of this key, or the heat map's y axis (default:
        another grid key, the one with the fewest values).
    style : {"auto", "lines", "heatmap"}
        ``auto``: a heat map when ``by`` has more than :data:`MAX_LINES`
        values.
    ecdf : bool
        Monte Carlo: the empirical distribution function instead of a
        histogram.

    Returns
    -------
    SweepFigure

    Raises
    ------
    UserError
        For an unknown metric or key, or runs whose cases differ in nothing.
    """
    table = read_sweep(runs)
    chosen = _chosen_metrics(table, metrics)
    for option, key in (("--x", x), ("--by", by)):
        if key is not None and key not in table.keys:
            raise UserError(
                f"{option} {key}: not a key that differs between the cases; the runs' keys: "
                f"{', '.join(table.keys) or 'none'}"
            )
    if by is not None and by == x:
        raise UserError(f"--by {by}: the same key as --x; give another")
    if by is not None and by in table.random:
        raise UserError(
            f"--by {by}: a drawn key (each case its own value); give it as --x for its "
            f"scatter, or --by one of {', '.join(table.grid) or 'the grid keys (none here)'}"
        )
    if style == "heatmap" and not (len(table.grid) >= 2 or (x and by)):
        raise UserError(
            "--heatmap needs two keys that differ between the cases; the runs have "
            f"{', '.join(table.keys) or 'none'}"
        )
    # draws give the Monte Carlo figure (a grid key beside them its colours), unless --x
    # names a grid key: then the grid's figure, pooled over the draws
    drawn_x = x in table.random if x is not None else True
    if (table.random and drawn_x and by not in table.random) or (
        not table.keys and table.replicated
    ):
        return _monte_carlo(table, chosen, x, by, ecdf)
    if not table.grid:
        raise UserError(
            f"{', '.join(table.runs)}: every case has the same parameters, nothing to draw a "
            "metric against; `ehcli plot` draws its time series"
        )
    return _grid(table, chosen, x, by, style)


def _chosen_metrics(table: SweepTable, metrics: Sequence[str] | None) -> list[str]:
    if not metrics:
        return [DEFAULT_METRIC if DEFAULT_METRIC in table.metrics else table.metrics[0]]
    unknown = [m for m in metrics if m not in table.metrics]
    if unknown:
        raise UserError(
            f"--metric: unknown {', '.join(unknown)}; the runs have {', '.join(table.metrics)}"
        )
    return list(metrics)


def _default_axes(table: SweepTable, x: str | None, by: str | None) -> tuple[str, str | None]:
    """The x key (numeric with the most values first) and the by key (``run`` for several
    runs, else the one with the fewest values)."""
    frame = table.frame
    if x is None:
        candidates = [k for k in table.grid if k != by]
        x = max(
            candidates,
            key=lambda k: (is_numeric(frame[k]), frame[k].nunique(), -candidates.index(k)),
        )
    if by is None:
        others = [k for k in table.grid if k != x]
        if "run" in others:  # several runs: a line each (their other settings may differ)
            by = "run"
        elif others:
            by = min(others, key=lambda k: (frame[k].nunique(), others.index(k)))
    return x, by


def _notes(table: SweepTable, used: list[str], kind: str) -> list[str]:
    """The caption: what a point's statistics are over, keys pooled, cases not ok."""
    frame, notes = table.frame, []
    # a Monte Carlo's drawn keys not scattered against are left out, not pooled
    pooled = [k for k in (table.grid if kind == "montecarlo" else table.keys) if k not in used]
    if kind != "montecarlo":
        sizes = frame[frame["status"] == "ok"].groupby(used).size()
        if len(sizes) and sizes.max() > 1:
            over = "the ok cases of each point"
            if table.replicated:
                over += f" ({REPLICATE} 0-{int(frame[REPLICATE].max())})"
            notes.append(
                f"cell: the mean over {over}"
                if kind == "heatmap"
                else f"mean ± sd over {over}; dots: the cases"
            )
        else:
            notes.append("one case per point (no replicates: [sweep] repeat = N gives mean ± sd)")
    if pooled:
        notes.append(
            "pooled over "
            + ", ".join(f"{k} ({frame[k].nunique()} values)" for k in pooled)
            + " (--x / --by choose the keys)"
        )
    bad = frame[frame["status"] != "ok"]
    if len(bad):
        counts = bad["status"].value_counts()
        notes.append(
            f"not ok: {len(bad)} of {len(frame)} cases ("
            + ", ".join(f"{s} {n}" for s, n in counts.items())
            + "), drawn as red crosses (on the axis when their metric is NaN), in no statistic"
        )
    return notes


def _finish(fig: Figure, table: SweepTable, what: str, notes: list[str]) -> None:
    fig.suptitle(f"{', '.join(table.runs)}: {what}", fontsize=10)
    if notes:
        fig.supxlabel("\n".join(notes), x=0.01, ha="left", fontsize=7, color="0.25")


def _positions(values: pd.Series, order: list[Any]) -> np.ndarray:
    """Text values at evenly spaced ticks 0, 1, ... in ``order``."""
    index = {v: i for i, v in enumerate(order)}
    return np.array([index[v] for v in values], dtype=float)


def _mark_not_ok(ax: Axes, xs: np.ndarray, ys: np.ndarray, statuses: np.ndarray) -> None:
    """Red crosses at the not-ok cases: at their value, or on the axis when it is NaN."""
    on_axis = blended_transform_factory(ax.transData, ax.transAxes)
    for status in dict.fromkeys(statuses):
        mine = statuses == status
        finite = mine & np.isfinite(ys)
        label = f"{status} ({int(mine.sum())})"
        if finite.any():
            ax.scatter(
                xs[finite], ys[finite], marker="x", color=_NOT_OK, s=24, zorder=4, label=label
            )
            label = "_"
        if (mine & ~finite).any():
            # on the axis: widen the x range to them, leaving y to the data
            low = ax.dataLim.y0 if np.isfinite(ax.dataLim.y0) else 0.0
            ax.update_datalim(
                np.column_stack([xs[mine & ~finite], np.full((mine & ~finite).sum(), low)])
            )
            ax.autoscale_view()
            ax.scatter(
                xs[mine & ~finite],
                np.full(int((mine & ~finite).sum()), 0.02),
                marker="x",
                color=_NOT_OK,
                s=24,
                zorder=4,
                transform=on_axis,
                clip_on=False,
                label=label,
            )


def _grid(
    table: SweepTable, metrics: list[str], x: str | None, by: str | None, style: str
) -> SweepFigure:
    x, by = _default_axes(table, x, by)
    frame = table.frame
    heat = by is not None and (
        style == "heatmap" or (style == "auto" and frame[by].nunique() > MAX_LINES)
    )
    if style == "lines" or by is None:
        heat = False
    kind = "heatmap" if heat else "lines"
    used = [x] + ([by] if by else [])
    fig, axes = plt.subplots(
        len(metrics),
        1,
        squeeze=False,
        sharex=not heat,
        figsize=(7.6, 3.1 * len(metrics) + 0.9),
        layout="constrained",
    )
    for ax, metric in zip(axes[:, 0], metrics, strict=True):
        if heat:
            assert by is not None
            _heatmap(fig, ax, table, metric, x, by)
        else:
            _lines(ax, table, metric, x, by)
    if not heat:
        axes[-1, 0].set_xlabel(_label(x, table.units))
    against = f"against {x}" + ((f" and {by}" if heat else f", a line per {by}") if by else "")
    caption = _notes(table, used, kind)
    _finish(fig, table, f"{', '.join(metrics)} {against}", caption)
    return SweepFigure(fig, caption, kind)


def _lines(ax: Axes, table: SweepTable, metric: str, x: str, by: str | None) -> None:
    """Mean ± sd of ``metric`` against ``x``: a band (numeric x) or error bars (text x)."""
    frame = table.frame
    numeric = is_numeric(frame[x])
    order = ordered_values(frame[x])
    groups = ordered_values(frame[by]) if by else [None]
    palette = plt.get_cmap("tab10")
    for i, group in enumerate(groups):
        rows = frame if by is None else frame[frame[by] == group]
        color = palette(i % 10) if by else "tab:blue"
        label = format_value(group) if by else metric
        stats = point_statistics(rows, [x], metric)
        stats = stats[stats["n"] > 0]  # a point with no ok case: its crosses only
        ok = rows[rows["status"] == "ok"]
        if numeric:
            xs, dots = stats[x].to_numpy(dtype=float), ok[x].to_numpy(dtype=float)
        else:
            shift = (i - (len(groups) - 1) / 2) * 0.08
            xs = _positions(stats[x], order) + shift
            dots = _positions(ok[x], order) + shift
        mean, sd = stats["mean"].to_numpy(), stats["sd"].to_numpy()
        if numeric:
            ax.plot(xs, mean, "o-", ms=3.5, lw=1.3, color=color, label=label, zorder=3)
            band = np.isfinite(sd)
            if band.any():
                ax.fill_between(
                    xs, mean - sd, mean + sd, where=band, color=color, alpha=0.22, lw=0, zorder=2
                )
        else:
            ax.errorbar(
                xs, mean, yerr=sd, fmt="o", ms=4, capsize=3, color=color, label=label, zorder=3
            )
        if len(stats) and stats["n"].max() > 1 and stats["n"].max() <= MAX_DOTS:
            ax.scatter(dots, ok[metric], s=7, color=color, alpha=0.4, lw=0, zorder=2.5)
    bad = frame[frame["status"] != "ok"]
    if len(bad):
        xs = bad[x].to_numpy(dtype=float) if numeric else _positions(bad[x], order)
        _mark_not_ok(ax, xs, bad[metric].to_numpy(dtype=float), bad["status"].to_numpy())
    if numeric and _log_scale(frame[x]):
        ax.set_xscale("log")
    if not numeric:
        ax.set_xticks(range(len(order)), [format_value(v) for v in order])
        if max(len(format_value(v)) for v in order) * len(order) > 60:
            ax.tick_params(axis="x", labelrotation=20)
    ax.set_ylabel(_label(metric, table.units))
    ax.grid(True, lw=0.3)
    handles, labels = ax.get_legend_handles_labels()
    sizes = frame[frame["status"] == "ok"].groupby([x, by] if by else [x]).size()
    most = int(sizes.max()) if len(sizes) else 0
    if most > 1:  # what the bands (error bars) are
        from matplotlib.patches import Patch

        handles.append(Patch(color="0.6", alpha=0.5, lw=0))
        labels.append(f"± 1 sd (n ≤ {most})")
    if len(handles) > 1 or by:
        ax.legend(
            handles,
            labels,
            fontsize=7,
            title=_label(by, table.units) if by else None,
            title_fontsize=7,
            loc="upper left",
            bbox_to_anchor=(1.01, 1.0),
        )


def _heatmap(fig: Figure, ax: Axes, table: SweepTable, metric: str, x: str, y: str) -> None:
    """The mean of ``metric`` over the ok cases of each (x, y) cell; crosses for cells with
    cases not ok, grey for a cell without an ok case."""
    frame = table.frame
    xs, ys = ordered_values(frame[x]), ordered_values(frame[y])
    stats = point_statistics(frame, [y, x], metric)
    grid = stats.pivot_table(index=y, columns=x, values="mean", dropna=False)
    grid = grid.reindex(index=ys, columns=xs)
    values = np.ma.masked_invalid(grid.to_numpy(dtype=float))
    mesh = ax.pcolormesh(
        np.arange(len(xs) + 1) - 0.5,
        np.arange(len(ys) + 1) - 0.5,
        values,
        cmap="viridis",
        shading="flat",
    )
    ax.set_facecolor("0.85")  # cells with no ok case
    fig.colorbar(mesh, ax=ax, label=f"{_label(metric, table.units)} (mean)", pad=0.01)
    bad = frame[frame["status"] != "ok"].groupby([y, x]).size()
    if len(xs) * len(ys) <= 150:
        finite = values.compressed()
        middle = (finite.min() + finite.max()) / 2 if finite.size else 0.0
        for i, j in np.ndindex(len(ys), len(xs)):
            v = grid.iloc[i, j]
            if np.isfinite(v):
                color = "white" if v < middle else "black"
                ax.text(j, i, f"{v:.3g}", ha="center", va="center", fontsize=6.5, color=color)
    for (yv, xv), count in bad.items():
        ax.text(
            xs.index(xv) + 0.45,
            ys.index(yv) + 0.42,
            f"×{count}",
            ha="right",
            va="bottom",
            fontsize=6,
            color=_NOT_OK,
            fontweight="bold",
        )
    ax.set_xticks(range(len(xs)), [format_value(v) for v in xs])
    ax.set_yticks(range(len(ys)), [format_value(v) for v in ys])
    if max(len(format_value(v)) for v in xs) * len(xs) > 50:
        ax.tick_params(axis="x", labelrotation=30)
    ax.set_xlabel(_label(x, table.units))
    ax.set_ylabel(_label(y, table.units))
    ax.set_title(f"{metric}: mean over the ok cases of each cell", fontsize=8)


def _monte_carlo(
    table: SweepTable, metrics: list[str], x: str | None, by: str | None, ecdf: bool
) -> SweepFigure:
    """A row per metric: its distribution, then its scatter against each drawn key."""
    frame = table.frame
    keys = [x] if x is not None else table.random[:MAX_SCATTERS]
    if by is None:
        few = [k for k in table.grid if frame[k].nunique() <= MAX_LINES]
        by = few[0] if len(table.grid) == 1 and few else None
    groups = ordered_values(frame[by]) if by else [None]
    palette = plt.get_cmap("tab10")
    colors = {g: palette(i % 10) if by else "tab:blue" for i, g in enumerate(groups)}
    fig, axes = plt.subplots(
        len(metrics),
        1 + len(keys),
        squeeze=False,
        figsize=(3.3 * (1 + len(keys)) + 0.6, 2.9 * len(metrics) + 1.0),
        layout="constrained",
    )
    ok = frame[frame["status"] == "ok"]
    bad = frame[frame["status"] != "ok"]
    for row, metric in enumerate(metrics):
        _distribution(axes[row, 0], ok, metric, by, groups, colors, ecdf, table.units)
        for col, key in enumerate(keys, start=1):
            ax = axes[row, col]
            for group in groups:
                rows = ok if by is None else ok[ok[by] == group]
                ax.scatter(
                    rows[key],
                    rows[metric],
                    s=7,
                    alpha=0.55,
                    lw=0,
                    color=colors[group],
                    label=format_value(group) if by else "_",
                )
            if len(bad):
                _mark_not_ok(
                    ax,
                    bad[key].to_numpy(dtype=float),
                    bad[metric].to_numpy(dtype=float),
                    bad["status"].to_numpy(),
                )
            finite = ok[[key, metric]].dropna()
            r = finite[key].corr(finite[metric]) if len(finite) > 2 else float("nan")
            ax.set_title(f"r = {r:.2f}" if np.isfinite(r) else "r: -", fontsize=8)
            ax.set_xlabel(_label(key, table.units))
            ax.set_ylabel(_label(metric, table.units))
            ax.grid(True, lw=0.3)
            if _log_scale(frame[key]) and frame[key].max() / frame[key].min() >= 10:
                ax.set_xscale("log")
            ax.tick_params(axis="x", labelsize=7)
            ax.xaxis.get_offset_text().set_fontsize(7)
            if col == len(keys) and (by or len(bad)):
                ax.legend(
                    fontsize=7,
                    title=_label(by, table.units) if by else None,
                    title_fontsize=7,
                    loc="upper left",
                    bbox_to_anchor=(1.01, 1.0),
                )
    notes = _notes(table, [*keys, *([by] if by else [])], "montecarlo")
    if keys:
        seeds = ", ".join(f"{run} seed {s}" for run, s in table.seeds.items() if s is not None)
        drawn = f"drawn by [sweep.random] ({seeds})" if seeds else "drawn by [sweep.random]"
        notes.insert(0, f"{len(frame)} cases {drawn}; r: Pearson's correlation over the ok cases")
    else:
        notes.insert(0, f"{len(frame)} cases: the replicates of one point (sweep.replicate)")
    what = f"{', '.join(metrics)} over {len(frame)} cases"
    _finish(fig, table, what, notes)
    return SweepFigure(fig, notes, "montecarlo")


def _distribution(
    ax: Axes,
    ok: pd.DataFrame,
    metric: str,
    by: str | None,
    groups: list[Any],
    colors: dict[Any, Any],
    ecdf: bool,
    units: dict[str, str],
) -> None:
    """The histogram (or ECDF) of ``metric`` over the ok cases, its mean and 5-95 % range."""
    values = ok[metric].to_numpy(dtype=float)
    values = values[np.isfinite(values)]
    if values.size:
        bins = np.histogram_bin_edges(values, bins=min(40, max(8, int(np.sqrt(values.size)))))
    else:
        bins = np.linspace(0.0, 1.0, 9)
    for group in groups:
        rows = ok if by is None else ok[ok[by] == group]
        mine = rows[metric].to_numpy(dtype=float)
        mine = mine[np.isfinite(mine)]
        label = format_value(group) if by else "_"
        if ecdf:
            ax.ecdf(mine, color=colors[group], label=label)
        else:
            # one group: bars (white edges); several: an outline each, in its colour
            style: dict[str, Any] = (
                {"histtype": "bar", "edgecolor": "white", "linewidth": 0.4, "alpha": 0.75}
                if by is None
                else {"histtype": "step", "linewidth": 1.4}
            )
            ax.hist(mine, bins=list(bins), color=colors[group], label=label, **style)
    unit = units.get(metric, "")
    if values.size:
        mean = float(values.mean())
        low, high = np.percentile(values, [5, 95])
        ax.axvline(mean, color="black", lw=1.1, label=f"mean {mean:.4g} {unit}".rstrip())
        ax.axvline(
            low,
            color="black",
            lw=0.8,
            ls=":",
            label=f"5-95 %: {low:.4g}-{high:.4g} {unit}".rstrip(),
        )
        ax.axvline(high, color="black", lw=0.8, ls=":")
    ax.set_xlabel(_label(metric, units))
    ax.set_ylabel("fraction of cases" if ecdf else "cases")
    ax.set_title(f"n = {values.size} ok", fontsize=8)
    ax.grid(True, lw=0.3)
    ax.legend(fontsize=6.5, loc="best")
