"""SIGTERM handled as Ctrl-C is: what a run or a tuning finished is kept, a resume hint printed.

A batch system (or ``kill``) stops a job with SIGTERM; without this, Python
dies of it at once: no resume line, and the staging left as it was.
"""

from __future__ import annotations

import contextlib
import os
import signal
from collections.abc import Iterator

__all__ = ["Terminated", "terminate_as_interrupt"]


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is, as Ctrl-C's ``KeyboardInterrupt`` would be."""


@contextlib.contextmanager
def terminate_as_interrupt() -> Iterator[None]:
    """Turn SIGTERM into :class:`Terminated` while the block runs (main thread only).

    Only in this process: a worker forked meanwhile that still has the handler
    dies of SIGTERM as usual.
    """
    me = os.getpid()

    def handler(signum: int, frame: object) -> None:
        if os.getpid() != me:
            signal.signal(signal.SIGTERM, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGTERM)
        raise Terminated

    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (a notebook's worker): leave it
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
