"""An optional time limit on a batch's simulation (``[experiment] case_timeout``).

A plugin that hangs in ``step()`` would otherwise hold its run until Ctrl-C.
The limit is a wall-clock timer (``SIGALRM``) in the process that runs the
batch; when it expires, :class:`CaseTimedOut` is raised where the batch is,
and :func:`ehcli.run.batch.simulate_isolating` reruns the batch's cases in
parts, each part with the limit again, so that the case that hangs fails as
timed out and its batch-mates get their numbers.

It is a ``BaseException``: a plugin's ``except Exception`` does not swallow
it. Python code is interrupted at once; compiled code (numba) when it next
returns to Python, between the loop's blocks of samples.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator

__all__ = ["CaseTimedOut", "time_limit"]


class CaseTimedOut(BaseException):
    """A batch's simulation ran past its limit: ``seconds``."""

    def __init__(self, seconds: float) -> None:
        super().__init__(f"ran past the time limit, case_timeout = {seconds:g} s")
        self.seconds = seconds


def _limits_here() -> bool:
    """Whether a limit can be kept in this thread (the main thread, with ``SIGALRM``)."""
    return hasattr(signal, "setitimer") and threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def time_limit(seconds: float | None) -> Iterator[None]:
    """Raise :class:`CaseTimedOut` in the block once ``seconds`` of wall time have passed.

    No limit when ``seconds`` is None or where no timer can be set here
    (the runner refuses a limit on an executor that cannot keep it).
    """
    if seconds is None or not _limits_here():
        yield
        return

    def expire(signum: int, frame: object) -> None:
        raise CaseTimedOut(seconds)

    previous = signal.signal(signal.SIGALRM, expire)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, previous)
