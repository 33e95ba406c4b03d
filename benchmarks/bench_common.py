"""What the benchmark scripts share (imported as a sibling module when a script is run)."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

import numpy as np

import ds2f_opt as ds


def worst_load_error(
    est: ds.Estimate, pieces: list[int], forces: np.ndarray, *, require_success: bool = False
) -> float:
    """Largest relative force error over the loads on ``pieces`` (N, shape (k, 3)).

    ``inf`` when a load is missed, when any external section is spurious, or, with
    ``require_success``, when the estimate is not a success.
    """
    ext = est.external_contacts
    if (require_success and not est.success) or len(ext) != len(pieces):
        return float("inf")
    worst = 0.0
    for p, f in zip(pieces, forces, strict=True):
        hit = [c for c in ext if c.first_piece <= p <= c.last_piece]
        if len(hit) != 1:
            return float("inf")
        worst = max(worst, float(np.linalg.norm(hit[0].force - f) / np.linalg.norm(f)))
    return worst


#: Appended to a first-call script: wait for the kernels' background compilation to end
#: (``ds2f_opt._jit``), so that the next process finds the cache filled and no process is left
#: running on a deleted cache directory.
WAIT_FOR_BACKGROUND = "\nfrom ds2f_opt._jit import wait_for_background\nwait_for_background()\n"


def run_script(script: str, cwd: str, cache: str, *args: str, **env: str) -> list[str]:
    """The printed words of ``python -c script args`` in a new process whose kernel cache is
    ``cache`` (``NUMBA_CACHE_DIR``), with ``env`` added to its environment; the process
    waits for its background compilation before it exits (:data:`WAIT_FOR_BACKGROUND`)."""
    return subprocess.run(
        [sys.executable, "-c", script + WAIT_FOR_BACKGROUND, *args],
        cwd=cwd,
        env={**os.environ, "NUMBA_CACHE_DIR": cache, **env},
        check=True,
        capture_output=True,
        text=True,
    ).stdout.split()


def cold_and_warm(script: str, cwd: str) -> dict[str, list[str]]:
    """The printed words of ``python -c script`` in two new processes sharing one kernel cache:
    first with the cache empty (the first use after an install), then filled (after the
    first process's background compilation has ended)."""
    with tempfile.TemporaryDirectory() as cache:
        return {label: run_script(script, cwd, cache) for label in ("empty", "filled")}


#: The 1-minute load average per core below which the machine counts as quiet (then this
#: benchmark has a core of its own; above it other jobs share the cores).
QUIET_LOAD_PER_CORE = 0.5


def machine_state() -> str:
    """One line for a benchmark's output: the load averages, the cores, ``quiet`` or
    ``loaded`` (1-minute load per core below / above :data:`QUIET_LOAD_PER_CORE`) and the
    time of one tiny numpy addition (a yardstick of the per-call overhead at this moment).

    Printed by every benchmark next to its medians: on a shared machine the figures depend
    on the other jobs, so each run says which state it measured in.
    """
    cores = os.cpu_count() or 1
    try:
        one, five, fifteen = os.getloadavg()
    except OSError:  # no load average on this platform
        return f"machine: {cores} cores, load average unknown"
    label = "quiet" if one / cores < QUIET_LOAD_PER_CORE else "loaded"
    a = np.ones(3)
    times = []
    for _ in range(2000):
        t0 = time.perf_counter()
        a + a
        times.append(time.perf_counter() - t0)
    yard = float(np.median(times)) * 1e6
    return (
        f"machine: {label} (load average {one:.2f} {five:.2f} {fifteen:.2f} over 1/5/15 min, "
        f"{cores} cores; numpy a+b {yard:.2f} µs)"
    )


def target_table(rows: list[tuple[str, float, float]], unit: str = "ms") -> str:
    """Lines ``figure | target | measured | meets`` for ``(figure, target, measured)`` rows
    (both in ``unit``, lower is better), headed by :func:`machine_state`."""
    width = max([len(r[0]) for r in rows] + [6])
    lines = [
        machine_state(),
        f"{'figure':{width}s} {'target ' + unit:>12s} {'measured ' + unit:>14s}  verdict",
    ]
    for name, target, measured in rows:
        verdict = "meets" if measured <= target else "MISSES"
        lines.append(f"{name:{width}s} {target:12.4g} {measured:14.4g}  {verdict}")
    return "\n".join(lines)
