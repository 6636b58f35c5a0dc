"""``ehcli identify``: the plant fitted to a rig's recordings, friction from a run."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import click

from ehcli.cli.running import executor_options
from ehcli.errors import UserError

if TYPE_CHECKING:  # the CLI imports numpy only when a command runs
    import numpy as np

    from ehcli.config import ExperimentFile
    from ehcli.store import RunFolder

__all__ = ["identify"]


@click.group()
def identify():
    """Identify model parameters from a run, an experiment or a rig's recordings.

    \b
    Examples:
      ehcli identify plant experiments/identify/rig-plant.toml --write-toml plant.toml
      ehcli identify friction results/fig14-c2
      ehcli identify friction experiments/replay/vtnsi-act5.toml --write-toml fit.toml
    """


def _listed(text: str | None) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()] if text else []


@identify.command(
    "plant", short_help="Fit the plant (and friction) to a rig's recordings, with intervals."
)
@click.argument("file", type=click.Path(path_type=Path))
@click.option(
    "--out",
    type=click.Path(file_okay=False, path_type=Path),
    help="Folder to write (default: results/<[identify] name, else the experiment's>).",
)
@click.option(
    "--set",
    "overrides",
    multiple=True,
    metavar="KEY=VALUE",
    help="Override a key, e.g. --set identify.bootstrap=50 (repeatable).",
)
@click.option(
    "--fit",
    "keys",
    metavar="KEYS",
    help="Comma-separated keys to fit, e.g. plant.c_pos,plant.a (bounds from "
    "[identify.keys], else a decade either side of the file's value, log scale).",
)
@click.option(
    "--channels", metavar="CHANNELS", help="Comma-separated channels: x, p_load, p1, p2, x_spool."
)
@click.option(
    "--bootstrap",
    type=click.IntRange(min=0),
    help="Also refit this many resamples of recording segments (intervals by percentile).",
)
@executor_options(
    "Run each set of candidates on this many local processes (or Dask workers); 1 "
    "runs them in this process on every core, numba's threads (the fastest on one machine).",
    "the candidates",
)
@click.option(
    "--write-toml",
    type=click.Path(dir_okay=False, path_type=Path),
    metavar="FILE",
    help="Write the fitted [plant] (and [friction]) tables to FILE, for ehcli run and tune.",
)
@click.option(
    "--tune",
    "template",
    type=click.Path(dir_okay=False, path_type=Path),
    metavar="TEMPLATE",
    help="With --write-tune: the experiment (with its [tune] table) whose gains to tune.",
)
@click.option(
    "--write-tune",
    type=click.Path(dir_okay=False, path_type=Path),
    metavar="FILE",
    help="Write TEMPLATE with the fitted plant and the intervals as its [tune.conditions] "
    "box, with a [tune.validation] of its own: a robust tuning (ehcli tune FILE).",
)
@click.option(
    "--box",
    type=click.Choice(["random", "grid"]),
    default="random",
    show_default=True,
    help="The box's scenarios: random points inside it, or every corner.",
)
@click.option(
    "--box-points",
    type=click.IntRange(min=1, max=10_000),
    default=16,
    show_default=True,
    help="Random points of the box (and of its validation sample).",
)
@click.option(
    "--box-widen",
    type=click.FloatRange(min=1.0, max=1e6),
    default=1.0,
    show_default=True,
    help="Widen the box: each end this many times as far from the value as the interval's "
    "(a rig drifts between days more than one recording's noise allows).",
)
def identify_plant(**given):
    """Fit the plant that reproduces a rig's recordings, with its uncertainty.

    FILE is an experiment file with a [replay] mapping of the recording (the
    valve command u, the position and the pressures) and an [identify] table
    (the keys to fit with their bounds, the channels, more recordings, the
    search); source = "driven" (or "replay"). Every candidate plant is driven
    by the recorded command; its simulated position and pressures are
    compared with the recorded ones, each channel weighted by its noise.
    CMA-ES generations and the least-squares Jacobians run as batches.

    Prints every key's value, standard error and interval (keys the data do
    not see are held, and said so), the correlations, and each channel's
    fit; stores the run (one case per recording) with parameters.parquet,
    plant.toml, fit.png and identify.json. Exit 0, 1 when the fit did not
    converge (its last figures printed, no table written), 2 on bad input.

    \b
    Examples:
      ehcli identify plant experiments/identify/rig-plant.toml --write-toml plant.toml
      ehcli identify plant experiments/identify/rig-plant.toml --bootstrap 20 --out results/rig-boot
      ehcli identify plant experiments/identify/rig-plant.toml \\
          --tune experiments/identify/c2-rig.toml --write-tune c2-robust.toml
    """
    from ehcli.identify.cli import IdentifyOptions, run_identification
    from ehcli.store import StoreError

    if given["scheduler"] and given["executor"] != "dask":
        raise UserError("--scheduler goes with --executor dask")
    if (given["template"] is None) != (given["write_tune"] is None):
        raise UserError("--tune TEMPLATE and --write-tune FILE go together")
    given["overrides"] = list(given["overrides"])
    given["keys"], given["channels"] = _listed(given["keys"]), _listed(given["channels"])
    options = IdentifyOptions(**given)
    try:
        status = run_identification(options)
    except StoreError as exc:
        click.echo(f"error: --out {given['out'] or 'results'}: {exc}", err=True)
        sys.exit(1)
    sys.exit(status)


@identify.command(
    "friction", short_help="Fit a friction model (eq. 4) to a run or an experiment file."
)
@click.argument("target", metavar="RUN_OR_EXPERIMENT", type=click.Path(path_type=Path))
@click.option(
    "--case", type=int, default=0, show_default=True, help="Case of the run to fit (its number)."
)
@click.option(
    "--min-speed",
    type=float,
    default=2e-3,
    show_default=True,
    help="Fit only samples sliding faster than this [m/s].",
)
@click.option(
    "-o",
    "--output",
    type=click.Path(dir_okay=False, path_type=Path),
    help="Scatter plot (default: friction-identification.png in the run's folder, "
    "results/<name> for an experiment file).",
)
@click.option(
    "--write-toml",
    type=click.Path(dir_okay=False, path_type=Path),
    metavar="FILE",
    help="Write the fit as a [friction] table to FILE (TOML), to paste or include.",
)
@click.option("--model", help="Friction model to fit (default: the run's, else karnopp-stribeck).")
@click.option(
    "--fit",
    "keys",
    help="Comma-separated parameters to fit (default: every number parameter but v_stick).",
)
def identify_friction(target, case, min_speed, output, write_toml, model, keys):
    """Fit a friction model by eq. 4 to a stored run or an experiment file.

    F_f = A p_load - m x'' - k x - b x', the derivatives RTS-smoothed from the
    measured position, fitted through the friction plugin's own estimate(v);
    prints the fit with 95% confidence intervals.

    \b
    Examples:
      ehcli identify friction results/fig14-c2 --write-toml friction.toml
      ehcli identify friction results/compare-models --case 5 --model lugre --fit Fs,Fc,sigma2
    """
    from ehcli.analysis.identify import eq4_friction, fit_friction, scatter_figure
    from ehcli.plugin.registry import load_plugin

    t, x, p, plant, sigma, folder, ran = _measurements(target, case)
    model = model or (ran if ran != "none" else "karnopp-stribeck")
    friction_cls = load_plugin("friction", model, "--model")
    velocity, friction = eq4_friction(t, x, p, plant, sigma)
    chosen = [k.strip() for k in keys.split(",") if k.strip()] if keys else None
    fit = fit_friction(model, friction_cls, velocity, friction, min_speed, chosen)
    click.echo(fit.table())
    path = scatter_figure(
        velocity, friction, fit, output or folder / "friction-identification.png", min_speed
    )
    click.echo(f"plot: {path}")
    if write_toml is not None:
        from ehcli.identify.cli import write_text

        write_text(write_toml, fit.toml(), "--write-toml")
        click.echo(f"friction table: {write_toml}")


def _run_config(folder: RunFolder) -> ExperimentFile:
    """The run's experiment.toml, validated; a DamagedStore naming it and the key when not."""
    from pydantic import ValidationError

    from ehcli.config import ExperimentFile
    from ehcli.config.messages import describe
    from ehcli.store.folder import EXPERIMENT
    from ehcli.store.reading import damaged

    try:
        return ExperimentFile.model_validate(folder.experiment())
    except ValidationError as exc:
        raise damaged(folder.path / EXPERIMENT, describe(exc, ExperimentFile)) from None


