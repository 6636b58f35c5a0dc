"""The paper's claims (docs/model.md section 8), checked in simulation.

Each test names the claim it checks; the figures come from
ehcli.reproduction, averaged over independent sensor-noise replicates (the
stick-slip hunting under friction makes a single realisation noisy), with
the tuned gains of experiments/paper/*.toml. docs/paper/RESULTS.md has the
same figures, written by `make paper`.
"""

import pytest
import reproduction as claims

from tests.conftest import REPO

PAPER = REPO / "experiments" / "paper"


def _with_and_without_friction(marks_with_friction):
    """Parametrize ``friction`` over Karnopp (with these marks) and no friction."""
    return pytest.mark.parametrize(
        "friction",
        [
            pytest.param(True, id="karnopp", marks=marks_with_friction),
            pytest.param(False, id="no-friction"),
        ],
    )


_C1_NOT_WITHIN_1_5 = pytest.mark.xfail(
    strict=True,
    reason="not reproduced with the robust gains (issue 24): with friction C1 gives 5.73 N, "
    "1.504x the full controller's 3.81 N (8 replicates). The single-point gains gave 1.34x "
    "(4.67 against 3.49 N), but C1 ran away at 2 Hz and at 250 N; the box's tuning (also at "
    "nominal weights 0.75 and 0.9) finds no C1 nearer. Strict, so that it is noticed if it "
    "holds again.",
)


@_with_and_without_friction(_C1_NOT_WITHIN_1_5)
def test_full_controller_tracks_the_sine_and_c1_is_nearly_as_good(friction):
    """Paper: the full controller tracks the 1 Hz sine closely (Fig. 10); C1 is
    nearly as good (Fig. 12). Checked: full within 35% rms, 10 deg, gain 0.8-1.2;
    C1's rms_error within 1.5x of the full controller's."""
    out = claims.claim_full_tracks_c1_close(PAPER, friction)
    print(out)
    assert out["full_rms"] < 0.35 * 131.0
    assert abs(out["full_lag"]) < 10.0 and 0.8 < out["full_gain"] < 1.2
    assert out["ratio"] <= 1.5


def test_tuned_targets_at_1hz_with_friction_and_noise():
    """The tuned files (make tune-paper) against the targets of the tuning issue, replicate
    means with Karnopp friction and noise: full <= 5 N, C1 <= 10 N, and the paper's order
    full < C1 < C2."""
    out = claims.claim_order_full_c1_c2(PAPER)
    print(out)
    assert out["rms"]["full"] <= 5.0
    assert out["rms"]["c1"] <= 10.0
    assert out["rms"]["full"] < out["rms"]["c1"] < out["rms"]["c2"]


def test_full_controller_tracks_10hz_without_friction():
    """Paper Fig. 8: the full controller with the gradient adaptation on c tracks the
    10 Hz sine. Checked: gain >= 0.85 without friction (replicate mean)."""
    out = claims.claim_full_tracks_10hz(PAPER)
    print(out)
    assert out["gain"] >= 0.85


_SQUARE_NOT_HELD = pytest.mark.xfail(
    strict=True,
    reason="not reproduced with robust gains (issue 24): the square wave's flat parts are "
    "20.3 N rms (8 replicates). Gains tuned at this point alone held 5.8 N here but 46-137 N "
    "over the box's held-out draws (102 N at 0.47 Hz, c_neg 5.95e9, beta -8 %); the box's "
    "tuning at nominal weights 0.5 / 0.75 / 0.9 gives 28.5 / 20.3 / 5.8 N here against "
    "35 / 41 / 116 N in the held-out tail: no gains of this law hold both. Strict, so that "
    "it is noticed if it holds again.",
)


@pytest.mark.parametrize(
    ("file", "bound"),
    [
        pytest.param("fig09-full-square", 8.0, marks=_SQUARE_NOT_HELD),
        ("fig15-c2-step", 8.0),
    ],
)
def test_square_wave_and_step_are_held_on_their_flat_parts(file, bound):
    """Paper Figs. 9 and 15: the square wave (full controller) and the slow step (C2) are
    tracked. Checked: rms over the flat parts (settled_rms_error) <= 8 N."""
    out = claims.claim_settled(PAPER, file, bound)
    print(out)
    assert out["holds"]


_C2_LEADS_WITH_FRICTION = pytest.mark.xfail(
    strict=True,
    reason="not reproduced with the robust gains (issue 24) under friction: C2's phase lag "
    "is -0.08 deg (a lead), C1's 0.28 deg (8 replicates); without friction C2 lags more, as "
    "the paper says. The single-point gains reproduced it (C2's K3 was 1.61e-11, now "
    "2.26e-11: a faster pressure loop). Strict, so that it is noticed if it holds again.",
)


@_with_and_without_friction(_C2_LEADS_WITH_FRICTION)
def test_c2_lags_more_than_c1(friction):
    """Paper: C2 shows a visibly larger phase lag than C1 (Fig. 14 against Fig. 12),
    with the rig's measurement chain (noise, filtered differentiation)."""
    out = claims.claim_c2_lags_c1(PAPER, friction)
    print(out)
    assert out["c2_lag"] > out["c1_lag"]


