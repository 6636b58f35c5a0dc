"""``ehcli new``: a commented starter experiment file that validates and runs."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import click

from ehcli.errors import UserError

__all__ = ["new"]


@click.command()
@click.argument("file", type=click.Path(dir_okay=False, path_type=Path))
@click.option(
    "--controller",
    default="alleyne-c2",
    show_default=True,
    help="Controller to run (see `ehcli plugins`); its keys are written with their defaults.",
)
@click.option(
    "--friction",
    default="none",
    show_default=True,
    help="Friction model of the simulated rig (see `ehcli plugins`; the paper's: "
    "karnopp-stribeck).",
)
def new(file, controller, friction):
    """Write FILE: a commented starter experiment that validates and runs.

    Every table a first experiment needs, each key at its default with its
    unit and meaning (the controller's and friction model's from their
    declarations, as `ehcli plugins show` prints them), and a commented
    [sweep] to grow it into a sweep. The experiment's name is FILE's stem.
    Never overwrites a file.

    \b
    Examples:
      ehcli new my-experiment.toml
      ehcli new c1-friction.toml --controller alleyne-c1 --friction karnopp-stribeck
      ehcli new my-experiment.toml && ehcli run my-experiment.toml --plot
    """
    from ehcli.config import load_experiment
    from ehcli.config.starter import experiment_name, starter_experiment

    if file.exists():
        raise UserError(f"{file}: exists; give a new file name (ehcli new never overwrites)")
    starter = starter_experiment(experiment_name(file.stem), controller, friction, str(file))
    folder = file.parent
    if not folder.is_dir():
        raise UserError(f"{file}: no folder {folder} to write it in; make it first")
    # created exclusively, under an unpredictable name: no planted link is written through
    try:
        handle, name = tempfile.mkstemp(prefix=f".{file.name}.", suffix=".new", dir=folder)
    except OSError as exc:
        raise UserError(f"{file}: cannot write it: {exc.strerror or exc}") from None
    temporary = Path(name)
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            stream.write(starter.text)
        os.chmod(temporary, 0o644 & ~_umask())
        if not starter.missing:
            load_experiment(temporary)  # what it promises: it validates as written
        os.replace(temporary, file)
    except OSError as exc:
        raise UserError(f"{file}: cannot write it: {exc.strerror or exc}") from None
    finally:
        temporary.unlink(missing_ok=True)
    click.echo(
        f"wrote {file}: controller {controller}, friction {friction}, every key at its default"
    )
    if starter.missing:
        click.echo(f"fill in (no default): {', '.join(starter.missing)}; then:")
    click.echo(f"next: ehcli validate {file}  then  ehcli run {file} --plot")


def _umask() -> int:
    """This process's umask (read by setting it, then put back)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask
