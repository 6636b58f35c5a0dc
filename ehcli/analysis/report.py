"""`ehcli report`: stored runs as one self-contained HTML file, to share.

One file, no external reference (styles inline, figures as base64 PNG in
``data:`` URIs, no script), so it opens offline in any browser and can be
mailed. For each run: a summary (cases by status, start, command, time),
its figures (the sweep or Monte Carlo figure when its cases differ in a
parameter or repeat; the time series when it stored some), the metrics'
statistics over its ok cases (and per point of a sweep: mean ± sd and n),
the cases not ok with their errors, every case's row, the experiment as
run, and its provenance (run.json, flattened). Several runs get an
overview table and their time series overlaid first.

Every figure is a ``<figure id="fig-...">`` and every table a ``<table
id="table-...">``, so a reader (or a test) can find each.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ehcli.analysis.compare import compare, read_run
from ehcli.analysis.sweep_table import point_statistics, read_sweep
from ehcli.errors import UserError
from ehcli.store import RunFolder, atomic_write_bytes
from ehcli.store.folder import EXPERIMENT

__all__ = ["MAX_ROWS", "Report", "build_report", "write_report"]

#: Rows of a run's case table shown in full; beyond, the first ones and a note.
MAX_ROWS = 500
_STYLE = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 78em; padding: 0 1em;
       color: #222; }
h1 { font-size: 1.6em; } h2 { border-bottom: 1px solid #ccc; margin-top: 2em; }
h3 { margin-top: 1.5em; }
table { border-collapse: collapse; margin: 0.5em 0 1em; font-size: 12px; }
caption { text-align: left; font-weight: 600; padding: 0.3em 0; }
th, td { border: 1px solid #ddd; padding: 2px 6px; vertical-align: top; }
th { background: #f3f3f3; text-align: left; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.scroll { overflow-x: auto; max-height: 40em; overflow-y: auto; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 12px; color: #555; white-space: pre-line; }
pre { background: #f7f7f7; padding: 0.8em; overflow-x: auto; font-size: 12px; }
.bad { color: #b00; } .meta { color: #555; } nav li { margin: 0.1em 0; }
"""


@dataclass
class Report:
    """What :func:`build_report` gives: the HTML and the ids of its figures and tables."""

    html: str
    figures: list[str] = field(default_factory=list)
    tables: list[str] = field(default_factory=list)


class _Page:
    """The document as it is written, with the ids of what it holds."""

    def __init__(self) -> None:
        self.parts: list[str] = []
        self.figures: list[str] = []
        self.tables: list[str] = []

    def add(self, text: str) -> None:
        self.parts.append(text)

    def figure(self, ident: str, fig: Any, title: str, caption: str) -> None:
        """Embed a matplotlib figure as a base64 PNG (and close it), titled and captioned."""
        import matplotlib.pyplot as plt

        buffer = io.BytesIO()
        fig.savefig(buffer, format="png", dpi=100)
        plt.close(fig)
        data = base64.b64encode(buffer.getvalue()).decode("ascii")
        self.figures.append(ident)
        self.add(
            f'<figure id="{_e(ident)}"><img alt="{_e(title)}" src="data:image/png;base64,{data}">'
            f"<figcaption><b>{_e(title)}.</b> {_e(caption)}</figcaption></figure>"
        )

    def table(
        self,
        ident: str,
        frame: pd.DataFrame,
        caption: str,
        units: dict[str, str] | None = None,
        note: str = "",
    ) -> None:
        """A DataFrame as a table: units in the headers, numbers to 6 digits, NaN blank."""
        units = units or {}
        self.tables.append(ident)
        head = "".join(
            f"<th>{_e(c)}{f' [{_e(units[c])}]' if units.get(c) else ''}</th>" for c in frame.columns
        )
        numeric = [pd.api.types.is_numeric_dtype(frame[c]) for c in frame.columns]
        rows = []
        for record in frame.itertuples(index=False):
            cells = "".join(
                f'<td class="num">{_e(_cell(v))}</td>' if num else f"<td>{_e(_cell(v))}</td>"
                for v, num in zip(record, numeric, strict=True)
            )
            rows.append(f"<tr>{cells}</tr>")
        self.add(
            f'<div class="scroll"><table id="{_e(ident)}"><caption>{_e(caption)}</caption>'
            f"<thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table></div>"
        )
        if note:
            self.add(f'<p class="meta">{_e(note)}</p>')


def _e(text: object) -> str:
    return html.escape(str(text), quote=True)


