"""Speed of method="svd": time per estimate at n = 32, 100, 1000 (plain script, not a test).

Cases (noise-free static equilibria, so every run does the full pipeline and must find the
loads):

- ``mujoco-clamped``: the clamped 32-piece MuJoCo scene with two 3D contacts (both clamps,
  twist from the 3D loads), n = 32 only (settling larger MuJoCo cables takes minutes);
- ``cantilever``: one clamp, two 3D loads, gravity, from the static forward model
  (:func:`ds2f_opt.statics.equilibrium`), n = 32, 100, 1000.

Inputs: ``torques`` (the couples given: the solver alone plus the result assembly),
``frames`` (couples from the cable model) and ``positions`` (frames unknown: exact twist
solve).  ``estimate ms`` is the public ``ds.estimate(...)`` call (validation, couples, solve);
``stream ms`` is ``ds.Estimator(...).update(rod)`` on the same rod (the streaming path: the
frame's problem through ``make_problem``, then the svd stream); ``solve ms`` is
``solvers.svd.solve(problem)`` on a prepared problem.  Median of repeats (minimum in
brackets), ``time.perf_counter``.  The machine is shared, so the output starts with its state
(``bench_common.machine_state``: load averages, quiet or loaded, the time of one tiny numpy
addition) and ends with the issue's targets against the measured medians.

``--first-call`` times instead the first ``ds.estimate`` call of a new process (import of
numba and of the compiled kernels, ``ds2f_opt/_jit.py``): with an empty kernel cache (the
compilation after an install) and with the cache it leaves.

Run::

    .venv/bin/python benchmarks/bench_svd.py [--quick] [--first-call]

Targets: issue 15, the authors' C++ per call (74 µs at n = 32 with frames, DESIGN.md §7) and
<= 1 ms at n = 1000 with frames, for ``estimate`` and ``stream``; issue 3, positions only
(exact twist) <= 10 ms at n = 32.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import numpy as np
from bench_common import cold_and_warm, machine_state, target_table, worst_load_error

import ds2f_opt as ds
from ds2f_opt import statics
from ds2f_opt.problem import make_problem
from ds2f_opt.solvers import svd


def median_time(fn: Callable[[], object], repeats: int, budget: float = 2.0) -> tuple[float, float]:
    """Median and minimum wall time of ``fn`` in s over ``repeats`` calls (fewer if over
    ``budget`` s).  On a shared machine the minimum is the better estimate of the cost."""
    fn()  # warm up (imports, caches)
    times = []
    start = time.perf_counter()
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
        if time.perf_counter() - start > budget and len(times) >= 5:
            break
    return float(np.median(times)), float(np.min(times))


def cantilever(n: int) -> tuple[ds.Rod, ds.Material, np.ndarray, list[int], np.ndarray]:
    mat = ds.Material.round(radius=3e-3, youngs_modulus=3e7, shear_modulus=1e7, density=2000)
    th = np.radians(30.0)
    frame = np.array([[np.cos(th), 0, -np.sin(th)], [0, 1, 0], [np.sin(th), 0, np.cos(th)]])
    pieces = [int(n * 0.35), int(n * 0.6)]
    forces = np.array([[0.03, 0.05, -0.03], [-0.02, -0.04, 0.05]])
    loads = [statics.PointLoad(p, f, r) for p, f, r in zip(pieces, forces, (0.5, 0.3), strict=True)]
    eq = statics.equilibrium(
        np.full(n, 0.5 / n), mat, [statics.ClampPose(0, np.zeros(3), frame)], loads, max_iter=100
    )
    if not eq.converged:
        raise RuntimeError(f"forward equilibrium did not converge at n={n}")
    return ds.Rod(eq.nodes, eq.frames), mat, np.array([0.0, 0.0, -9.81]), pieces, forces


def mujoco_clamped() -> tuple[ds.Rod, ds.Material, np.ndarray, list[int], np.ndarray]:
    from ds2f_opt.sim import Load, SceneSpec, simulate

    loads = [Load(12, (0.3, 0.5, -0.3), 0.5), Load(18, (-0.2, -0.4, 0.5), 0.3)]
    gt = simulate(SceneSpec(kind="clamped", n_pieces=32), loads, tol=1e-7, max_steps=40000)
    return gt.rod(), gt.material, np.asarray(gt.gravity), [12, 18], gt.load_forces


_FIRST_CALL = """
import time
t0 = time.perf_counter()
import numpy as np
import ds2f_opt as ds
from bench_svd import cantilever
rod, mat, gravity, _, _ = cantilever(32)
t1 = time.perf_counter()
ds.estimate(rod, mat, gravity=gravity)
t2 = time.perf_counter()
ds.estimate(ds.Rod(rod.nodes), mat, gravity=gravity)
t3 = time.perf_counter()
print(f"{t1 - t0:.2f} {t2 - t1:.2f} {t3 - t2:.2f}")
"""


def first_call() -> None:
    """First calls in new processes, kernel cache empty and then filled (NUMBA_CACHE_DIR)."""
    here = os.path.dirname(os.path.abspath(__file__))
    print("first ds.estimate of a new process, n = 32 (s):")
    print(f"{'kernel cache':14s} {'import+rod':>10s} {'frames':>8s} {'positions':>10s}")
    for label, out in cold_and_warm(_FIRST_CALL, here).items():
        print(f"{label:14s} {out[0]:>10s} {out[1]:>8s} {out[2]:>10s}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="n = 32 and 100 only, fewer repeats")
    ap.add_argument(
        "--first-call", action="store_true", help="time the first call of a new process"
    )
    args = ap.parse_args()
    if args.first_call:
        first_call()
        return
    sizes = [32, 100] if args.quick else [32, 100, 1000]
    reps = 50 if args.quick else 200

    cases = [("mujoco-clamped", 32, mujoco_clamped)]
    cases += [("cantilever", n, lambda n=n: cantilever(n)) for n in sizes]
    print(machine_state())
    header = f"{'case':16s} {'n':>5s} {'input':10s} {'estimate ms (min)':>18s}"
    header += (
        f" {'stream ms (min)':>16s} {'solve ms (min)':>16s} {'iters':>6s} {'max rel err':>12s}"
    )
    # (figure, target ms, measured median ms) of issue 15 (and issue 3's positions row).
    targets: list[tuple[str, float, float]] = []
    print(header)
    print("-" * len(header))
    for name, n, build in cases:
        rod, mat, gravity, pieces, forces = build()
        clamps = (0, n - 1) if name == "mujoco-clamped" else (0,)
        torques = ds.elastic_torques(rod, mat)
        inputs = {
            "torques": dict(rod=rod, torques=torques),
            "frames": dict(rod=rod, torques=None),
            "positions": dict(rod=ds.Rod(rod.nodes), torques=None),
        }
        for label, inp in inputs.items():
            r, tq = inp["rod"], inp["torques"]
            kw = dict(gravity=gravity, torques=tq, clamps=clamps)
            prob = make_problem(r, mat, method=svd.METHOD, **kw)
            est = ds.estimate(r, mat, **kw)
            n_rep = reps if (label != "positions" or n <= 100) else max(reps // 10, 5)
            t_est = median_time(lambda r=r, m=mat, kw=kw: ds.estimate(r, m, **kw), n_rep)
            t_solve = median_time(lambda prob=prob: svd.solve(prob), n_rep)
            tracker = ds.Estimator(mat, gravity=gravity, clamps=clamps)
            t_stream = median_time(lambda tr=tracker, r=r, tq=tq: tr.update(r, tq), n_rep)
            it = est.diagnostics.get("window_iterations", "")
            it = f"{it}+{est.diagnostics.get('twist_iterations', '')}" if it != "" else "-"
            err = worst_load_error(est, pieces, forces)
            print(
                f"{name:16s} {n:5d} {label:10s} {t_est[0] * 1e3:9.3f} ({t_est[1] * 1e3:6.3f})"
                f" {t_stream[0] * 1e3:8.3f} ({t_stream[1] * 1e3:6.3f})"
                f" {t_solve[0] * 1e3:8.3f} ({t_solve[1] * 1e3:6.3f}) {it:>6s} {err:12.2e}",
                flush=True,
            )
            if name == "cantilever" and label == "frames" and n in (32, 1000):
                limit = 0.074 if n == 32 else 1.0
                targets.append((f"estimate, frames, n = {n}", limit, t_est[0] * 1e3))
                targets.append((f"stream, frames, n = {n}", limit, t_stream[0] * 1e3))
            if name == "cantilever" and label == "positions" and n == 32:
                targets.append(("estimate, positions, n = 32", 10.0, t_est[0] * 1e3))
    print()
    print(target_table(targets))


if __name__ == "__main__":
    main()
