"""Sweep and Monte Carlo figures, read back from the figure objects.

The statistics are checked against pandas' groupby and numpy on
cases.parquet, read independently of the figure's code.
"""

import matplotlib
import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import PathCollection, PolyCollection, QuadMesh

from ehcli.analysis.plot import make_figure
from ehcli.analysis.sweep_plot import sweep_figure
from tests.conftest import base_experiment

matplotlib.use("Agg")

NOISE = {"position_noise": 1e-6, "pressure_noise": 2e4, "spool_noise": 1e-7}
K3 = [1.0e-11, 1.6e-11, 2.5e-11, 4.0e-11]


def ran(cli, write_experiment, doc, name):
    result = cli("run", write_experiment(doc, f"{name}.toml"), "--out", name)
    assert result.exit_code == 0, result.output + result.stderr
    return name


@pytest.fixture
def grid(cli, write_experiment, tmp_path):
    """K3 x friction model, 3 noise replicates each, no time series stored."""
    doc = base_experiment(
        experiment={"duration": 0.4},
        sensors=NOISE,
        metrics={"start": 0.1},
        output={"timeseries": "none"},
        sweep={
            "grid": {"controller.K3": K3, "friction.model": ["none", "coulomb"]},
            "repeat": 3,
        },
    )
    return tmp_path / ran(cli, write_experiment, doc, "grid")


def band_limits(band: PolyCollection) -> dict[float, tuple[float, float]]:
    """x -> (lowest, highest) y of a fill_between band."""
    vertices = band.get_paths()[0].vertices
    out: dict[float, list[float]] = {}
    for x, y in vertices:
        out.setdefault(float(x), []).append(float(y))
    return {x: (min(ys), max(ys)) for x, ys in out.items()}


def test_a_sweep_draws_mean_and_sd_bands_per_line(grid, cli):
    cases = pd.read_parquet(grid / "cases.parquet")
    expected = cases.groupby(["friction.model", "controller.K3"])["rms_error"].agg(["mean", "std"])
    drawn = sweep_figure([grid])
    assert drawn.kind == "lines"
    (ax,) = drawn.figure.axes
    assert ax.get_xlabel().startswith("controller.K3") and ax.get_ylabel() == "rms_error [N]"
    assert ax.get_xscale() == "log"  # K3 spaced geometrically
    lines = [line for line in ax.get_lines() if not line.get_label().startswith("_")]
    assert [line.get_label() for line in lines] == ["none", "coulomb"]  # the file's order
    legend = ax.get_legend()
    assert legend.get_title().get_text() == "friction.model"
    assert "± 1 sd (n ≤ 3)" in [t.get_text() for t in legend.get_texts()]
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 2
    for line, band in zip(lines, bands, strict=True):
        want = expected.loc[line.get_label()]
        np.testing.assert_allclose(line.get_xdata(), K3)
        np.testing.assert_allclose(line.get_ydata(), want["mean"], rtol=1e-12)
        limits = band_limits(band)
        for k3, (mean, sd) in want.iterrows():
            low, high = limits[k3]
            assert low == pytest.approx(mean - sd, rel=1e-12)
            assert high == pytest.approx(mean + sd, rel=1e-12)
    # each case a dot, in its line's colour
    dots = [c for c in ax.collections if isinstance(c, PathCollection)]
    assert sum(len(d.get_offsets()) for d in dots) == len(cases)
    assert "sweep.replicate 0-2" in drawn.figure._supxlabel.get_text()
    # from cases.parquet alone: the run stored no time series, and plot draws it by default
    assert not (grid / "timeseries").exists() or not list((grid / "timeseries").iterdir())
    result = cli("plot", grid, "--metric", "rms_error,u_rms", "-o", "two.png")
    assert result.exit_code == 0 and "plot: two.png" in result.output


