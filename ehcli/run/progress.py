"""Progress of a run: a bar on a terminal, plain periodic lines elsewhere.

Work is counted in samples × cases, so the bar moves while a batch runs:
the runner tells :meth:`Progress.advance` how far each running batch is
(the engine reports every quarter second) and :meth:`Progress.finish_batch`
when one ends. A resumed run starts with the stored cases counted as done;
rate and time left count only the work of this run.

Plain lines come every :data:`LOG_INTERVAL` seconds (the environment
variable ``EHCLI_PROGRESS_INTERVAL`` sets another, in seconds); the bar is
redrawn at most every :data:`BAR_INTERVAL` seconds.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable, Hashable
from typing import TextIO

__all__ = ["BAR_INTERVAL", "INTERVAL_VARIABLE", "LOG_INTERVAL", "Progress"]

#: Seconds between two plain progress lines when the stream is not a terminal.
LOG_INTERVAL = 3.0
#: Seconds between two redraws of the bar on a terminal (at most).
BAR_INTERVAL = 0.2
#: Environment variable that sets the plain lines' interval, in seconds.
INTERVAL_VARIABLE = "EHCLI_PROGRESS_INTERVAL"


def _log_interval() -> float:
    text = os.environ.get(INTERVAL_VARIABLE, "")
    try:
        value = float(text)
    except ValueError:
        return LOG_INTERVAL
    return value if math.isfinite(value) and value > 0 else LOG_INTERVAL


def _duration(seconds: float) -> str:
    """``42 s``, ``3 min 20 s`` or ``2 h 05 min``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    minutes = int(seconds // 60)
    if minutes < 90:
        return f"{minutes} min {int(seconds % 60):02d} s"
    return f"{minutes // 60} h {minutes % 60:02d} min"


class Progress:
    """Reports cases and samples done of the total, the rate and the time left.

    Parameters
    ----------
    total : int
        Cases of the run (those already stored, on a resume, are counted as
        done by :meth:`begin`).
    stream : file, optional
        Where to write (stderr by default).
    interval : float, optional
        Seconds between plain lines when the stream is not a terminal
        (default: ``EHCLI_PROGRESS_INTERVAL``, else :data:`LOG_INTERVAL`).
    clock : callable, optional
        Monotonic clock in seconds (for tests).

    Notes
    -----
    Until :meth:`begin` gives the samples, every case counts as one sample.
    """

    def __init__(
        self,
        total: int,
        stream: TextIO | None = None,
        interval: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.total = total
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval = _log_interval() if interval is None else interval
        self.clock = clock
        self.total_samples = max(total, 1)
        self.done = self.start_done = 0
        self.done_samples = self.start_samples = 0
        self.running: dict[Hashable, int] = {}
        self.origin: tuple[float, int] | None = None  # (time, samples) of the first report
        self.started = self.last = clock()
        self.drawn = False  # the bar is on the terminal's current line

    @property
    def samples(self) -> int:
        """Samples × cases done: finished batches, running ones and stored cases."""
        return self.done_samples + sum(self.running.values())

    def begin(self, total_samples: int, done: int = 0, done_samples: int = 0) -> None:
        """Start counting: the run's samples × cases, and what is already stored.

        Parameters
        ----------
        total_samples : int
            Samples × cases of the whole run, stored cases included.
        done : int
            Cases already stored (a resume).
        done_samples : int
            Their samples × cases.
        """
        self.total_samples = max(total_samples, 1)
        self.done = self.start_done = done
        self.done_samples = self.start_samples = done_samples
        self.running.clear()
        self.origin = None
        self.started = self.last = self.clock()
        if done:
            self._write(f"{done}/{self.total} cases ({self._percent():.0f}%) already stored")

    def advance(self, batch: Hashable, samples: int) -> None:
        """A running batch has ``samples`` samples × cases done (cumulative)."""
        if self.origin is None:
            self.origin = (self.clock(), self.samples)
        self.running[batch] = samples
        self._draw()

    def finish_batch(self, batch: Hashable, cases: int, samples: int) -> None:
        """A batch of ``cases`` cases and ``samples`` samples × cases is done."""
        if self.origin is None:
            self.origin = (self.clock(), self.samples)
        self.running.pop(batch, None)
        self.done += cases
        self.done_samples += samples
        self._draw(force=self.done >= self.total)

    def clear(self) -> None:
        """Take the bar off the terminal's line (before other output is written there)."""
        if self.tty and self.drawn:
            self.stream.write("\r\033[K")
            self.stream.flush()
            self.drawn = False

    def close(self, summary: bool = True) -> None:
        """End the bar's line; with ``summary``, say how long the run took.

        The last line reads ``N/N cases in 12 s, 3.4 cases/s`` (the cases run
        now, not those stored before).
        """
        if summary:
            elapsed = self.clock() - self.started
            new = self.done - self.start_done
            rate = f", {new / elapsed:.3g} cases/s" if elapsed > 0 and new else ""
            stored = f" ({self.start_done} were stored)" if self.start_done else ""
            self._write(f"{self.done}/{self.total} cases in {_duration(elapsed)}{rate}{stored}")
        elif self.drawn:
            self.stream.write("\n")
            self.stream.flush()
        self.drawn = False

    def _percent(self) -> float:
        return 100.0 * min(self.samples / self.total_samples, 1.0)

    def _rate(self, samples: int) -> float:
        """Samples × cases a second: since the first report of work once it is a second
        old (worker start-up is not work), else since :meth:`begin`."""
        now = self.clock()
        if self.origin is not None:
            at, before = self.origin
            if now - at >= 1.0 and samples > before:
                return (samples - before) / (now - at)
        elapsed = now - self.started
        return (samples - self.start_samples) / elapsed if elapsed > 0 else 0.0

    def _text(self) -> str:
        samples = self.samples
        per_case = self.total_samples / max(self.total, 1)
        rate = self._rate(samples)
        if rate > 0:
            left = f"{_duration((self.total_samples - samples) / rate)} left"
            speed = f"{rate / per_case:.3g} cases/s ({rate:.3g} samples/s)"
        else:
            left, speed = "time left unknown", "rate unknown"
        return f"{self.done}/{self.total} cases ({self._percent():.0f}%), {speed}, {left}"

    def _write(self, text: str) -> None:
        """One finished line: over the bar on a terminal, a plain line elsewhere."""
        if self.tty:
            self.stream.write(f"\r\033[K{self._bar()} {text}\n")
        else:
            self.stream.write(f"progress: {text}\n")
        self.stream.flush()
        self.last = self.clock()
        self.drawn = False

    def _bar(self, width: int = 30) -> str:
        filled = int(width * self._percent() / 100)
        return f"[{'#' * filled}{'.' * (width - filled)}]"

    def _draw(self, force: bool = False) -> None:
        now = self.clock()
        # a bar taken off its line (by clear) comes back at once
        due = now - self.last >= (BAR_INTERVAL if self.tty else self.interval)
        if not (force or due or (self.tty and not self.drawn)):
            return
        if self.tty:
            self.stream.write(f"\r\033[K{self._bar()} {self._text()}")
            self.drawn = True
        else:
            self.stream.write(f"progress: {self._text()}\n")
        self.stream.flush()
        self.last = now
