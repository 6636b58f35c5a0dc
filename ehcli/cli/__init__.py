"""The ``ehcli`` command line.

Exit status: 0 when every case ran, 1 when a case failed (or the filesystem
during a run), 2 on bad input (one line on stderr, no traceback, nothing
written), 130 on Ctrl-C.
"""

from __future__ import annotations

import click

from ehcli import __version__
from ehcli.cli import identify, results, running
from ehcli.cli import plugins as plugins_command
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


class _Group(click.Group):
    """Turns a UserError anywhere below into one line on stderr and exit 2."""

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
@click.version_option(__version__, prog_name="ehcli")
def main():
    """Force-control experiments on a simulated electro-hydraulic actuator.

    Reproduces Alleyne & Liu (2000). Start with `ehcli run experiments/paper/fig14-c2.toml`;
    `ehcli COMMAND -h` shows each command's options and examples.

    \b
    Examples:
      ehcli run experiments/paper/fig14-c2.toml --plot
      ehcli compare results/fig14-c2 results/fig15-c2ff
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


for _command in (
    running.run,
    running.tune,
    running.validate,
    plugins_command.plugins,
    results.compare,
    results.plot,
    results.export,
    results.runs,
    identify.identify,
    running.schema,
):
    main.add_command(_command)
