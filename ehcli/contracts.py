"""Plugin API 1.x's ``ehcli.contracts``, gone since API 2.0: importing it says how to port.

What it held is in :mod:`ehcli.api` (Controller, FrictionModel, PluginParams,
Measurement, ReferenceSample, stack_params, friction_kernel); CHANGELOG.md, Plugin API
2.0.
"""

from ehcli.plugin.versions import legacy_module_error

raise legacy_module_error(__name__)
