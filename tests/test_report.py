"""`ehcli report`: one self-contained HTML file, parsed back.

The file is read with the standard library's HTML parser: every figure is
an embedded PNG (decoded and checked by its signature and size), every
table is there with its rows, the experiment and provenance are the run's
own, every case not ok is listed with its error, and nothing refers to
anything outside the file.
"""

import base64
import json
import struct
from html.parser import HTMLParser

import pandas as pd
import pytest

from tests.conftest import base_experiment

NOISE = {"position_noise": 1e-6, "pressure_noise": 2e4, "spool_noise": 1e-7}


class Page(HTMLParser):
    """What a report holds: figures (id -> image bytes), tables (id -> rows), pre blocks."""

    def __init__(self):
        super().__init__()
        self.figures, self.tables, self.pre, self.references = {}, {}, {}, []
        self.tags = []
        self._figure = self._table = self._pre = None
        self._row = self._cell = None

    def handle_starttag(self, tag, attrs):
        attrs = dict(attrs)
        self.tags.append(tag)
        for name in ("src", "href"):
            if name in attrs:
                self.references.append(attrs[name])
        if tag == "figure":
            self._figure = attrs["id"]
        elif tag == "img" and self._figure:
            head, data = attrs["src"].split(",", 1)
            assert head == "data:image/png;base64"
            self.figures[self._figure] = base64.b64decode(data, validate=True)
        elif tag == "table":
            self._table = attrs["id"]
            self.tables[self._table] = []
        elif tag == "tr" and self._table:
            self._row = []
        elif tag in ("td", "th") and self._row is not None:
            self._cell = ""
        elif tag == "pre":
            self._pre = attrs.get("id", "")
            self.pre[self._pre] = ""

    def handle_endtag(self, tag):
        if tag == "figure":
            self._figure = None
        elif tag in ("td", "th") and self._cell is not None:
            self._row.append(self._cell)
            self._cell = None
        elif tag == "tr" and self._row is not None:
            self.tables[self._table].append(self._row)
            self._row = None
        elif tag == "table":
            self._table = None
        elif tag == "pre":
            self._pre = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell += data
        if self._pre is not None:
            self.pre[self._pre] += data


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


@pytest.fixture
def two_runs(cli, write_experiment, tmp_path):
    """A tau sweep with a diverged case (time series stored), and a Monte Carlo without."""
    doc = base_experiment(
        experiment={"duration": 0.3, "substeps": 1},
        sensors=NOISE,
        sweep={"grid": {"plant.tau": [3e-3, 1e-5]}, "repeat": 2},
    )
    assert cli("run", write_experiment(doc, "tau.toml"), "--out", "tau").exit_code == 0
    mc = base_experiment(
        experiment={"duration": 0.2},
        output={"timeseries": "none"},
        sweep={
            "random": {
                "n": 12,
                "seed": 3,
                "plant.a": {"dist": "normal", "mean": 1.513e10, "relative": 0.1},
            }
        },
    )
    assert cli("run", write_experiment(mc, "mc.toml"), "--out", "mc").exit_code == 0
    return tmp_path / "tau", tmp_path / "mc"


def test_the_report_holds_every_figure_and_table(two_runs, cli, tmp_path):
    tau, mc = two_runs
    out = tmp_path / "share" / "report.html"
    result = cli("report", tau, mc, "-o", out)
    assert result.exit_code == 0, result.stderr
    assert result.output.strip() == f"report: {out}  (3 figure(s), 10 table(s))"
    page = Page()
    page.feed(out.read_text(encoding="utf-8"))
    # the sweep's figure and time series, the Monte Carlo's figure (it stored no time series);
    # no overlay, since one of the runs has no time series
    assert set(page.figures) == {"fig-tau-sweep", "fig-tau-timeseries", "fig-mc-sweep"}
    for data in page.figures.values():
        width, height = png_size(data)
        assert width > 300 and height > 200
    expected_tables = {"table-overview"} | {
        f"table-{run}-{what}"
        for run in ("tau", "mc")
        for what in ("statistics", "not-ok", "cases", "provenance")
    }
    assert set(page.tables) == expected_tables | {"table-tau-points"}
    # self-contained: no script, no stylesheet link, no reference but to itself
    assert "script" not in page.tags and "link" not in page.tags
    assert all(r.startswith(("data:", "#")) for r in page.references), page.references
    # the cases not ok, each with its status and error
    cases = pd.read_parquet(tau / "cases.parquet")
    bad = cases[cases["status"] != "ok"]
    header, *rows = page.tables["table-tau-not-ok"]
    assert header[:2] == ["case", "status"] and header[-1] == "error"
    assert [int(r[0]) for r in rows] == list(bad["case"]) and len(rows) == 2
    assert [r[-1] for r in rows] == list(bad["error"])
    assert page.tables["table-mc-not-ok"] == [["case", "status", "plant.a [Pa/m]", "error"]]
    # every case's row, with the stored values to six digits
    header, *rows = page.tables["table-mc-cases"]
    mc_cases = pd.read_parquet(mc / "cases.parquet")
    assert len(rows) == 12
    column = next(i for i, h in enumerate(header) if h.startswith("rms_error"))
    assert [float(r[column]) for r in rows] == [float(f"{v:.6g}") for v in mc_cases["rms_error"]]
    # the sweep's points: mean ± sd over the ok cases, the diverged point counted apart
    header, *rows = page.tables["table-tau-points"]
    assert header[:3] == ["plant.tau [s]", "ok cases", "not ok"]
    ok = cases[cases["status"] == "ok"]["rms_error"]
    assert [r[:4] for r in rows] == [  # ascending tau: the diverged point first, no statistic
        ["1e-05", "0", "2", ""],
        ["0.003", "2", "0", f"{ok.mean():.4g} ± {ok.std():.2g}"],
    ]
    # the experiment as run, and its provenance
    assert page.pre["experiment-tau"] == (tau / "experiment.toml").read_text()
    provenance = dict(page.tables["table-tau-provenance"][1:])
    info = json.loads((tau / "run.json").read_text())
    assert provenance["config_hash"] == info["config_hash"]
    assert provenance["versions.ehcli"] == info["versions"]["ehcli"]
    overview = page.tables["table-overview"]
    assert [r[0] for r in overview[1:]] == ["tau", "mc"]
    assert [r[4] for r in overview[1:]] == ["2", "0"]  # not ok


def test_report_refuses_bad_input_and_writes_nothing(two_runs, cli, tmp_path):
    tau, _ = two_runs
    for args, fragment in [
        (["nowhere", "-o", "r.html"], "not an ehcli run"),
        ([tau, "-o", "r.txt"], "give a file ending in .html"),
        ([tau, "-o", tmp_path], "a folder"),
    ]:
        result = cli("report", *args)
        assert result.exit_code == 2 and fragment in result.stderr, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1
    assert not list(tmp_path.glob("*.html")) and not list(tmp_path.glob("r.*"))
    result = cli("report", tau)  # default: beside the run
    assert result.exit_code == 0 and (tau / "report.html").is_file()


def test_a_run_named_twice_gets_ids_of_its_own(two_runs, cli, tmp_path):
    tau, _ = two_runs
    assert cli("report", tau, tau, "-o", "twice.html").exit_code == 0
    text = (tmp_path / "twice.html").read_text(encoding="utf-8")
    page = Page()
    page.feed(text)
    assert {"fig-tau-sweep", "fig-tau-2-sweep", "fig-overview-timeseries"} <= set(page.figures)
    # every table's id is its own: as many distinct ids as tables
    assert text.count("<table id=") == len(page.tables) == 1 + 2 * 5
