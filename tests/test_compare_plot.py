"""`ehcli compare` and `ehcli plot` on small runs the tests make themselves."""

import csv
import io
import json
import re

import matplotlib
import pandas as pd
import pytest

from ehcli.analysis.compare import compare
from ehcli.analysis.plot import make_figure
from tests.conftest import base_experiment

matplotlib.use("Agg")


@pytest.fixture
def runs(write_experiment, cli, tmp_path):
    """Two small runs: a K3 grid under C2, and C1 at one K3 value as a baseline."""
    grid = base_experiment(
        experiment={"duration": 0.6}, sweep={"grid": {"controller.K3": [1e-11, 2e-11]}}
    )
    assert (
        cli(
            "run", write_experiment(grid, "grid.toml"), "--out", tmp_path / "grid", "--plot"
        ).exit_code
        == 0
    )
    single = base_experiment(experiment={"duration": 0.6})
    assert (
        cli(
            "run",
            write_experiment(single, "c1.toml"),
            "--out",
            tmp_path / "c1",
            "--set",
            "controller.model=alleyne-c1",
            "--set",
            "controller.K3=2e-11",
        ).exit_code
        == 0
    )
    return tmp_path / "grid", tmp_path / "c1"


def stored(run):
    return pd.read_parquet(run / "cases.parquet")


def test_compare_csv_and_json_hold_the_stored_values_exactly(runs, cli):
    grid, c1 = runs
    result = cli("compare", grid, c1, "--format", "csv")
    assert result.exit_code == 0
    first, body = result.output.split("\n", 1)
    assert first.startswith("# units: ") and "rms_error=N" in first and "u_rms=V" in first
    rows = list(csv.DictReader(io.StringIO(body)))
    assert [r["run"] for r in rows] == ["grid", "grid", "c1"]
    assert rows[0]["controller.model"] == "alleyne-c2" and rows[2]["controller.model"] == (
        "alleyne-c1"
    )
    assert float(rows[1]["controller.K3"]) == 2e-11
    expected = pd.concat([stored(grid), stored(c1)], ignore_index=True)
    for row, (_, want) in zip(rows, expected.iterrows(), strict=True):
        assert float(row["rms_error"]) == want["rms_error"]
        assert float(row["phase_lag_deg"]) == want["phase_lag_deg"]
        assert float(row["saturation_fraction"]) == want["saturation_fraction"]
    # pandas reads the CSV as it is, the comment line skipped
    read = pd.read_csv(io.StringIO(result.output), comment="#")
    assert list(read["rms_error"]) == list(expected["rms_error"])
    document = json.loads(cli("compare", grid, c1, "--format", "json").output)
    records = document["rows"]
    assert [r["u_rms"] for r in records] == list(expected["u_rms"])
    # the keys are cases.parquet's column names; the units come apart
    metrics = [c for c in stored(grid).columns if c not in ("run_id", "case", "status", "error")]
    metrics = [c for c in metrics if "." not in c]
    columns = document["columns"]
    assert columns[:4] == ["run", "case", "controller.K3", "controller.model"]
    assert columns[-len(metrics) :] == metrics and set(records[0]) == set(columns)
    # C1 has keys C2 has not (k4, derivative_cutoff): they differ between the rows too
    assert "controller.k4" in columns and records[0]["controller.k4"] is None  # NaN: null
    assert document["units"]["rms_error"] == "N" and document["units"]["u_rms"] == "V"
    assert document["units"]["gain_ratio"] == ""


def test_compare_shows_a_key_the_files_differ_in_though_no_sweep_varied_it(
    write_experiment, cli, tmp_path
):
    # issue 15: two runs whose files differ in K3 (no sweep) showed no K3 column
    for name, k3 in (("a", 1.0e-11), ("b", 3.0e-11)):
        doc = base_experiment(experiment={"duration": 0.3}, controller={"K3": k3})
        assert cli("run", write_experiment(doc, f"{name}.toml"), "--out", tmp_path / name)
    document = json.loads(cli("compare", tmp_path / "a", tmp_path / "b", "--format", "json").output)
    assert "controller.K3" in document["columns"], document["columns"]
    assert [r["controller.K3"] for r in document["rows"]] == [1.0e-11, 3.0e-11]
    # a key equal in both, at its default in one file and written in the other, is not shown
    doc = base_experiment(experiment={"duration": 0.3}, sensors={"position_noise": 0.0})
    assert cli("run", write_experiment(doc, "c.toml"), "--out", tmp_path / "c")
    same = json.loads(cli("compare", tmp_path / "a", tmp_path / "c", "--format", "json").output)
    assert not [c for c in same["columns"] if c.startswith("sensors.")], same["columns"]


