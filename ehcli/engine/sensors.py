"""The rig's sensors: position, load pressure and spool position.

Each reading is the true value plus Gaussian noise, optionally quantized to a
step. Every case draws from its own random stream, derived from the
experiment seed and the case's index (:func:`case_stream`), in fixed-size
blocks, so a case gives the same numbers whatever batch it runs in.
"""

from __future__ import annotations

from collections.abc import Sequence

import numba as nb
import numpy as np

from ehcli.config.tables import SensorsTable
from ehcli.plugin.contracts import Measurement

__all__ = ["NOISE_BLOCK", "SENSOR_STREAM", "Sensors", "case_stream", "sense"]

#: Spawn-key slot of the sensor noise in a case's seed sequence.
SENSOR_STREAM = 0
_CHANNELS = (0, 2, 3)  # state columns measured: position, load pressure, spool
NOISE_BLOCK = 1024  # samples drawn per refill; fixed, so draws never depend on the batch


@nb.njit(cache=True, inline="always")
def sense(value, sigma, draw, quantum, noisy):
    """One case's reading of one channel: ``value + sigma draw``, then quantized.

    The noise is added when the batch is ``noisy`` (any sigma > 0); the
    reading is rounded to a multiple of ``quantum`` when it is > 0 (half to
    even, ``np.rint``). What :meth:`Sensors.read` and the compiled loop run.
    """
    reading = value + sigma * draw if noisy else value
    if quantum > 0.0:
        reading = np.rint(reading / quantum) * quantum
    return reading


@nb.njit(cache=True)
def _read_samples(states, k0, k1, sigma, draws, first, quantum, noisy, out):
    """Every case's readings of samples k0..k1-1 into ``out`` (samples, 3, n), from
    ``states`` (samples, n, 4), sample k taking the draws ``draws[:, first + k - k0]``."""
    for k in range(k0, k1):
        used = first + k - k0
        for j in range(3):
            column = _CHANNELS[j]
            for i in range(states.shape[1]):
                out[k, j, i] = sense(
                    states[k, i, column], sigma[j, i], draws[i, used, j], quantum[j, i], noisy
                )


def case_stream(seed: int, case: int, purpose: int) -> np.random.Generator:
    """The random generator of one case for one purpose.

    ``SeedSequence(seed, spawn_key=(case, purpose))``: independent streams for
    every case and purpose, reproducible from the experiment seed alone.
    """
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(case, purpose)))


class Sensors:
    """Noisy, quantized readings of the plant's state for a batch of cases.

    Parameters
    ----------
    tables : list of ehcli.config.tables.SensorsTable
        One ``[sensors]`` table per case.
    seed : int
        The experiment seed.
    case_ids : sequence of int
        Index of each case in the sweep.
    """

    def __init__(self, tables: Sequence[SensorsTable], seed: int, case_ids: Sequence[int]) -> None:
        def column(name: str) -> np.ndarray:
            return np.array([getattr(table, name) for table in tables], dtype=float)

        # channel order: position [m], load pressure [Pa], spool position [m]
        self.sigma = np.stack(
            [column("position_noise"), column("pressure_noise"), column("spool_noise")]
        )
        self.quantum = np.stack(
            [column("position_quantum"), column("pressure_quantum"), column("spool_quantum")]
        )
        self.noisy = bool(np.any(self.sigma > 0.0))
        self.rngs = [case_stream(seed, case, SENSOR_STREAM) for case in case_ids]
        #: a block of draws, case by case: (n, NOISE_BLOCK, 3), each case's contiguous,
        #: so that its generator writes them in place
        self.draws = np.zeros((len(tables), NOISE_BLOCK, 3))
        self._used = NOISE_BLOCK

    def refill(self) -> None:
        """Draw the next block of ``NOISE_BLOCK`` samples' noise into :attr:`draws`.

        What :meth:`read` does every ``NOISE_BLOCK`` samples; a compiled loop
        that reads :attr:`draws` itself calls it once a block instead.
        """
        for i, rng in enumerate(self.rngs):
            rng.standard_normal((NOISE_BLOCK, 3), out=self.draws[i])
        self._used = 0

    def read_all(self, states: np.ndarray, readings: np.ndarray) -> None:
        """The readings of a whole run's states at once, as :meth:`read` makes them.

        ``states`` (samples, n, 4); ``readings`` (samples, 3, n), written. The
        same draws, block by block, from each case's stream (a fresh
        :class:`Sensors`: its streams from their start).
        """
        samples = states.shape[0]
        for k0 in range(0, samples, NOISE_BLOCK):
            k1 = min(k0 + NOISE_BLOCK, samples)
            if self.noisy:
                self.refill()
            _read_samples(
                states, k0, k1, self.sigma, self.draws, 0, self.quantum, self.noisy, readings
            )

    def read(self, t: float, state: np.ndarray) -> Measurement:
        """Measure ``state`` (shape (n, 4)) at time ``t``; new arrays every call."""
        if self.noisy and self._used == NOISE_BLOCK:
            self.refill()
        channels = np.empty((3, state.shape[0]))  # new arrays every call
        used = min(self._used, NOISE_BLOCK - 1)  # (not noisy: never drawn, zeros)
        _read_samples(
            state[None],
            0,
            1,
            self.sigma,
            self.draws,
            used,
            self.quantum,
            self.noisy,
            channels[None],
        )
        if self.noisy:
            self._used += 1
        return Measurement(
            t=t, x=channels[0], p_load=channels[1], x_spool=channels[2], v_true=state[:, 1].copy()
        )
