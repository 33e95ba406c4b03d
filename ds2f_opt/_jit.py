"""Compiled kernels: numba's ``njit``, imported and compiled on a kernel's first call.

The estimators' O(n) loops over pieces, windows and sections are small (a few flops per
piece), so in numpy their cost is the fixed cost of each array call: ~100 calls of ~1 µs for a
32-piece rod.  Written as plain loops and compiled, they take a few µs.  ``import ds2f_opt``
stays light: numba is imported only when a kernel first runs, and compiled machine code is
cached on disk (``cache=True``: next to the module, or numba's user cache directory when the
package directory is not writable, or ``NUMBA_CACHE_DIR``), so only the first process after an
install or a change of a module pays the compilation (0.5-2 s per kernel, ~30 s of CPU for
all).

A kernel may call other kernels (of its module or imported ones): they are compiled with it
and bound in its globals.  ``kernel.py_func`` is the plain Python function.  Once compiled, a
kernel's module name is bound to numba's dispatcher itself (a lazy initialisation: the same
function, without the wrapper's call), which also has ``py_func``.

First use (a cold disk cache)
-----------------------------
A kernel whose machine code is not on disk (numba's index file for it is missing: the first
run after an install or a change of its module) is not compiled in the calling process.
Instead, on the first such call, one background process (a new interpreter on the same
package, environment and cache, at the lowest priority) runs :data:`WARMUP_MODULE`'s
``run()``: estimates of small wires by every method, which compile every kernel with the
argument types the estimators pass into the disk cache.  Meanwhile the cold kernels run as
plain Python (``py_func``, the same source, interpreted: ~1000× slower per call, which makes
the first svd estimate of a 32-piece wire take ~10 ms instead of ~30 s of compilation).  A
kernel without callees that has run :data:`HOT_SECONDS` interpreted is compiled here (a loop
calls it: the fit's Newton iterations call three kernels thousands of times); one with callees
waits for the background process.  Interpreted, a kernel runs under
``numpy.errstate(all="ignore")`` and its numpy scalars are returned as Python ones, as numba
does (``error_model="numpy"``: a division by zero gives inf/NaN, no warning); a Python
``ArithmeticError`` or ``ValueError`` (a float division by zero, a math domain error, which
compiled give inf/NaN) makes that call compile and run the kernel here instead (kernels write
only their output arrays, so running one again is safe).  Kernels already on disk before the
process started are loaded and run compiled at once.

When the background process has ended (checked on each interpreted call: a waiter thread
reaps it, so it leaves no zombie, and sets its exit code), the kernels switch to their
dispatchers, which load from disk in milliseconds; a kernel still missing from the cache (a
failed background process, argument types the warm-up did not meet) compiles here then.  The
estimates are the same either way, to the bit: kernels are written so that interpreter and
compiled code do the same IEEE operations in the same order; in particular a square is written
``x * x``, never ``x ** 2`` (numba compiles that as ``x * x``, Python calls ``pow``, which
rounds differently in ~0.1 % of cases).  ``tests/test_kernels.py`` compares whole estimates
(:func:`interpreted`) and checks the kernels' source for ``**``.

- One line on stderr says what happens, :data:`BACKGROUND_MESSAGE` (or
  :data:`COMPILE_MESSAGE` when compiling here): once per process each (module flags: the
  only state here besides the process handle; about the terminal, not about any estimate).
  No logging handler and no warning (a test run that turns warnings into errors must not
  fail on a cold cache).
- ``DS2F_OPT_BACKGROUND_COMPILE=0`` (:data:`BACKGROUND_COMPILE_ENV`) starts no process: cold
  kernels compile in the calling process on their first call (~20–40 s for the first fit).
  The background process itself runs with it (it compiles; it starts no process of its own).
- At most one background process per process (a forked child starts its own if it needs
  one).  Processes starting together each start one, but those take an exclusive
  ``flock`` on this file, so they compile one after the other: the later ones find the cache
  filled and only load it.  numba writes each cache file atomically (a temporary file
  renamed), and an index entry whose code file is not there yet reads as a cache miss (the
  kernel compiles here), so a cache being written is never read half-done; a kernel counts as
  on disk only when its index is older than the background process (it may still be adding
  argument types to a newer one).
- Where no process can be started (or the interpreter is frozen, or the kernel has no cache
  location) kernels compile here, as with the variable set to ``0``.

numba keys its disk cache on the kernel's code and its module file's time stamp, not on the
compile options below: after changing those, delete the ``*.nbi``/``*.nbc`` files in
``__pycache__`` (an installed new version has new files, so users never see stale code).
"""

