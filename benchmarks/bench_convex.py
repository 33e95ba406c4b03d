"""Speed of method="convex" in streaming use: time per frame (plain script, not a test).

A stream is a sequence of noise-free static equilibria of one rod whose loads change from
frame to frame, estimated one after the other by one :class:`ConvexEstimator` (the program
is built for the first frame and re-solved for the others):

- ``mujoco-clamped``: the clamped 32-piece MuJoCo scene, two 3D contacts whose forces are
  scaled by 0.8 .. 1.2 over 4 frames (n = 32 only: larger MuJoCo cables settle for minutes);
- ``cantilever``: one clamp, two 3D loads, gravity, from the static forward model
  (:func:`ds2f_opt.statics.equilibrium`), 4 frames (3 at n = 1000), n = 32, 100, 1000.

Inputs: ``frames`` (the couples from the cable model and the given frames) and ``positions``
(frames unknown: two twist stages and the exact twist refit).  Configurations:

- ``clarabel``: the default estimator — direct Clarabel backend, group penalty, 2 reweighted
  passes, refit and clean-up, each frame's reweighting started from the previous frame's
  (the issue's target);
- ``estimator``: ``ds.Estimator(method="convex").update``, the public stream (the same
  program and warm start; the issue's target too);
- ``clarabel-cold``: ``ConvexEstimator(warm_start=False)``: every frame's passes from
  uniform weights, as one estimate;
- ``clarabel-rw1``: one reweighted pass;
- ``cvxpy-dpp``: the CVXPY formulation with ``cp.Parameter`` data (n <= 100);
- ``one-shot``: ``ds.estimate(method="convex")`` per frame (CVXPY problem built each time).

Columns: ``frame ms`` the median wall time of one ``estimate`` call over repeats of the whole
stream (minimum in brackets: the machine is shared by several engineers, so the minimum is
the better estimate of the cost), ``solver ms`` the part spent inside the solver (Clarabel
or CVXPY's solve, all passes), ``first ms`` the first frame (program build), ``max rel err``
the worst relative force error over the stream (every load must be found, nothing else).
``a+b µs`` is the time of one tiny numpy addition, a yardstick of the machine load.

Run::

    .venv/bin/python benchmarks/bench_convex.py [--quick] [--target]

Targets: issue 15, <= 2 ms per frame at n = 32 in streaming use (the ``clarabel`` and
``estimator`` rows); issue 4, <= 5 ms per frame at n = 32 (Clarabel, group penalty,
reweighting included) and <= 300 ms at n = 1000: the ``clarabel`` rows with ``frames``
input.  ``--target`` runs only those rows (n = 32 and 1000, with ``clarabel-cold`` beside them);
every run ends with the targets against the measured medians and the machine's state
(``bench_common.machine_state``).
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Callable

import numpy as np
from bench_common import machine_state, target_table, worst_load_error

import ds2f_opt as ds
from ds2f_opt import statics
from ds2f_opt.solvers.convex import ConvexEstimator

Frame = tuple[ds.Rod, np.ndarray]  # (rod, load forces (k, 3))
#: Targets: median wall time per frame (s) by n (issue 15 at n = 32, issue 4 at n = 1000).
TARGET_S = {32: 2e-3, 1000: 0.3}


def cantilever(n: int, scales: list[float]) -> tuple[list[Frame], ds.Material, np.ndarray, list]:
    mat = ds.Material.round(radius=3e-3, youngs_modulus=3e7, shear_modulus=1e7, density=2000)
    th = np.radians(30.0)
    pose = np.array([[np.cos(th), 0, -np.sin(th)], [0, 1, 0], [np.sin(th), 0, np.cos(th)]])
    pieces = [int(n * 0.35), int(n * 0.6)]
    base = np.array([[0.03, 0.05, -0.03], [-0.02, -0.04, 0.05]])
    frames: list[Frame] = []
    initial = None
    for s in scales:
        forces = base * s
        loads = [
            statics.PointLoad(p, f, r) for p, f, r in zip(pieces, forces, (0.5, 0.3), strict=True)
        ]
        eq = statics.equilibrium(
            np.full(n, 0.5 / n),
            mat,
            [statics.ClampPose(0, np.zeros(3), pose)],
            loads,
            initial=initial,
            max_iter=100,
        )
        if not eq.converged:
            raise RuntimeError(f"forward equilibrium did not converge at n={n}")
        initial = ds.Rod(eq.nodes, eq.frames)
        frames.append((initial, forces))
    return frames, mat, np.array([0.0, 0.0, -9.81]), pieces


def mujoco_clamped(scales: list[float]) -> tuple[list[Frame], ds.Material, np.ndarray, list]:
    from ds2f_opt.sim import Load, SceneSpec, simulate

    frames: list[Frame] = []
    gt = None
    for s in scales:
        loads = [Load(12, (0.3 * s, 0.5 * s, -0.3 * s), 0.5), Load(18, (-0.2, -0.4, 0.5 * s), 0.3)]
        gt = simulate(SceneSpec(kind="clamped", n_pieces=32), loads, tol=1e-7, max_steps=40000)
        frames.append((gt.rod(), np.asarray(gt.load_forces)))
    assert gt is not None
    return frames, gt.material, np.asarray(gt.gravity), [12, 18]


def stream(
    make: Callable[[], Callable[[ds.Rod], ds.Estimate]],
    frames: list[Frame],
    pieces: list[int],
    repeats: int,
    budget: float,
) -> tuple[float, float, float, float, float]:
    """(first, median, min, median solver) times in s and the worst error over the stream."""
    run = make()
    t0 = time.perf_counter()
    est = run(frames[0][0])
    first = time.perf_counter() - t0
    times, solver = [], []
    worst = worst_load_error(est, pieces, frames[0][1], require_success=True)
    start = time.perf_counter()
    for _ in range(repeats):
        for rod, forces in frames:
            t0 = time.perf_counter()
            est = run(rod)
            times.append(time.perf_counter() - t0)
            solver.append(est.diagnostics.get("solve_time_s", float("nan")))
            worst = max(worst, worst_load_error(est, pieces, forces, require_success=True))
        if time.perf_counter() - start > budget and len(times) >= 3:
            break
    return first, float(np.median(times)), float(np.min(times)), float(np.median(solver)), worst


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="n = 32 and 100 only, fewer repeats")
    ap.add_argument(
        "--target", action="store_true", help="only the issue's rows (clarabel, frames input)"
    )
    args = ap.parse_args()
    sizes = [32, 100] if args.quick else [32, 100, 1000]
    if args.target:
        sizes = [32] if args.quick else [32, 1000]
    budget = 2.0 if args.quick else 8.0

    # ds.Estimator warns per frame of a weakly determined tangential force (cantilever).
    warnings.simplefilter("ignore", ds.WeakEstimateWarning)
    print(machine_state())
    targets: list[tuple[str, float, float]] = []
    cases = [("mujoco-clamped", 32, lambda: mujoco_clamped([0.8, 0.93, 1.07, 1.2]))]
    for n in sizes:
        scales = [0.8, 1.0, 1.2] if n >= 1000 else [0.8, 0.93, 1.07, 1.2]
        cases.append(("cantilever", n, lambda n=n, s=scales: cantilever(n, s)))
    header = (
        f"{'case':15s} {'n':>5s} {'input':9s} {'config':13s} {'first ms':>9s} "
        f"{'frame ms (min)':>17s} {'solver ms':>9s} {'max rel err':>11s}"
    )
    print(header)
    print("-" * len(header))
    for name, n, build in cases:
        frames, mat, gravity, pieces = build()
        clamps = (0, n - 1) if name == "mujoco-clamped" else (0,)
        for label in ("frames",) if args.target else ("frames", "positions"):
            fr = frames if label == "frames" else [(ds.Rod(r.nodes), f) for r, f in frames]
            kw = {"gravity": gravity, "clamps": clamps}
            configs: dict[str, Callable[[], Callable[[ds.Rod], ds.Estimate]]] = {
                "clarabel": lambda n=n, mat=mat, kw=kw: ConvexEstimator(n, mat, **kw).estimate,
                "estimator": lambda mat=mat, kw=kw: ds.Estimator(mat, method="convex", **kw).update,
                "clarabel-cold": lambda n=n, mat=mat, kw=kw: (
                    ConvexEstimator(n, mat, warm_start=False, **kw).estimate
                ),
                "clarabel-rw1": lambda n=n, mat=mat, kw=kw: (
                    ConvexEstimator(n, mat, reweight=1, **kw).estimate
                ),
            }
            if n <= 100:
                configs["cvxpy-dpp"] = lambda n=n, mat=mat, kw=kw: (
                    ConvexEstimator(n, mat, backend="cvxpy", **kw).estimate
                )
                configs["one-shot"] = lambda mat=mat, kw=kw: (
                    lambda rod: ds.estimate(rod, mat, method="convex", **kw)
                )
            if args.target:
                configs = {c: configs[c] for c in ("clarabel", "estimator", "clarabel-cold")}
            elif label == "positions" and n >= 1000:
                configs = {"clarabel": configs["clarabel"]}
            for config, make in configs.items():
                reps = 1 if n >= 1000 else 50
                first, med, mn, sol, err = stream(make, fr, pieces, reps, budget)
                verdict = ""
                if args.target and config != "clarabel-cold":
                    limit = TARGET_S.get(n)
                    if limit is not None:
                        ok = med <= limit and err < 1e-6
                        verdict = f"  {'meets' if ok else 'MISSES'} {limit * 1e3:g} ms"
                print(
                    f"{name:15s} {n:5d} {label:9s} {config:13s} {first * 1e3:9.1f} "
                    f"{med * 1e3:8.2f} ({mn * 1e3:6.2f}) {sol * 1e3:9.2f} {err:11.1e}{verdict}",
                    flush=True,
                )
                if config == "clarabel" and label == "frames" and n in TARGET_S:
                    targets.append((f"{name} n = {n} frame", TARGET_S[n] * 1e3, med * 1e3))
                    if n == 32:  # issue 4's earlier target
                        targets.append((f"{name} n = {n} frame (issue 4)", 5.0, med * 1e3))
                if config == "estimator" and label == "frames" and n == 32:
                    targets.append((f"{name} n = {n} Estimator.update", 2.0, med * 1e3))
    print()
    print(target_table(targets))


if __name__ == "__main__":
    main()
