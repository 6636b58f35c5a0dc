"""ehcli: an experiment runner for force control of electro-hydraulic actuators.

Reproduces and extends Alleyne & Liu (2000), "A simplified approach to force
control for electro-hydraulic systems". See README.md for the user guide and
``ehcli.api`` for the plugin contracts.
"""

from importlib import metadata as _metadata

__all__ = ["API_VERSION", "__version__"]


try:
    __version__ = _metadata.version("ehcli")
except _metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

#: Version of the plugin contract (``ehcli.api``; CHANGELOG.md). Every plugin
#: class declares ``api_version``; the loader refuses one whose major part differs.
API_VERSION = "2.1"
