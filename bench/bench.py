"""`make bench`: wall times and speed ratios, measured in one run on this machine.

Not a test: it prints numbers with the targets beside them and asserts nothing.
Everything runs fig14 (C2, 10 s at 1 kHz, 10 RK4 substeps, Karnopp friction,
sensor noise, the Kalman estimator on), with overrides:

(a) one case, every signal recorded and stored, after a first run that compiles;
(b) a 1000-case Monte Carlo sweep over plant.a, plant.c_neg and controller.K3,
    metrics only, batched, on 2 local processes;
(c) single-case runs of 20 of those cases, extrapolated to 1000; the ratio (c)/(b);
(d) a 100-case grid as one batch against the same 100 cases one case a batch;
(e) the estimator's cost: 1000 cases of 2 s with it on against off;
(f) peak memory (max RSS of a fresh process) of 1,000- and 10,000-case
    metrics-only sweeps (2 s each, to keep the run short).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ehcli.config import load_experiment
from ehcli.run.runner import run_experiment

REPO = Path(__file__).resolve().parents[1]
FIG14 = REPO / "experiments/paper/fig14-c2.toml"
MONTE_CARLO = (
    "sweep.random={n = %d, seed = 3, "
    '"plant.a" = {dist = "normal", mean = 1.513e10, relative = 0.05}, '
    '"plant.c_neg" = {dist = "uniform", mean = 7.0e9, relative = 0.1}, '
    '"controller.K3" = {dist = "lognormal", mean = 2.0e-11, relative = 0.1}}'
)
METRICS_ONLY = "output.timeseries=none"


def timed_run(overrides, out, **kwargs):
    experiment = load_experiment(FIG14, overrides)
    t0 = time.perf_counter()
    run_experiment(experiment, out, **kwargs)
    return time.perf_counter() - t0, experiment


def peak_memory(cases: int, out: Path) -> float:
    """Max RSS [MB] of a fresh process running a metrics-only sweep of ``cases``."""
    code = f"""
import resource, sys
from pathlib import Path
from ehcli.config import load_experiment
from ehcli.run.runner import run_experiment
e = load_experiment({str(FIG14)!r}, [{MONTE_CARLO % cases!r}, {METRICS_ONLY!r},
                    "experiment.duration=2.0", "metrics.start=1.0"])
