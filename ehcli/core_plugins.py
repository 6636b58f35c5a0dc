"""The plugins ehcli itself ships, so that a bare install runs: friction ``none``
and controller ``open-loop``.

They are registered through ehcli's own entry points, like any other
distribution's, and written against the same contracts.
"""

import numpy as np
from pydantic import Field

from ehcli import API_VERSION
from ehcli.plugin.compiled import friction_estimate_kernel
from ehcli.plugin.contracts import (
    Controller,
    FrictionModel,
    Measurement,
    PluginParams,
    ReferenceSample,
    friction_kernel,
)
from ehcli.plugin.waveforms import WaveformParams, evaluate_waveform

__all__ = ["NoFriction", "OpenLoop", "OpenLoopParams"]


@friction_kernel
def _no_friction(
    v: float, f_other: float, z: np.ndarray, params: np.ndarray, out: np.ndarray
) -> None:
    out[0] = 0.0
    out[1] = 0.0


@friction_estimate_kernel
def _no_friction_estimate(v: float, params: np.ndarray) -> float:
    return 0.0


class NoFriction(FrictionModel):
    """``none``: no friction, F_f = 0."""

    api_version = API_VERSION

    class Params(PluginParams):
        pass

    kernel = _no_friction
    estimate_kernel = _no_friction_estimate

    def estimate(self, v: np.ndarray) -> np.ndarray:
        """Zero [N], the shape of ``v``."""
        return np.zeros(np.shape(v))


class OpenLoopParams(WaveformParams):
    """The command's waveform: its offset and amplitude in volts."""

    offset: float = Field(default=0.0, description="V")
    amplitude: float = Field(default=0.0, description="V")


class OpenLoop(Controller):
    """``open-loop``: plays a valve command u(t) [V], for model validation (paper Fig. 7).

    Keys of a reference: ``kind, offset, amplitude, frequency, start`` (kinds
    constant, sine, square, step).
    """

    api_version = API_VERSION
    Params = OpenLoopParams

    def step(self, t: float, meas: Measurement, ref: ReferenceSample) -> np.ndarray:
        """The command u(t) [V], shape ``(n,)``."""
        p = self.params
        value, _ = evaluate_waveform(p.kind, p.offset, p.amplitude, p.frequency, p.start, t)
        return value
