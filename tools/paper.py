"""`make paper`: run every experiment of experiments/paper and regenerate docs/paper/.

For each file: a run as written (results/<name>) and one without friction
(results/<name>-no-friction); a PNG in the paper's layout (desired against
actual force; the adapted parameters for Figs. 11 and 13; the pressure for
the open-loop Fig. 7); and docs/paper/RESULTS.md, a generated table per
experiment, followed by the paper's claims as checked by ehcli.reproduction.
"""

from __future__ import annotations

import dataclasses
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import reproduction as claims
import robustness

from ehcli.analysis.compare import compare, format_rows
from ehcli.analysis.plot import make_figure, save_figure
from ehcli.config import load_experiment
from ehcli.run.runner import run_experiment
from ehcli.store import RunFolder

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "experiments" / "paper"
BEYOND = REPO / "experiments" / "beyond"
DOCS = REPO / "docs" / "paper"
RESULTS = REPO / "results"

#: Panels of each figure, after the paper's: force tracking, then what it plotted beside.
LAYOUT = {
    "fig07-open-loop": [["p_load"], ["u"]],
    "fig08-full-10hz": [["force_ref", "force"], ["ctrl.c_hat"]],
    "fig09-full-square": [["force_ref", "force"], ["ctrl.c_hat"]],
    "fig10-full": [["force_ref", "force"], ["force error"], ["ctrl.a_hat_pos", "ctrl.a_hat_neg"]],
    "fig12-c1": [["force_ref", "force"], ["force error"], ["ctrl.Ka_pos", "ctrl.Ka_neg"]],
    "fig14-c2": [["force_ref", "force"], ["force error"]],
    "fig15-c2-step": [["force_ref", "force"], ["force error"]],
    "pi-baseline": [["force_ref", "force"], ["force error"]],
}
ADAPTED = ("a_hat_pos", "a_hat_neg", "c_hat", "Ka_pos", "Ka_neg")
#: Extra rows for analysis: (experiment, overrides, label).
ANALYSIS = [
    (
        "fig08-full-10hz",
        ['controller.velocity="true"', "friction.model=none"],
        "none; true velocity (analysis only)",
    ),
    ("fig14-c2", ['controller.velocity="true"'], "as in the file; true velocity (analysis only)"),
]


def fmt(value, digits=4):
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "–"
    return f"{value:.{digits}g}"


def run_one(path: Path, overrides, name: str):
    """Run a file with REPLICATES noise seeds; returns its folder, metric means and sds, finals."""
    experiment = load_experiment(path, [*overrides, f"sweep.repeat={claims.REPLICATES}"])
    summary = run_experiment(experiment, RESULTS / name)
    cases = summary.cases
    row = {}
    for metric in METRICS:
        values = cases[metric].to_numpy(dtype=float)
        row[metric] = float(np.mean(values))
        row[f"{metric}_sd"] = float(np.std(values, ddof=1))
    series = RunFolder(summary.run_dir).read_timeseries()
    last = series.groupby("case").tail(1)
    finals = {k: float(last[f"ctrl.{k}"].mean()) for k in ADAPTED if f"ctrl.{k}" in last}
    return summary.run_dir, row, finals


METRICS = ("rms_error", "max_error", "phase_lag_deg", "gain_ratio", "settled_rms_error")


def pm(row, metric, digits=3):
    """mean ± sd of a metric over the replicates."""
    if not np.isfinite(row[metric]):
        return "–"
    return f"{fmt(row[metric], digits)} ± {fmt(row[metric + '_sd'], 2)}"


def table(rows) -> str:
    lines = [
        "| experiment | friction | rms_error [N] | max_error [N] | phase lag [deg] | gain | "
        "flat-part rms [N] | final adapted values (mean) |",
        "|---|---|---:|---:|---:|---:|---:|---|",
    ]
    for name, label, row, finals in rows:
        adapted = ", ".join(f"{k} = {v:.4g}" for k, v in finals.items()) or "–"
        flat = pm(row, "settled_rms_error") if name in FLAT else "–"
        lines.append(
            f"| {name} | {label} | {pm(row, 'rms_error')} | {pm(row, 'max_error')} | "
            f"{pm(row, 'phase_lag_deg')} | {pm(row, 'gain_ratio')} | {flat} | "
            f"{adapted} |"
        )
    return "\n".join(lines) + "\n"