from __future__ import annotations

import contextlib
import math
import os
import sys
import time
import types
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

if TYPE_CHECKING:
    import subprocess

__all__ = [
    "BACKGROUND_COMPILE_ENV",
    "BACKGROUND_MESSAGE",
    "COMPILE_MESSAGE",
    "WARMUP_MODULE",
    "compile_kernels",
    "interpreted",
    "kernel",
    "readonly",
    "wait_for_background",
]

#: The line printed on stderr when a kernel compiles in this process without a disk cache.
COMPILE_MESSAGE = (
    "ds2f_opt: compiling the estimators' kernels once (~20-40 s; cached on disk for later runs) ..."
)
#: The line printed on stderr when the background compilation starts.
BACKGROUND_MESSAGE = (
    "ds2f_opt: compiling the estimators' kernels in the background, once (~1 min of an idle "
    "core; cached on disk for later runs); the estimates run slower until it is done"
)
#: Set this environment variable to ``0`` to start no background compilation.
BACKGROUND_COMPILE_ENV = "DS2F_OPT_BACKGROUND_COMPILE"
#: The module whose ``run()`` the background process runs (the warm-up workload).
WARMUP_MODULE = "ds2f_opt._warmup"

#: numba's options: ``error_model="numpy"``, a division by zero gives inf/NaN as in numpy (the
#: callers' checks see it) instead of raising from inside the loop; IEEE arithmetic as
#: written (no fastmath); the GIL released.
_OPTIONS: dict[str, Any] = {"nogil": True, "error_model": "numpy"}

#: The messages this process printed already.
_announced: set[str] = set()

#: A kernel that calls no other kernel and has run this long interpreted (s, in total) while
#: the background compilation runs is compiled here (a loop calls it often: a fit's Newton
#: iterations).  A fraction of what compiling such a kernel costs (0.3-2 s): a kernel that
#: hot in the first estimate stays hot (the fit's forward model runs a dozen of them
#: thousands of times); a kernel with callees (a long compilation: the svd pipeline's takes
#: ~10 s) waits for the background process however long it runs.
HOT_SECONDS = 0.1

#: Every kernel, in definition order (for :func:`interpreted`).
_KERNELS: list[_Kernel] = []

#: Depth of :func:`interpreted` contexts.
_forced = 0


class _Background:
    """The background compilation of one process: its handle, the parent's pid and when
    it started (``time.time()``)."""

    __slots__ = ("pid", "process", "started")

    def __init__(self, process: subprocess.Popen[bytes] | None) -> None:
        self.process = process
        self.pid = os.getpid()
        self.started = time.time()

    def running(self) -> bool:
        """Whether it is running for this process (a forked child has none)."""
        p = self.process
        return p is not None and p.returncode is None and self.pid == os.getpid()


#: This process's background compilation (``None``: none tried yet).
_background: _Background | None = None

#: What the background process runs: at the lowest priority (idle cores only: it must not
#: slow the estimates it is there to speed up), after the other processes compiling this
#: package (``flock`` on this file), the package the parent imported, the warm-up.
_SCRIPT = """
import os, sys
if {nice} and hasattr(os, "nice"):
    os.nice(19)
try:
    import fcntl
    lock = open({lock!r}, "rb")
    fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
except (ImportError, OSError):
    pass
sys.path.insert(0, {root!r})
from {module} import run
run()
"""


def _index_mtime(dispatcher: Any) -> float | None:
    """When numba's disk-cache index of ``dispatcher`` was written (``time.time()`` scale),
    ``None`` when there is none (its compiled code is not on disk), ``-inf`` when it cannot
    tell (numba internals changed, caching off)."""
    try:
        index = dispatcher._cache._cache_file._index_path
    except AttributeError:
        return -math.inf
    try:
        return os.stat(index).st_mtime
    except OSError:
        return None


def _cache_is_cold(dispatcher: Any) -> bool:
    """Whether numba has no disk-cache index for this dispatcher (False when it cannot tell)."""
    return _index_mtime(dispatcher) is None


def _announce(message: str) -> None:
    """Print ``message`` on stderr, once per process."""
    if message in _announced:
        return
    _announced.add(message)
    try:
        sys.stderr.write(message + "\n")
        sys.stderr.flush()
    except (OSError, ValueError, AttributeError):  # no usable stderr: stay silent
        pass


def _running_background() -> _Background | None:
    """This process's background compilation while it runs, else ``None``."""
    bg = _background
    return bg if bg is not None and bg.running() else None


