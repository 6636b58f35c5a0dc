"""`make bench`: wall times and speed ratios, measured in one run on this machine.

Not a test: it prints numbers with the targets beside them and asserts nothing.
Everything runs fig14 (C2, 10 s at 1 kHz, 10 RK4 substeps, Karnopp friction,
sensor noise, the Kalman estimator on), with overrides:

(a) one case, every signal recorded and stored, through the CLI: the real-time
    factor from run.json's compute seconds (numba's start-up apart);
(a2) the full backstepping controller's paper files (fig08, fig09, fig10), one case each,
    through the CLI: the real-time factor, and fig10 on the numpy loop (the same
    kernel called from Python each sample) in the same run, as the baseline;
(b) a 1000-case Monte Carlo sweep over plant.a, plant.c_neg and controller.K3,
    metrics only, on 2 local processes, against the compiled plant alone on
    the same 1000 cases (held at their equilibrium command, on 2 threads);
(c) single-case runs of 20 of those cases, extrapolated to 1000; the ratio (c)/(b);
(d) a 100-case grid as one batch against the same 100 cases one case a batch;
(e) the estimator's cost: 1000 cases of 2 s with it on against off;
(f) peak memory (max RSS of a fresh process) of 1,000- and 10,000-case
    metrics-only sweeps (2 s each, to keep the run short);
(g) a 40-generation single-scenario tuning of fig14 on 2 processes (bench/single-fig14.toml);
(h) idle against loaded (one CPU-bound process per core beside it): one run
    of 2 threaded batches, and one of many small batches on 2 processes;
(i) start-up: `ehcli validate` of fig14 against `python -c "import pydantic, numpy"`,
    and the floor any CLI on pydantic, entry points and click starts from;
(j) a 2-batch sweep on `--jobs 2` against `--jobs 1`;
(k) a robust tuning of fig14 over 24 scenarios x 4 replicates (bench/robust-fig14.toml,
    96 cases a candidate) on 2 processes, to convergence: its generations against the
    budget's, and the wall time a generation idle and with one busy process per core.
(l) `ehcli identify plant`: a 5-parameter fit (c+, c-, a, tau, lam) on one 10 s
    recording at 1 kHz with the paper's noise, made by ehcli with hidden values: wall
    time idle and with one busy process per core, simulated seconds per second, the
    largest error against the hidden values (identify_bench, printed after the rest).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

from ehcli.config import load_experiment
from ehcli.run.options import RunOptions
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


def timed_run(overrides, out, **options):
    """Seconds to run fig14 with ``overrides`` into ``out``; ``options``: RunOptions' fields."""
    experiment = load_experiment(FIG14, overrides)
    t0 = time.perf_counter()
    run_experiment(experiment, out, RunOptions(FIG14, out, overrides, **options))
    return time.perf_counter() - t0, experiment