def _cell(value: Any) -> str:
    """A table cell: floats to 6 significant digits, NaN and None blank."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, float | np.floating):
        return f"{float(value):.6g}"
    return str(value)


def _slugs(names: list[str]) -> list[str]:
    """An id-safe name per run, unique (``-2``, ``-3`` after a repeated name)."""
    out: list[str] = []
    for name in names:
        slug = base = "".join(c if c.isalnum() or c in "-_" else "-" for c in name)
        n = 1
        while slug in out:
            n += 1
            slug = f"{base}-{n}"
        out.append(slug)
    return out


def _flatten(value: Any, prefix: str = "") -> dict[str, str]:
    """run.json as dotted keys and printable values (lists joined)."""
    if isinstance(value, dict):
        out: dict[str, str] = {}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}{k}."))
        return out
    if isinstance(value, list):
        text = (
            " ".join(map(str, value))
            if all(not isinstance(v, dict | list) for v in value)
            else json.dumps(value)
        )
        return {prefix[:-1]: text}
    return {prefix[:-1]: "" if value is None else str(value)}


def _distribution(cases: pd.DataFrame, metrics: list[str], units: dict[str, str]) -> pd.DataFrame:
    """Each metric over the ok cases: its unit, n, mean, sd, min, 5 %, median, 95 %, max."""
    ok = cases[cases["status"] == "ok"]
    rows = []
    for metric in metrics:
        values = ok[metric].to_numpy(dtype=float)
        values = values[np.isfinite(values)]
        if values.size == 0:
            rows.append({"metric": metric, "unit": units.get(metric, ""), "n": 0})
            continue
        p5, p50, p95 = np.percentile(values, [5, 50, 95])
        rows.append(
            {
                "metric": metric,
                "unit": units.get(metric, ""),
                "n": int(values.size),
                "mean": float(values.mean()),
                "sd": float(values.std(ddof=1)) if values.size > 1 else math.nan,
                "min": float(values.min()),
                "5 %": float(p5),
                "median": float(p50),
                "95 %": float(p95),
                "max": float(values.max()),
            }
        )
    return pd.DataFrame(rows)


def _per_point(cases: pd.DataFrame, keys: list[str], metrics: list[str]) -> pd.DataFrame:
    """A sweep's points: the keys, its ok and other cases, and each metric as ``mean ± sd``."""
    table = point_statistics(cases, keys, metrics[0])[keys + ["ok", "not_ok"]]
    table = table.rename(columns={"ok": "ok cases", "not_ok": "not ok"})
    for metric in metrics:
        stats = point_statistics(cases, keys, metric)
        table[metric] = [
            "" if not np.isfinite(m) else f"{m:.4g}" + (f" ± {s:.2g}" if np.isfinite(s) else "")
            for m, s in zip(stats["mean"], stats["sd"], strict=True)
        ]
    return table


def _run_section(page: _Page, path: Path, slug: str) -> None:
    from ehcli.analysis.plot import timeseries_figure
    from ehcli.analysis.sweep_plot import sweep_figure

    run = read_run(path)
    folder = RunFolder(path)
    info = folder.info()
    cases = run.cases
    counts = cases["status"].value_counts()
    page.add(f'<section id="run-{_e(slug)}"><h2>{_e(run.name)}</h2>')
    summary = ", ".join(f"{n} {s}" for s, n in counts.items())
    command = " ".join(map(str, info.get("ehcli_command", []))) or info.get("command", "")
    timings = info.get("timings", {})
    page.add(
        f'<p class="meta">{_e(folder.path)}: {len(cases)} case(s), {_e(summary)}; started '
        f"{_e(info.get('started_at', '?'))}, {float(timings.get('wall_seconds', math.nan)):.3g} s "
        f"wall; <code>{_e(command)}</code></p>"
    )
    table = read_sweep([path])
    page.add("<h3>Figures</h3>")
    if table.keys or table.replicated:
        swept = sweep_figure([path])
        what = "Monte Carlo" if swept.kind == "montecarlo" else "Sweep"
        page.figure(f"fig-{slug}-sweep", swept.figure, what, "\n".join(swept.caption))
    stored = folder.stored_cases()
    if stored:
        drawn = timeseries_figure([path])
        caption = "\n".join(drawn.notes) or f"Every stored case ({len(stored)})."
        page.figure(f"fig-{slug}-timeseries", drawn.figure, "Time series", caption)
    else:
        page.add('<p class="meta">No time series stored (its [output] timeseries).</p>')
    if len(cases) > 1:
        page.add("<h3>Statistics</h3>")
        page.table(
            f"table-{slug}-statistics",
            _distribution(cases, run.metrics, run.units),
            "Each metric over the ok cases",
        )
        if table.grid:
            page.table(
                f"table-{slug}-points",
                _per_point(cases, table.grid, run.metrics),
                "Each point of the sweep: mean ± sd over its ok cases",
                run.units,
            )
    page.add("<h3>Cases not ok</h3>")
    bad = cases[cases["status"] != "ok"]
    bad_view = bad[["case", "status", *run.varied, "error"]]
    page.table(
        f"table-{slug}-not-ok",
        bad_view,
        f"Cases not ok: {len(bad)} of {len(cases)}",
        run.units,
        "" if len(bad) else "Every case is ok.",
    )
    page.add("<h3>Cases</h3>")
    rows = compare([path]).frame
    page.table(
        f"table-{slug}-cases",
        rows.head(MAX_ROWS),
        f"Every case: the parameters that differ, the metrics ({len(rows)} rows)",
        run.units,
        f"The first {MAX_ROWS} of {len(rows)}; all of them: ehcli compare {path} --format csv"
        if len(rows) > MAX_ROWS
        else "",
    )
    page.add("<h3>Experiment, as run</h3>")
    text = (folder.path / EXPERIMENT).read_text(encoding="utf-8")
    page.add(f'<pre id="experiment-{_e(slug)}">{_e(text)}</pre>')
    page.add("<h3>Provenance</h3>")
    flat = _flatten(info)
    page.table(
        f"table-{slug}-provenance",
        pd.DataFrame({"key": list(flat), "value": list(flat.values())}),
        "run.json: versions, code, host, executor, timings",
    )
    page.add("</section>")