def _start_background() -> _Background | None:
    """Start the background compilation (at most once per process); ``None`` when none is
    started (one was already, the environment says not to, no process can be started)."""
    global _background
    if _background is not None and _background.pid == os.getpid():
        return None
    if os.environ.get(BACKGROUND_COMPILE_ENV, "1") == "0" or getattr(sys, "frozen", False):
        return None
    import subprocess
    import threading

    try:
        process = subprocess.Popen(
            [sys.executable, "-c", _script(nice=True)],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env={**os.environ, BACKGROUND_COMPILE_ENV: "0"},
        )
    except (OSError, ValueError):
        _background = _Background(None)  # tried: compile here from now on
        return None
    # The waiter reaps the process as soon as it ends (no zombie) and sets its returncode.
    threading.Thread(target=process.wait, name="ds2f_opt-kernels", daemon=True).start()
    _background = _Background(process)
    return _background


def _script(nice: bool) -> str:
    """The warm-up script of a compiling process (:data:`_SCRIPT`) for this package."""
    here = os.path.abspath(__file__)
    root = os.path.dirname(os.path.dirname(here))
    return _SCRIPT.format(nice=nice, lock=here, root=root, module=WARMUP_MODULE)


def compile_kernels() -> tuple[int, float]:
    """Compile every kernel into numba's disk cache now, in a child process at normal priority
    (the background process's warm-up, :data:`WARMUP_MODULE`, waited for): the step to run
    once after an install (``ds2f-opt compile``) so that even the first estimate loads
    compiled code.

    Returns
    -------
    exit_code : int
        The child's exit code (0: every kernel is on disk).
    seconds : float
        Wall time (s); ~1 s when the cache was filled already.
    """
    import subprocess

    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-W", "ignore", "-c", _script(nice=False)],
        stdin=subprocess.DEVNULL,
        env={**os.environ, BACKGROUND_COMPILE_ENV: "0"},
        check=False,
    )
    return done.returncode, time.perf_counter() - t0


def wait_for_background(timeout: float | None = None) -> int | None:
    """Block until this process's background compilation has ended.

    Parameters
    ----------
    timeout : float, optional
        At most this many seconds.

    Returns
    -------
    int or None
        Its exit code (0: the kernels are on disk); ``None`` when none runs or ran in this
        process, or it is still running after ``timeout``.
    """
    bg = _background
    if bg is None or bg.process is None or bg.pid != os.getpid():
        return None
    import subprocess

    try:
        return bg.process.wait(timeout)
    except subprocess.TimeoutExpired:
        return None


def _boxed(value: Any) -> Any:
    """``value`` with numpy scalars as Python scalars, in tuples too (numba's boxing)."""
    if isinstance(value, np.generic):
        return value.item()
    if type(value) is tuple:
        return tuple(_boxed(v) for v in value)
    return value


def _rebound(fn: types.FunctionType, names: dict[str, Any]) -> types.FunctionType:
    """``fn``'s code with ``names`` in its globals (a copy of its module's)."""
    bound = types.FunctionType(
        fn.__code__, {**fn.__globals__, **names}, fn.__name__, fn.__defaults__, fn.__closure__
    )
    bound.__qualname__, bound.__module__ = fn.__qualname__, fn.__module__
    bound.__doc__ = fn.__doc__
    return bound


F = TypeVar("F", bound=Callable[..., Any])