def peak_memory(cases: int, out: Path) -> float:
    """Max RSS [MB] of a fresh process running a metrics-only sweep of ``cases``."""
    code = f"""
import resource, sys
from pathlib import Path
import pandas as pd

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
    """Wall time of a 40-generation single-scenario tuning of fig14 (population 10,
    4 replicates; bench/single-fig14.toml), 2 jobs."""

    tune_file = REPO / "bench" / "single-fig14.toml"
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
            "--set",
            "tune.tolerance=0.0",  # all 40 generations, converged or not
        ],
        check=True,
        capture_output=True,
    )
    wall = time.perf_counter() - t0
    return wall, wall / 40


ROBUST = REPO / "bench" / "robust-fig14.toml"


def _tuning_info(arguments: list[str], loaded: bool = False) -> dict:
    """tune.json of ``ehcli tune ARGUMENTS`` run in a fresh process (beside one CPU-bound
    process per core when ``loaded``)."""
    spinners = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"])
        for _ in range((os.cpu_count() or 1) if loaded else 0)
    ]
    try:
        cli_wall(["tune", *arguments])
    finally:
        for spinner in spinners:
            spinner.kill()
    out = Path(arguments[arguments.index("--out") + 1])
    return json.loads((out / "tune.json").read_text())


def robust_tuning(tmp: Path) -> dict:
    """(k): the robust tuning to convergence, then 4 generations of it loaded.

    A generation's time is the median of its generations after the first (which
    also starts the processes and loads numba's cache).
    """
    import statistics

    whole = _tuning_info([str(ROBUST), "--jobs", "2", "--out", str(tmp / "robust")])
    short = [str(ROBUST), "--jobs", "2", "--set", "tune.budget=40"]
    idle = _tuning_info([*short, "--out", str(tmp / "robust-idle")])
    busy = _tuning_info([*short, "--out", str(tmp / "robust-busy")], loaded=True)
    return {
        "generations": whole["generations"],
        "budget_generations": whole["tune"]["budget"] // whole["population"],
        "stop": whole["stop"],
        "evaluations": whole["evaluations"],
        "wall_s": whole["timings"]["wall_seconds"],
        "idle_s": statistics.median(idle["timings"]["generation_seconds"][1:]),
        "busy_s": statistics.median(busy["timings"]["generation_seconds"][1:]),
        "cases_per_generation": 96 * whole["population"],
    }


BUSY_SWEEP = [
    "--set", "sweep.repeat=40", "--set", "experiment.duration=2.0",
    "--set", "metrics.start=1.0", "--set", 'output.timeseries="none"',
]  # fmt: skip


def cli_wall(arguments: list[str], env: dict[str, str] | None = None) -> float:
    """Wall time [s] of ``ehcli ARGUMENTS`` in a fresh process."""
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "ehcli", *arguments], env=env, capture_output=True, check=True
    )
    return time.perf_counter() - t0


def busy_ratio(arguments: list[str], policy: str | None = None) -> tuple[float, float]:
    """Idle and loaded wall time [s] of ``ehcli ARGUMENTS``.

    Loaded: one CPU-bound process per core beside it. ``policy``: OMP_WAIT_POLICY
    for the run ("" is libgomp's own spin-then-wait; None leaves ehcli's default,
    PASSIVE).
    """
    env = {k: v for k, v in os.environ.items() if k != "OMP_WAIT_POLICY"}
    if policy is not None:
        env["OMP_WAIT_POLICY"] = policy
    cli_wall(arguments, env)  # caches warm
    idle = min(cli_wall(arguments, env), cli_wall(arguments, env))
    spinners = [
        subprocess.Popen([sys.executable, "-c", "while True: pass"])
        for _ in range(os.cpu_count() or 1)
    ]
    try:
        loaded = cli_wall(arguments, env)
    finally:
        for spinner in spinners:
            spinner.kill()
    return idle, loaded


def run_json_timings(arguments: list[str], out: Path) -> dict:
    """run.json's timings of ``ehcli run ARGUMENTS --out OUT`` in a fresh process."""
    cli_wall(["run", *arguments, "--out", str(out)])
    return json.loads((out / "run.json").read_text())["timings"]


def startup_ratio() -> tuple[float, float]:
    """Best of 5: ``ehcli validate`` of fig14, and python importing pydantic and numpy [s].

    With Python's bytecode cache, as an installed package has it (pip compiles
    at install; an editable install writes it at first import): one validate
    first writes it, where ``PYTHONDONTWRITEBYTECODE`` (set on some CI machines)
    would leave ehcli's own modules, the only ones not compiled at install,
    to be compiled at every start.
    """
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    cli_wall(["validate", str(FIG14)], env)  # writes the cache
    validate = min(cli_wall(["validate", str(FIG14)], env) for _ in range(5))
    baseline = []
    for _ in range(5):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import pydantic, numpy"], check=True, env=env)
        baseline.append(time.perf_counter() - t0)
    return validate, min(baseline)


#: What any pydantic-validated, plugin-discovering click CLI loads before its own
#: code: numpy, one pydantic model with a constrained field (pydantic loads its
#: validators and schema machinery on the first model), the entry points, click.
FLOOR = (
    "import numpy, click\n"
    "from importlib.metadata import entry_points\n"
    "from pydantic import BaseModel, Field\n"
    "class M(BaseModel):\n"
    "    x: float = Field(0.0, ge=0.0)\n"
    "entry_points()\n"
)


def startup_floor() -> float:
    """Best of 5 [s]: python running :data:`FLOOR` (bytecode cached)."""
    env = dict(os.environ)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    best = []
    for _ in range(5):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", FLOOR], check=True, env=env)
        best.append(time.perf_counter() - t0)
    return min(best)


