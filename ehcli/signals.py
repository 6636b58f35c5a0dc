"""Plugin API 1.x's ``ehcli.signals``, gone since API 2.0: importing it says how to port.

Its ``SignalParams`` and ``evaluate`` are :mod:`ehcli.api`'s ``WaveformParams`` and
``evaluate_waveform``; CHANGELOG.md, Plugin API 2.0.
"""

from ehcli.plugin.versions import legacy_module_error

raise legacy_module_error(__name__)
