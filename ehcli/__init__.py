"""ehcli: an experiment runner for force control of electro-hydraulic actuators.

Reproduces and extends Alleyne & Liu (2000), "A simplified approach to force
control for electro-hydraulic systems". See README.md for the user guide and
``ehcli.api`` for the plugin contracts.
"""

__all__ = ["API_VERSION", "__version__"]


__version__ = "0.1.0"

#: Version of the plugin contract (``ehcli.api``). A plugin class may
#: declare ``api_version``; the loader refuses one whose major part differs.
API_VERSION = "1.0"
