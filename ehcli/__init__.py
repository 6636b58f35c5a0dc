"""ehcli: an experiment runner for force control of electro-hydraulic actuators.

Reproduces and extends Alleyne & Liu (2000), "A simplified approach to force
control for electro-hydraulic systems". See README.md for the user guide and
``ehcli.api`` for the plugin contracts.
"""

from importlib import metadata as _metadata

__all__ = ["API_VERSION", "Run", "__version__", "open", "run_file"]


try:
    __version__ = _metadata.version("ehcli")
except _metadata.PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

#: Version of the plugin contract (``ehcli.api``; CHANGELOG.md). Every plugin
#: class declares ``api_version``; the loader refuses one whose major part differs.
API_VERSION = "2.1"


def __getattr__(name: str) -> object:
    # the notebook API (ehcli.notebook), imported when first used: `import ehcli`
    # stays as light as the CLI's start needs (PEP 562)
    if name in ("Run", "run_file", "open"):
        from ehcli import notebook

        return {"Run": notebook.Run, "run_file": notebook.run_file, "open": notebook.open_run}[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
