"""`ehcli plot`'s time-series figures, read back from the figure objects.

Each series (a run's case) has one colour in every panel and is named, in
the figure's legend, by the values that tell it apart; a panel's own legend
lists only its signals and the series it draws; no panel is empty; every
stored case is drawn, or a note says which were and how to pick others.
"""

import tomllib
from collections import defaultdict

import matplotlib
import numpy as np
import pandas as pd
import pytest
from matplotlib.colors import to_hex

from ehcli.analysis.plot import MAX_SERIES, make_figure, timeseries_figure
from tests.conftest import REPO, base_experiment

matplotlib.use("Agg")


def ran(cli, write_experiment, doc, name, *extra):
    result = cli("run", write_experiment(doc, f"{name}.toml"), "--out", name, *extra)
    assert result.exit_code == 0, result.output + result.stderr
    return name


def panels(fig):
    """The time axes (not a colour bar's), top to bottom."""
    return [ax for ax in fig.axes if ax.get_label() != "<colorbar>"]


def series_lines(ax):
    """(run, case, signal) -> the line, for every line a series drew in the panel."""
    return {tuple(line.get_gid().split("/")): line for line in ax.get_lines() if line.get_gid()}


def figure_legend(fig):
    (legend,) = fig.legends
    return {
        text.get_text(): to_hex(handle.get_color())
        for text, handle in zip(legend.get_texts(), legend.legend_handles, strict=True)
    }


@pytest.fixture
def mixed(cli, write_experiment, tmp_path):
    """C2 and PI, each without friction and with LuGre: plugins' signals some cases lack."""
    doc = base_experiment(
        experiment={"duration": 0.3},
        controller={"model": "alleyne-c2"},
        sweep={
            "grid": {"controller.model": ["alleyne-c2", "pi"], "friction.model": ["none", "lugre"]}
        },
    )
    c2 = {k: doc["controller"].pop(k) for k in list(doc["controller"]) if k != "model"}
    doc["controller"]["alleyne-c2"] = c2
    doc["controller"]["pi"] = {"Kp": 9.06e-4, "Ki": 0.19}
    doc["friction"]["lugre"] = {"sigma0": 1.0e6}
    return tmp_path / ran(cli, write_experiment, doc, "mixed")


def test_one_colour_per_case_in_every_panel_and_each_legend_its_own_entries(mixed):
    fig = make_figure([mixed])
    legend = figure_legend(fig)
    # short labels: the swept values only; the keys are the legend's title
    assert list(legend) == ["alleyne-c2, none", "alleyne-c2, lugre", "pi, none", "pi, lugre"]
    assert fig.legends[0].get_title().get_text() == "controller.model, friction.model"
    assert len(set(legend.values())) == 4
    colour_of_case = dict(zip(range(4), legend.values(), strict=True))
    cases = pd.read_parquet(mixed / "cases.parquet")
    seen = defaultdict(set)
    for ax in panels(fig):
        drawn = series_lines(ax)
        assert drawn, f"panel {ax.get_ylabel()} is empty"
        for (_run, case, signal), line in drawn.items():
            if signal == "force_ref":
                continue
            seen[int(case)].add(ax.get_ylabel())
            assert to_hex(line.get_color()) == colour_of_case[int(case)], (ax.get_ylabel(), case)
    labels = [ax.get_ylabel() for ax in panels(fig)]
    assert labels[:3] == ["force [N]", "F_d - F [N]", "u [V]"]
    # C2's adapted parameters, PI's error and integral, LuGre's bristle state: each in its
    # panel, drawn by the cases that have them, and its legend names those cases only
    by_label = {ax.get_ylabel(): ax for ax in panels(fig)}
    expected = {
        "K̂a+, K̂a- [s]": {"alleyne-c2, none", "alleyne-c2, lugre"},
        "e [N]": {"pi, none", "pi, lugre"},
        "∫e dt [N s]": {"pi, none", "pi, lugre"},
        "z [mm]": {"alleyne-c2, lugre", "pi, lugre"},
    }
    for label, names in expected.items():
        ax = by_label[label]
        cases_drawn = {int(c) for (_, c, _) in series_lines(ax)}
        assert {list(legend)[c] for c in cases_drawn} == names
        texts = {t.get_text() for t in ax.get_legend().get_texts()}
        assert texts - {"K̂a+", "K̂a-"} == names, (label, texts)
    # the force panel's own legend is its signals' styles (every case draws there)
    force_texts = [t.get_text() for t in panels(fig)[0].get_legend().get_texts()]
    assert force_texts == ["F_d", "F", "F̂"]
    assert set(cases["case"]) == set(seen)


