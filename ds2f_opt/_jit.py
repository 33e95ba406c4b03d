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

The first kernel of a process that finds no disk cache (the index file numba would read) prints
one line on stderr, :data:`COMPILE_MESSAGE`, before it compiles: the ~10 s of the first
estimate after an install are otherwise a silent hang.  Once per process (a module flag: the
only state here, and it is about the terminal, not about any estimate); no logging handler
and no warning (a test run that turns warnings into errors must not fail on a cold cache).

numba keys its disk cache on the kernel's code and its module file's time stamp, not on the
compile options below: after changing those, delete the ``*.nbi``/``*.nbc`` files in
``__pycache__`` (an installed new version has new files, so users never see stale code).
"""

from __future__ import annotations

import os
import sys
import types
from collections.abc import Callable
from typing import Any, TypeVar

import numpy as np

__all__ = ["COMPILE_MESSAGE", "kernel", "readonly", "ready"]

#: The line printed on stderr when the first kernel of a process compiles without a disk cache.
COMPILE_MESSAGE = (
    "ds2f_opt: compiling the estimators' kernels once (~10 s; cached on disk for later runs) ..."
)

#: Whether this process printed :data:`COMPILE_MESSAGE` already.
_announced = False


def _cache_is_cold(dispatcher: Any) -> bool:
    """Whether numba has no disk-cache index for this dispatcher (its compiled code is not on
    disk: the first run after an install or a change of the module).  False when it cannot
    tell (numba internals changed, caching off)."""
    try:
        index = dispatcher._cache._cache_file._index_path
    except AttributeError:
        return False
    return not os.path.exists(index)


def _announce(dispatcher: Any) -> None:
    """Print :data:`COMPILE_MESSAGE` once per process, when ``dispatcher`` will compile."""
    global _announced
    if _announced or not _cache_is_cold(dispatcher):
        return
    _announced = True
    try:
        sys.stderr.write(COMPILE_MESSAGE + "\n")
        sys.stderr.flush()
    except (OSError, ValueError, AttributeError):  # no usable stderr: stay silent
        pass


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
            else:
                _announce(self._compiled)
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


def ready(k: Any) -> bool:
    """Whether calling kernel ``k`` (a :func:`kernel` or its dispatcher) runs without a long
    compilation: it is compiled in this process already, or its machine code is in numba's
    disk cache (loaded in milliseconds).  True also when caching is off (nothing to wait
    for: it compiles on its call either way).  Imports numba, compiles nothing."""
    dispatcher = k.compiled() if isinstance(k, _Kernel) else k
    return bool(dispatcher.overloads) or not _cache_is_cold(dispatcher)


def readonly(a: Any) -> Any:
    """``a`` as a C-contiguous float64 array that is read-only (a view when it is one already).

    numba compiles a kernel once per argument type, and a read-only array is another type
    than a writeable one: passing the same argument read-only from every caller (the
    problem's arrays are read-only, solved ones are not) saves a compilation on a cold cache.
    """
    if (
        type(a) is np.ndarray
        and a.dtype == np.float64
        and not a.flags.writeable
        and a.flags.c_contiguous
    ):
        return a  # already what the kernels get (the problem's own arrays): no new view
    v = np.ascontiguousarray(a, dtype=np.float64).view()
    v.setflags(write=False)
    return v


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
