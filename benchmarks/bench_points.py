"""Speed of point clouds in: resample, order_points, prepare_points (plain script, not a test).

Inputs, on a smooth 3D wire of 0.51 m (``_curve``), M = 1,000, 10,000 and 100,000 points:

- ``ordered``: exact points in order along the wire, one uniformly random in each of M
  equal stretches;
- ``cloud``: a depth camera's view: points spread over a 1 mm radius across the wire, jitter
  σ = 0.5 mm per coordinate, shuffled.

Rows:

- ``resample``: ``io.resample(ordered, 32)`` (the equal-chord walk);
- ``order_points``: ``io.order_points(cloud)``;
- ``prepare auto/ordered``: ``io.prepare_points(ordered, 32)`` (the order check finds none,
  so: the check and the resampling);
- ``prepare auto/cloud``: ``io.prepare_points(cloud, 32)`` (the check, ordering, resampling).

Median of repeats (minimum in brackets), ``time.perf_counter``, after one warm-up call; the
peak of numpy's allocations during one call (``tracemalloc``).  The machine is shared, so
the table also prints ``a+b µs``: the time of one tiny numpy addition, a yardstick for the
load at the time of the run.  ``--first-call`` times instead the first ``resample`` of a new
process, with an empty numba cache (the compilation after an install) and with the cache it
leaves.

Run::

    .venv/bin/python benchmarks/bench_points.py [--quick] [--first-call]

Targets (issue 15): resample <= 2 ms at 1,000 points and <= 50 ms at 100,000 points, memory
O(M) (before: 0.5 ms per point, 5.6 s at 10,000 points).
"""

from __future__ import annotations

import argparse
import os
import time
import tracemalloc
from collections.abc import Callable

import numpy as np
from bench_common import cold_and_warm, machine_state, target_table

from ds2f_opt import io

TARGETS_MS = {1_000: 2.0, 100_000: 50.0}


def _curve(s: np.ndarray) -> np.ndarray:
    return np.c_[
        0.35 * s,
        0.08 * np.sin(np.pi * s) + 0.03 * np.sin(3 * np.pi * s),
        -0.12 * np.sin(np.pi * s) ** 2 + 0.02 * s,
    ]


def inputs(m: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(ordered, cloud), each (m, 3) in m."""
    rng = np.random.default_rng(seed)
    dense = _curve(np.linspace(0.0, 1.0, 20001))
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))]
    s = arc[-1] * (np.arange(m) + rng.uniform(0.1, 0.9, m)) / m  # stratified: no repeats
    s[0], s[-1] = 0.0, arc[-1]
    ordered = np.stack([np.interp(s, arc, dense[:, c]) for c in range(3)], axis=1)
    t = np.gradient(ordered, axis=0)
    t /= np.linalg.norm(t, axis=1)[:, None]
    a = np.cross(t, [0.0, 0.0, 1.0])
    a /= np.linalg.norm(a, axis=1)[:, None]
    b = np.cross(t, a)
    r = 1e-3 * np.sqrt(rng.uniform(size=m))
    phi = rng.uniform(0.0, 2 * np.pi, m)
    cloud = ordered + (r * np.cos(phi))[:, None] * a + (r * np.sin(phi))[:, None] * b
    cloud = cloud + 5e-4 * rng.normal(size=cloud.shape)
    return ordered, cloud[rng.permutation(m)]


def median_time(fn: Callable[[], object], repeats: int, budget: float = 5.0) -> tuple[float, float]:
    """Median and minimum wall time of ``fn`` in s over ``repeats`` calls (fewer if over
    ``budget`` s, at least 3)."""
    fn()  # warm up (compiled kernels, caches)
    times = []
    start = time.perf_counter()
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if time.perf_counter() - start > budget and len(times) >= 3:
            break
    return float(np.median(times)), float(np.min(times))


def peak_mb(fn: Callable[[], object]) -> float:
    tracemalloc.start()
    fn()
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak / 1e6


_FIRST_CALL = """
import time
import numpy as np
t0 = time.perf_counter()
from ds2f_opt import io
t1 = time.perf_counter()
s = np.linspace(0.0, 1.0, 1000)
pts = np.c_[0.35 * s, 0.08 * np.sin(np.pi * s), 0.02 * s]
io.resample(pts, 32)
t2 = time.perf_counter()
io.resample(pts, 32)
t3 = time.perf_counter()
print(f"{t1 - t0:.2f} {t2 - t1:.3f} {(t3 - t2) * 1e3:.2f}")
"""


def first_call() -> None:
    """First resample in new processes, numba cache empty and then filled."""
    here = os.path.dirname(os.path.abspath(__file__))
    print("first io.resample of a new process, 1,000 points, 32 pieces:")
    print(f"{'kernel cache':14s} {'import s':>9s} {'first s':>8s} {'second ms':>10s}")
    for label, out in cold_and_warm(_FIRST_CALL, here).items():
        print(f"{label:14s} {out[0]:>9s} {out[1]:>8s} {out[2]:>10s}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="1,000 and 10,000 points only")
    ap.add_argument("--first-call", action="store_true", help="time the first resample")
    args = ap.parse_args()
    if args.first_call:
        first_call()
        return
    sizes = [1_000, 10_000] if args.quick else [1_000, 10_000, 100_000]
    print(machine_state())
    targets: list[tuple[str, float, float]] = []
    print(f"{'M':>8s}  {'row':22s} {'median ms':>10s} {'(min)':>9s} {'peak MB':>8s}  target")
    for m in sizes:
        ordered, cloud = inputs(m)
        rows: list[tuple[str, Callable[[], object], int]] = [
            ("resample", lambda o=ordered: io.resample(o, 32), 50),
            ("order_points", lambda c=cloud: io.order_points(c), 10),
            ("prepare auto/ordered", lambda o=ordered: io.prepare_points(o, 32), 10),
            ("prepare auto/cloud", lambda c=cloud: io.prepare_points(c, 32), 10),
        ]
        for label, fn, reps in rows:
            med, low = median_time(fn, reps if m < 100_000 else max(3, reps // 5))
            mem = peak_mb(fn)
            target = ""
            if label == "resample" and m in TARGETS_MS:
                ok = "ok" if med * 1e3 <= TARGETS_MS[m] else "MISSED"
                target = f"<= {TARGETS_MS[m]:g} ms {ok}"
                targets.append((f"resample, {m:,} points", TARGETS_MS[m], med * 1e3))
            print(
                f"{m:8d}  {label:22s} {med * 1e3:10.2f} {f'({low * 1e3:.2f})':>9s} "
                f"{mem:8.1f}  {target}",
                flush=True,
            )
    print()
    print(target_table(targets))


if __name__ == "__main__":
    main()
