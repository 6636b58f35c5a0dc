"""The ``ehcli`` command line.

Exit status: 0 when every case ran, 1 when a case failed (or the filesystem
during a run), 2 on bad input (one line on stderr, no traceback, nothing
written), 130 on Ctrl-C.
"""

from __future__ import annotations

import importlib
import os

import click

from ehcli.errors import UserError

__all__ = ["MAX_ERROR_LINE", "main", "one_line"]


#: Longest error line printed [characters]: a message echoing a long value is cut.
MAX_ERROR_LINE = 400


def one_line(message: str, limit: int = MAX_ERROR_LINE) -> str:
    """``message`` on one line of at most ``limit`` characters (cut in the middle)."""
    text = " ".join(message.split())
    if len(text) <= limit:
        return text
    # keep the start (file, key) and the end (how to fix it)
    head = limit * 2 // 3
    tail = limit - head - 30
    return f"{text[:head]} ... [{len(text) - head - tail} characters cut] ... {text[-tail:]}"


#: Each command: the module that defines it and its function there. A module is
#: imported when its command runs (or help lists it): `ehcli validate` loads no
#: plotting, comparing or identifying code.
COMMANDS = {
    "run": ("running", "run"),
    "tune": ("running", "tune"),
    "validate": ("running", "validate"),
    "new": ("new", "new"),
    "plugins": ("plugins", "plugins"),
    "compare": ("results", "compare"),
    "plot": ("results", "plot"),
    "export": ("results", "export"),
    "runs": ("results", "runs"),
    "report": ("report", "report"),
    "identify": ("identify", "identify"),
    "schema": ("running", "schema"),
}


class _Group(click.Group):
    """Loads its commands when used; turns a UserError anywhere below into one line on
    stderr and exit 2."""

    def list_commands(self, ctx):
        return list(COMMANDS)

    def get_command(self, ctx, cmd_name):
        if cmd_name not in COMMANDS:
            return None
        module, name = COMMANDS[cmd_name]
        return getattr(importlib.import_module(f"ehcli.cli.{module}"), name)

    def main(self, *args, **kwargs):
        # pydantic looks for its own plugins with a second scan of every installed
        # distribution (about 20 ms); ehcli uses none. A user's setting wins.
        os.environ.setdefault("PYDANTIC_DISABLE_PLUGINS", "__all__")
        return super().main(*args, **kwargs)

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except UserError as exc:
            click.echo(f"error: {one_line(str(exc))}", err=True)
            ctx.exit(2)
        except KeyboardInterrupt:
            click.echo("interrupted; earlier results are untouched", err=True)
            ctx.exit(130)


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="ehcli", prog_name="ehcli")  # looked up when asked
def main():
    """Force-control experiments on a simulated electro-hydraulic actuator.

    Reproduces Alleyne & Liu (2000). Start with `ehcli run experiments/paper/fig14-c2.toml`;
    `ehcli COMMAND -h` shows each command's options and examples.

    \b
    Examples:
      ehcli run experiments/paper/fig14-c2.toml --plot
      ehcli compare results/fig14-c2 results/fig15-c2-step
      ehcli runs

    \b
    Exit status:
      0    every case ran (diverged cases included: a result)
      1    a case failed (a plugin raised), or the filesystem failed during a run
      2    bad input: one line on stderr naming the file and key, nothing written
      130  interrupted (Ctrl-C); the finished batches are kept for --resume

    \b
    Shell completion (click's):
      bash: eval "$(_EHCLI_COMPLETE=bash_source ehcli)"   in ~/.bashrc
      zsh:  eval "$(_EHCLI_COMPLETE=zsh_source ehcli)"    in ~/.zshrc
      fish: _EHCLI_COMPLETE=fish_source ehcli > ~/.config/fish/completions/ehcli.fish
    """
