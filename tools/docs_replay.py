"""`make docs` (second half): docs/replay.md, the vtnsi replay figure, the identified
friction and the identified plant.

Replays experiments/replay/vtnsi-act5.toml (on the recording copied into
data/vtnsi-rotary-actuator/), identifies friction on a fig14 run, and goes
from the rig recordings of data/synthetic-rig/ to an identified plant
(experiments/identify/rig-plant.toml), a robust tuning of C2 over its
intervals (experiments/identify/c2-rig.toml), and the tuned gains checked on
the rig itself (its hidden values, tools/rig_recordings.py).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
EHCLI = [sys.executable, "-m", "ehcli"]


def ehcli(*args) -> str:
    out = subprocess.run([*EHCLI, *map(str, args)], capture_output=True, text=True, cwd=REPO)
    if out.returncode not in (0,):
        raise SystemExit(f"ehcli {' '.join(map(str, args))} failed: {out.stderr.strip()}")
    return out.stdout


def on_the_rig(experiment: str, name: str, hidden: dict, plant: str) -> tuple[float, float]:
    """rms_error mean and sd of ``experiment`` over 8 noise replicates [N], on the rig's
    plant (``hidden``) or the preset's (``plant = "preset"``)."""
    sets = ["--set", "sweep.repeat=8", "--set", 'output.timeseries="none"']
    if plant == "rig":
        sets += [f"--set={k}={v!r}" for k, v in hidden.items() if k != "friction.model"]
    else:  # the preset's values of the keys identified
        sets += [f"--set={key}={value!r}" for key, value in PRESET.items()]
    out = f"results/{name}"
    ehcli("run", experiment, *sets, "--out", out)
    cases = pd.read_parquet(REPO / out / "cases.parquet")
    return float(cases["rms_error"].mean()), float(cases["rms_error"].std(ddof=1))


#: The preset's (docs/model.md section 7, Table 1 III) values of the keys the example fits.
PRESET = {
    "plant.c_pos": 8.0e9,
    "plant.c_neg": 8.0e9,
    "plant.a": 1.513e10,
    "plant.tau": 3.0e-3,
    "plant.lam": 1.0,
    "friction.Fc": 131.0,
}


def plant_section(figures: Path) -> str:
    """The identified plant of the rig recordings, the robust tuning, the rig's check."""
    sys.path.insert(0, str(REPO / "tools"))
    from rig_recordings import HIDDEN

    fit_command = [
        "identify", "plant", "experiments/identify/rig-plant.toml",
        "--tune", "experiments/identify/c2-rig.toml",
        "--write-tune", "results/c2-rig-robust.toml", "--box-widen", "400",
    ]  # fmt: skip
    identified = ehcli(*fit_command)
    figure = figures / "rig-plant-fit.png"
    (REPO / figure).write_bytes((REPO / "results/rig-plant/fit.png").read_bytes())
    frame = pd.read_parquet(REPO / "results/rig-plant/parameters.parquet")
    rows = ["| key | start (the preset) | fitted | standard error | the rig | error / se |"]
    rows.append("|---|---|---|---|---|---|")
    z_scores = {}
    for row in frame.to_dict("records"):
        truth = HIDDEN[row["key"]]
        z_scores[row["key"]] = (row["value"] - truth) / row["se"]
        rows.append(
            f"| `{row['key']}` | {row['start']:.6g} | {row['value']:.6g} | {row['se']:.3g} | "
            f"{truth:.6g} | {z_scores[row['key']]:+.2f} |"
        )
    largest = max(z_scores, key=lambda k: abs(z_scores[k]))
    flow = frame.set_index("key").loc["plant.c_pos"]
    half = 100 * (flow["high"] - flow["low"]) / 2 / flow["value"]
    cases = pd.read_parquet(REPO / "results/rig-plant/cases.parquet").set_index("role")
    held = cases.loc["held-out"]
    tuned = ehcli("tune", "results/c2-rig-robust.toml", "--jobs", "2")
    kept = [line for line in tuned.splitlines() if not line.startswith("  scenario c")]
    best = "results/c2-rig-tune/best.toml"
    template = "experiments/identify/c2-rig.toml"
    checks = [
        ("fig14's gains (tuned on the preset)", template, "fig14-gains"),
        ("the robust best (tuned on the identified box)", best, "robust-best"),
    ]
    table = ["| gains | on the preset | on the rig |", "|---|---|---|"]
    found = {}
    for label, experiment, name in checks:
        found[name] = {
            plant: on_the_rig(experiment, f"{name}-{plant}", HIDDEN, plant)
            for plant in ("preset", "rig")
        }
        table.append(
            f"| {label} | "
            + " | ".join(f"{m:.2f} ± {sd:.2f} N" for m, sd in found[name].values())
            + " |"
        )
    nominal, robust = found["fig14-gains"], found["robust-best"]
    if nominal["rig"][0] > robust["rig"][0] and nominal["preset"][0] < robust["preset"][0]:
        verdict = (
            "The gains tuned on the preset are the better on the preset, and the worse on "
            "the rig they were meant for; those tuned over the identified box do on the rig "
            "about as well as on their box."
        )
    elif nominal["rig"][0] > robust["rig"][0]:
        verdict = "The gains tuned over the identified box are the better on the rig."
    else:
        verdict = (
            "Here the gains tuned on the preset do no worse on the rig than those tuned over "
            "the identified box."
        )
    command = "ehcli " + " ".join(fit_command)
    return f"""## The plant of a rig, identified, then robust gains for it

A rig's recordings say which plant it is: `ehcli identify plant` drives the
simulated plant with each recording's valve command (`source = "driven"`)
and fits the keys of `[identify.keys]` so that its position and load
pressure reproduce the recorded ones, each channel weighted by its noise.
The recordings here (data/synthetic-rig/, its PROVENANCE.md) are of a rig
made by ehcli itself, so that the truth is known: the paper's plant with
its flow gains, stiffness, valve lag and leakage changed and the paper's
sensor noise; rig-1 and rig-2 are fitted from the preset, rig-3 is held
back. `experiments/identify/rig-plant.toml`:

    {command}

```
{identified.strip()}
```

![recorded against the fitted plant, with residuals](replay/rig-plant-fit.png)

The fit against the rig's hidden values (tools/rig_recordings.py):

{chr(10).join(rows)}

Every error is within {abs(z_scores[largest]):.1f} standard errors (the
largest, `{largest}`'s, {z_scores[largest]:+.2f}). With friction in the plant
the cost is rough at this fine a scale (a stick starts on an RK4 substep),
which the Jacobian's intervals do not know, so they may be a little short;
without friction, tools/identify_coverage.py measures their coverage over
20 noise seeds (the README gives it). The held-back rig-3 is reproduced as
well as the fitted recordings (x {held["fit_x"]:.2f} %, p_load
{held["fit_p_load"]:.2f} %: the rest is the sensors' noise). The intervals
are narrow (±{half:.4f} % for the flow gain c+): 20 s of a rich command pin
the plant far better than a rig stays put from one day to the next (the
oil's temperature moves its bulk modulus, and with it a, by percents), so
`--box-widen 400` widens each interval 400 times, to ±{400 * half:.2g} % for
c+, to make the box of a robust tuning. `--write-tune` writes a copy of
`experiments/identify/c2-rig.toml` (C2, as fig14) with the identified plant
in its `[plant]` and `[friction]`, that box as `[tune.conditions]` (16
random points) and a `[tune.validation]` of 16 points of its own:

    ehcli tune results/c2-rig-robust.toml --jobs 2

```
{chr(10).join(kept).strip()}
```

(the per-scenario lines of the search left out.) Checked on the rig itself,
which only a synthetic rig allows, each over 8 noise replicates (rms force
error, mean ± sd):

{chr(10).join(table)}

{verdict}
"""


def main() -> int:
    figures = (DOCS / "replay").relative_to(REPO)  # ehcli runs in REPO: relative paths in the text
    (REPO / figures).mkdir(parents=True, exist_ok=True)
    experiment = REPO / "experiments/replay/vtnsi-act5.toml"
    run_output = ehcli("run", experiment)
    ehcli(
        "plot",
        "results/vtnsi-act5",
        "--signals",
        "x,v_hat,p_load,force_hat_smooth",
        "--window",
        "0:3",
        "-o",
        figures / "vtnsi-act5.png",
    )
    replay_text = f"""```
{run_output.strip()}
```

![vtnsi actuator 5: stroke and force estimate](replay/vtnsi-act5.png)
"""
    ehcli("run", "experiments/paper/fig14-c2.toml")
    table_file = Path("results/fig14-c2/friction.toml")
    fit = ehcli(
        "identify",
        "friction",
        "results/fig14-c2",
        "-o",
        figures / "fig14-friction-identification.png",
        "--write-toml",
        str(table_file),
    )
    table = table_file.read_text()
    text = f"""# Replay and identification

Generated by `make docs` (tools/docs_replay.py); do not edit by hand.

## A real recording: vtnsi actuator 5

`ehcli run experiments/replay/vtnsi-act5.toml` replays one opening stroke of a
real hydraulic rotary actuator (vtnsi/actuator_dataset, MIT licensed, copied
into data/vtnsi-rotary-actuator/ with its licence and PROVENANCE.md). The
file's comments state every assumption: the sampling period (4 ms, the bound
the file names allow), the angle-to-stroke scale, the pressure scale, the
chamber order, and an environment (m, k, b) that only makes the estimator's
force a pipeline check. Panels: the measured position, the Kalman velocity,
the pressure difference p1 − p2, and the smoothed force estimate
m x'' + k x + b x'.

{replay_text}
## Friction identified from a simulated run (paper eq. 4, Fig. 5)

`ehcli identify friction results/fig14-c2 --write-toml friction.toml` on the
fig14 run (Karnopp–Stribeck friction with Fs = 200 N, Fc = 131 N, sigma_s =
1144 N s/m; sensor noise on):

```
{fit.strip()}
```

and `friction.toml`, ready to paste into an experiment file:

```toml
{table.strip()}
```

![identified friction](replay/fig14-friction-identification.png)

The fit goes through the friction plugin's own `estimate(v)` (`--model`
chooses another, `--fit` the keys). The breakaway force is well identified.
The Coulomb force, the Stribeck slope and the viscous term are not: with the
tuned C2 the piston seldom slides faster than (Fs − Fc) / sigma_s ≈ 0.06 m/s,
where the Stribeck line meets Fc, so over the speeds it reaches the three
trade off against each other, and their 95% intervals are wide. A run that
slides faster (a larger amplitude or frequency) separates them. `v_s` has no
effect within that speed range and is held, as the table says.
"""
    text += "\n" + plant_section(figures)
    (DOCS / "replay.md").write_text(text)
    print(f"wrote {DOCS / 'replay.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
