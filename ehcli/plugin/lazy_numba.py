"""Numba compiled on first use, so that importing a plugin imports no numba.

``import numba`` alone takes about half a second, more than everything else
``ehcli validate`` does. Plugins decorate their kernels and the shared laws
at import; the decorators here only record the function, and numba is
imported and the function compiled (or loaded from numba's cache) when the
plant first needs it, or Python first calls it:

- :class:`LazyJit`: ``numba.njit`` on first call. Other numba functions may
  call it: once numba is imported, its type is that of the real dispatcher
  (:func:`ensure_numba` registers it), so a kernel compiled later calls the
  compiled function.
- :class:`LazyCFunc`: ``numba.cfunc`` of a fixed signature, compiled on first
  use of its ``address`` (what the plant's loop takes) or a call.
- :class:`LazyIntrinsic`: a numba intrinsic built by a factory on first use.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["LazyCFunc", "LazyIntrinsic", "LazyJit", "ensure_numba", "lazy_njit"]

_registered = False


def ensure_numba() -> None:
    """Import numba and teach it the type of a :class:`LazyJit` (once per process)."""
    global _registered
    if _registered:
        return
    from numba.core.registry import cpu_target
    from numba.core.typing.typeof import typeof_impl

    @typeof_impl.register(LazyJit)
    def _typeof_lazy(value: LazyJit, context: Any) -> Any:
        # a global LazyJit in a function numba compiles is what it stands for
        # (a dispatcher, or an intrinsic, whose typing the context registers)
        compiled = value.dispatcher
        typing = cpu_target.typing_context
        typing.refresh()
        return typing.resolve_value_type(compiled)

    _registered = True


class _Lazy:
    """A function kept for numba to compile later, under its own name and docstring."""

    def __init__(self, function: Callable[..., Any], options: dict[str, Any]) -> None:
        self.py_func = function
        self.options = options
        self.__doc__ = function.__doc__
        self.__name__ = self.__qualname__ = function.__name__
        self.__module__ = function.__module__
        self.__wrapped__ = function


class LazyJit(_Lazy):
    """A function that becomes ``numba.njit(**options)(function)`` on first use.

    Parameters
    ----------
    function : callable
        Numba-compilable Python function.
    **options
        ``numba.njit`` options (``cache``, ``inline``, ...).
    """

    def __init__(self, function: Callable[..., Any], **options: Any) -> None:
        super().__init__(function, options)
        self._dispatcher: Any = None

    @property
    def dispatcher(self) -> Any:
        """The numba dispatcher (compiled for each argument type as it is called)."""
        if self._dispatcher is None:
            ensure_numba()
            import numba

            self._dispatcher = numba.njit(**self.options)(self.py_func)
        return self._dispatcher

    def __call__(self, *args: Any) -> Any:
        return self.dispatcher(*args)

    def __repr__(self) -> str:
        return f"<lazily compiled numba function {self.__module__}.{self.__name__}>"


def lazy_njit(**options: Any) -> Callable[[Callable[..., Any]], LazyJit]:
    """Decorator: ``@lazy_njit(cache=True)`` is ``@numba.njit(cache=True)`` on first use."""

    def decorate(function: Callable[..., Any]) -> LazyJit:
        return LazyJit(function, **options)

    return decorate


class LazyCFunc(_Lazy):
    """A ``numba.cfunc`` of ``signature()`` compiled on first use.

    Parameters
    ----------
    function : callable
        Numba-compilable Python function.
    signature : callable
        Returns the numba signature (built only when compiling, with numba).
    **options
        ``numba.cfunc`` options (``cache``).
    """

    def __init__(
        self, function: Callable[..., Any], signature: Callable[[], Any], **options: Any
    ) -> None:
        super().__init__(function, options)
        self._signature = signature
        self._cfunc: Any = None

    @property
    def compiled(self) -> Any:
        """The ``numba.core.ccallback.CFunc`` (compiled, or loaded from numba's cache)."""
        if self._cfunc is None:
            ensure_numba()
            import numba

            self._cfunc = numba.cfunc(self._signature(), **self.options)(self.py_func)
        return self._cfunc

    @property
    def address(self) -> int:
        """The compiled function's address, for the plant's loop."""
        return int(self.compiled.address)

    @property
    def ctypes(self) -> Any:
        """The compiled function as a ctypes function."""
        return self.compiled.ctypes

    @property
    def signature(self) -> Any:
        """Its numba signature."""
        return self._signature()

    def __call__(self, *args: Any) -> Any:
        return self.compiled(*args)

    def __repr__(self) -> str:
        return f"<lazily compiled numba cfunc {self.__module__}.{self.__name__}>"


class LazyIntrinsic(LazyJit):
    """A numba intrinsic that ``factory()`` builds (importing numba) on first use.

    Parameters
    ----------
    factory : callable
        Returns the ``numba.extending.intrinsic``; its name and docstring are this one's.
    """

    def __init__(self, factory: Callable[[], Any]) -> None:
        super().__init__(factory)
        self._factory = factory

    @property
    def dispatcher(self) -> Any:
        """The intrinsic (only numba-compiled code calls it)."""
        if self._dispatcher is None:
            ensure_numba()
            self._dispatcher = self._factory()
        return self._dispatcher
