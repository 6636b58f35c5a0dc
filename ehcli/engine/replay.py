"""Recorded data as the loop's source: the same measurements for every case.

The recording is read and resampled by :mod:`ehcli.config.recording`.
"""

from __future__ import annotations

import numpy as np

from ehcli.config import Case
from ehcli.config.recording import Recording
from ehcli.plugin.contracts import Measurement, stack_params

__all__ = ["ReplaySource"]


class ReplaySource:
    """The loop's source for a recording: the same measurements for every case.

    Parameters
    ----------
    recording : Recording
    n : int
        Number of cases (a sweep over controller parameters on one recording).
    cases : list of Case
        The batch: its friction model serves the controller's feedforward.
    """

    def __init__(self, recording: Recording, n: int, cases: list[Case]) -> None:
        self.recording = recording
        self.n = n
        friction_cls = cases[0].friction_cls
        self.friction = friction_cls(stack_params([case.friction_params for case in cases]), n)
        self.samples = recording.t.size
        nan = np.full(self.samples, np.nan)
        s = recording.signals
        self._x = s.get("position", nan)
        self._p = s.get("p_load", nan)
        self._spool = s.get("x_spool", nan)
        self.diverged_at = np.full(n, np.nan)
        mapped = [s[key] for key in ("position", "p_load", "x_spool") if key in s]
        #: per sample: a mapped reading is missing (blank or non-finite in the file);
        #: the loop then holds the last command instead of stepping the controller
        self.missing = (
            np.any(np.isnan(np.stack(mapped)), axis=0) if mapped else np.zeros(self.samples, bool)
        )

    def measure(self, k: int, t: float) -> Measurement:
        """The recorded readings at sample k, shape (n,) each; no true state."""

        def at(values: np.ndarray) -> np.ndarray:
            return np.full(self.n, values[k])

        return Measurement(t=t, x=at(self._x), p_load=at(self._p), x_spool=at(self._spool))

    def apply(self, k: int, u: np.ndarray, t: float) -> None:
        """Open loop: the command changes nothing in a recording."""

    def columns(self) -> dict[str, np.ndarray]:
        """Recorded columns, shape (samples, n): what the store calls x, p_load, ..."""
        s = self.recording.signals
        nan = np.full(self.samples, np.nan)

        def tile(values: np.ndarray) -> np.ndarray:
            return np.repeat(values[:, None], self.n, axis=1)

        out = {
            "x": tile(self._x),
            "v": tile(nan),
            "p_load": tile(self._p),
            "x_spool": tile(self._spool),
            "force": tile(s.get("force", nan)),
        }
        if "u" in s:
            out["u_recorded"] = tile(s["u"])
        out["meas.x"], out["meas.p_load"], out["meas.x_spool"] = (
            out["x"],
            out["p_load"],
            out["x_spool"],
        )
        return out
