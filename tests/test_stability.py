"""A loop that runs away is `unstable`, not `ok` (issue 23 item 3): the rule, its metrics
checked against analytic signals, a real runaway, and every shipped experiment staying ok."""

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from ehcli.analysis import stability
from ehcli.analysis.metrics import tracking_metrics
from ehcli.plugin.waveforms import WaveformParams
from tests.conftest import REPO

CAPACITY = 3.2673e-4 * 1.0344e7  # A Ps of the paper's plant [N]
SINE = WaveformParams(kind="sine", offset=1000.0, amplitude=131.0, frequency=1.0, start=0.0)


def test_new_metrics_against_analytic_signals():
    """An error 5 sin(7 t) (1 + t) on a 1000 + 131 sin(2 pi t) reference, sampled densely,
    plus a transient 200 exp(-5 t) long gone by the window (4-8 s, where it is below 1e-6 N):
    the rms ratio of the window's quarters, the peak and the relative rms by quadrature."""
    t = np.arange(0.0, 8.0, 1e-4)
    reference = 1000.0 + 131.0 * np.sin(2 * np.pi * t)
    error = 5.0 * np.sin(7.0 * t) * (1.0 + t) + 200.0 * np.exp(-5.0 * t)
    force = reference - error
    m = tracking_metrics(t, force, reference, np.zeros_like(t), 10.0, 4.0, SINE)
    window = t >= 4.0
    q = window.sum() // 4
    tw = t[window]

    def rms_of(t0, t1):  # the rms of the error over [t0, t1), by a fine midpoint rule
        s = np.linspace(t0, t1, 400_001)[:-1] + (t1 - t0) / 800_000
        return math.sqrt(np.mean((5.0 * np.sin(7.0 * s) * (1.0 + s)) ** 2))

    growth = rms_of(tw[-q], tw[-1] + 1e-4) / rms_of(tw[0], tw[q])
    assert m["error_growth"] == pytest.approx(growth, rel=2e-3)
    assert m["peak_error"] == pytest.approx(np.max(np.abs(error)), rel=1e-12)
    assert m["peak_error"] == pytest.approx(200.0, rel=1e-9)  # at t = 0: the whole run
    assert m["max_error"] < 50.0  # the window's
    assert m["relative_rms_error"] == pytest.approx(
        rms_of(4.0, 8.0) / (131.0 / math.sqrt(2)), rel=2e-3
    )
    flat = tracking_metrics(t, force, np.full_like(t, 1000.0), np.zeros_like(t), 10.0, 4.0, SINE)
    assert math.isnan(flat["relative_rms_error"])  # a constant reference has no spread


def _metrics(**values):
    base = {
        "saturation_fraction": 0.0,
        "rms_error": 5.0,
        "relative_rms_error": 0.05,
        "error_growth": 1.1,
    }
    return {**base, **values}


@pytest.mark.parametrize(
    ("values", "fragment"),
    [
        ({"saturation_fraction": 0.26}, "valve saturated 26 %"),
        ({"rms_error": 400.0, "relative_rms_error": 4.3}, "force error 400 N rms (4.3x"),
        ({"rms_error": 400.0, "relative_rms_error": math.nan}, "force error 400 N rms (0.12 of"),
        ({"rms_error": 100.0, "error_growth": 3.5}, "grows 3.5x"),
    ],
)
def test_each_rule_alone_makes_a_case_unstable(values, fragment):
    reason = stability.unstable_reason(_metrics(**values), CAPACITY)
    assert reason is not None and reason.startswith("unstable: ") and fragment in reason


@pytest.mark.parametrize(
    "values",
    [
        {},  # a good loop
        {"saturation_fraction": 0.25},  # at the limit, not above
        {"rms_error": 400.0, "relative_rms_error": 1.9},  # large, but it follows the reference
        {"rms_error": 300.0, "relative_rms_error": 5.0},  # below a tenth of A Ps
        {"rms_error": 60.0, "error_growth": 10.0},  # grows, but below 2 % of A Ps
        {"rms_error": math.nan, "error_growth": math.nan, "relative_rms_error": math.nan},
    ],
)
def test_inside_the_limits_is_not_unstable(values):
    assert stability.unstable_reason(_metrics(**values), CAPACITY) is None


def test_a_c1_runaway_at_2_hz_is_unstable_and_run_exits_0(cli, tmp_path):
    """The issue's case: fig12's C1 gains of then (tuned at 1 Hz alone; the shipped ones
    are robust) at twice their frequency bang the valve."""
    fig12 = REPO / "experiments" / "paper" / "fig12-c1.toml"
    single_point = [
        "controller.K3=1.357e-11",
        "controller.k4=136.8",
        "controller.rho_K=1.056e-06",
        "controller.derivative_cutoff=446.0",
        "estimator.bandwidth=45.98",
        "reference.frequency=2.0",
    ]
    sets = [word for key in single_point for word in ("--set", key)]
    result = cli("run", fig12, *sets, "--out", "results/c1-2hz")
    assert result.exit_code == 0, result.output
    assert "unstable: 1 of 1 case(s) ran away" in result.output
    cases = pd.read_parquet(tmp_path / "results" / "c1-2hz" / "cases.parquet")
    row = cases.iloc[0]
    assert row["status"] == "unstable"
    assert row["saturation_fraction"] > 0.3 and "valve saturated" in row["error"]
    assert np.isfinite(row["rms_error"]) and row["rms_error"] > 1000.0  # metrics kept
    shown = cli("compare", "results/c1-2hz", "--format", "csv").output
    assert "status" in shown.splitlines()[1] and ",unstable," in shown


SHIPPED = sorted(
    p
    for folder in ("paper", "beyond", "friction")
    for p in (REPO / "experiments" / folder).glob("*.toml")
)


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_experiment_stays_ok(cli, tmp_path, path: Path):
    result = cli("run", path, "--out", f"results/{path.stem}")
    assert result.exit_code == 0, result.output
    cases = pd.read_parquet(tmp_path / "results" / path.stem / "cases.parquet")
    assert (cases["status"] == "ok").all(), cases[["status", "error"]].to_string()