def test_two_keys_as_a_heat_map_and_the_keys_swapped(grid):
    cases = pd.read_parquet(grid / "cases.parquet")
    drawn = sweep_figure([grid], metrics=["u_rms"], style="heatmap")
    assert drawn.kind == "heatmap"
    ax = drawn.figure.axes[0]
    (mesh,) = [c for c in ax.collections if isinstance(c, QuadMesh)]
    want = cases.pivot_table(
        index="friction.model", columns="controller.K3", values="u_rms", aggfunc="mean"
    ).reindex(["none", "coulomb"])
    np.testing.assert_allclose(np.asarray(mesh.get_array()).reshape(2, 4), want.to_numpy())
    assert [t.get_text() for t in ax.get_xticklabels()] == ["1e-11", "1.6e-11", "2.5e-11", "4e-11"]
    assert [t.get_text() for t in ax.get_yticklabels()] == ["none", "coulomb"]
    (bar,) = [a for a in drawn.figure.axes if a.get_label() == "<colorbar>"]
    assert bar.get_ylabel() == "u_rms [V] (mean)"
    # a text key on x: evenly spaced ticks, error bars, a line per K3
    swapped = sweep_figure([grid], x="friction.model", by="controller.K3", style="lines")
    ax = swapped.figure.axes[0]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["none", "coulomb"]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    assert labels == ["1e-11", "1.6e-11", "2.5e-11", "4e-11", "± 1 sd (n ≤ 3)"]
    assert len(ax.containers) == 4  # the error bars, one set per K3


def test_a_monte_carlo_draws_a_histogram_and_scatters_with_correlations(
    cli, write_experiment, tmp_path
):
    doc = base_experiment(
        experiment={"duration": 0.3},
        metrics={"start": 0.1},
        sweep={
            "random": {
                "n": 40,
                "seed": 5,
                "plant.a": {"dist": "normal", "mean": 1.513e10, "relative": 0.1},
                "controller.K3": {"dist": "lognormal", "mean": 2e-11, "relative": 0.3},
            }
        },
    )
    run = tmp_path / ran(cli, write_experiment, doc, "mc")
    cases = pd.read_parquet(run / "cases.parquet")
    drawn = sweep_figure([run])
    assert drawn.kind == "montecarlo"
    histogram, *scatters = drawn.figure.axes
    assert histogram.get_xlabel() == "rms_error [N]" and histogram.get_ylabel() == "cases"
    heights = [p.get_height() for p in histogram.patches]
    counts, _ = np.histogram(cases["rms_error"], bins=len(heights))
    assert sum(heights) == 40 and heights == list(counts)
    lines = {line.get_label().split()[0]: line for line in histogram.get_lines()}
    assert lines["mean"].get_xdata()[0] == pytest.approx(cases["rms_error"].mean(), rel=1e-12)
    assert [ax.get_xlabel() for ax in scatters] == ["plant.a [Pa/m]", "controller.K3 [m/Pa]"]
    for ax, key in zip(scatters, ["plant.a", "controller.K3"], strict=True):
        (points,) = [c for c in ax.collections if isinstance(c, PathCollection)]
        np.testing.assert_array_equal(points.get_offsets(), cases[[key, "rms_error"]].to_numpy())
        r = np.corrcoef(cases[key], cases["rms_error"])[0, 1]
        assert ax.get_title() == f"r = {r:.2f}"
    assert "40 cases drawn by [sweep.random] (mc seed 5)" in drawn.caption[0]
    result = cli("plot", run, "--by", "plant.a")
    assert result.exit_code == 2 and "--by plant.a: a drawn key" in result.stderr
    ecdf = sweep_figure([run], x="plant.a", ecdf=True)
    first, only = ecdf.figure.axes
    assert first.get_ylabel() == "fraction of cases" and only.get_xlabel() == "plant.a [Pa/m]"
    (curve,) = [line for line in first.get_lines() if line.get_label() == "_"][:1] or [
        first.get_lines()[0]
    ]
    assert curve.get_ydata().max() == pytest.approx(1.0)


