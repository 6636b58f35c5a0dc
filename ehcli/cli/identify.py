"""``ehcli identify friction``: friction fitted from a run or an experiment."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import click

from ehcli.errors import UserError

if TYPE_CHECKING:  # the CLI imports numpy only when a command runs
    import numpy as np

__all__ = ["identify"]


@click.group()
def identify():
    """Identify model parameters from a run or an experiment.

    \b
    Examples:
      ehcli identify friction results/fig14-c2
      ehcli identify friction experiments/replay/vtnsi-act5.toml --write-toml fit.toml
    """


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
        _write_text(write_toml, fit.toml())
        click.echo(f"friction table: {write_toml}")


def _write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` whole or not at all (a temporary file, then renamed)."""
    temporary = path.with_name(f".{path.name}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        temporary.write_text(text, encoding="utf-8")
        temporary.replace(path)
    except OSError as exc:
        temporary.unlink(missing_ok=True)
        raise UserError(f"--write-toml {path}: cannot write: {exc.strerror or exc}") from None


def _measurements(
    target: Path, case: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, float], float, Path, str]:
    """t, measured position and pressure, plant, position noise, folder, friction model."""
    from ehcli.config import ExperimentFile, load_experiment, resolved_plant
    from ehcli.engine.loop import simulate_batch
    from ehcli.store import RunFolder

    if target.is_dir():
        folder = RunFolder(target)
        frame, _ = folder.read_case(case, ["t", "meas.x", "meas.p_load"])
        config = ExperimentFile.model_validate(folder.experiment())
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