def _overview(page: _Page, paths: Sequence[Path]) -> None:
    from ehcli.analysis.plot import timeseries_figure

    rows = []
    for path in paths:
        run = read_run(path)
        info = RunFolder(path).info()
        ok = run.cases[run.cases["status"] == "ok"]
        rms = ok["rms_error"] if "rms_error" in ok else pd.Series(dtype=float)
        rows.append(
            {
                "run": run.name,
                "started": info.get("started_at", ""),
                "cases": len(run.cases),
                "ok": len(ok),
                "not ok": len(run.cases) - len(ok),
                "rms_error mean": float(rms.mean()) if len(rms) else math.nan,
                "rms_error sd": float(rms.std()) if len(rms) > 1 else math.nan,
                "controller": run.parameters.get("controller.model", ""),
                "friction": run.parameters.get("friction.model", ""),
            }
        )
    page.add('<section id="overview"><h2>Overview</h2>')
    page.table(
        "table-overview",
        pd.DataFrame(rows),
        "The runs",
        {"rms_error mean": "N", "rms_error sd": "N"},
    )
    if all(RunFolder(p).stored_cases() for p in paths):
        drawn = timeseries_figure(list(paths))
        page.figure(
            "fig-overview-timeseries",
            drawn.figure,
            "The runs' time series overlaid",
            "\n".join(drawn.notes),
        )
    page.add("</section>")


def build_report(runs: Sequence[str | Path], title: str | None = None) -> Report:
    """The HTML report of run folders ``runs``.

    Parameters
    ----------
    runs : list of path
        Run folders.
    title : str, optional
        The page's title (default: the runs' names).

    Returns
    -------
    Report
        The HTML text and the ids of its figures and tables.
    """
    from importlib.metadata import version

    paths = [Path(r) for r in runs]
    names = [RunFolder(p).name for p in paths]  # every run checked before anything is drawn
    heading = title or f"ehcli report: {', '.join(names)}"
    page = _Page()
    made = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    page.add(
        f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
        f'<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<title>{_e(heading)}</title><style>{_STYLE}</style></head><body>"
        f"<h1>{_e(heading)}</h1>"
        f'<p class="meta">Made {made} by ehcli {_e(version("ehcli"))} from {len(paths)} '
        "stored run(s); this file holds everything it shows and opens offline.</p>"
    )
    slugs = _slugs(names)
    links = "".join(
        f'<li><a href="#run-{_e(slug)}">{_e(n)}</a></li>'
        for n, slug in zip(names, slugs, strict=True)
    )
    overview = '<li><a href="#overview">Overview</a></li>' if len(paths) > 1 else ""
    page.add(f"<nav><ul>{overview}{links}</ul></nav>")
    if len(paths) > 1:
        _overview(page, paths)
    for path, slug in zip(paths, slugs, strict=True):
        _run_section(page, path, slug)
    page.add("</body></html>\n")
    return Report("".join(page.parts), page.figures, page.tables)


def write_report(
    runs: Sequence[str | Path], output: str | Path, title: str | None = None
) -> Report:
    """Build the report and write it to ``output`` (.html or .htm; under a temporary name)."""
    output = Path(output)
    if output.is_dir():
        raise UserError(f"-o {output}: a folder; give a file such as {output / 'report.html'}")
    if output.suffix.lower() not in (".html", ".htm"):
        raise UserError(f"-o {output}: the report is HTML; give a file ending in .html")
    report = build_report(runs, title)
    try:
        output.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(output, report.html.encode("utf-8"))
    except OSError as exc:
        raise UserError(f"-o {output}: cannot write there: {exc.strerror or exc}") from None
    return report
