"""A rich valve command for a rig test: steps, a chirp and band-limited noise.

What a plant's recording should hold for ``ehcli identify plant`` to see its
parameters: steps (the flow gains and the load's statics, both spool
directions), a chirp sweeping through the hydraulic resonance (the
stiffness a, the valve's lag), and band-limited noise (every frequency at
once). The docs' rig recordings (tools/rig_recordings.py) and the tests'
are made with it.
"""

from __future__ import annotations

import numpy as np

__all__ = ["rich_command"]


def rich_command(
    duration: float,
    sample_rate: float,
    seed: int = 0,
    amplitude: float = 1.0,
    rest: float = 0.5,
    f_low: float = 0.5,
    f_high: float = 40.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Time [s] and valve command [V]: rest, steps, a chirp, noise, zero mean.

    Parameters
    ----------
    duration : float
        Length [s].
    sample_rate : float
        Samples per second [Hz].
    seed : int
        Of the noise and the step levels.
    amplitude : float
        Scale of the command [V]: the steps reach about ±amplitude, the chirp
        amplitude / 2, the noise amplitude / 4 rms.
    rest : float
        Zero command at the start [s] (the rig at rest).
    f_low, f_high : float
        The chirp's start and end frequencies [Hz] (linear sweep).

    Returns
    -------
    t, u : ndarray, shape (samples,)
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration * sample_rate))) / sample_rate
    u = np.zeros(t.size)
    active = duration - rest
    # the first third: steps of 0.25 s to random levels, alternating in sign
    steps_end = rest + active / 3.0
    edges = np.arange(rest, steps_end, 0.25)
    for j, t0 in enumerate(edges):
        level = amplitude * (0.4 + 0.6 * rng.random()) * (1.0 if j % 2 == 0 else -1.0)
        u[(t >= t0) & (t < min(t0 + 0.25, steps_end))] = level
    # the second third: a linear chirp from f_low to f_high
    chirp_end = rest + 2.0 * active / 3.0
    inside = (t >= steps_end) & (t < chirp_end)
    tau = t[inside] - steps_end
    span = chirp_end - steps_end
    phase = 2.0 * np.pi * (f_low * tau + 0.5 * (f_high - f_low) / span * tau**2)
    u[inside] = 0.5 * amplitude * np.sin(phase)
    # the last third: white noise through a one-pole low-pass at f_high
    last = t >= chirp_end
    white = rng.standard_normal(int(last.sum()))
    alpha = 1.0 - np.exp(-2.0 * np.pi * f_high / sample_rate)
    noise = np.empty_like(white)
    state = 0.0
    for k, w in enumerate(white):
        state += alpha * (w - state)
        noise[k] = state
    if noise.size:
        noise *= 0.25 * amplitude / max(float(np.std(noise)), 1e-12)
        u[last] = noise - noise.mean()
    return t, u
