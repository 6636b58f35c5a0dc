"""Controllers and friction models found through entry points, checked as they load.

Groups ``ehcli.controllers`` and ``ehcli.friction``; the entry point's name is
the name used in experiment files. Our own plugins are registered the same
way as anyone else's (``plugins/ehcli-builtin``). Each plugin is checked when
it is discovered, against the contract of ``ehcli.api`` (a subclass of
Controller or FrictionModel, ``api_version`` by the rules of
:mod:`ehcli.plugin.versions`, ``Params`` a pydantic model, ``step``
overridden with the contract's arity, a friction ``kernel`` compiled with the
exact signature, a sane ``n_states``), then built with its default parameters
for two cases and stepped once on nominal inputs. A plugin that fails to
import or any check is listed as broken, with a one-line reason, and the
others keep working.

Two distributions offering one name of one kind are both listed as a
conflict, and the bare name is refused until one is chosen: ``dist:name``
(``friction.model = "my-dist:none"``) or a ``prefer`` list of distributions.

Classes can also be registered without installing them, for a plugin's tests:
:func:`registered_plugins` (in this process, and through :data:`ENV_PLUGINS`
in the processes it starts); a registered name hides an installed one.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import io
import re
import sys
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import cache
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path
from typing import Literal, cast, overload

import numpy as np
from pydantic import BaseModel

from ehcli.errors import UserError, did_you_mean
from ehcli.plugin.contracts import (
    Controller,
    FrictionModel,
    Signal,
    friction_kernel_signature,
)
from ehcli.plugin.lazy_numba import LazyCFunc
from ehcli.plugin.smoke import one_line, smoke_problem
from ehcli.plugin.versions import api_version_problem

__all__ = [
    "ENV_PLUGINS",
    "GROUPS",
    "RegisteredPlugin",
    "PluginInfo",
    "contract_problem",
    "discover",
    "load_plugin",
    "normalize_distribution",
    "plugins_named",
    "registered_plugins",
    "resolve_plugin",
    "split_name",
]

#: Kind of plugin -> entry-point group.
GROUPS: dict[str, str] = {"controller": "ehcli.controllers", "friction": "ehcli.friction"}

#: Kind of plugin -> the contract's base class.
BASES: dict[str, type] = {"controller": Controller, "friction": FrictionModel}


@dataclass(frozen=True)
class PluginInfo:
    """One registered plugin: loaded, broken, or in conflict with another distribution's.

    Attributes
    ----------
    name, kind : str
        Entry-point name (as in experiment files) and ``"controller"`` or ``"friction"``.
    distribution, version : str
        The distribution that registers it, and its version.
    target : str
        The entry point's ``module:attribute``.
    cls : type of Controller or FrictionModel, or None
        The plugin class, a subclass of the kind's base (None when broken).
    error : str or None
        Why it is broken (one line), else None.
    conflicts : tuple of str
        The other distributions that offer the same name of the same kind.
    note : str or None
        Something worth knowing that does not break it (a smoke step skipped).
    api_version : str or None
        The ``api_version`` the class declares (also when broken; None: undeclared
        or no class).
    """

    name: str
    kind: str
    distribution: str
    version: str
    target: str
    cls: type[Controller] | type[FrictionModel] | None = None
    error: str | None = None
    conflicts: tuple[str, ...] = ()
    note: str | None = None
    api_version: str | None = None

    @property
    def status(self) -> str:
        """``"broken"`` (error), ``"conflict"`` (another distribution has the name) or ``"ok"``."""
        if self.error is not None:
            return "broken"
        return "conflict" if self.conflicts else "ok"

    @property
    def qualified_name(self) -> str:
        """``distribution:name``, the spelling that picks this one among conflicting ones."""
        return f"{self.distribution}:{self.name}"


def normalize_distribution(distribution: str) -> str:
    """A distribution name as packaging compares them (PEP 503)."""
    return re.sub(r"[-_.]+", "-", distribution).lower()


def split_name(name: str) -> tuple[str | None, str]:
    """``"dist:name"`` -> ``("dist", "name")``; a bare ``"name"`` -> ``(None, "name")``."""
    distribution, colon, bare = name.partition(":")
    return (distribution.strip(), bare.strip()) if colon else (None, name)


def _declared_signals_problem(cls: type, attribute: str) -> str | None:
    declared = getattr(cls, attribute, None)
    if not isinstance(declared, dict):
        return f"{attribute} must be a dict of names to ehcli.api.Signal, not {declared!r}"
    for name, signal in declared.items():
        if not (isinstance(name, str) and name.isidentifier()):
            return f"{attribute} has the name {name!r}; names must be identifiers"
        if not isinstance(signal, Signal):
            return (
                f"{attribute}[{name!r}] is {type(signal).__name__}, not an "
                "ehcli.api.Signal(unit, group, label)"
            )
    return None


def _step_problem(cls: type[Controller]) -> str | None:
    if cls.step is Controller.step:
        return (
            "does not override step(t, meas, ref): Controller.step only raises NotImplementedError"
        )
    raw = inspect.getattr_static(cls, "step")
    step = cls.step
    if not callable(step):
        return "step is not a method"
    try:
        signature = inspect.signature(step)
    except (TypeError, ValueError):
        return None  # a builtin or C method: nothing to inspect
    args = (
        (0.0, None, None)
        if isinstance(raw, staticmethod | classmethod)
        else (None, 0.0, None, None)
    )
    try:
        signature.bind(*args)
    except TypeError:
        shown = str(signature).replace("(self, ", "(", 1).replace("(self)", "()", 1)
        return f"step{shown} does not take the contract's (t, meas, ref)"
    return None


def _kernel_problem(cls: type[FrictionModel]) -> str | None:
    """What is wrong with the kernel as declared (nothing compiled: _kernel_compile_problem)."""
    kernel = getattr(cls, "kernel", None)
    if kernel is None:
        return "has no kernel: set kernel to a function decorated with ehcli.api.friction_kernel"
    if isinstance(kernel, LazyCFunc):
        return None  # friction_kernel's: the contract's signature, compiled on first use
    numba = sys.modules.get("numba")  # a numba cfunc exists only once numba is imported
    if numba is None or not isinstance(kernel, numba.core.ccallback.CFunc):
        what = "a plain Python function" if inspect.isfunction(kernel) else type(kernel).__name__
        return f"kernel is {what}, not a numba cfunc: decorate it with ehcli.api.friction_kernel"
    signature = getattr(kernel, "_sig", None)  # numba's CFunc keeps its signature there
    if signature != friction_kernel_signature():
        return (
            f"kernel is a cfunc of signature {signature}, not the contract's "
            f"{friction_kernel_signature()}: decorate it with ehcli.api.friction_kernel"
        )
    if not kernel.address:
        return "kernel is a cfunc that was never compiled (no address)"
    return None


def _kernel_compile_problem(cls: type[FrictionModel]) -> str | None:
    """Why the kernel does not compile (numba's first line), or None."""
    kernel = getattr(cls, "kernel", None)
    if not isinstance(kernel, LazyCFunc):
        return None  # compiled already, and checked by _kernel_problem
    try:
        _ = kernel.address  # compiles it, or loads it from numba's cache
    except Exception as exc:
        return f"kernel does not compile: {one_line(exc)}"
    return None


def _n_states_problem(cls: type[FrictionModel]) -> str | None:
    n_states = cls.n_states
    if isinstance(n_states, bool) or not isinstance(n_states, int | np.integer) or n_states < 0:
        return f"n_states must be a non-negative int, not {n_states!r}"
    declared = getattr(cls, "STATES", {})
    if isinstance(declared, dict) and len(declared) not in (0, n_states):
        return f"declares {len(declared)} STATES but n_states = {n_states}"
    return None


def contract_problem(kind: str, cls: object) -> str | None:
    """What is wrong with a plugin class by its declarations alone, or None.

    Parameters
    ----------
    kind : {"controller", "friction"}
    cls : object
        What the entry point gave.
    """
    if not isinstance(cls, type):
        return f"entry point gives {type(cls).__name__}, not a class"
    base = BASES[kind]
    if not issubclass(cls, base):
        return f"is not a subclass of ehcli.api.{base.__name__}"
    problem = api_version_problem(getattr(cls, "api_version", None))
    if problem:
        return problem
    params = getattr(cls, "Params", None)
    if not (isinstance(params, type) and issubclass(params, BaseModel)):
        return "has no Params (a pydantic model of its parameters, from ehcli.api.PluginParams)"
    if kind == "controller":
        controller = cast(type[Controller], cls)
        return _step_problem(controller) or _declared_signals_problem(cls, "SIGNALS")
    if not callable(getattr(cls, "estimate", None)):
        return "has no estimate(v) method"
    model = cast(type[FrictionModel], cls)
    return (
        _kernel_problem(model)
        or _n_states_problem(model)
        or _declared_signals_problem(cls, "STATES")
    )


#: The environment variable naming plugins to load without installing them,
#: ``KIND:NAME=MODULE:ATTR`` separated by commas (what :func:`registered_plugins`
#: sets for the processes a test starts).
ENV_PLUGINS = "EHCLI_PLUGINS"


@dataclass(frozen=True)
class _Distribution:
    name: str
    version: str


@dataclass(frozen=True)
class RegisteredPlugin:
    """A plugin registered without an installed entry point: in this process, or by
    :data:`ENV_PLUGINS`. Quacks like an entry point for :func:`_load`."""

    name: str
    value: str  # module:attribute
    dist: _Distribution
    cls: object = None  # the class itself (registered in this process), else imported from value

    def load(self) -> object:
        """The class: as registered, or imported from ``value``."""
        if self.cls is not None:
            return self.cls
        return EntryPoint(self.name, self.value, "ehcli").load()


#: (kind, name) -> the plugin registered in this process (:func:`registered_plugins`).
_REGISTERED: dict[tuple[str, str], RegisteredPlugin] = {}


@cache
def _distribution_of(module: str) -> _Distribution:
    """The installed distribution holding ``module``, else its top-level package's name."""
    from importlib.metadata import PackageNotFoundError, packages_distributions, version

    top = module.split(".")[0]
    for name in sorted(packages_distributions().get(top, [])):
        try:
            return _Distribution(name, version(name))
        except PackageNotFoundError:  # pragma: no cover (listed, then gone)
            continue
    return _Distribution(top, "not installed")


_ENV_ENTRY = re.compile(r"^(?P<kind>[a-z]+):(?P<name>[^:=,\s]+)\s*=\s*(?P<value>[\w.]+:[\w.]+)$")


def _environment_plugins() -> dict[tuple[str, str], RegisteredPlugin]:
    """The plugins :data:`ENV_PLUGINS` names, or a UserError for an entry it cannot read."""
    import os

    found = {}
    for entry in os.environ.get(ENV_PLUGINS, "").split(","):
        entry = entry.strip()
        if not entry:
            continue
        match = _ENV_ENTRY.match(entry)
        if match is None or match["kind"] not in GROUPS:
            raise UserError(
                f"{ENV_PLUGINS}: {entry[:80]!r}: expected KIND:NAME=MODULE:CLASS with KIND "
                "controller or friction, e.g. friction:my-dahl=my_package.dahl:Dahl"
            )
        value = match["value"]
        found[match["kind"], match["name"]] = RegisteredPlugin(
            match["name"], value, _distribution_of(value.split(":")[0])
        )
    return found


@cache
def _entry_points() -> tuple[tuple[str, EntryPoint | RegisteredPlugin], ...]:
    """Every plugin source of both kinds, none loaded: the registered ones, and the
    installed entry points of any other name (a registered name shadows them)."""
    registered = {**_environment_plugins(), **_REGISTERED}
    installed = entry_points()  # one scan of the installed distributions for both groups
    return tuple((kind, plugin) for (kind, _), plugin in registered.items()) + tuple(
        (kind, ep)
        for kind, group in GROUPS.items()
        for ep in installed.select(group=group)
        if (kind, ep.name) not in registered
    )


def _forget() -> None:
    """Drop what discovery cached: the registered plugins changed."""
    for cached in (_entry_points, _offering, discover):
        cached.cache_clear()


@cache
def _load(kind: str, ep: EntryPoint | RegisteredPlugin, smoke: bool = True) -> PluginInfo:
    """One entry point loaded and checked: its contract, and a smoke step unless ``smoke``
    is False (the kernel is not compiled: see :func:`discover`)."""
    dist = ep.dist.name if ep.dist is not None else "?"
    version = ep.dist.version if ep.dist is not None else "?"
    cls, error, note, api_version = None, None, None, None
    try:
        with contextlib.redirect_stdout(io.StringIO()):  # a print at import: not in --json
            cls = ep.load()
        declared = getattr(cls, "api_version", None)
        api_version = None if declared is None else str(declared)
        error = contract_problem(kind, cls)
        if error is None and smoke:
            error, note = smoke_problem(kind, cls)
    except Exception as exc:  # a broken plugin must not break the others
        error = one_line(exc)
    return PluginInfo(
        ep.name,
        kind,
        dist,
        version,
        ep.value,
        # contract_problem passed: a subclass of the kind's base
        cast(type[Controller] | type[FrictionModel], cls) if error is None else None,
        error,
        (),
        note,
        api_version,
    )


def _with_conflicts(
    found: list[PluginInfo], offering: dict[tuple[str, str], list[str]]
) -> list[PluginInfo]:
    """Each plugin with the other distributions that offer its name."""
    resolved = []
    for info in found:
        others = tuple(
            sorted(d for d in offering.get((info.kind, info.name), []) if d != info.distribution)
        )
        resolved.append(dataclasses.replace(info, conflicts=others) if others else info)
    return resolved


@cache
def _offering() -> dict[tuple[str, str], list[str]]:
    """(kind, name) -> the distributions that register it, for names registered twice or more.

    From the entry points alone; a distribution's name is read from its
    metadata (slow: a parse per distribution) only for a name offered twice.
    """
    counts: dict[tuple[str, str], int] = {}
    for kind, ep in _entry_points():
        counts[kind, ep.name] = counts.get((kind, ep.name), 0) + 1
    offering: dict[tuple[str, str], list[str]] = {}
    for kind, ep in _entry_points():
        if counts[kind, ep.name] > 1:
            offering.setdefault((kind, ep.name), []).append(ep.dist.name if ep.dist else "?")
    return offering


@cache
def discover(full: bool = True) -> tuple[PluginInfo, ...]:
    """Every registered plugin of both kinds, checked, sorted by kind, name and distribution.

    Parameters
    ----------
    full : bool
        Also run each plugin's smoke step and compile each friction kernel (or
        load it from numba's cache), so that one that fails either is listed
        as broken; this imports numba. False: the declarations alone (what
        ``ehcli schema`` needs, in a fraction of the time).
    """
    found = [_checked(kind, ep, full) for kind, ep in _entry_points()]
    resolved = _with_conflicts(found, _offering())
    return tuple(sorted(resolved, key=lambda i: (i.kind, i.name, i.distribution)))


def _checked(kind: str, ep: EntryPoint | RegisteredPlugin, full: bool) -> PluginInfo:
    """:func:`_load`, and with ``full`` a friction kernel compiled (or loaded from cache)."""
    info = _load(kind, ep, full)
    if full and info.kind == "friction" and info.cls is not None:
        problem = _kernel_compile_problem(cast(type[FrictionModel], info.cls))
        if problem is not None:
            info = dataclasses.replace(info, cls=None, error=problem)
    return info


def plugins_named(name: str, kind: str | None = None) -> list[PluginInfo]:
    """The plugins registered as bare ``name`` (of ``kind``, or both), checked as
    :func:`discover` checks them, sorted by kind and distribution; no other plugin
    is imported."""
    found = [
        _checked(k, ep, True)
        for k, ep in _entry_points()
        if ep.name == name and (kind is None or k == kind)
    ]
    return sorted(_with_conflicts(found, _offering()), key=lambda i: (i.kind, i.distribution))


def _named(kind: str, name: str, smoke: bool = True) -> list[PluginInfo]:
    """The plugins of ``kind`` registered as ``name``, loaded (no other plugin is imported)."""
    found = [_load(k, ep, smoke) for k, ep in _entry_points() if k == kind and ep.name == name]
    return sorted(_with_conflicts(found, _offering()), key=lambda info: info.distribution)


def _installed_names(kind: str) -> str:
    """The working plugins of ``kind``, for a message (this loads them all)."""
    infos = [info for info in discover(full=False) if info.kind == kind]
    names = {i.name if i.status != "conflict" else i.qualified_name for i in infos if i.cls}
    return ", ".join(sorted(names)) or "none"


def resolve_plugin(
    kind: str,
    name: str,
    where: str = "load_plugin",
    prefer: Sequence[str] = (),
    *,
    smoke: bool = True,
) -> PluginInfo:
    """The registered plugin that ``name`` means, or a UserError that says how to choose.

    Parameters
    ----------
    kind : {"controller", "friction"}
    name : str
        Entry-point name as written in the experiment file, or
        ``"distribution:name"`` to pick one distribution's.
    where : str
        Where the name came from (file and key), for the message.
    prefer : sequence of str
        Distribution names, first wins, for a name that several distributions
        offer (ignored when the name is qualified or unique).
    smoke : bool
        Run the plugin's smoke step (once a process), so that a broken one is
        refused here; False for what needs its declarations alone (units,
        signals: a reader of stored runs), which then imports no numba (a
        built-in's step runs its compiled kernel).

    Returns
    -------
    PluginInfo
        With ``cls``, ``distribution``, ``version`` and ``name`` of the one to run.
    """
    distribution, bare = split_name(name)
    offered = _named(kind, bare, smoke)
    if not offered:
        installed = _installed_names(kind)
        hint = did_you_mean(bare, installed.split(", "))
        raise UserError(
            f"{where}: unknown {kind} {bare!r}{hint}; installed: {installed} (see `ehcli plugins`)"
        )
    if distribution is not None:
        wanted = normalize_distribution(distribution)
        chosen = [i for i in offered if normalize_distribution(i.distribution) == wanted]
        if not chosen:
            dists = ", ".join(i.distribution for i in offered)
            raise UserError(
                f"{where}: distribution {distribution!r} offers no {kind} "
                f"{bare!r}; it is offered by {dists}"
            )
        info = chosen[0]
    elif len(offered) > 1:
        ranked = [
            i
            for p in prefer
            for i in offered
            if normalize_distribution(i.distribution) == normalize_distribution(p)
        ]
        if not ranked:
            dists = ", ".join(i.distribution for i in offered)
            example = next((i for i in offered if i.distribution != "ehcli"), offered[0])
            raise UserError(
                f"{where}: {kind} {bare!r} is offered by several distributions ({dists}); "
                f"choose one by writing its distribution before the name, e.g. "
                f'{kind}.model = "{example.distribution}:{bare}", or by a prefer list of '
                "distributions (first wins)"
            )
        info = ranked[0]
    else:
        info = offered[0]
    if info.cls is None:
        raise UserError(
            f"{where}: {kind} plugin {name!r} ({info.distribution}) is broken: {info.error}"
        )
    return info


@overload
def load_plugin(
    kind: Literal["controller"],
    name: str,
    where: str = ...,
    prefer: Sequence[str] = (),
    *,
    smoke: bool = ...,
) -> type[Controller]: ...


@overload
def load_plugin(
    kind: Literal["friction"],
    name: str,
    where: str = ...,
    prefer: Sequence[str] = (),
    *,
    smoke: bool = ...,
) -> type[FrictionModel]: ...


@overload
def load_plugin(
    kind: str,
    name: str,
    where: str = ...,
    prefer: Sequence[str] = (),
    *,
    smoke: bool = ...,
) -> type[Controller] | type[FrictionModel]: ...


def load_plugin(
    kind: str,
    name: str,
    where: str = "load_plugin",
    prefer: Sequence[str] = (),
    *,
    smoke: bool = True,
) -> type[Controller] | type[FrictionModel]:
    """The class of plugin ``name`` of ``kind``, or a UserError naming the choices.

    ``where`` says where the name came from, for the message (a file and key).

    ``name`` may be ``"distribution:name"``; ``prefer`` chooses among
    distributions that offer the same name; ``smoke`` as :func:`resolve_plugin`'s.
    A controller is a subclass of :class:`Controller`, a friction model of
    :class:`FrictionModel`.
    """
    cls = resolve_plugin(kind, name, where, prefer, smoke=smoke).cls
    assert cls is not None  # resolve_plugin refuses a broken plugin
    return cls


def _kind_of(cls: object) -> str:
    for kind, base in BASES.items():
        if isinstance(cls, type) and issubclass(cls, base):
            return kind
    raise TypeError(f"{cls!r} is neither an ehcli.api.Controller nor a FrictionModel subclass")


def _import_path(cls: type) -> str | None:
    """``module:qualname`` that imports ``cls`` in another process, or None (a local class)."""
    module = sys.modules.get(cls.__module__)
    if module is None or cls.__module__ == "__main__" or "<locals>" in cls.__qualname__:
        return None
    found: object = module
    for part in cls.__qualname__.split("."):
        found = getattr(found, part, None)
    return f"{cls.__module__}:{cls.__qualname__}" if found is cls else None


def _import_root(module: str) -> str | None:
    """The folder ``module``'s top-level package was imported from, unless a child
    process finds it anyway (site-packages)."""
    import site
    import sysconfig

    top = sys.modules.get(module.split(".")[0])
    location = getattr(top, "__file__", None)
    if location is None:
        return None
    path = Path(location).resolve().parent
    root = path.parent if Path(location).name == "__init__.py" else path
    sites = {Path(p).resolve() for p in (*site.getsitepackages(), site.getusersitepackages())}
    sites |= {Path(sysconfig.get_paths()[k]).resolve() for k in ("purelib", "platlib")}
    return None if root in sites else str(root)


@contextlib.contextmanager
def registered_plugins(plugins: Mapping[str, type]) -> Iterator[None]:
    """Register plugin classes under names for the duration, as if installed.

    For a plugin's tests without installing it (like pytest's ``-p``): inside
    the ``with``, ``load_plugin``, experiment files and ``ehcli`` commands run
    in this process see each class under its name, checked as any installed
    plugin is; a registered name hides an installed plugin of that name and
    kind. Processes started inside (``subprocess`` running ``ehcli``, ``--jobs``
    workers) see them too, through the ``EHCLI_PLUGINS`` environment variable
    and ``PYTHONPATH``, which are set for the duration; that takes a class its
    module can import (not one defined inside a function).

    Parameters
    ----------
    plugins : mapping of str to type
        Name (as experiment files write it) -> a subclass of
        :class:`~ehcli.api.Controller` or :class:`~ehcli.api.FrictionModel`
        (its kind).

    Examples
    --------
    >>> with registered_plugins({"my-law": MyLaw}):  # doctest: +SKIP
    ...     subprocess.run(["ehcli", "plugins", "check", "my-law"], check=True)
    """
    import os

    added: dict[tuple[str, str], RegisteredPlugin] = {}
    exported, roots = [], []
    for name, cls in plugins.items():
        if not isinstance(name, str) or not re.fullmatch(r"[^:=,\s]+", name):
            raise ValueError(f"plugin name {name!r}: a name without ':', '=', ',' or spaces")
        kind = _kind_of(cls)
        target = _import_path(cls)
        added[kind, name] = RegisteredPlugin(
            name,
            target or f"{cls.__module__}:{cls.__qualname__}",
            _distribution_of(cls.__module__),
            cls,
        )
        if target is not None:
            exported.append(f"{kind}:{name}={target}")
            root = _import_root(cls.__module__)
            if root is not None and root not in roots:
                roots.append(root)
    saved = {key: os.environ.get(key) for key in (ENV_PLUGINS, "PYTHONPATH")}
    previous = dict(_REGISTERED)
    try:
        if exported:
            os.environ[ENV_PLUGINS] = ",".join(filter(None, [*exported, saved[ENV_PLUGINS]]))
        paths = [r for r in roots if r not in (saved["PYTHONPATH"] or "").split(os.pathsep)]
        if paths:
            os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [*paths, saved["PYTHONPATH"]]))
        _REGISTERED.update(added)
        _forget()
        yield
    finally:
        _REGISTERED.clear()
        _REGISTERED.update(previous)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        _forget()
