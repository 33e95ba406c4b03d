"""Compiled kernels: numba's ``njit``, imported and compiled on a kernel's first call.

The estimators' O(n) loops over pieces, windows and sections are small (a few flops per
piece), so in numpy their cost is the fixed cost of each array call: ~100 calls of ~1 µs for a
32-piece rod.  Written as plain loops and compiled, they take a few µs.  ``import ds2f_opt``
stays light: numba is imported only when a kernel first runs, and compiled machine code is
cached on disk (``cache=True``: next to the module, or numba's user cache directory), so only
the first call after an install or a change of the module pays the compilation (~1 s per
kernel).

A kernel may call other kernels of its own module (they are compiled first and bound in its
globals); ``kernel.py_func`` is the plain Python function.  Once compiled, a kernel's module
name is bound to numba's dispatcher itself (a lazy initialisation: the same function, without
the wrapper's call), which also has ``py_func``.

numba keys its disk cache on the kernel's code and its module file's time stamp, not on the
compile options below: after changing those, delete the ``*.nbi``/``*.nbc`` files in
``__pycache__`` (an installed new version has new files, so users never see stale code).
"""

from __future__ import annotations

import types
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["kernel"]

F = TypeVar("F", bound=Callable[..., Any])


class _Kernel:
    """A function compiled by ``numba.njit`` on its first call (see the module docstring)."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.py_func = fn
        self.__wrapped__ = fn
        self.__name__ = fn.__name__
        self.__qualname__ = fn.__qualname__
        self.__doc__ = fn.__doc__
        self._compiled: Callable[..., Any] | None = None

    def compiled(self) -> Callable[..., Any]:
        """The numba dispatcher (compiling this kernel and the kernels it calls)."""
        if self._compiled is None:
            import numba

            fn = self.py_func
            deps = {
                name: fn.__globals__[name].compiled()
                for name in fn.__code__.co_names
                if isinstance(fn.__globals__.get(name), _Kernel)
            }
            if deps:
                # The same code with the dispatchers of the kernels it calls in its globals.
                glob = {**fn.__globals__, **deps}
                bound = types.FunctionType(
                    fn.__code__, glob, fn.__name__, fn.__defaults__, fn.__closure__
                )
                bound.__qualname__, bound.__module__ = fn.__qualname__, fn.__module__
                bound.__doc__ = fn.__doc__
                fn = bound
            # error_model="numpy": a division by zero gives inf/NaN as in numpy (the callers'
            # checks see it) instead of raising from inside the loop; IEEE arithmetic as
            # written (no fastmath).
            options = {"nogil": True, "error_model": "numpy"}
            try:
                self._compiled = numba.njit(cache=True, **options)(fn)
            except RuntimeError:  # no writable cache location: compile for this process
                self._compiled = numba.njit(**options)(fn)
            # Calls from the kernel's module go to the dispatcher directly from now on (its
            # name is looked up per call); the dispatcher is the same function, compiled.
            module = self.py_func.__globals__
            if module.get(self.__name__) is self:
                module[self.__name__] = self._compiled
        return self._compiled

    def __call__(self, *args: Any) -> Any:
        compiled = self._compiled
        if compiled is None:
            compiled = self.compiled()
        return compiled(*args)


def kernel(fn: F) -> F:
    """Compile ``fn`` with ``numba.njit(cache=True)`` on its first call.

    Parameters
    ----------
    fn : callable
        Arrays and scalars in, arrays and scalars out, in numba's nopython subset; it may call
        other kernels of its module.

    Returns
    -------
    callable
        Same signature; ``.py_func`` is ``fn`` itself.
    """
    return _Kernel(fn)  # type: ignore[return-value]
