"""How a run (or a tuning) was asked for: its options as one object.

The command that repeats or resumes a run is derived from that object
(:meth:`Invocation.words`, :meth:`Invocation.resume_command`), so a new
option is added in one place and the resume line cannot forget it.
"""

from __future__ import annotations

import os
import shlex
import shutil
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar

__all__ = ["Invocation", "RunOptions", "program"]


@dataclass
class Invocation:
    """The options every running command shares (``ehcli run``, ``ehcli tune``).

    Attributes
    ----------
    file : Path
        The experiment (or tune) file as given.
    out : Path, optional
        ``--out`` as given (None: the command's default folder).
    overrides : sequence of str
        ``--set KEY=VALUE``, in order.
    jobs : int
        Local worker processes (1: inline), or workers of a local Dask cluster.
    executor : {"local", "dask"}
    scheduler : str, optional
        A Dask scheduler's address (None: a local cluster).
    resume : bool
        Keep what an interrupted run of the same experiment stored.
    """

    #: The subcommand these options belong to.
    command: ClassVar[str] = ""

    file: Path
    out: Path | None = None
    overrides: Sequence[str] = field(default_factory=tuple)
    jobs: int = 1
    executor: str = "local"
    scheduler: str | None = None
    resume: bool = False

    def flags(self) -> list[str]:
        """The command's own options, as words (those at their default left out)."""
        return []

    def words(self, program: str = "ehcli", out: Path | None = None) -> list[str]:
        """The argv of ``ehcli COMMAND FILE`` with these options (defaults left out,
        ``--resume`` too); ``out`` in place of :attr:`out` when given."""
        words = [program, self.command, str(self.file)]
        out = out if out is not None else self.out
        if out is not None:
            words += ["--out", str(out)]
        for override in self.overrides:
            words += ["--set", override]
        if self.jobs != 1:
            words += ["--jobs", str(self.jobs)]
        if self.executor != "local":
            words += ["--executor", self.executor]
        if self.scheduler is not None:
            words += ["--scheduler", self.scheduler]
        return [*words, *self.flags()]

    def resume_command(self, out: Path | None = None) -> str:
        """The shell command that resumes this run: every option as given, then ``--resume``
        (``out``: the folder it writes, when the command's default was taken)."""
        return shlex.join([*self.words(program(), out), "--resume"])


@dataclass
class RunOptions(Invocation):
    """How ``ehcli run`` (or the Python API's ``run_file``) was asked to run.

    Attributes
    ----------
    batch_size : int, optional
        At most this many cases a batch (None: ``[sweep] batch_size``).
    plot, strict : bool
        ``--plot`` and ``--strict`` (the CLI's; a rerun repeats them).
    """

    command: ClassVar[str] = "run"

    batch_size: int | None = None
    plot: bool = False
    strict: bool = False

    def flags(self) -> list[str]:
        words = ["--batch-size", str(self.batch_size)] if self.batch_size is not None else []
        return words + ["--plot"] * self.plot + ["--strict"] * self.strict


def program() -> str:
    """How to call this ehcli again: ``ehcli`` when that is the one on the PATH, else
    the path it was run by (``.venv/bin/ehcli`` without the venv active)."""
    invoked = sys.argv[0]
    if os.path.basename(invoked) != "ehcli":  # python -m ehcli, or a test's runner
        return "ehcli"
    found = shutil.which("ehcli")
    if found is not None and os.path.exists(invoked) and os.path.samefile(found, invoked):
        return "ehcli"
    return invoked