def test_the_measurement_is_drawn_under_the_truth_and_the_desired_force_on_top(mixed):
    fig = make_figure([mixed], cases=[0, 1])
    lines = series_lines(panels(fig)[0])
    force = [line.get_zorder() for key, line in lines.items() if key[2] == "force"]
    estimate = [line.get_zorder() for key, line in lines.items() if key[2] == "force_hat"]
    reference = [line.get_zorder() for key, line in lines.items() if key[2] == "force_ref"]
    assert len(force) == len(estimate) == 2 and len(reference) == 1  # shared F_d: once
    assert max(estimate) < min(force) < min(reference)
    thin = [line.get_linewidth() for key, line in lines.items() if key[2] == "force_hat"]
    assert max(thin) < min(line.get_linewidth() for k, line in lines.items() if k[2] == "force")


def test_every_case_is_drawn_on_a_colour_scale_or_a_note_says_which(
    cli, write_experiment, tmp_path
):
    values = [1e-11 + 1e-12 * k for k in range(12)]
    doc = base_experiment(experiment={"duration": 0.15}, sweep={"grid": {"controller.K3": values}})
    twelve = tmp_path / ran(cli, write_experiment, doc, "twelve")
    drawn = timeseries_figure([twelve])
    fig = drawn.figure
    assert drawn.notes == []
    force = series_lines(panels(fig)[0])
    assert sorted({int(c) for (_, c, s) in force if s == "force"}) == list(range(12))
    # many values of one key: a colour scale, its label the key, no legend cut short
    (bar,) = [ax for ax in fig.axes if ax.get_label() == "<colorbar>"]
    assert "controller.K3" in bar.get_ylabel()
    assert not fig.legends
    colours = {c: to_hex(line.get_color()) for (_, c, s), line in force.items() if s == "force"}
    assert len(set(colours.values())) == 12
    # more cases than MAX_SERIES: an even selection, and a note naming it and --case
    many = [1e-11 + 1e-13 * k for k in range(MAX_SERIES + 5)]
    doc["sweep"]["grid"]["controller.K3"] = many
    doc["experiment"]["duration"] = 0.05
    run = tmp_path / ran(cli, write_experiment, doc, "many")
    drawn = timeseries_figure([run])
    cases = {int(c) for (_, c, s) in series_lines(panels(drawn.figure)[0]) if s == "force"}
    assert len(cases) == MAX_SERIES and {0, MAX_SERIES + 4} <= cases
    (note,) = drawn.notes
    assert f"drawn: {MAX_SERIES} of {MAX_SERIES + 5} stored cases" in note and "--case" in note
    assert note in drawn.figure._supxlabel.get_text()
    result = cli("plot", run)  # a sweep: the figure of its metrics by default
    assert result.exit_code == 0 and (run / "sweep.png").is_file()
    result = cli("plot", run, "--kind", "timeseries")
    assert result.exit_code == 0 and "note: drawn: 20 of 25" in result.stderr


def test_a_replay_shows_the_recorded_command_and_no_empty_panel(cli, write_experiment, tmp_path):
    doc = tomllib.loads((REPO / "experiments/paper/fig14-c2.toml").read_text())
    doc["experiment"]["duration"] = 1.0
    doc["metrics"]["start"] = 0.5
    ran(cli, write_experiment, doc, "sim")
    exported = tmp_path / "case0.parquet"
    result = cli("export", tmp_path / "sim", "-o", exported)
    replay = dict(doc, experiment={**doc["experiment"], "source": "replay"})
    del replay["experiment"]["duration"]
    replay["replay"] = tomllib.loads(result.output.split("\n", 1)[1])["replay"]
    del replay["replay"]["force"]  # a rig without a load cell: no true force
    run = tmp_path / ran(cli, write_experiment, replay, "replay")
    fig = make_figure([run])
    labels = [ax.get_ylabel() for ax in panels(fig)]
    assert "F_d - F [N]" not in labels  # no force, no error: the panel is left out
    assert all(series_lines(ax) for ax in panels(fig))
    (command,) = [ax for ax in panels(fig) if ax.get_ylabel() == "u [V]"]
    signals = {key[2]: line for key, line in series_lines(command).items()}
    assert set(signals) == {"u", "u_recorded"}
    stored = pd.read_parquet(run / "timeseries")
    np.testing.assert_array_equal(signals["u_recorded"].get_ydata(), stored["u_recorded"])
    assert signals["u_recorded"].get_zorder() < signals["u"].get_zorder()
    assert [t.get_text() for t in command.get_legend().get_texts()] == ["u", "u (recorded)"]
    force_signals = {key[2] for key in series_lines(panels(fig)[0])}
    assert "force" not in force_signals and "force_hat" in force_signals