def plant_alone(experiment) -> float:
    """Wall time [s] of the compiled plant alone over ``experiment``'s cases and duration.

    Each case held at its equilibrium valve command, every period one call of
    the threaded plant (numba's threads, as many as cores): what no controller,
    sensor or estimator adds to.
    """
    import numpy as np

    from ehcli.config import resolved_plant
    from ehcli.engine.loop import SimulatedSource
    from ehcli.plugin.plant_params import PlantParams

    cases = experiment.cases
    config = experiment.config.experiment
    plant = PlantParams.from_cases([resolved_plant(c.config.plant) for c in cases])
    dt = 1.0 / config.sample_rate
    samples = int(round(config.duration * config.sample_rate))
    source = SimulatedSource(cases, plant, dt, 1, np.full(len(cases), 1000.0), False)
    u = np.ascontiguousarray(source.state[:, 3] / plant.K)  # x4 = K u at rest
    source.apply(0, u, 0.0)  # compiled before the clock starts
    t0 = time.perf_counter()
    for k in range(samples):
        source.apply(k, u, k * dt)
    return time.perf_counter() - t0


def full_controller(tmp: Path) -> None:
    """(a2): fig08-10 compiled through the CLI, and fig10 on the numpy loop."""
    from ehcli.engine.loop import loop_of, simulate_batch

    print("(a2) the full controller, one case, `ehcli run` (run.json's compute seconds)")
    factors = []
    for name in ("fig08-full-10hz", "fig09-full-square", "fig10-full"):
        path = REPO / "experiments/paper" / f"{name}.toml"
        timings = run_json_timings([str(path)], tmp / name)
        experiment = load_experiment(path)
        duration = experiment.config.experiment.duration
        factor = duration / timings["compute_seconds"]
        factors.append(factor)
        loop = "/".join(x for x in loop_of(experiment.cases) if x)
        print(f"    {name}: {loop} loop, real-time factor {factor:.0f}x (target >= 200x)")
    experiment = load_experiment(REPO / "experiments/paper/fig10-full.toml")
    t0 = time.perf_counter()
    simulate_batch(experiment.cases, None, True, compiled=False)
    numpy_factor = experiment.config.experiment.duration / (time.perf_counter() - t0)
    print(
        f"    fig10 on the numpy loop: {numpy_factor:.0f}x real time; "
        f"compiled/numpy {factors[-1] / numpy_factor:.1f}x"
    )