#: Experiments whose reference has jumps: their flat-part rms is reported.
FLAT = ("fig09-full-square", "fig15-c2-step")


def claims_section() -> str:
    full = claims.claim_full_tracks_c1_close(PAPER)
    full_nf = claims.claim_full_tracks_c1_close(PAPER, friction=False)
    order = claims.claim_order_full_c1_c2(PAPER)
    order_nf = claims.claim_order_full_c1_c2(PAPER, friction=False)
    lag = claims.claim_c2_lags_c1(PAPER)
    lag_nf = claims.claim_c2_lags_c1(PAPER, friction=False)
    switched = claims.claim_switched_adaptation(PAPER)
    recover = claims.claim_adaptation_recovers_from_30_percent(PAPER)
    pi = claims.claim_pi_worse_than_c1(PAPER)
    pi_nf = claims.claim_pi_worse_than_c1(PAPER, friction=False)
    friction = claims.claim_friction_compensation(PAPER)
    fast = claims.claim_full_tracks_10hz(PAPER)
    fast_f = claims.claim_full_tracks_10hz(PAPER, friction=True)
    square = claims.claim_settled(PAPER, "fig09-full-square", 8.0)
    step = claims.claim_settled(PAPER, "fig15-c2-step", 8.0)

    def verdict(ok):
        return "**reproduced**" if ok else "**not reproduced**"

    def spread(d, key):
        return f"{fmt(d['rms'][key])} ± {fmt(d['sd'][key], 2)}"

    def lags(d, which):
        values = d[f"{which}_lags"]
        return f"{fmt(float(np.mean(values)), 3)} ± {fmt(float(np.std(values, ddof=1)), 2)}"

    sym, asym = switched["symmetric"], switched["asymmetric"]
    loop_text = (
        "lowers it further"
        if friction["force_loop_helps"]
        else "does **not** lower it further with the tuned gains: the force it closes on is "
        "estimated from a noisy position (F̂ = m x'' + k x + b x', Kalman-filtered), and at "
        "a few newtons of error the estimate's own error (force_hat_rms_error in the table "
        "above) is larger than what is left to correct"
    )
    c2_lag_text = (
        (
            "C2's phase lag is larger than C1's, as the paper says, but by tenths of a degree "
            f"(C2 {fmt(lag['c2_lag'], 2)} against C1 {fmt(lag['c1_lag'], 2)} deg with friction): "
            'the paper\'s "fairly large phase lag" does not appear with gains tuned for '
            "rms_error; C2's larger error is in the shape of the wave at the friction "
            "reversals (its max_error in the table above)"
        )
        if lag["holds"] and lag["c2_lag"] < 2.0
        else "C2's phase lag is larger than C1's, as the paper says"
        if lag["holds"]
        else "C2's phase lag is **not** larger than C1's here: once tuned, both lag by a degree "
        "or less, and C2's larger error is in the shape of the wave (the friction "
        'reversals) rather than a lag; the paper\'s "fairly large phase lag" does not '
        "appear with gains tuned for rms_error in this simulation"
    )
    return f"""## The paper's claims

Every figure is the mean ± sample sd over {claims.REPLICATES} independent sensor-noise
replicates (one batch each), over the metrics window of the file (from 5 s for the 1 Hz
sines: three periods after the sine starts, past the adaptation transient). The tests in
`tests/test_paper_claims.py` assert the same claims on the same files.

| claim (docs/model.md §8) | figures | verdict |
|---|---|---|
| the full controller tracks the 1 Hz sine (Fig. 10) | Karnopp: rms {fmt(full["full_rms"])} N, lag {fmt(full["full_lag"], 3)} deg, gain {fmt(full["full_gain"], 3)}; no friction: rms {fmt(full_nf["full_rms"])} N | {verdict(full["full_rms"] < 0.35 * 131)} |
| C1 is nearly as good (rms within 1.5x of the full controller's) | Karnopp: {fmt(full["c1_rms"])} N against {fmt(full["full_rms"])} N (x{fmt(full["ratio"], 3)}); no friction: {fmt(full_nf["c1_rms"])} against {fmt(full_nf["full_rms"])} N (x{fmt(full_nf["ratio"], 3)}) | {verdict(full["holds"] and full_nf["holds"])} |
| the order at 1 Hz: full < C1 < C2 | Karnopp, rms [N]: full {spread(order, "full")}, C1 {spread(order, "c1")}, C2 {spread(order, "c2")}; no friction: full {spread(order_nf, "full")}, C1 {spread(order_nf, "c1")}, C2 {spread(order_nf, "c2")} | {verdict(order["holds"])} with friction; {verdict(order_nf["holds"])} without |
| C2 lags more than C1 at 1 Hz (Fig. 14) | lag [deg], Karnopp: C2 {lags(lag, "c2")}, C1 {lags(lag, "c1")}; no friction: C2 {lags(lag_nf, "c2")}, C1 {lags(lag_nf, "c1")} | {verdict(lag["holds"] and lag_nf["holds"])} |
| the full controller tracks the 10 Hz sine (Fig. 8; gain ≥ 0.85) | no friction: gain {fmt(fast["gain"], 3)} ± {fmt(fast["gain_sd"], 2)}, rms {fmt(fast["rms"])} ± {fmt(fast["rms_sd"], 2)} N, lag {fmt(fast["lag"], 3)} deg; Karnopp: gain {fmt(fast_f["gain"], 3)}, rms {fmt(fast_f["rms"])} N | {verdict(fast["holds"])} |
| the square wave is held (Fig. 9; flat-part rms ≤ 8 N) | rms over the flat parts (0.2 s after each jump left out) {fmt(square["settled"])} ± {fmt(square["settled_sd"], 2)} N (whole window {fmt(square["rms"])} N) | {verdict(square["holds"])} |
| C2 is adequate for slow steps (Fig. 15) | rms after the step has settled (0.5 s) {fmt(step["settled"])} ± {fmt(step["settled_sd"], 2)} N (whole window {fmt(step["rms"])} N) | {verdict(step["holds"])} |
| switched adaptation: one value for a symmetric valve, two for an asymmetric one (Fig. 11) | symmetric: â+ {fmt(sym["a_hat_pos"])}, â− {fmt(sym["a_hat_neg"])} ({100 * sym["gap"]:.1f}% apart); c_neg = 0.75 c_pos: â+ {fmt(asym["a_hat_pos"])}, â− {fmt(asym["a_hat_neg"])} ({100 * asym["gap"]:.1f}% apart) | {verdict(switched["holds"])} |
| adaptation recovers from an estimate 30% off | force error rms {fmt(recover["first_second_rms"])} N in the first second of the sine, {fmt(recover["last_second_rms"])} N in the last | {verdict(recover["holds"])} |
| linear PI, best-tuned, tracks worse than C1 | best PI (grid, or CMA-ES on pi-baseline.toml; Kp = {fmt(pi["pi_Kp"])} V/N, Ki = {fmt(pi["pi_Ki"])} V/(N s)): {fmt(pi["pi_rms"])} N against C1's {fmt(pi["c1_rms"])} N with friction; {fmt(pi_nf["pi_rms"])} against {fmt(pi_nf["c1_rms"])} N without | {verdict(pi["holds"] and pi_nf["holds"])} |
| friction feedforward (eq. 23) lowers rms_error under Karnopp friction | full controller: {fmt(friction["no compensation"])} N without, {fmt(friction["feedforward"])} N with | {verdict(friction["feedforward_helps"])} |
| the outer force loop (beyond the paper) lowers it further | Ki = {friction["force_loop_Ki"]} 1/s: {fmt(friction["feedforward + force loop"])} N | {verdict(friction["force_loop_helps"])} |

{c2_lag_text}.

Without feedforward the piston never breaks away: the 131 N sine is below the
200 N breakaway force, so the force on the environment stays constant and the
rms error is the sine's own rms (92.6 N); the best linear PI is stuck the same way.
Fed the true velocity (analysis only, zero while stuck), C2 with the
`desired-sign` feedforward stays stuck too (the fig14 "true velocity" row): the
feedforward's magnitude is the measured speed's, and it is the sensor noise in
the measured velocity that starts the motion.
The outer force loop {loop_text}.

**Friction feedforward that does not hunt.** Table 1's Stribeck slope
σ_s = 1144 N s/m is larger than the environment's damping b = 310 N s/m, so in
the Stribeck range the friction falls faster with speed than the damper's force
rises: the mass sees negative damping there. A feedforward F̂_f(v) at the
*measured* velocity (the paper's) takes its sign from a noisy, differentiated
signal near every reversal and flips ±F_s on noise, which is what makes C2 hunt.
`feedforward_velocity = "desired-sign"` takes the sign from the desired velocity
x2d (computed from F_d through the known m, k, b; it flips once per reversal) and
the magnitude from the measured speed. Mean rms over 4 replicates with the
earlier gains: C2 33.3 N (measured) → 54.1 N (desired) → 19.6 N (desired-sign);
C1 9.1 → 7.6 N with desired-sign; the full controller 3.9 N measured against
4.5 N desired-sign. The tuned files use the best of these: `measured` for the
full controller (fig10, fig08, fig09), `desired-sign` for C1 and C2 (fig12, fig14).

**What changed from Table 1, and why** (each file says so in its comments): the
paper's k3 = 2000 1/s, K3 = 1.5e-10 m/Pa and ρ3/ρ4 ≈ 1e-20 are unstable with a
1 ms hold and a 3 ms valve in this simulation; the gains now in
`experiments/paper/*.toml` were found by `ehcli tune` (`make tune-paper`, the tuning
files in `experiments/paper/tune/`: CMA-ES, 4 common noise replicates a
candidate, 300 evaluations), and the velocity fed back is the Kalman estimator's
(`velocity = "kalman"`) rather than a Butterworth-differentiated position, which
is what the earlier reproduction lacked: with the 150 Hz Butterworth the full
controller reached 35 N at 1 Hz and a gain of 0.33 at 10 Hz, and C1 looked better
than the full controller, an artifact of those gains.
"""