def test_compare_sort_descending_limit_only_changed_and_baseline_plugin_warning(runs, cli):
    grid, c1 = runs
    document = json.loads(
        cli("compare", grid, c1, "--sort", "-rms_error", "--limit", "2", "--format", "json").output
    )
    values = [r["rms_error"] for r in document["rows"]]
    everything = pd.concat([stored(grid), stored(c1)])["rms_error"]
    assert values == sorted(everything, reverse=True)[:2]
    chosen = json.loads(
        cli("compare", grid, c1, "--params", "controller.model", "--format", "json").output
    )
    assert chosen["columns"][:3] == ["run", "case", "controller.model"]
    changed = json.loads(cli("compare", grid, "--only-changed", "--format", "json").output)
    assert "saturation_fraction" not in changed["columns"]  # 0 in both cases
    assert "rms_error" in changed["columns"]
    result = cli("compare", grid, "--baseline", c1)
    assert "baseline c1 runs controller.model = 'alleyne-c1'" in result.stderr


def test_compare_table_and_markdown(runs, cli):
    grid, c1 = runs
    table = cli("compare", grid, c1).output.splitlines()
    assert table[0].split()[:5] == ["run", "case", "controller.K3", "[m/Pa]", "controller.model"]
    # every cell of the table sits in its header's column, six significant digits:
    # text left-aligned under its header, numbers right-aligned to its header's end
    listed = cli("compare", grid, c1, "--format", "csv").output.split("\n", 1)[1]
    rows = list(csv.DictReader(io.StringIO(listed)))
    units = json.loads(cli("compare", grid, c1, "--format", "json").output)["units"]
    headers = list(rows[0])
    shown = {name: f"{name} [{units[name]}]" if units[name] else name for name in headers}
    assert len(table) == 1 + len(rows) == 4
    starts, at = [], 0
    for name in headers:
        at = table[0].index(shown[name], at)
        starts.append(at)
        at += len(shown[name])
    text = {"run", "controller.model"}
    for line, row in zip(table[1:], rows, strict=True):
        for name, start in zip(headers, starts, strict=True):
            if name in text:
                cell = row[name]
            else:
                cell = f"{float(row[name]):.6g}" if row[name] else ""  # NaN: blank
            if name in text:
                begin, end = start, start + len(cell)
            else:
                begin, end = start + len(shown[name]) - len(cell), start + len(shown[name])
            assert line[begin:end] == cell, (name, line)
            assert line[begin - 1 : begin] in ("", " ") and line[end : end + 1] in ("", " ")
    assert "nan" not in " ".join(table).lower(), "a missing value is a blank cell"
    end = starts[headers.index("rms_error")] + len("rms_error [N]")  # numbers end-aligned
    assert f"{stored(grid)['rms_error'][0]:.6g}" == table[1][:end].split()[-1]
    markdown = cli(
        "compare", grid, "--format", "markdown", "--metrics", "rms_error,u_rms"
    ).output.splitlines()
    header = [c.strip() for c in markdown[0].strip("|").split("|")]
    assert header == ["run", "case", "controller.K3 [m/Pa]", "rms_error [N]", "u_rms [V]"]
    # a pipe table: text left-aligned, numbers right-aligned, every row as wide
    rule = markdown[1].strip("|").split("|")
    assert [re.fullmatch(r":-+|-+:", c) and c[-1] == ":" for c in rule] == [
        False,
        True,
        True,
        True,
        True,
    ]
    assert len({len(line) for line in markdown}) == 1, markdown
    cells = [c.strip() for c in markdown[3].strip("|").split("|")]
    assert cells == [
        "grid",
        "1",
        "2e-11",
        f"{stored(grid)['rms_error'][1]:.6g}",
        f"{stored(grid)['u_rms'][1]:.6g}",
    ]


def test_compare_sort_and_baseline_ratios(runs, cli):
    grid, c1 = runs
    compared = compare([grid], baseline=c1, metrics=["rms_error"], sort="rms_error")
    frame, warnings = compared.frame, compared.warnings
    assert list(frame["rms_error"]) == sorted(stored(grid)["rms_error"])
    assert compared.units["rms_error_diff"] == "N" and compared.units["rms_error_ratio"] == ""
    # the baseline shares controller.K3 with the grid: case 1 (2e-11) matches, case 0 does not
    base = stored(c1)["rms_error"][0]
    row = frame[frame["controller.K3"] == 2e-11].iloc[0]
    assert row["rms_error_ratio"] == row["rms_error"] / base
    assert row["rms_error_diff"] == row["rms_error"] - base
    unmatched = frame[frame["controller.K3"] == 1e-11].iloc[0]
    assert pd.isna(unmatched["rms_error_ratio"])
    unmatched_warnings = [w for w in warnings if "no matching baseline case" in w]
    assert len(unmatched_warnings) == 1
    assert any("runs controller.model" in w for w in warnings), warnings
    result = cli("compare", grid, "--baseline", c1)
    assert result.exit_code == 0 and "warning:" in result.stderr