run_experiment(e, Path({str(out)!r}))
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024)
"""
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    return float(result.stdout.strip().splitlines()[-1])


def timed_tuning(tmp: Path) -> tuple[float, float]:
    """Wall time of a 40-generation tuning of fig14 (population 10, 4 replicates), 2 jobs."""

    tune_file = REPO / "experiments" / "paper" / "tune" / "fig14-c2.toml"
    t0 = time.perf_counter()
    subprocess.run(
        [
            sys.executable,
            "-m",
            "ehcli",
            "tune",
            str(tune_file),
            "--jobs",
            "2",
            "--out",
            str(tmp / "tune"),
            "--set",
            "tune.budget=400",
            "--set",
            "tune.population=10",
            "--set",
            "tune.replicates=4",
        ],
        check=True,
        capture_output=True,
    )
    wall = time.perf_counter() - t0
    return wall, wall / 40


def busy_ratio(tmp: Path, policy: str | None) -> tuple[float, float]:
    """Idle and loaded wall time of 40 fig14 cases (2 s) in 2 threaded batches of 20.

    Loaded: one CPU-bound process per core beside it. ``policy``: OMP_WAIT_POLICY
    for the run ("" is libgomp's own spin-then-wait; None leaves ehcli's default,
    PASSIVE).
    """
    command = [
        sys.executable, "-m", "ehcli", "run", str(REPO / "experiments/paper/fig14-c2.toml"),
        "--set", "sweep.repeat=40", "--set", "experiment.duration=2.0",
        "--set", "metrics.start=1.0", "--set", "sweep.batch_size=20",
        "--set", 'output.timeseries="none"', "--out", str(tmp / "busy"),
    ]  # fmt: skip
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if policy is not None:
        env["OMP_WAIT_POLICY"] = policy

    def wall() -> float:
        t0 = time.perf_counter()
        subprocess.run(command, env=env, capture_output=True, check=True)
        return time.perf_counter() - t0

    wall()  # caches warm
    idle = min(wall(), wall())
    spinners = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"])
        for _ in range(os.cpu_count() or 1)
    ]
    try:
        loaded = wall()
    finally:
        for spinner in spinners:
            spinner.kill()
    return idle, loaded


def main():
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        first, experiment = timed_run([], tmp / "first")
        one, _ = timed_run([], tmp / "one")
        duration = experiment.config.experiment.duration
        rate = experiment.config.experiment.sample_rate
        substeps = experiment.config.experiment.substeps
        print(
            f"(a) fig14, one case, everything on and stored (first run, compiling or loading "
            f"the cache: {first:.2f} s)"
        )
        print(f"    wall {one:.3f} s   real-time factor {duration / one:.1f}x   (target >= 20x)")

        mc = [MONTE_CARLO % 1000, METRICS_ONLY]
        batched, experiment = timed_run(mc, tmp / "mc", jobs=2)
        n = len(experiment.cases)
        steps = n * duration * rate
        print(f"(b) {n}-case Monte Carlo, metrics only, estimator on, jobs = 2")
        print(
            f"    wall {batched:.2f} s   (target < 8 s)   "
            f"{batched / steps * 1e9:.0f} ns per case-sample, "
            f"{batched / (steps * substeps) * 1e9:.1f} ns per case-substep"
        )
        sample = 20
        singles, _ = timed_run([*mc, f"sweep.random.n={sample}"], tmp / "singles", batch_size=1)
        extrapolated = singles / sample * n
        print(
            f"(c) {sample} single-case runs {singles:.2f} s, extrapolated to {n}: "
            f"{extrapolated:.0f} s   ratio (c)/(b) {extrapolated / batched:.0f}x   "
            "(target >= 50x)"
        )

        k3 = [1.0e-11 + i * 1.0e-12 for i in range(10)]
        c_neg = [6.0e9 + i * 2.0e8 for i in range(10)]
        grid = [f'sweep.grid={{"controller.K3" = {k3}, "plant.c_neg" = {c_neg}}}', METRICS_ONLY]
        batch100, _ = timed_run(grid, tmp / "batch", batch_size=100)
        singles100, _ = timed_run(grid, tmp / "singles100", batch_size=1)
        print(
            f"(d) 100-case grid: one batch {batch100:.2f} s, 100 single runs "
            f"{singles100:.2f} s   ratio {singles100 / batch100:.1f}x   (target >= 30x)"
        )

        # the velocity from the Butterworth filter in both, so that the estimator can be off
        many = [
            MONTE_CARLO % 1000,
            METRICS_ONLY,
            "experiment.duration=2.0",
            "metrics.start=1.0",
            'controller.velocity="butterworth"',
        ]
        off, _ = timed_run([*many, "estimator.model=none"], tmp / "est-off")
        on, _ = timed_run(many, tmp / "est-on")
        print(
            f"(e) 1000 cases x 2 s, metrics only: estimator off {off:.2f} s, on {on:.2f} s   "
            f"ratio {on / off:.2f}x   (target <= 2x)"
        )

        small = peak_memory(1000, tmp / "mem1k")
        large = peak_memory(10000, tmp / "mem10k")
        print(
            f"(f) peak memory, metrics-only sweeps of 2 s: 1,000 cases {small:.0f} MB, "
            f"10,000 cases {large:.0f} MB   ratio {large / small:.2f}x   (target <= 1.5x)"
        )
        tune_s, tune_gen = timed_tuning(tmp)
        print(
            f"(g) ehcli tune fig14-c2: 40 generations x 10 candidates x 4 replicates "
            f"(1,600 cases of 10 s), jobs = 2: wall {tune_s:.1f} s, {tune_gen:.2f} s a "
            f"generation, {1600 * 10 / tune_s:.0f} simulated case-seconds per second"
        )
        spin_idle, spin_loaded = busy_ratio(tmp, "")
        passive_idle, passive_loaded = busy_ratio(tmp, None)
        print(
            "(h) 40 cases in 2 threaded batches, idle and with one busy process per core: "
            f"threads spinning (libgomp's default) {spin_idle:.1f} s / {spin_loaded:.1f} s = "
            f"{spin_loaded / spin_idle:.1f}x; waiting passively (ehcli's default) "
            f"{passive_idle:.1f} s / {passive_loaded:.1f} s = "
            f"{passive_loaded / passive_idle:.1f}x   (target <= 2.5x)"
        )
        print(
            json.dumps(
                {
                    "busy_spin_ratio": spin_loaded / spin_idle,
                    "busy_passive_ratio": passive_loaded / passive_idle,
                    "tune40_jobs2_s": tune_s,
                    "one_case_s": one,
                    "mc1000_jobs2_s": batched,
                    "singles_extrapolated_s": extrapolated,
                    "grid100_batch_s": batch100,
                    "grid100_singles_s": singles100,
                    "estimator_off_s": off,
                    "estimator_on_s": on,
                    "peak_mb_1k": small,
                    "peak_mb_10k": large,
                }
            )
        )


if __name__ == "__main__":
    main()