def beyond_section() -> str:
    """The anticipating friction feedforward at 10 Hz and 1 Hz, beside the paper's."""
    rows, results = [], []
    for label, path in (
        ("paper's full controller, fig08 (10 Hz)", PAPER / "fig08-full-10hz.toml"),
        ("anticipating feedforward (10 Hz)", BEYOND / "full-10hz-lead.toml"),
        ("paper's full controller, fig10 (1 Hz)", PAPER / "fig10-full.toml"),
        ("anticipating feedforward (1 Hz)", BEYOND / "full-1hz-lead.toml"),
    ):
        run = claims.simulate_file(path)
        results.append(run)
        params = run["cases"][0].controller_params
        lead = (
            f"{1e3 * params.feedforward_lead:.3g} ms, margin {params.friction_margin:.3g}"
            if params.feedforward_velocity == "desired"
            else f"{params.feedforward_velocity} velocity"
        )
        rows.append(
            f"| {label} | {path.relative_to(REPO)} | {lead} | "
            f"{fmt(run['rms_error'])} ± {fmt(run['rms_error_sd'], 2)} | "
            f"{fmt(run['max_error'])} | {fmt(run['phase_lag_deg'], 3)} | "
            f"{fmt(run['gain_ratio'], 3)} |"
        )
    table_rows = "\n".join(rows)
    fast_paper, fast_lead, slow_paper, slow_lead = results
    goal = 24.0
    reached = fast_lead["rms_error"] <= goal
    return f"""## Beyond the paper: friction reversals at 10 Hz

With Table 1's friction every velocity reversal flips the friction force from
about +F_s to −F_s (400 N) in a few milliseconds, while the valve alone lags by
3 ms. `experiments/beyond/` feeds forward the friction estimate at the desired
velocity `feedforward_lead` seconds ahead (x2d + lead·x2d', the reference being
known), scaled by `friction_margin`, both tuned with the loop gains by
`ehcli tune` (`make tune-beyond`) over a box of conditions about each file's
operating point (the 10 Hz file: 8–12 Hz, 101–161 N, c_neg 5e9–8e9, the bulk
modulus and Ps ±20 %; the 1 Hz file: the paper's box), half the objective the
file as it is. Karnopp friction and sensor noise on; mean ± sd over
{claims.REPLICATES} replicates:

| controller | file | feedforward | rms_error [N] | max_error [N] | lag [deg] | gain |
|---|---|---|---:|---:|---:|---:|
{table_rows}

The issue's goal at 10 Hz is ≤ {goal:g} N: **{"reached" if reached else "not reached"}**,
{fmt(fast_lead["rms_error"])} N against the paper's full controller's
{fmt(fast_paper["rms_error"])} N. The floor under it (the issue's own
computation): with the command held 1 ms, |u| ≤ 10 V and the valve's 3 ms lag,
the friction steps at the reversals alone cost at least 18 N rms of real force,
and a model-predictive controller with the true states, the exact model, no
noise and the future reference known reaches 21.7 N. What is left between the
result and that floor is the error concentrated at the reversals (max_error
{fmt(fast_lead["max_error"])} N): the pressure must follow the friction's step
through the 3 ms valve and a loop the 1 ms hold keeps slow, and the
feedforward's lead ({1e3 * fast_lead["cases"][0].controller_params.feedforward_lead:.2g} ms)
trades flipping early against pushing the wrong way before the reversal. The
on-line friction magnitude (`friction_rate`) does not help here: at 10 Hz it
learns from A·P_L − F̂ while F̂ lags the friction's steps (67 N with it on).
At 1 Hz the anticipating feedforward gives {fmt(slow_lead["rms_error"])} N against
the paper's feedforward at the measured velocity ({fmt(slow_paper["rms_error"])} N):
at 1 Hz the piston sticks for a while at each reversal, and a feedforward at the
desired velocity pushes with ±F_s while it is stuck, where the measured velocity
waits for the breakaway.
"""


