"""The rig's sensors: position, load pressure and spool position.

Each reading is the true value plus Gaussian noise, optionally quantized to a
step. Every case draws from its own random stream, derived from the
experiment seed and the case's index (:func:`case_stream`), in fixed-size
blocks, so a case gives the same numbers whatever batch it runs in.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ehcli.config.tables import SensorsTable
from ehcli.plugin.contracts import Measurement

__all__ = ["NOISE_BLOCK", "SENSOR_STREAM", "Sensors", "case_stream"]

#: Spawn-key slot of the sensor noise in a case's seed sequence.
SENSOR_STREAM = 0
_CHANNELS = np.array([0, 2, 3])  # state columns measured: position, load pressure, spool
NOISE_BLOCK = 1024  # samples drawn per refill; fixed, so draws never depend on the batch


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
        self.quantized = [bool(np.any(q > 0.0)) for q in self.quantum]
        self._safe_quantum = np.where(self.quantum > 0.0, self.quantum, 1.0)
        self.rngs = [case_stream(seed, case, SENSOR_STREAM) for case in case_ids]
        #: a block of draws, case by case: (n, NOISE_BLOCK, 3), each case's contiguous,
        #: so that its generator writes them in place
        self.draws = np.zeros((len(tables), NOISE_BLOCK, 3))
        self._noise = self.draws.transpose(1, 2, 0)  # the same, sample by sample: (block, 3, n)
        self._used = NOISE_BLOCK

    def refill(self) -> None:
        """Draw the next block of ``NOISE_BLOCK`` samples' noise into :attr:`draws`.

        What :meth:`read` does every ``NOISE_BLOCK`` samples; a compiled loop
        that reads :attr:`draws` itself calls it once a block instead.
        """
        for i, rng in enumerate(self.rngs):
            rng.standard_normal((NOISE_BLOCK, 3), out=self.draws[i])
        self._used = 0

    def read(self, t: float, state: np.ndarray) -> Measurement:
        """Measure ``state`` (shape (n, 4)) at time ``t``; new arrays every call."""
        channels = state.T.take(_CHANNELS, axis=0)  # a new, C-ordered (3, n) array
        if self.noisy:
            if self._used == NOISE_BLOCK:
                self.refill()
            channels += self.sigma * self._noise[self._used]
            self._used += 1
        for j in range(3):
            if self.quantized[j]:
                q = self._safe_quantum[j]
                channels[j] = np.where(
                    self.quantum[j] > 0.0, np.round(channels[j] / q) * q, channels[j]
                )
        return Measurement(
            t=t, x=channels[0], p_load=channels[1], x_spool=channels[2], v_true=state[:, 1].copy()
        )