def main():
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        run_json_timings([str(FIG14)], tmp / "first")  # compiles, or loads numba's cache
        one = run_json_timings([str(FIG14)], tmp / "one")
        experiment = load_experiment(FIG14)
        duration = experiment.config.experiment.duration
        rate = experiment.config.experiment.sample_rate
        substeps = experiment.config.experiment.substeps
        print("(a) fig14, one case, everything on and stored, `ehcli run` (run.json's timings)")
        print(
            f"    compute {one['compute_seconds']:.3f} s   real-time factor "
            f"{duration / one['compute_seconds']:.0f}x   (target >= 100x)   "
            f"numba's start-up {one['startup_seconds']:.2f} s, wall {one['wall_seconds']:.2f} s"
        )

        full_controller(tmp)

        mc = [MONTE_CARLO % 1000, METRICS_ONLY]
        batched, experiment = timed_run(mc, tmp / "mc", jobs=2)
        plant = plant_alone(experiment)
        n = len(experiment.cases)
        steps = n * duration * rate
        print(f"(b) {n}-case Monte Carlo, metrics only, estimator on, jobs = 2")
        print(
            f"    wall {batched:.2f} s   (target <= 6 s)   the compiled plant alone "
            f"{plant:.2f} s, ratio {batched / plant:.2f}x (target <= 2x)   "
            f"{batched / steps * 1e9:.0f} ns per case-sample, "
            f"{batched / (steps * substeps) * 1e9:.1f} ns per case-substep"
        )
        sample = 20
        singles, _ = timed_run([*mc, f"sweep.random.n={sample}"], tmp / "singles", batch_size=1)
        extrapolated = singles / sample * n
        print(
            f"(c) {sample} single-case runs {singles:.2f} s, extrapolated to {n}: "
            f"{extrapolated:.0f} s   ratio (c)/(b) {extrapolated / batched:.1f}x   "
            "(was >= 50x when one case ran its controller from Python)"
        )

        k3 = [1.0e-11 + i * 1.0e-12 for i in range(10)]
        c_neg = [6.0e9 + i * 2.0e8 for i in range(10)]
        grid = [f'sweep.grid={{"controller.K3" = {k3}, "plant.c_neg" = {c_neg}}}', METRICS_ONLY]
        batch100, _ = timed_run(grid, tmp / "batch", batch_size=100)
        singles100, _ = timed_run(grid, tmp / "singles100", batch_size=1)
        print(
            f"(d) 100-case grid: one batch {batch100:.2f} s, 100 single runs "
            f"{singles100:.2f} s   ratio {singles100 / batch100:.1f}x   "
            "(was >= 30x with a Python controller)"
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
            f"(g) ehcli tune fig14-c2 at its point alone: 40 generations x 10 candidates "
            f"x 4 replicates (1,600 cases of 10 s), jobs = 2: wall {tune_s:.1f} s, "
            f"{tune_gen:.2f} s a generation, {1600 * 10 / tune_s:.0f} simulated case-seconds "
            "per second"
        )
        threaded = ["run", str(FIG14), *BUSY_SWEEP, "--set", "sweep.batch_size=20"]
        threaded += ["--out", str(tmp / "busy-threads")]
        processes = ["run", str(FIG14), *BUSY_SWEEP, "--set", "sweep.batch_size=2"]
        processes += ["--jobs", "2", "--out", str(tmp / "busy-processes")]
        spin_idle, spin_loaded = busy_ratio(threaded, "")
        big_idle, big_loaded = busy_ratio(threaded)
        small_idle, small_loaded = busy_ratio(processes)
        print(
            "(h) 40 cases of 2 s, idle and with one busy process per core (target <= 2.5x):\n"
            f"    2 threaded batches of 20: {big_idle:.2f} s / {big_loaded:.2f} s = "
            f"{big_loaded / big_idle:.1f}x   (threads spinning, libgomp's default: "
            f"{spin_idle:.2f} s / {spin_loaded:.2f} s = {spin_loaded / spin_idle:.1f}x)\n"
            f"    20 batches of 2 on 2 processes: {small_idle:.2f} s / {small_loaded:.2f} s = "
            f"{small_loaded / small_idle:.1f}x"
        )
        validate, baseline = startup_ratio()
        print(
            f"(i) `ehcli validate` fig14 {validate:.2f} s, `python -c 'import pydantic, numpy'` "
            f"{baseline:.2f} s   ratio {validate / baseline:.2f}x   (target <= 2x)"
        )
        floor = startup_floor()
        print(
            f"    the floor of a pydantic + entry points + click CLI (numpy, one pydantic "
            f"model, entry_points(), click): {floor:.2f} s = {floor / baseline:.2f}x"
        )
        two = ["run", str(FIG14), "--set", "sweep.repeat=128", "--set", "sweep.batch_size=64"]
        two += ["--set", 'output.timeseries="none"']
        cli_wall([*two, "--out", str(tmp / "two-warm")])
        jobs1 = cli_wall([*two, "--jobs", "1", "--out", str(tmp / "two-1")])
        jobs2 = cli_wall([*two, "--jobs", "2", "--out", str(tmp / "two-2")])
        print(
            f"(j) 128 cases of 10 s in 2 batches: --jobs 1 {jobs1:.2f} s (threads), --jobs 2 "
            f"{jobs2:.2f} s (processes)   ratio jobs1/jobs2 {jobs1 / jobs2:.2f}x"
        )
        robust = robust_tuning(tmp)
        print(
            f"(k) robust tuning of fig14, 24 scenarios x 4 replicates "
            f"({robust['cases_per_generation']} cases of 10 s a generation), jobs = 2:\n"
            f"    {robust['generations']} generations of at most "
            f"{robust['budget_generations']} ({robust['evaluations']} evaluations, "
            f"{robust['wall_s']:.0f} s), stopped: {robust['stop']}\n"
            f"    a generation idle {robust['idle_s']:.2f} s, with one busy process per core "
            f"{robust['busy_s']:.2f} s   ratio {robust['busy_s'] / robust['idle_s']:.2f}x   "
            "(target <= 2.5x)"
        )
        print(
            json.dumps(
                {
                    "one_case_compute_s": one["compute_seconds"],
                    "one_case_realtime_factor": duration / one["compute_seconds"],
                    "mc1000_jobs2_s": batched,
                    "mc1000_plant_alone_s": plant,
                    "singles_extrapolated_s": extrapolated,
                    "grid100_batch_s": batch100,
                    "grid100_singles_s": singles100,
                    "estimator_off_s": off,
                    "estimator_on_s": on,
                    "peak_mb_1k": small,
                    "peak_mb_10k": large,
                    "tune40_jobs2_s": tune_s,
                    "busy_threads_ratio": big_loaded / big_idle,
                    "busy_threads_spin_ratio": spin_loaded / spin_idle,
                    "busy_processes_ratio": small_loaded / small_idle,
                    "validate_s": validate,
                    "startup_floor_s": floor,
                    "import_pydantic_numpy_s": baseline,
                    "jobs1_s": jobs1,
                    "jobs2_s": jobs2,
                    "robust_tune_generations": robust["generations"],
                    "robust_tune_budget_generations": robust["budget_generations"],
                    "robust_tune_generation_idle_s": robust["idle_s"],
                    "robust_tune_generation_busy_s": robust["busy_s"],
                }
            )
        )