#: Controller keys that switch the friction feedforward to its on-line estimate
#: (the robustness table's extra friction rows).
ONLINE_FRICTION = {"controller.friction_rate": 5.0}


def robustness_section() -> str:
    """The four controllers over the conditions of tools/robustness.py, with the verdicts."""
    labels, cells = robustness.study(online=ONLINE_FRICTION)

    def worst_ratio(keep: Callable[[str], bool]) -> str:
        """The worst kept row's mean over nominal, per controller."""
        kept = {name: [c.mean for row, c in cells[name].items() if keep(row)] for name in cells}
        return ", ".join(
            f"{name} {max(means) / cells[name]['nominal'].mean:.2g}x"
            for name, means in kept.items()
            if means
        )

    ratio = worst_ratio(lambda row: True)
    box = worst_ratio(lambda row: not row.startswith("friction"))
    online = worst_ratio(lambda row: "on-line" in row)
    return f"""## Off the tuned point

Every controller file run over the conditions of issue 24 (`tools/robustness.py`),
one condition at a time from the file as it is, {robustness.REPLICATES} noise
replicates each: rms_error [N], mean ± sd over the ok and unstable cases, and
how many cases ran away (`unstable`, README "Unstable cases") or diverged.
A condition sets experiment keys, which the plant and the controllers' model
terms both see (as any experiment file states them: Ps, the bulk modulus
through `plant.beta_scale`, c_neg); in the friction rows the plant's friction
(every coefficient of its law) is scaled while the feedforward keeps assuming
the file's, so the feedforward is 25 % off. The verdicts are the paper's
claims checked on each row.

{robustness.markdown(labels, cells)}
The worst row against nominal, without the friction rows (the box of the tunings):
{box}; with them: {ratio} (the paper's exact-knowledge feedforward 25 % off;
the on-line estimate's rows alone: {online}).
"""