class _Kernel:
    """A function compiled by ``numba.njit`` on its first call (see the module docstring)."""

    def __init__(self, fn: Callable[..., Any]) -> None:
        self.py_func = fn
        self.__wrapped__ = fn
        self.__name__ = fn.__name__
        self.__qualname__ = fn.__qualname__
        self.__doc__ = fn.__doc__
        #: The dispatcher this kernel's calls go to (``None``: not decided yet, or waiting
        #: for the background compilation).
        self._compiled: Callable[..., Any] | None = None
        self._numba: Any = None  # numba's dispatcher, made but not necessarily compiled
        self._cacheable = False  # the dispatcher has a disk cache
        self._python: Callable[..., Any] | None = None  # py_func with Python callees
        self._waits = False  # interpreted until the background compilation ends
        self._leaf = False  # calls no other kernel
        self._spent = 0.0  # s run interpreted while waiting
        _KERNELS.append(self)

    def _callees(self) -> dict[str, _Kernel]:
        """The kernels this one calls, by their names in its globals."""
        fn = self.py_func
        out = {}
        for name in fn.__code__.co_names:
            value = fn.__globals__.get(name)
            if value is None or isinstance(value, types.ModuleType):
                continue
            # A kernel, or the dispatcher a compiled kernel's module name is bound to.
            k = value if isinstance(value, _Kernel) else getattr(value, "_ds2f_kernel", None)
            if k is not None:
                out[name] = k
        return out

    def _dispatcher(self) -> Any:
        """numba's dispatcher of this kernel (imports numba; compiles nothing)."""
        if self._numba is None:
            import numba

            fn = self.py_func
            callees = {name: k._dispatcher() for name, k in self._callees().items()}
            if callees:  # the same code with the dispatchers of the kernels it calls
                fn = _rebound(fn, callees)
            try:
                self._numba = numba.njit(cache=True, **_OPTIONS)(fn)
                self._cacheable = True
            except RuntimeError:  # no cache location: compile for this process
                self._numba = numba.njit(**_OPTIONS)(fn)
            self._numba._ds2f_kernel = self
        return self._numba

    def compiled(self) -> Callable[..., Any]:
        """The numba dispatcher (compiling this kernel and its callees on its first call, or
        loading them from disk), from now on the target of this kernel's calls."""
        if self._compiled is None:
            self._compiled = self._dispatcher()
            self._waits = False
            # Calls from the kernel's module go to the dispatcher directly from now on (its
            # name is looked up per call); the dispatcher is the same function, compiled.
            module = self.py_func.__globals__
            if module.get(self.__name__) is self:
                module[self.__name__] = self._compiled
        return self._compiled

    def interpreted(self) -> Callable[..., Any]:
        """``py_func`` calling the plain Python functions of its callees (not their
        wrappers): the kernel as plain Python, as numba would compile it."""
        if self._python is None:
            fn = self.py_func
            callees = {name: k.interpreted() for name, k in self._callees().items()}
            self._python = _rebound(fn, callees) if callees else fn
            self._leaf = not callees
        return self._python

    def _choose(self) -> Callable[..., Any] | None:
        """The dispatcher for this call, or ``None`` to interpret it (module docstring)."""
        if _forced:
            return None
        bg = _running_background()
        if self._waits and bg is not None:
            return None
        d = self._dispatcher()
        if not self._cacheable:
            return self.compiled()
        written = _index_mtime(d)
        if bg is None:
            if written is not None:
                return self.compiled()
            bg = _start_background()
            if bg is None:  # none started (or it ran already): compile here
                _announce(COMPILE_MESSAGE)
                return self.compiled()
            _announce(BACKGROUND_MESSAGE)
        elif written is not None and written < bg.started:
            return self.compiled()  # on disk before the background process started
        self._waits = True
        return None

    def _interpret(self, args: tuple[Any, ...]) -> Any:
        """One call as plain Python (numba's semantics, module docstring)."""
        fn = self._python or self.interpreted()
        start = time.perf_counter()
        with np.errstate(all="ignore"):
            try:
                out = _boxed(fn(*args))
            except (ArithmeticError, ValueError):
                if _forced:
                    raise
                return self.compiled()(*args)
        if not _forced and self._leaf:
            self._spent += time.perf_counter() - start
            if self._spent > HOT_SECONDS:
                self.compiled()  # hot: the next call compiles it here
        return out

    def __call__(self, *args: Any) -> Any:
        compiled = self._compiled
        if compiled is None:
            compiled = self._choose()
            if compiled is None:
                return self._interpret(args)
        return compiled(*args)


@contextlib.contextmanager
def interpreted() -> Iterator[None]:
    """Run every kernel as plain Python inside the ``with`` block, as on a cold cache while
    the background compilation runs (compiled kernels are unbound for the block and bound
    again after it).  A Python ``ArithmeticError``/``ValueError`` inside a kernel is raised,
    not handed to the compiled kernel.  For tests and measurements; not thread-safe."""
    global _forced
    saved = [(k, k._compiled) for k in _KERNELS if k._compiled is not None]
    for k, d in saved:
        module = k.py_func.__globals__
        if module.get(k.__name__) is d:
            module[k.__name__] = k
        k._compiled = None
    _forced += 1
    try:
        yield
    finally:
        _forced -= 1
        for k, d in saved:
            k._compiled = d
            module = k.py_func.__globals__
            if module.get(k.__name__) is k:
                module[k.__name__] = d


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
    """Compile ``fn`` with ``numba.njit(cache=True)`` on its first call (or run it as plain
    Python while the background compilation runs; module docstring).

    Parameters
    ----------
    fn : callable
        Arrays and scalars in, arrays and scalars out, in numba's nopython subset; it may call
        other kernels; it writes only its output arrays.

    Returns
    -------
    callable
        Same signature; ``.py_func`` is ``fn`` itself.
    """
    return _Kernel(fn)  # type: ignore[return-value]
