"""Numba plumbing: friction kernels and controller steps called through their
addresses, entry points bound once."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from numba.core.dispatcher import Dispatcher

from ehcli.plugin.compiled import address_intrinsic, controller_kernel_signature
from ehcli.plugin.contracts import friction_kernel_signature

__all__ = ["bound_entry_point", "controller_from_address", "is_cached", "kernel_from_address"]


#: The friction kernel at ``address`` (a cfunc's ``.address``) as a callable.
#:
#: The loop takes the kernel as a plain integer: numba then neither types nor
#: unboxes a function object on each call (about 10 µs a call, more than a
#: period of the plant for one case), and the loop compiles, and caches, once
#: for every friction model. The address must be a cfunc of
#: :func:`~ehcli.plugin.contracts.friction_kernel_signature`.
kernel_from_address = address_intrinsic(friction_kernel_signature)()

#: The compiled controller step at ``address`` (a cfunc of
#: :func:`~ehcli.plugin.compiled.controller_kernel_signature`), likewise.
controller_from_address = address_intrinsic(controller_kernel_signature)()


def bound_entry_point(dispatcher: Dispatcher[Any], *args: object) -> Callable[..., Any]:
    """Call a numba dispatcher once and return its compiled entry point for these types.

    Calling the entry point directly skips numba's per-call type resolution,
    which for a cfunc argument costs about 10 µs: more than one period of the
    plant itself for a single case. Later calls must pass arguments of the
    same types.
    """
    dispatcher(*args)
    signature = tuple(dispatcher.typeof_pyval(arg) for arg in args)
    # numba builds CompileResult as a namedtuple from a list of fields, which mypy cannot read
    return dispatcher.overloads[signature].entry_point  # type: ignore[attr-defined]


def is_cached(dispatcher: Dispatcher[Any]) -> bool:
    """Whether numba's on-disk cache holds ``dispatcher`` compiled for this source and CPU.

    False on a first run (a fresh clone, the source changed since, another
    CPU): its first call then compiles, which for the compiled loop takes
    half a minute. Read from the cache's index (numba's private layout; when
    it cannot be read, True: nothing is said rather than something wrong).
    """
    try:
        index = dispatcher._cache._cache_file._load_index()  # type: ignore[attr-defined]
        magic = dispatcher.targetctx.codegen().magic_tuple()  # type: ignore[attr-defined]
    except Exception:  # noqa: BLE001 -- another numba's layout: cannot tell
        return True
    return any(key[1] == magic for key in index)