def force_estimate_section() -> str:
    """Issue 24 item 4: the hydraulic estimator against the paper's Butterworth, on fig14."""
    rows = []
    for label, overrides in (("none", ["friction.model=none"]), ("Karnopp–Stribeck", [])):
        out = claims.claim_force_estimate(PAPER, overrides)
        rows.append(
            f"| {label} | {fmt(out['hydraulic'], 3)} | {fmt(out['butterworth'], 3)} "
            f"({out['butterworth_cutoff']:.0f} Hz) | {out['ratio']:.2f} | "
            f"{'holds' if out['holds'] else '**no**'} |"
        )
    table_rows = "\n".join(rows)
    return f"""## The force estimate without a load cell

fig14 with `[estimator] model = "hydraulic"` (an extended Kalman filter on the
plant's own equations, docs/model.md section 6) in the loop, 4 noise replicates,
rms error of F̂ against the true force from 5 s; beside it the paper's way, the
2nd-order Butterworth differentiation of the same run's position readings at
its best cut-off within 30–100 Hz. The issue's bar: at most 0.85 of it.

| friction | hydraulic [N] | Butterworth, best [N] | ratio | ≤ 0.85 |
|---|---:|---:|---:|---|
{table_rows}

The shipped files keep their kinematic Kalman filter for the velocity they feed
back: with friction on, the hydraulic filter's velocity is worse within about
15 ms of a reversal, which a feedforward at the measured velocity pays for
(fig10 3.5 → 12 N with the single-point gains); without friction it is better everywhere.
"""


