"""Controllers and friction models found through entry points.

Groups ``ehcli.controllers`` and ``ehcli.friction``; the entry point's name is
the name used in experiment files. Our own plugins are registered the same
way as anyone else's (``plugins/ehcli-builtin``). A plugin that fails to
import or does not meet its contract is listed as broken, with its error, and
the others keep working.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from importlib.metadata import entry_points

from pydantic import BaseModel

from ehcli import API_VERSION
from ehcli.errors import UserError

__all__ = ["GROUPS", "PluginInfo", "discover", "load_plugin"]

#: Kind of plugin -> entry-point group.
GROUPS: dict[str, str] = {"controller": "ehcli.controllers", "friction": "ehcli.friction"}


@dataclass(frozen=True)
class PluginInfo:
    """One registered plugin, loaded or broken."""

    name: str
    kind: str
    distribution: str
    version: str
    target: str
    cls: type | None = None
    error: str | None = None

    @property
    def status(self) -> str:
        """``"ok"`` or ``"broken"``."""
        return "ok" if self.error is None else "broken"


def _contract_problem(kind: str, cls) -> str | None:
    """What is wrong with a loaded plugin class, or None."""
    if not isinstance(cls, type):
        return f"entry point gives {type(cls).__name__}, not a class"
    params = getattr(cls, "Params", None)
    if not (isinstance(params, type) and issubclass(params, BaseModel)):
        return "has no Params (a pydantic model of its parameters)"
    version = str(getattr(cls, "api_version", ""))
    if version.split(".")[0] != API_VERSION.split(".")[0]:
        return f"written for plugin API {version or '?'}, this ehcli has {API_VERSION}"
    if kind == "controller" and not callable(getattr(cls, "step", None)):
        return "has no step(t, meas, ref) method"
    if kind == "friction":
        if getattr(cls, "kernel", None) is None:
            return "has no compiled kernel"
        if not callable(getattr(cls, "estimate", None)):
            return "has no estimate(v) method"
    return None


@cache
def discover() -> tuple[PluginInfo, ...]:
    """Every registered plugin of both kinds, sorted by kind and name."""
    found = []
    for kind, group in GROUPS.items():
        for ep in entry_points(group=group):
            dist = ep.dist.name if ep.dist is not None else "?"
            version = ep.dist.version if ep.dist is not None else "?"
            cls, error = None, None
            try:
                cls = ep.load()
                error = _contract_problem(kind, cls)
            except Exception as exc:  # a broken plugin must not break the others
                error = f"{type(exc).__name__}: {exc}".splitlines()[0]
            found.append(PluginInfo(ep.name, kind, dist, version, ep.value,
                                    cls if error is None else None, error))
    return tuple(sorted(found, key=lambda info: (info.kind, info.name)))


def load_plugin(kind: str, name: str, where: str) -> type:
    """The class of plugin ``name`` of ``kind``, or a UserError naming the choices.

    Parameters
    ----------
    kind : {"controller", "friction"}
    name : str
        Entry-point name, as written in the experiment file.
    where : str
        Where the name came from (file and key), for the message.
    """
    infos = [info for info in discover() if info.kind == kind]
    for info in infos:
        if info.name == name:
            if info.cls is None:
                raise UserError(f"{where}: {kind} plugin {name!r} is broken: {info.error}")
            return info.cls
    working = ", ".join(info.name for info in infos if info.cls is not None) or "none"
    raise UserError(f"{where}: unknown {kind} {name!r}; installed: {working} "
                    "(see `ehcli plugins`)")
