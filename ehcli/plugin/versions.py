"""The plugin API's version rules, stated once: what a plugin may declare, and the advice.

A plugin class declares ``api_version = "MAJOR.MINOR"``, the plugin API it is
written for. This ehcli (plugin API :data:`ehcli.API_VERSION`) loads it when

- its major equals ehcli's (another major is another contract), and
- its minor is at most ehcli's (a newer minor may use what this ehcli lacks).

Minors only add: a plugin written for 2.0 runs on every 2.x. Each API version
ships with an ehcli release (:data:`API_RELEASES`), so a plugin's dependency
``ehcli>=X.Y`` guarantees the API it declares. Every refusal ends with the same
advice (:func:`version_advice`).

The modules of plugin API 1.x (``ehcli.contracts``, ``ehcli.control``, ...)
exist only to raise :func:`legacy_module_error` when imported, so that a 1.x
plugin is told to port instead of reading "No module named ...".
"""

from __future__ import annotations

import re
import sys

from ehcli import API_VERSION

__all__ = [
    "API_RELEASES",
    "PORT_CHECKLIST",
    "api_version_problem",
    "legacy_module_error",
    "parse_api_version",
    "version_advice",
]

#: Plugin API version -> the ehcli release that first shipped it (CHANGELOG.md).
API_RELEASES: dict[str, str] = {"1.0": "0.1.0", "2.0": "0.2.0", "2.1": "0.3.0"}

#: Where a plugin written for 1.x reads how to port it.
PORT_CHECKLIST = 'CHANGELOG.md, Plugin API 2.0, "To port one"'

#: What a 1.x plugin changes, in a few words (the checklist says it in full).
_CHANGED_IN_2 = (
    "import ehcli.api only, stick_mode is stick_band(), check_velocity_source is gone, "
    "SIGNALS/STATES, needs() and check_context() are new, a swept or set key of a model "
    "no case selects is an error"
)


def _ehcli_version() -> str:
    import ehcli

    return str(ehcli.__version__)


def _pin(release: str) -> str:
    """``"0.3.0"`` -> ``"ehcli>=0.3"``: the dependency that guarantees that release."""
    major, minor, *_ = release.split(".")
    return f"ehcli>={major}.{minor}"


def parse_api_version(version: str) -> tuple[int, int] | None:
    """``"2.1"`` -> ``(2, 1)``; None for anything but ``MAJOR.MINOR`` in the digits 0-9
    (``\\d`` would take another script's digits, "٢.١", as 2.1)."""
    match = re.fullmatch(r"([0-9]+)\.([0-9]+)", version)
    return None if match is None else (int(match[1]), int(match[2]))


def version_advice() -> str:
    """The one advice every version refusal gives: what to declare, and the pin with it."""
    major = API_VERSION.split(".")[0]
    choices = " or ".join(
        f'"{api}" ({_pin(release)})'
        for api, release in API_RELEASES.items()
        if api.split(".")[0] == major
    )
    return (
        f"declare api_version = {choices}, the lowest with what the plugin uses, and "
        'require that ehcli in its dependencies (docs/plugins.md, "The API version")'
    )


def api_version_problem(version: object) -> str | None:
    """Why a declared ``api_version`` does not load in this ehcli, or None when it does.

    Parameters
    ----------
    version : object
        The class's ``api_version`` attribute (None: not declared).
    """
    ours = f"this ehcli {_ehcli_version()} has plugin API {API_VERSION}"
    advice = version_advice()
    if version is None:
        return f"declares no api_version (required since plugin API 2.0): {advice}"
    if not isinstance(version, str):
        return f"api_version must be a string, not {version!r}: {advice}"
    parsed = parse_api_version(version)
    if parsed is None:
        return f"api_version {version!r} is not MAJOR.MINOR: {advice}"
    major, minor = parsed
    our_major, our_minor = map(int, API_VERSION.split("."))
    if major == 1 and our_major == 2:
        return (
            f"api_version {version!r}: written for plugin API 1.x, {ours}; port it by "
            f"{PORT_CHECKLIST} ({_CHANGED_IN_2}), then {advice}"
        )
    if major != our_major:
        return (
            f"api_version {version!r}: written for plugin API {major}.x, {ours}; use an "
            f"ehcli with plugin API {major}.x, or {advice}"
        )
    if minor > our_minor:
        return (
            f"api_version {version!r} is newer than this ehcli's plugin API {API_VERSION} "
            f"(ehcli {_ehcli_version()}): upgrade ehcli, or {advice}"
        )
    return None


def _importer() -> str:
    """Who imports a 1.x module: ``distribution D (module M)``, or the module or script."""
    frame = sys._getframe(3)  # past this, legacy_module_error and the 1.x module's body
    while frame is not None and frame.f_code.co_filename.startswith("<frozen importlib"):
        frame = frame.f_back  # type: ignore[assignment]  # None ends the loop
    if frame is None:
        return "a plugin"
    name = str(frame.f_globals.get("__name__", "?"))
    if name == "__main__":
        return f"the script {frame.f_code.co_filename}"
    from importlib.metadata import packages_distributions

    distributions = sorted(set(packages_distributions().get(name.split(".")[0], [])))
    if distributions:
        return f"distribution {', '.join(distributions)} (module {name})"
    return f"module {name} (in no installed distribution)"


def legacy_module_error(module: str) -> ImportError:
    """The error a plugin API 1.x module raises when imported: one line, how to port.

    Parameters
    ----------
    module : str
        The 1.x module's name (``ehcli.contracts``, ...).
    """
    return ImportError(
        f"{module} is plugin API 1.x, gone since plugin API 2.0: {_importer()} is written "
        f"for 1.x, and this ehcli {_ehcli_version()} has plugin API {API_VERSION}; import "
        f"from ehcli.api instead, port it by {PORT_CHECKLIST}, then "
        f"{version_advice()}",
        name=module,
    )
