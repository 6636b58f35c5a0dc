"""Plugin API 1.x's ``ehcli.plugins``, gone since API 2.0: importing it says how to port.

Its ``load_plugin`` is :mod:`ehcli.api`'s; a plugin's tests give its classes to the
conformance suite, or register them with ``ehcli.api.registered_plugins``.
"""

from ehcli.plugin.versions import legacy_module_error

raise legacy_module_error(__name__)
