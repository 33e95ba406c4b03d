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

``--first-call`` times instead the first two ``ds.estimate`` calls of new processes at n = 32
(svd with frames, svd positions only, convex with frames, fit on noisy positions), each case
with its own empty kernel cache (a temporary ``NUMBA_CACHE_DIR``: the first use after an
install, of this checkout's code) and then with the cache it left; wall times, and the CPU
time of the first estimate's process (``time.process_time``: what it costs on a quiet machine,
where the background process has the other core); ``compiled after`` is when
the background compilation (``ds2f_opt/_jit.py``) had ended, from the start of the process,
``compiled here`` the kernels compiled in the process itself (numba's cache misses: 0 when
everything was interpreted or loaded).  A third run, ``after compile``, has another empty
cache that ``ds2f-opt compile`` (:func:`ds2f_opt._jit.compile_kernels`) filled first: the
first process after the README's install; its ``import+rod`` plus ``first`` is issue 15's
first estimate after an install (target 3 s).  ``--in-process`` adds a run with an empty cache
and ``DS2F_OPT_BACKGROUND_COMPILE=0`` (everything compiled in the process).

Run::

    .venv/bin/python benchmarks/bench_svd.py [--quick] [--first-call [--in-process]]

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
from bench_common import machine_state, run_script, target_table, worst_load_error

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
import sys, time
t0 = time.perf_counter()
import numpy as np
import ds2f_opt as ds
from ds2f_opt import _jit
case, path = sys.argv[1], sys.argv[2]
d = np.load(path)
mat = ds.Material(*d["material"].tolist())
kw = dict(gravity=d["gravity"], clamps=(0,))
if case == "svd frames":
    rod = ds.Rod(d["nodes"], d["frames"])
elif case == "svd positions":
    rod = ds.Rod(d["nodes"])
elif case == "convex":
    rod, kw["method"] = ds.Rod(d["nodes"], d["frames"]), "convex"
else:
    rod, kw["method"], kw["noise"] = ds.Rod(d["noisy"]), "fit", float(d["noise"])
t1, c1 = time.perf_counter(), time.process_time()
ds.estimate(rod, mat, **kw)
t2, c2 = time.perf_counter(), time.process_time()
ds.estimate(rod, mat, **kw)
t3 = time.perf_counter()
done = "-" if _jit.wait_for_background() is None else f"{time.perf_counter() - t0:.1f}"
here = sum(sum(k._numba._cache_misses.values()) for k in _jit._KERNELS if k._numba is not None)
print(f"{t1 - t0:.2f} {t2 - t1:.3f} {c2 - c1:.3f} {t3 - t2:.3f} {done} {here}")
"""

#: ``ds2f-opt compile`` in a new process (the README's install step).
_COMPILE = """
from ds2f_opt import _jit
code, seconds = _jit.compile_kernels()
print(code, f"{seconds:.1f}")
"""

#: The first-call cases: what the new process estimates (n = 32, one clamp, gravity).
FIRST_CALL_CASES = ("svd frames", "svd positions", "convex", "fit")
#: Node noise of the fit's first-call case (m).
FIRST_CALL_NOISE = 5e-4


def first_call(in_process: bool) -> None:
    """First estimates of new processes, each case with its own empty kernel cache
    (``NUMBA_CACHE_DIR``, a temporary directory: a cold cache of this checkout's code) and
    then the cache that process and its background compilation left; with ``in_process``
    also with an empty cache and ``DS2F_OPT_BACKGROUND_COMPILE=0`` (compiled in the
    process, the behaviour before the background compilation)."""
    import tempfile

    here = os.path.dirname(os.path.abspath(__file__))
    rod, mat, gravity, _, _ = cantilever(32)
    noisy = rod.nodes + FIRST_CALL_NOISE * np.random.default_rng(1).normal(size=rod.nodes.shape)
    noisy[:2] = rod.nodes[:2]  # the clamp's nodes are exact
    material = [mat.bend_stiffness, mat.twist_stiffness, mat.mass_per_length]
    print(machine_state())
    print("first ds.estimate calls of a new process, n = 32, one clamp (s):")
    header = f"{'case':14s} {'kernel cache':22s} {'import+rod':>10s} {'first':>7s} {'(CPU)':>7s}"
    header += f" {'second':>7s}"
    header += f" {'compiled after':>14s} {'compiled here':>13s}"
    print(header)
    print("-" * len(header))
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "rod.npz")
        np.savez(
            path,
            nodes=rod.nodes,
            frames=rod.frames,
            noisy=noisy,
            gravity=gravity,
            material=material,
            noise=FIRST_CALL_NOISE,
        )
        targets: list[tuple[str, float, float]] = []
        for case in FIRST_CALL_CASES:
            runs = [("empty", {}), ("filled", {}), ("after compile", {})]
            if in_process:
                runs.append(("empty, in-process", {"DS2F_OPT_BACKGROUND_COMPILE": "0"}))
            with (
                tempfile.TemporaryDirectory() as cache,
                tempfile.TemporaryDirectory() as cold,
                tempfile.TemporaryDirectory() as installed,
            ):
                run_script(_COMPILE, here, installed)
                for label, env in runs:
                    where = cold if env else installed if label == "after compile" else cache
                    out = run_script(_FIRST_CALL, here, where, case, path, **env)
                    print(
                        f"{case:14s} {label:22s} {out[0]:>10s} {out[1]:>7s} {out[2]:>7s}"
                        f" {out[3]:>7s} {out[4]:>14s} {out[5]:>13s}",
                        flush=True,
                    )
                    if label == "after compile":
                        first = float(out[0]) + float(out[1])
                        targets.append((f"{case}: first estimate after install", 3.0, first))
    print(machine_state())
    print(target_table(targets, unit="s"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="n = 32 and 100 only, fewer repeats")
    ap.add_argument(
        "--first-call", action="store_true", help="time the first calls of new processes"
    )
    ap.add_argument(
        "--in-process",
        action="store_true",
        help="with --first-call: also compile in the process (no background compilation)",
    )
    args = ap.parse_args()
    if args.first_call:
        first_call(args.in_process)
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
