"""`make paper`: run every experiment of experiments/paper and regenerate docs/paper/.

For each file: a run as written (results/<name>) and one without friction
(results/<name>-no-friction); a PNG in the paper's layout (desired against
actual force; the adapted parameters for Figs. 11 and 13; the pressure for
the open-loop Fig. 7); and docs/paper/RESULTS.md, a generated table per
experiment, followed by the paper's claims as checked by ehcli.reproduction.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

from ehcli import reproduction as claims
from ehcli.compare import compare, format_rows
from ehcli.config import load_experiment
from ehcli.plot import make_figure, save_figure
from ehcli.runner import run_experiment
from ehcli.store import read_timeseries

REPO = Path(__file__).resolve().parents[1]
PAPER = REPO / "experiments" / "paper"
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
    ("fig08-full-10hz", ['controller.velocity="true"', "friction.model=none"],
     "none; true velocity (analysis only)"),
    ("fig14-c2", ['controller.velocity="true"'], "as in the file; true velocity (analysis only)"),
]


def fmt(value, digits=4):
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "–"
    return f"{value:.{digits}g}"


def run_one(path: Path, overrides, name: str):
    experiment = load_experiment(path, overrides)
    summary = run_experiment(experiment, RESULTS / name)
    row = summary.cases.iloc[0].to_dict()
    series = read_timeseries(summary.run_dir, 0)
    finals = {k: float(series[f"ctrl.{k}"].iloc[-1]) for k in ADAPTED if f"ctrl.{k}" in series}
    return summary.run_dir, row, finals


def table(rows) -> str:
    lines = ["| experiment | friction | rms_error [N] | max_error [N] | phase lag [deg] | gain | "
             "final adapted values |", "|---|---|---:|---:|---:|---:|---|"]
    for name, label, row, finals in rows:
        adapted = ", ".join(f"{k} = {v:.4g}" for k, v in finals.items()) or "–"
        lines.append(f"| {name} | {label} | {fmt(row['rms_error'])} | {fmt(row['max_error'])} | "
                     f"{fmt(row['phase_lag_deg'], 3)} | {fmt(row['gain_ratio'], 3)} | {adapted} |")
    return "\n".join(lines) + "\n"


def claims_section() -> str:
    full = claims.claim_full_tracks_c1_close(PAPER)
    full_nf = claims.claim_full_tracks_c1_close(PAPER, friction=False)
    lag = claims.claim_c2_lags_c1(PAPER)
    lag_nf = claims.claim_c2_lags_c1(PAPER, friction=False)
    switched = claims.claim_switched_adaptation(PAPER)
    recover = claims.claim_adaptation_recovers_from_30_percent(PAPER)
    pi = claims.claim_pi_worse_than_c1(PAPER)
    pi_nf = claims.claim_pi_worse_than_c1(PAPER, friction=False)
    friction = claims.claim_friction_compensation(PAPER)

    def verdict(ok):
        return "**reproduced**" if ok else "**not reproduced**"

    sym, asym = switched["symmetric"], switched["asymmetric"]
    loop_text = (
        "lowers it further" if friction["force_loop_helps"] else
        "does **not** lower it further: the force it closes on is estimated by filtered "
        "double differentiation of a noisy position, whose noise and lag cost as much as the "
        "integral gains")
    return f"""## The paper's claims

Each figure is the mean over {claims.REPLICATES} independent sensor-noise
replicates (one batch); under friction a single realisation of the stick-slip
hunting moves rms_error by up to 20%. The tests in
`tests/test_paper_claims.py` assert the same claims.

