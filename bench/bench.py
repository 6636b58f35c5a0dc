"""`make bench`: wall time and speed ratios, measured in one run on this machine.

Not a test: it prints numbers and the targets beside them, and asserts nothing.

1. fig14 (C2, 10 s at 1 kHz, 10 RK4 substeps, friction, sensor noise, every
   signal recorded and stored), one case, after a first run that compiles.
2. A 100-case grid over controller.K3 and plant.c_neg, run as one batch,
   against the same 100 cases run one case a batch (batch_size = 1).
3. The Kalman force estimator's cost: 1000 cases (2 s each, metrics only) with
   [estimator] model = "constant-acceleration" against "none".
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from ehcli.config import load_experiment
from ehcli.runner import run_experiment

REPO = Path(__file__).resolve().parents[1]
FIG14 = REPO / "experiments/paper/fig14-c2.toml"


def timed_run(overrides, out, batch_size=None):
    experiment = load_experiment(FIG14, overrides)
    t0 = time.perf_counter()
    run_experiment(experiment, out, batch_size=batch_size)
    return time.perf_counter() - t0, experiment


def main():
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        first, experiment = timed_run([], tmp / "first")
        one, _ = timed_run([], tmp / "one")
        duration = experiment.config.experiment.duration
        print(f"fig14, one case, everything on (first run, compiling or loading the cache: "
              f"{first:.2f} s)")
        print(f"  wall {one:.3f} s   real-time factor {duration / one:.1f}x   (target >= 20x)")

        k3 = [1.0e-11 + i * 1.0e-12 for i in range(10)]
        c_neg = [6.0e9 + i * 2.0e8 for i in range(10)]
        grid = [f"sweep.grid={{\"controller.K3\" = {k3}, \"plant.c_neg\" = {c_neg}}}",
                "output.timeseries=none"]
        batched, experiment = timed_run(grid, tmp / "batch")
        n = len(experiment.cases)
        singles, _ = timed_run(grid, tmp / "singles", batch_size=1)
        steps = n * duration * experiment.config.experiment.sample_rate
        substeps = experiment.config.experiment.substeps
        print(f"{n}-case grid (metrics only)")
        print(f"  one batch       {batched:7.2f} s   {batched / steps * 1e9:8.0f} ns per "
              f"case-sample ({batched / (steps * substeps) * 1e9:.0f} ns per case-substep)")
        print(f"  {n} single runs {singles:7.2f} s")
        print(f"  ratio singles / batch {singles / batched:.1f}x   (target >= 30x)")

        many = ["experiment.duration=2.0", "metrics.start=1.0", "output.timeseries=none",
                "sweep.repeat=1000"]
        off, _ = timed_run([*many, "estimator.model=none"], tmp / "est-off")
        on, _ = timed_run(many, tmp / "est-on")
        print("1000 cases x 2 s, metrics only")
        print(f"  estimator off {off:6.2f} s   on (constant-acceleration) {on:6.2f} s   "
              f"ratio {on / off:.2f}x   (target <= 2x)")


if __name__ == "__main__":
    main()
