"""ehcli: an experiment runner for force control of electro-hydraulic actuators.

Reproduces and extends Alleyne & Liu (2000), "A simplified approach to force
control for electro-hydraulic systems". See README.md for the user guide and
``ehcli.contracts`` for the plugin contracts.
"""

import os

__all__ = ["API_VERSION", "__version__"]

# numba's OpenMP threads would otherwise spin between the compiled plant's
# parallel periods and slow the Python half of the loop on the same cores
# (measured: a 1000-case batch on 2 threads 5.0 s spinning, 2.0 s passive).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

__version__ = "0.1.0"

#: Version of the plugin contract (``ehcli.contracts``). A plugin class may
#: declare ``api_version``; the loader refuses one whose major part differs.
API_VERSION = "1.0"
