"""``open-loop``: plays a valve command u(t), for model validation (paper Fig. 7)."""

from ehcli.plugin.contracts import Controller
from ehcli.plugin.waveforms import SignalParams, evaluate

__all__ = ["OpenLoop"]


class OpenLoop(Controller):
    """Command u(t) [V] with the keys of a reference: ``kind, offset, amplitude,
    frequency, start`` (kinds constant, sine, square, step)."""

    Params = SignalParams

    def step(self, t, meas, ref):
        p = self.params
        value, _ = evaluate(p.kind, p.offset, p.amplitude, p.frequency, p.start, t)
        return value