def identify_bench() -> None:
    """(l): a 5-parameter `ehcli identify plant` on one 10 s recording, idle and loaded."""
    import tomli_w

    from ehcli.testing.plant_rig import (
        FIT_BOUNDS,
        HIDDEN_PLANT,
        PAPER_NOISE,
        fit_document,
        record_rig,
    )

    hidden = {**HIDDEN_PLANT, "plant.lam": 1.6}
    keys = {**FIT_BOUNDS, "plant.lam": {"low": 0.1, "high": 10.0, "scale": "log"}}
    with tempfile.TemporaryDirectory() as work:
        tmp = Path(work)
        recording = record_rig(tmp / "rig.parquet", hidden, 10.0, 1, PAPER_NOISE)
        fit = tmp / "fit.toml"
        fit.write_text(tomli_w.dumps(fit_document(recording, keys)))
        out = tmp / "fitted"
        arguments = ["identify", "plant", str(fit), "--out", str(out)]
        cli_wall(arguments)  # numba's cache warm
        idle = cli_wall(arguments)
        timings = json.loads((out / "identify.json").read_text())["timings"]
        spinners = [
            subprocess.Popen([sys.executable, "-c", "while True: pass"])
            for _ in range(os.cpu_count() or 1)
        ]
        try:
            loaded = cli_wall(arguments)
        finally:
            for spinner in spinners:
                spinner.kill()
        busy = json.loads((out / "identify.json").read_text())["timings"]
        values = pd.read_parquet(out / "parameters.parquet").set_index("key")["value"]
    error = max(abs(values[k] / hidden[k] - 1.0) for k in keys)
    rate = timings["simulated_seconds"] / timings["executor_seconds"]
    busy_rate = busy["simulated_seconds"] / busy["executor_seconds"]
    print(
        "(l) ehcli identify plant, 5 keys (c+, c-, a, tau, lam) on one 10 s recording at 1 kHz "
        "(x and p_load, the paper's noise):\n"
        f"    wall idle {idle:.1f} s, with one busy process per core {loaded:.1f} s   ratio "
        f"{loaded / idle:.2f}x\n"
        f"    {timings['simulations']} simulations, {timings['simulated_seconds']:.0f} simulated "
        f"s: {rate:.0f} simulated s per s idle, {busy_rate:.0f} loaded; largest error against "
        f"the hidden values {100 * error:.4f} %"
    )
    print(
        json.dumps(
            {
                "identify_idle_s": idle,
                "identify_busy_s": loaded,
                "identify_simulations": timings["simulations"],
                "identify_simulated_s_per_s": rate,
                "identify_simulated_s_per_s_busy": busy_rate,
                "identify_largest_error": error,
            }
        )
    )


if __name__ == "__main__":
    main()
    identify_bench()
