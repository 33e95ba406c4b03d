"""Compiled kernels: numba's ``njit``, imported and compiled on a kernel's first call.

The estimators' O(n) loops over pieces, windows and sections are small (a few flops per
piece), so in numpy their cost is the fixed cost of each array call: ~100 calls of ~1 µs for a
32-piece rod.  Written as plain loops and compiled, they take a few µs.  ``import ds2f_opt``
stays light: numba is imported only when a kernel first runs, and compiled machine code is
cached on disk (``cache=True``: next to the module, or numba's user cache directory), so only
the first call after an install or a change of the module pays the compilation (~1 s per
kernel).

A kernel is self-contained (it calls no other kernel): the lazy wrapper is not visible to
numba's compiler.  ``kernel.py_func`` is the plain Python function, for tests of the compiled
code against it.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, TypeVar

__all__ = ["kernel"]

F = TypeVar("F", bound=Callable[..., Any])


def kernel(fn: F) -> F:
    """Compile ``fn`` with ``numba.njit(cache=True)`` on its first call.

    Parameters
    ----------
    fn : callable
        Arrays and scalars in, arrays and scalars out, in numba's nopython subset.

    Returns
    -------
    callable
        Same signature; ``.py_func`` is ``fn`` itself.
    """
    compiled: Callable[..., Any] | None = None

    @functools.wraps(fn)
    def call(*args: Any) -> Any:
        nonlocal compiled
        if compiled is None:
            import numba

            try:
                compiled = numba.njit(cache=True, nogil=True)(fn)
            except RuntimeError:  # no writable cache location: compile for this process
                compiled = numba.njit(nogil=True)(fn)
        return compiled(*args)

    call.py_func = fn  # type: ignore[attr-defined]
    return call  # type: ignore[return-value]