def test_switched_adaptation_converges_to_one_or_two_values():
    """Paper Fig. 11: the switched adaptation converges to two distinct values with
    the rig's asymmetric valve. Checked: â+ and â- within 3% of each other for a
    symmetric valve, more than 10% apart with c_neg = 0.75 c_pos."""
    out = claims.claim_switched_adaptation(PAPER)
    print(out)
    assert out["symmetric"]["gap"] < 0.03
    assert out["asymmetric"]["gap"] > 0.10
    # and to the right values: a, and a c_pos / c_neg for the mis-modelled branch
    assert out["symmetric"]["a_hat_pos"] == pytest.approx(1.513e10, rel=0.03)
    assert out["asymmetric"]["a_hat_neg"] == pytest.approx(1.513e10 * 8 / 6, rel=0.05)


def test_adaptation_recovers_from_an_estimate_30_percent_off():
    """Paper: without adaptation tracking degrades, the loop being sensitive to a/c.
    Checked: from â 30% low, the force error in the last second is smaller than in
    the first second after the controller's sine starts."""
    out = claims.claim_adaptation_recovers_from_30_percent(PAPER)
    print(out)
    assert out["last_second_rms"] < out["first_second_rms"]


@pytest.mark.parametrize("friction", [True, False], ids=["karnopp", "no-friction"])
def test_linear_pi_tracks_worse_than_c1(friction):
    """Paper (and Alleyne & Liu 1999a): linear force feedback has fundamental limits.
    Checked: the PI baseline at its best gains on a grid (ehcli.reproduction.PI_GRID)
    has a larger rms_error than C1 on the same sine."""
    out = claims.claim_pi_worse_than_c1(PAPER, friction)
    print(out)
    assert out["pi_rms"] > out["c1_rms"]


@pytest.fixture(scope="module")
def compensation():
    return claims.claim_friction_compensation(PAPER)


def test_friction_feedforward(compensation):
    """Paper eq. 23: friction feedforward improves tracking under friction."""
    print(compensation)
    assert compensation["feedforward"] < compensation["no compensation"]


@pytest.mark.xfail(
    strict=True,
    reason=(
        "beyond the paper: with the robust gains (full controller 3.81 N) the outer force loop "
        "on the Kalman force estimate (Ki = 5) gives 3.87 N (3.5 -> 3.7 N with the single-point "
        "gains): the estimate's own error is larger "
        "than what is left to correct. It helped with the earlier gains (39 -> 36 N). Strict, "
        "so that it is noticed if it starts to hold."
    ),
)
def test_outer_force_loop_lowers_the_error_further(compensation):
    assert compensation["feedforward + force loop"] < compensation["feedforward"]


# -- off the tuned point (issue 24): tools/robustness.py on the shipped files ------------

#: The conditions of the box without its friction rows (the shipped files keep the
#: paper's exact-knowledge feedforward; the friction rows are met by the on-line estimate).
_BOX = (
    "nominal", "0.5 Hz", "2 Hz", "1000 ± 50 N", "1000 ± 250 N", "c_neg 5e9", "c_neg 8e9",
    "β −20 %", "β +20 %", "Ps −20 %", "Ps +20 %",
)  # fmt: skip
_ONLINE = {"controller.friction_rate": 5.0}


@pytest.fixture(scope="module")
def box():
    """Every paper controller over every condition, 4 noise replicates each (one batch a file)."""
    import robustness

    labels, cells = robustness.study(replicates=4, online=_ONLINE)
    print(robustness.markdown(labels, cells))
    return cells


@pytest.mark.parametrize("controller", ["full", "C1", "C2"])
def test_no_paper_controller_runs_away_anywhere_in_the_box(box, controller):
    bad = {row: box[controller][row] for row in _BOX if box[controller][row].unstable}
    bad.update({row: c for row, c in box[controller].items() if c.diverged})
    assert not bad, {row: cell.text() for row, cell in bad.items()}


@pytest.mark.parametrize(("controller", "bound"), [("full", 4.0), ("C1", 6.0), ("C2", 12.0)])
def test_nominal_targets_and_worst_case_within_three_times_nominal(box, controller, bound):
    nominal = box[controller]["nominal"].mean
    worst = max(box[controller][row].mean for row in _BOX)
    print(f"{controller}: nominal {nominal:.3g} N, worst {worst:.3g} N")
    assert nominal <= bound
    assert worst <= 3.0 * nominal


@pytest.mark.parametrize("row", ["nominal", "2 Hz"])
def test_the_papers_order_full_c1_c2_at_nominal_and_2_hz(box, row):
    full, c1, c2 = (box[name][row].mean for name in ("full", "C1", "C2"))
    assert full < c1 < c2


@pytest.mark.parametrize(("controller", "bound"), [("full", 8.0), ("C1", 10.0), ("C2", 15.0)])
@pytest.mark.parametrize("row", ["friction +25 %", "friction −25 %"])
def test_friction_off_the_feedforwards_model_with_the_on_line_estimate(box, controller, bound, row):
    """With the paper's exact-knowledge feedforward the same rows cost 35-45 N (C1 runs
    away); the on-line magnitude (friction_rate 5/s) brings them within the bounds."""
    online = box[controller][f"{row}, on-line estimate"]
    assert online.unstable == 0 and online.mean <= bound, online.text()
    assert box[controller][row].mean > bound  # the paper's feedforward alone does not