@pytest.mark.parametrize(
    "args, fragment",
    [
        (["nowhere"], "not an ehcli run"),
        (["{grid}", "--metrics", "speed"], "--metrics: unknown speed"),
        (["{grid}", "--sort", "speed"], "--sort: unknown metric"),
    ],
)
def test_compare_refuses_bad_input(runs, cli, args, fragment):
    grid, _ = runs
    result = cli("compare", *[a.format(grid=grid) for a in args])
    assert result.exit_code == 2 and fragment in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_default_plot_has_the_papers_panels(runs):
    grid, c1 = runs
    fig = make_figure([grid])
    labels = [ax.get_ylabel() for ax in fig.axes]
    # symbols and units on every axis; the controller's signals in one panel, labelled
    # as the plugin declares them (unit s)
    assert labels == ["force [N]", "F_d - F [N]", "u [V]", "K̂a+, K̂a- [s]"]
    force_ax = fig.axes[0]
    # desired force once, then the force and its estimate for each case
    lines = force_ax.get_lines()
    assert len(lines) == 5
    legend = force_ax.get_legend()
    assert [t.get_text() for t in legend.get_texts()] == [
        "F_d",
        "grid: controller.K3=1e-11: F",
        "grid: controller.K3=1e-11: F̂",
        "grid: controller.K3=2e-11: F",
        "grid: controller.K3=2e-11: F̂",
    ]
    # measured and estimated force in colours of their own
    colors = [line.get_color() for line in lines[1:]]
    assert len(set(colors)) == 4
    # the legend sits outside the axes: it never covers data
    fig.canvas.draw()
    box, axes_box = legend.get_window_extent(), force_ax.get_window_extent()
    assert box.x0 >= axes_box.x1
    assert len(fig.axes[3].get_lines()) == 4  # Ka_pos and Ka_neg for both cases
    assert fig.axes[-1].get_xlabel() == "t [s]"


def test_plot_shades_the_metrics_window_and_labels_a_one_case_run_with_its_value(
    runs, write_experiment, cli, tmp_path
):
    grid, _ = runs
    fig = make_figure([grid], cases=[1])
    # one case of a sweep: its swept value is in its label
    assert fig.axes[0].get_lines()[1].get_label() == "grid: controller.K3=2e-11: F"
    doc = base_experiment(experiment={"duration": 0.6}, metrics={"start": 0.25})
    assert cli("run", write_experiment(doc, "m.toml"), "--out", tmp_path / "m").exit_code == 0
    fig = make_figure([tmp_path / "m"])
    spans = [p for p in fig.axes[0].patches if p.get_x() == 0.25]
    assert spans, "the metrics window from [metrics] start is shaded"
    assert "metrics window" in fig._suptitle.get_text()
    # many series: the legend summarises beyond a few entries
    many = base_experiment(
        experiment={"duration": 0.2},
        sweep={"grid": {"controller.K3": [1e-11 * k for k in range(1, 9)]}},
    )
    assert (
        cli("run", write_experiment(many, "many.toml"), "--out", tmp_path / "many").exit_code == 0
    )
    texts = [
        t.get_text() for t in make_figure([tmp_path / "many"]).axes[2].get_legend().get_texts()
    ]
    assert len(texts) == 6 and texts[-1] == "... and 3 more"  # 8 cases, 5 shown


def test_plot_overlays_runs_signals_and_window(runs, cli, tmp_path):
    grid, c1 = runs
    fig = make_figure([grid, c1], cases=[0], signals=["p_load", "ctrl.Ka_pos"], window=(0.2, 0.4))
    # pressure in MPa (its offset of several MPa is unreadable in Pa)
    assert [ax.get_ylabel() for ax in fig.axes] == ["P_L [MPa]", "K̂a+ [s]"]
    lines = fig.axes[0].get_lines()
    assert [line.get_label() for line in lines] == [
        "grid: controller.K3=1e-11",
        "c1: controller.model=alleyne-c1, controller.K3=2e-11",  # its --set values
    ]
    stored_p = pd.read_parquet(grid / "timeseries" / "case-000000.parquet")
    assert lines[0].get_ydata().max() == stored_p[stored_p.t <= 0.4]["p_load"].max() * 1e-6
    t = lines[0].get_xdata()
    assert t.min() >= 0.2 and t.max() <= 0.4
    out = tmp_path / "fig.svg"
    result = cli("plot", grid, c1, "--case", 0, "-o", out)
    assert result.exit_code == 0 and out.read_text().startswith("<?xml")
    assert (grid / "plot.png").stat().st_size > 10_000  # written by run --plot
    for bad, fragment in [
        (["--window", "5"], "--window"),
        (["--signals", "nope"], "--signals"),
        (["-o", tmp_path / "x.gif"], ".png, .svg or .pdf"),
        (["--case", 7], "no time series stored for case 7"),
    ]:
        result = cli("plot", grid, *bad)
        assert result.exit_code == 2 and fragment in result.stderr, result.stderr