def main() -> int:
    t0 = time.time()
    DOCS.mkdir(parents=True, exist_ok=True)
    rows = []
    for path in sorted(PAPER.glob("*.toml")):
        name = path.stem
        run_dir, row, finals = run_one(path, [], name)
        rows.append((name, "as in the file", row, finals))
        if load_experiment(path).config.friction.model != "none":
            _, row_nf, finals_nf = run_one(path, ["friction.model=none"], f"{name}-no-friction")
            rows.append((name, "none", row_nf, finals_nf))
        for extra_name, overrides, label in ANALYSIS:
            if extra_name == name:
                _, row_x, finals_x = run_one(path, overrides, f"{name}-analysis")
                rows.append((name, label, row_x, finals_x))
        figure = make_figure([run_dir], cases=[0], panels=LAYOUT.get(name))
        save_figure(figure, DOCS / f"{name}.png")
        print(f"{name}: rms_error {fmt(row['rms_error'])} N -> docs/paper/{name}.png")
    trio = [RESULTS / n for n in ("fig10-full", "fig12-c1", "fig14-c2")]
    compared = compare(
        trio,
        metrics=["rms_error", "max_error", "phase_lag_deg", "gain_ratio", "force_hat_rms_error"],
        parameters=["controller.model"],
    )
    first = dataclasses.replace(compared, frame=compared.frame[compared.frame["case"] == 0])
    comparison = format_rows(first, "markdown")
    overlay = make_figure(
        trio, cases=[0], window=(4.0, 7.0), panels=[["force_ref", "force"], ["force error"]]
    )
    save_figure(overlay, DOCS / "compare-fig10-fig12-fig14.png")
    text = f"""# Reproducing Alleyne & Liu (2000) in simulation

Generated by `make paper` (tools/paper.py) from `experiments/paper/*.toml`; do
not edit by hand. Each experiment ran as written (Karnopp–Stribeck friction
with feedforward, sensor noise) and again with `--set friction.model=none`,
{claims.REPLICATES} noise replicates each (`sweep.repeat`). The figures are
`docs/paper/<experiment>.png` (replicate 0); the runs are in `results/`. The
gains were found by `ehcli tune` (`make tune-paper`).

## Per experiment

Mean ± sample sd over the replicates, from `[metrics] start` to the end; the
phase lag and gain are NaN (–) where the reference is not a sine (and the phase
where the force does not follow it at all, gain ~0); the flat-part
rms leaves out `[metrics] settle` seconds after each jump of a square or step;
the adapted values are the last sample's, averaged over the replicates.

{table(rows)}
## The three controllers side by side

`ehcli compare results/fig10-full results/fig12-c1 results/fig14-c2 --format markdown
--params controller.model --metrics rms_error,max_error,phase_lag_deg,gain_ratio,force_hat_rms_error`
(replicate 0 of each; without `--params` every key the three files differ in is a column):

{comparison}
![fig10, fig12 and fig14 overlaid](compare-fig10-fig12-fig14.png)

{claims_section()}
{robustness_section()}
{force_estimate_section()}
{beyond_section()}"""
    (DOCS / "RESULTS.md").write_text(text)
    print(f"wrote {DOCS / 'RESULTS.md'} in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
