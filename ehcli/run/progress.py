"""Progress of a run: a tqdm bar on a terminal, plain periodic lines elsewhere.

Work is counted in samples × cases, so the bar moves while a batch runs:
the runner tells :meth:`Progress.advance` how far each running batch is
(the engine reports every quarter second) and :meth:`Progress.finish_batch`
when one ends. A resumed run starts with the stored cases counted as done;
rate and time left count only the work of this run.

The bar, its rate (smoothed) and its time left are tqdm's. In a log, tqdm's
line is written as a plain line (``progress: ...``) every
:data:`LOG_INTERVAL` seconds (the environment variable
``EHCLI_PROGRESS_INTERVAL`` sets another, in seconds): tqdm alone would
redraw one line with carriage returns, which a log file keeps as one long
line. On a terminal the bar is redrawn at most every :data:`BAR_INTERVAL`
seconds. The last line (cases, elapsed time, cases a second) is ours.
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import threading
import time
from collections.abc import Callable, Hashable
from typing import Any, TextIO

from tqdm import tqdm

__all__ = ["BAR_INTERVAL", "INTERVAL_VARIABLE", "LOG_INTERVAL", "Progress"]

#: Seconds between two plain progress lines when the stream is not a terminal.
LOG_INTERVAL = 3.0
#: Seconds between two redraws of the bar on a terminal (at most).
BAR_INTERVAL = 0.2
#: Environment variable that sets the plain lines' interval, in seconds.
INTERVAL_VARIABLE = "EHCLI_PROGRESS_INTERVAL"

_TERMINAL_FORMAT = "{desc} {percentage:3.0f}%|{bar}| {rate_fmt}, {remaining} left"
_LOG_FORMAT = "{desc} ({percentage:.0f}%), {rate_fmt}, {remaining} left"


class _Bar(tqdm):
    """tqdm without its monitor thread and multiprocessing lock: a thread in the
    parent would keep the runner from forking its workers (see ``_start_method``)."""

    monitor_interval = 0


_Bar.set_lock(threading.RLock())


class _LogLines:
    """A file for tqdm that turns each redraw (``\\r`` + padded text) into one line."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream

    def write(self, text: str) -> None:
        line = text.replace("\r", "").rstrip()
        if line:
            self.stream.write(f"progress: {line}\n")

    def flush(self) -> None:
        self.stream.flush()


def _log_interval() -> float:
    text = os.environ.get(INTERVAL_VARIABLE, "")
    if not text.isascii():  # float() reads other scripts' digits too
        return LOG_INTERVAL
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
        Monotonic clock in seconds (for tests; tqdm is given it too).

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
        self.done = self.start_done = 0
        self.done_samples = 0
        self.running: dict[Hashable, int] = {}
        self.started = clock()
        self.bar: _Bar | None = None
        self.cleared = False  # the bar was taken off its line and is to come back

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
        self._close_bar()
        self.done = self.start_done = done
        self.done_samples = done_samples
        self.running.clear()
        self.started = self.clock()
        if done:
            percent = 100.0 * min(done_samples / max(total_samples, 1), 1.0)
            self._line(f"{done}/{self.total} cases ({percent:.0f}%) already stored")
        self.bar = self._new_bar(max(total_samples, 1), done_samples)

    def advance(self, batch: Hashable, samples: int) -> None:
        """A running batch has ``samples`` samples × cases done (cumulative)."""
        self.running[batch] = samples
        self._update()

    def finish_batch(self, batch: Hashable, cases: int, samples: int) -> None:
        """A batch of ``cases`` cases and ``samples`` samples × cases is done."""
        self.running.pop(batch, None)
        self.done += cases
        self.done_samples += samples
        self._update(force=self.done >= self.total)

    def clear(self) -> None:
        """Take the bar off the terminal's line (before other output is written there);
        it comes back at the next report."""
        if self.tty and self.bar is not None:
            self.bar.clear()
            self.stream.flush()
            self.cleared = True

    def close(self, summary: bool = True) -> None:
        """End the bar; with ``summary``, say how long the run took.

        The last line reads ``N/N cases in 12 s, 3.4 cases/s`` (the cases run
        now, not those stored before).
        """
        self._close_bar()
        if summary:
            elapsed = self.clock() - self.started
            new = self.done - self.start_done
            rate = f", {new / elapsed:.3g} cases/s" if elapsed > 0 and new else ""
            stored = f" ({self.start_done} were stored)" if self.start_done else ""
            self._line(f"{self.done}/{self.total} cases in {_duration(elapsed)}{rate}{stored}")

    def _new_bar(self, total_samples: int, done_samples: int) -> _Bar:
        options: dict[str, Any] = dict(
            total=total_samples,
            initial=done_samples,
            desc=self._cases(),
            unit=" samples",
            unit_scale=True,
            miniters=1,  # look at the clock on every report: a slow batch still shows
            leave=False,  # the summary line replaces the bar
            position=0,  # the first line, whatever other tqdm bars the process has
            disable=False,  # not TQDM_DISABLE's: ehcli's progress is its own
        )
        if self.tty:
            options |= dict(
                file=self.stream,
                bar_format=_TERMINAL_FORMAT,
                mininterval=BAR_INTERVAL,
                # the terminal's size once (a pseudo-terminal may report 0 x 0, on
                # which tqdm's own query hides the bar): 80 x 24 when unknown
                ncols=shutil.get_terminal_size().columns,
                nrows=shutil.get_terminal_size().lines,
            )
        else:
            options |= dict(
                file=_LogLines(self.stream),
                bar_format=_LOG_FORMAT,
                mininterval=self.interval,
                delay=self.interval,  # no "0%, rate unknown" line: the first after a while
            )
        bar = _Bar(**options)
        # tqdm reads time.time(); the tests give a clock of their own
        bar._time = self.clock
        bar.start_t = bar.last_print_t = self.clock()
        return bar

    def _cases(self) -> str:
        return f"{self.done}/{self.total} cases"

    def _update(self, force: bool = False) -> None:
        if self.bar is None:
            self.bar = self._new_bar(max(self.total, 1), 0)
        self.bar.set_description_str(self._cases(), refresh=False)
        # 100 % once every case is stored; until then at most 99 % (a batch whose
        # samples have all run is still computing and storing; tqdm rounds 99.99 up)
        ceiling = self.bar.total if self.done >= self.total else int(0.99 * self.bar.total)
        step = min(self.samples, ceiling) - self.bar.n
        if step > 0:
            self.bar.update(step)
        # the last report drawn, or the bar back after clear(), unless update just drew it
        if step > 0 and self.bar.last_print_n == self.bar.n:
            self.cleared = False
        elif force or self.cleared:
            self.bar.refresh()
            self.bar.last_print_t = self.clock()
            self.cleared = False

    def _close_bar(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def _line(self, text: str) -> None:
        """One finished line: over the bar on a terminal, a plain line elsewhere."""
        if self.tty:
            self.clear()
            self.stream.write(f"{text}\n")
        else:
            self.stream.write(f"progress: {text}\n")
        self.stream.flush()