def _measurements(
    target: Path, case: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, float], float, Path, str]:
    """t, measured position and pressure, plant, position noise, folder, friction model."""
    from ehcli.config import load_experiment, resolved_plant
    from ehcli.engine.loop import simulate_batch
    from ehcli.store import RunFolder

    if target.is_dir():
        folder = RunFolder(target)
        frame, _ = folder.read_case(case, ["t", "meas.x", "meas.p_load"])
        config = _run_config(folder)
        return (
            frame["t"].to_numpy(),
            frame["meas.x"].to_numpy(),
            frame["meas.p_load"].to_numpy(),
            resolved_plant(config.plant),
            config.sensors.position_noise or 1e-9,
            target,
            config.friction.model,
        )
    experiment = load_experiment(target)
    chosen = [c for c in experiment.cases if c.index == case]
    if not chosen:
        raise UserError(f"{target}: no case {case} (it has {len(experiment.cases)})")
    result = simulate_batch(chosen, experiment.recording)
    config = chosen[0].config
    return (
        result.t,
        result.columns["meas.x"][:, 0],
        result.columns["meas.p_load"][:, 0],
        resolved_plant(config.plant),
        config.sensors.position_noise or 1e-9,
        Path("results") / config.experiment.name,
        config.friction.model,
    )
