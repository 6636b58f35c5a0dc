"""ehcli: an experiment runner for force control of electro-hydraulic actuators.

Reproduces and extends Alleyne & Liu (2000), "A simplified approach to force
control for electro-hydraulic systems". See README.md for the user guide and
``ehcli.api`` for the plugin contracts.
"""

__all__ = ["API_VERSION", "Run", "UserError", "__version__", "open", "run_file"]

#: Version of the plugin contract (``ehcli.api``; CHANGELOG.md). Every plugin
#: class declares ``api_version``; the loader refuses another major or a newer
#: minor (the rules: ``ehcli.plugin.versions``, with the release of each version).
API_VERSION = "2.1"


def _version() -> str:
    from importlib import metadata

    try:
        return metadata.version("ehcli")
    except metadata.PackageNotFoundError:  # a source tree that was never installed
        return "0+unknown"


def __getattr__(name: str) -> object:
    # the version and the notebook API (ehcli.notebook), found when first used:
    # `import ehcli` stays as light as the CLI's start needs (PEP 562)
    if name == "__version__":
        globals()["__version__"] = version = _version()
        return version
    if name == "UserError":  # what the API raises for bad arguments (one line)
        from ehcli.errors import UserError

        return UserError
    if name in ("Run", "run_file", "open"):
        from ehcli import notebook

        return {"Run": notebook.Run, "run_file": notebook.run_file, "open": notebook.open_run}[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