def test_cases_not_ok_are_crosses_outside_the_statistics(cli, write_experiment, tmp_path):
    # tau = 1e-5 s with one substep diverges (tests/test_faults.py); its metrics are NaN
    doc = base_experiment(
        experiment={"duration": 0.4, "substeps": 1},
        sensors=NOISE,
        sweep={"grid": {"plant.tau": [3e-3, 2e-3, 1e-5]}, "repeat": 2},
    )
    run = tmp_path / ran(cli, write_experiment, doc, "bad")
    cases = pd.read_parquet(run / "cases.parquet")
    assert (cases["status"] == "diverged").sum() == 2
    drawn = sweep_figure([run])
    ax = drawn.figure.axes[0]
    crosses = [c for c in ax.collections if c.get_label() == "diverged (2)"]
    assert len(crosses) == 1 and len(crosses[0].get_offsets()) == 2
    (line,) = [line for line in ax.get_lines() if not line.get_label().startswith("_")]
    ok = cases[cases["status"] == "ok"].groupby("plant.tau")["rms_error"].mean()
    np.testing.assert_allclose(line.get_xdata(), ok.index)
    np.testing.assert_allclose(line.get_ydata(), ok.to_numpy(), rtol=1e-12)
    (note,) = drawn.notes
    assert note.startswith("not ok: 2 of 6 cases (diverged 2)")
    result = cli("plot", run)
    assert result.exit_code == 0 and "note: not ok: 2 of 6 cases" in result.stderr
    # their time series: named with their status, drawn under the ok cases
    series = make_figure([run])
    (legend,) = series.legends
    labels = [t.get_text() for t in legend.get_texts()]
    assert [label.endswith("(diverged)") for label in labels] == list(cases["status"] != "ok")
    lines = [line for line in series.axes[0].get_lines() if line.get_gid()]
    status = dict(zip(cases["case"].astype(str), cases["status"], strict=True))
    force = [line for line in lines if line.get_gid().endswith("/force")]
    bad_z = {line.get_zorder() for line in force if status[line.get_gid().split("/")[1]] != "ok"}
    ok_z = {line.get_zorder() for line in force if status[line.get_gid().split("/")[1]] == "ok"}
    assert max(bad_z) < min(ok_z)


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (["--metric", "speed"], "--metric: unknown speed; the runs have rms_error"),
        (["--x", "plant.a"], "--x plant.a: not a key that differs between the cases"),
        (["--by", "controller.K3", "--x", "controller.K3"], "the same key as --x"),
        (["--kind", "sweep", "--case", "1"], "--case: not an option of --kind sweep"),
    ],
)
def test_sweep_options_refuse_bad_input_in_one_line(grid, cli, args, fragment):
    result = cli("plot", grid, *args)
    assert result.exit_code == 2 and fragment in result.stderr, result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_a_run_without_a_sweep_has_no_sweep_figure(cli, write_experiment, tmp_path):
    run = tmp_path / ran(
        cli, write_experiment, base_experiment(experiment={"duration": 0.1}), "one"
    )
    result = cli("plot", run, "--kind", "sweep")
    assert result.exit_code == 2 and "every case has the same parameters" in result.stderr
    assert cli("plot", run).exit_code == 0 and (run / "plot.png").is_file()
    # replicates alone: the distribution over the noise
    doc = base_experiment(experiment={"duration": 0.1}, sensors=NOISE, sweep={"repeat": 5})
    doc["output"] = {"timeseries": "none"}
    reps = tmp_path / ran(cli, write_experiment, doc, "reps")
    drawn = sweep_figure([reps])
    assert drawn.kind == "montecarlo" and len(drawn.figure.axes) == 1
    assert sum(p.get_height() for p in drawn.figure.axes[0].patches) == 5
    assert cli("plot", reps).exit_code == 0 and (reps / "sweep.png").is_file()


def test_several_runs_draw_a_line_each(grid, cli, write_experiment, tmp_path):
    doc = base_experiment(
        experiment={"duration": 0.4},
        metrics={"start": 0.1},
        sweep={"grid": {"controller.K3": K3[:2]}},
    )
    other = tmp_path / ran(cli, write_experiment, doc, "other")
    drawn = sweep_figure([grid, other])
    (ax,) = drawn.figure.axes
    assert ax.get_legend().get_title().get_text() == "run"
    lines = {line.get_label(): line for line in ax.get_lines() if line.get_label()[0] != "_"}
    assert set(lines) == {"grid", "other"}
    stored = pd.read_parquet(other / "cases.parquet")
    np.testing.assert_allclose(lines["other"].get_ydata(), stored["rms_error"], rtol=1e-12)
    # the grid run's friction models are pooled, and the figure says so; the other run's
    # friction (not swept there) is its experiment's, so it is a key of the table too
    (pooled,) = drawn.notes
    assert pooled.startswith("pooled over friction.model (2 values)")


def test_run_plot_on_a_sweep_writes_its_sweep_figure(cli, write_experiment, tmp_path):
    """`ehcli run --plot` of a sweep: sweep.png beside the time series' plot.png."""
    doc = base_experiment(
        experiment={"duration": 0.4},
        metrics={"start": 0.1},
        sweep={"grid": {"controller.K3": K3[:2]}},
    )
    result = cli("run", write_experiment(doc, "k3.toml"), "--out", "k3", "--plot")
    assert result.exit_code == 0, result.output
    assert "plot: k3/plot.png" in result.output and "plot: k3/sweep.png" in result.output
    assert (tmp_path / "k3" / "sweep.png").stat().st_size > 10_000
    assert (tmp_path / "k3" / "plot.png").stat().st_size > 10_000
