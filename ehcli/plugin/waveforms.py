"""Test signals: the desired force F_d(t) and open-loop valve commands.

Every signal has the keys ``kind, offset, amplitude, frequency, start``:

- ``constant``: ``offset``
- ``sine``: ``offset + amplitude sin(2 pi frequency (t - start))`` from ``start`` on
- ``square``: ``offset + amplitude sgn(sin(2 pi frequency (t - start)))`` from ``start`` on
- ``step``: ``offset``, then ``offset + amplitude`` from ``start`` on

Before ``start`` every kind holds ``offset``. The derivative is analytic; it
is zero on the flats of a square wave or a step (their jumps have none).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["WaveformParams", "evaluate_waveform"]

SignalKind = Literal["constant", "sine", "square", "step"]


class WaveformParams(BaseModel):
    """A test signal's keys; the unit is the signal's own (N for a force, V for a command)."""

    model_config = ConfigDict(extra="forbid")

    kind: SignalKind = "constant"
    offset: float = 0.0
    amplitude: float = 0.0
    frequency: float = Field(default=0.0, ge=0.0, description="Hz")
    start: float = Field(default=0.0, ge=0.0, description="s")


def evaluate_waveform(
    kind: str,
    offset: float | np.ndarray,
    amplitude: float | np.ndarray,
    frequency: float | np.ndarray,
    start: float | np.ndarray,
    t: float | np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Value and time derivative of a signal at time ``t``.

    Parameters
    ----------
    kind : str
        One of ``constant, sine, square, step``.
    offset, amplitude, frequency, start : float or ndarray, shape (n,)
        The signal's keys (frequency in Hz, start in s).
    t : float or ndarray
        Time [s].

    Returns
    -------
    value, derivative : ndarray
        Broadcast shape of the inputs; derivative per second.
    """
    offset = np.asarray(offset, dtype=float)
    active = t >= start
    if kind == "constant":
        value = offset + np.zeros(np.broadcast(offset, amplitude, active).shape)
        return value, np.zeros(value.shape)
    if kind == "step":
        value = offset + np.where(active, amplitude, 0.0)
        return value, np.zeros(value.shape)
    omega = 2.0 * np.pi * np.asarray(frequency, dtype=float)
    phase = omega * (t - start)
    if kind == "sine":
        value = offset + np.where(active, amplitude * np.sin(phase), 0.0)
        derivative = np.where(active, amplitude * omega * np.cos(phase), 0.0)
        return value, derivative
    if kind == "square":
        # the first half-period is high, so the square starts with a jump at `start`
        level = np.where(np.sin(phase) >= 0.0, amplitude, -amplitude)
        value = offset + np.where(active, level, 0.0)
        return value, np.zeros(value.shape)
    raise ValueError(f"unknown signal kind {kind!r}")