def test_plot_shades_the_metrics_window_and_names_a_one_case_run(cli, write_experiment, tmp_path):
    doc = base_experiment(experiment={"duration": 0.6}, metrics={"start": 0.25})
    run = tmp_path / ran(cli, write_experiment, doc, "m")
    fig = make_figure([run])
    spans = [p for p in panels(fig)[0].patches if p.get_x() == 0.25]
    assert spans, "the metrics window from [metrics] start is shaded"
    assert "metrics window" in fig._suptitle.get_text()
    # in a window that starts inside the metrics window, the shading starts with the window
    inside = panels(make_figure([run], window=(0.3, 0.5)))[0]
    assert [p.get_x() for p in inside.patches] == [0.3] and inside.get_xlim()[0] > 0.28
    assert not fig.legends  # one series: nothing to tell apart
    labels = [ax.get_ylabel() for ax in panels(fig)]
    assert labels == ["force [N]", "F_d - F [N]", "u [V]", "K̂a+, K̂a- [s]"]
    assert panels(fig)[-1].get_xlabel() == "t [s]"


def test_plot_overlays_runs_signals_and_window(cli, write_experiment, tmp_path):
    grid = base_experiment(
        experiment={"duration": 0.6}, sweep={"grid": {"controller.K3": [1e-11, 2e-11]}}
    )
    ran(cli, write_experiment, grid, "grid", "--plot")
    single = base_experiment(experiment={"duration": 0.6})
    ran(
        cli,
        write_experiment,
        single,
        "c1",
        "--set",
        "controller.model=alleyne-c1",
        "--set",
        "controller.K3=2e-11",
    )
    grid, c1 = tmp_path / "grid", tmp_path / "c1"
    fig = make_figure([grid, c1], cases=[0], signals=["p_load", "ctrl.Ka_pos"], window=(0.2, 0.4))
    # pressure in MPa (its offset of several MPa is unreadable in Pa)
    assert [ax.get_ylabel() for ax in panels(fig)] == ["P_L [MPa]", "K̂a+ [s]"]
    # two runs: the run's name, then the values that differ between the series
    assert list(figure_legend(fig)) == ["grid, 1e-11, alleyne-c2", "c1, 2e-11, alleyne-c1"]
    # (a parameter with its unit, from the plugin's declaration: issue 27 item 4)
    assert fig.legends[0].get_title().get_text() == "run, controller.K3 [m/Pa], controller.model"
    lines = series_lines(panels(fig)[0])
    line = lines[("grid", "0", "p_load")]
    stored_p = pd.read_parquet(grid / "timeseries" / "case-000000.parquet")
    assert line.get_ydata().max() == stored_p[stored_p.t <= 0.4]["p_load"].max() * 1e-6
    t = line.get_xdata()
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
        (["--case", 0, "--metric", "rms_error"], "give the options of one kind"),
        (["--kind", "timeseries", "--x", "controller.K3"], "--x: not an option of --kind"),
    ]:
        result = cli("plot", grid, *bad)
        assert result.exit_code == 2 and fragment in result.stderr, result.stderr
        assert len(result.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize(
    ("output", "cases", "said"),
    [
        ({}, 101, '[output] timeseries = "auto" keeps them up to 100 cases and the run has 101'),
        ({"timeseries": "none"}, 2, '[output] timeseries = "none"'),
    ],
)
def test_no_time_series_says_what_the_file_said(
    cli, write_experiment, tmp_path, output, cases, said
):
    doc = base_experiment(
        experiment={"duration": 0.02},
        sweep={"grid": {"controller.K3": [1e-11 + 1e-14 * k for k in range(cases)]}},
    )
    if output:
        doc["output"] = output
    run = tmp_path / ran(cli, write_experiment, doc, "quiet")
    result = cli("plot", run, "--kind", "timeseries")
    assert result.exit_code == 2 and said in result.stderr and "--kind sweep" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    result = cli("plot", run)  # auto: the metrics, from cases.parquet alone
    assert result.exit_code == 0 and (run / "sweep.png").is_file(), result.stderr
