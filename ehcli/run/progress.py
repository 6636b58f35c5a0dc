"""Progress of a sweep: a bar on a terminal, plain periodic lines elsewhere."""

from __future__ import annotations

import sys
import time
from typing import TextIO

__all__ = ["Progress"]


class Progress:
    """Reports cases done of total, the rate and the time left.

    Parameters
    ----------
    total : int
        Cases to run (those already stored, on a resume, are counted as done).
    done : int
        Cases done before this run started.
    stream : file
        Where to write (stderr by default).
    interval : float
        Seconds between plain lines when the stream is not a terminal.
    """

    def __init__(
        self, total: int, done: int = 0, stream: TextIO | None = None, interval: float = 5.0
    ) -> None:
        self.total, self.start_done, self.done = total, done, done
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.interval = interval
        self.started = self.last = time.monotonic()

    def _text(self) -> str:
        elapsed = time.monotonic() - self.started
        new = self.done - self.start_done
        rate = new / elapsed if elapsed > 0 else 0.0
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        eta = f"{left:.0f} s left" if left == left else "time left unknown"
        return f"{self.done}/{self.total} cases, {rate:.1f} cases/s, {eta}"

    def update(self, cases: int) -> None:
        """Count ``cases`` more as done."""
        self.done += cases
        now = time.monotonic()
        if self.tty:
            width = 30
            filled = int(width * self.done / max(self.total, 1))
            self.stream.write(f"\r[{'#' * filled}{'.' * (width - filled)}] {self._text()}  ")
            self.stream.flush()
        elif now - self.last >= self.interval or self.done == self.total:
            self.stream.write(f"progress: {self._text()}\n")
            self.stream.flush()
            self.last = now

    def close(self) -> None:
        """End the bar's line."""
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
