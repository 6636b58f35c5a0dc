"""`ehcli compare` on small runs the tests make themselves (plots: tests/test_plot.py)."""

import csv
import io
import json
import re

import matplotlib
import pandas as pd
import pytest

from ehcli.analysis.compare import compare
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