| claim (MODEL.md §8) | figures | verdict |
|---|---|---|
| the full controller tracks the 1 Hz sine | Karnopp: rms {fmt(full['full_rms'])} N, lag {fmt(full['full_lag'], 3)} deg, gain {fmt(full['full_gain'], 3)}; no friction: rms {fmt(full_nf['full_rms'])} N | {verdict(full['full_rms'] < 0.35 * 131)} |
| C1's rms_error within 1.5x of the full controller's | Karnopp: {fmt(full['c1_rms'])} N against {fmt(full['full_rms'])} N (x{fmt(full['ratio'], 3)}); no friction: {fmt(full_nf['c1_rms'])} against {fmt(full_nf['full_rms'])} N (x{fmt(full_nf['ratio'], 3)}) | {verdict(full['holds'] and full_nf['holds'])} |
| C2 lags more than C1 at 1 Hz (rig's noise and filters) | Karnopp: C2 {fmt(lag['c2_lag'], 3)} deg, C1 {fmt(lag['c1_lag'], 3)} deg; no friction: C2 {fmt(lag_nf['c2_lag'], 3)}, C1 {fmt(lag_nf['c1_lag'], 3)} deg | {verdict(lag['holds'] and lag_nf['holds'])} |
| switched adaptation: one value for a symmetric valve, two for an asymmetric one | symmetric: â+ {fmt(sym['a_hat_pos'])}, â− {fmt(sym['a_hat_neg'])} ({100 * sym['gap']:.1f}% apart); c_neg = 0.75 c_pos: â+ {fmt(asym['a_hat_pos'])}, â− {fmt(asym['a_hat_neg'])} ({100 * asym['gap']:.1f}% apart) | {verdict(switched['holds'])} |
| adaptation recovers from an estimate 30% off | force error rms {fmt(recover['first_second_rms'])} N in the first second of the sine, {fmt(recover['last_second_rms'])} N in the last | {verdict(recover['holds'])} |
| linear PI, best-tuned, tracks worse than C1 | best PI on the grid (Kp = {pi['pi_Kp']} V/N, Ki = {pi['pi_Ki']} V/(N s)): {fmt(pi['pi_rms'])} N against C1's {fmt(pi['c1_rms'])} N with friction; {fmt(pi_nf['pi_rms'])} against {fmt(pi_nf['c1_rms'])} N without | {verdict(pi['holds'] and pi_nf['holds'])} |
| friction feedforward (eq. 23) lowers rms_error under Karnopp friction | full controller: {fmt(friction['no compensation'])} N without, {fmt(friction['feedforward'])} N with | {verdict(friction['feedforward_helps'])} |
| the outer force loop (beyond the paper) lowers it further | Ki = {friction['force_loop_Ki']} 1/s: {fmt(friction['feedforward + force loop'])} N | {verdict(friction['force_loop_helps'])} |

Without feedforward the piston never breaks away: the 131 N sine is below the
200 N breakaway force, so the force on the environment stays constant and the
rms error is the sine's own rms (92.6 N). The outer force loop {loop_text}.

The feedforward is the friction model's estimate at the *measured* velocity,
as the paper's identified model was used. While the piston sticks that
velocity is only differentiated sensor noise, whose random sign is what lets
the feedforward push the piston through breakaway: fed the true velocity
(zero while stuck, analysis only) C2 stays stuck (fig14-c2 row above, 92.6 N).
`feedforward_velocity = "desired"` takes the estimate at the desired velocity
instead, which breaks away deterministically but tracked worse in our sweeps.

What does not match the paper: its gains. k3 = 2000 1/s, K3 = 1.5e-10 m/Pa
and rho3/rho4 of order 1e-20 are all unstable with a 1 ms hold and a 3 ms valve
in this simulation (each experiment file says what it uses instead and why);
here C1 tracks better than the full controller rather than slightly worse
(we have not isolated why); and the full controller does not track the 10 Hz
sine of Fig. 8 closely: with the velocity differentiated through the
Butterworth filter its gain at 10 Hz is well below 1 (table above), and even
with the true velocity (analysis only) k3 = 300 1/s leaves it near 0.8. The
velocity estimate is the weak link at 10 Hz; the Kalman estimator is the
planned remedy.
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
        figure = make_figure([run_dir], panels=LAYOUT.get(name))
        save_figure(figure, DOCS / f"{name}.png")
        print(f"{name}: rms_error {fmt(row['rms_error'])} N -> docs/paper/{name}.png")
    trio = [RESULTS / n for n in ("fig10-full", "fig12-c1", "fig14-c2")]
    frame, _ = compare(trio, metrics=["rms_error", "max_error", "phase_lag_deg", "gain_ratio",
                                      "force_hat_rms_error"])
    comparison = format_rows(frame, "markdown")
    overlay = make_figure(trio, cases=[0], window=(2.0, 6.0),
                          panels=[["force_ref", "force"], ["force error"]])
    save_figure(overlay, DOCS / "compare-fig10-fig12-fig14.png")
    text = f"""# Reproducing Alleyne & Liu (2000) in simulation

Generated by `make paper` (tools/paper.py) from `experiments/paper/*.toml`; do
not edit by hand. Each experiment ran as written (Karnopp–Stribeck friction
with feedforward, sensor noise) and again with `--set friction.model=none`.
The figures are `docs/paper/<experiment>.png`; the runs are in `results/`.

## Per experiment

Metrics from `[metrics] start` to the end; the phase lag and gain are NaN (–)
where the reference is not a sine; the adapted values are the last sample's.

{table(rows)}
## The three controllers side by side

`ehcli compare results/fig10-full results/fig12-c1 results/fig14-c2 --format markdown`:

{comparison}
![fig10, fig12 and fig14 overlaid](compare-fig10-fig12-fig14.png)

{claims_section()}"""
    (DOCS / "RESULTS.md").write_text(text)
    print(f"wrote {DOCS / 'RESULTS.md'} in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
