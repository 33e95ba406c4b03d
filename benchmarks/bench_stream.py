"""Per-frame time of streaming estimation (ds.Estimator) against one-shot ds.estimate calls.

Sequences (no MuJoCo: exact equilibria of the static forward model, :func:`ds2f_opt.statics.
equilibrium`): the clamped 32-piece wire (15.6 mm pieces, both end pieces clamped), one or two
contacts sliding 1 mm per frame along the wire, their forces growing 3 % per frame, node noise
σ = 0.5 mm on every node but the clamp pieces', positions only.  Per method and case:

- ``one-shot ms``: median of ``ds.estimate(rod, ...)`` over the frames;
- ``first frame ms``: ``Estimator.update`` on the first frame (the cold frame: the convex
  program is built, the fit starts cold), median over ``--repeats`` new estimators;
- ``warm frames ms``: median of ``Estimator.update`` on the later frames;
- ``warm``: the fraction of later frames the fit warm-started (``diagnostics["init"] ==
  "initial"``); ``prog``: convex re-solved the program built on the first frame; ``-``: svd
  solves every frame alone;
- ``err one-shot``, ``err stream``: median relative force error of the true contacts over
  the later frames, one-shot and streamed (:func:`ds2f_opt.metrics.score_estimate`: a contact
  matches on its piece or a neighbouring one; a missed contact counts as 1).

``fit+frames`` is the fit with the clamp pieces' orientations known (``clamp_frames=``);
``fit`` fits the twist between the clamps, its warm frames from the previous fit's roll
within the first frame's bounds (``ds2f_opt/solvers/fit/stream.py``).  The process is warmed
up first (kernels compiled, CVXPY imported), so ``first frame`` is the per-wire cost, not the
per-install one (``bench_svd.py --first-call``).  Median of the frames,
``time.perf_counter``; the machine is shared, so compare rows of one run.

Run::

    .venv/bin/python benchmarks/bench_stream.py [--frames 12] [--repeats 3] [--methods fit ...]
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np
from bench_common import machine_state, target_table

import ds2f_opt as ds
from ds2f_opt.metrics import TrueContact, score_estimate
from ds2f_opt.rod import zero_twist_frames
from ds2f_opt.sim import SceneSpec, initial_nodes
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium

SPEC = SceneSpec(kind="clamped", n_pieces=32)
SIGMA = 5e-4
#: (arc length of the point in pieces, force in N) of each contact at frame 0.
CONTACTS = {
    1: [(12.6, (0.1, 0.5, -0.3))],
    2: [(9.6, (0.1, 0.5, -0.3)), (20.3, (-0.3, 0.2, 0.4))],
}


#: One frame's truth: the exact nodes (n+1, 3), m, and the true contacts.
Truth = tuple[np.ndarray, list[TrueContact]]


def sequence(k: int, frames: int, seed: int = 0) -> tuple[list[np.ndarray], list[Truth]]:
    """Noisy nodes of ``frames`` frames of the ``k``-contact case and their truth."""
    x0 = initial_nodes(SPEC)
    f0 = zero_twist_frames(x0)
    poses = [ClampPose(c, x0[c], f0[c]) for c in SPEC.clamp_pieces]
    ell = SPEC.piece_length
    rng = np.random.default_rng(seed)
    keep = np.zeros(SPEC.n + 1, dtype=bool)
    for c in SPEC.clamp_pieces:
        keep[c] = keep[c + 1] = True
    out, truth = [], []
    for t in range(frames):
        loads = []
        for s0, f in CONTACTS[k]:
            s = s0 + 1e-3 * t / ell
            p = int(s)
            loads.append(PointLoad(p, np.array(f) * (1 + 0.03 * t), s - p))
        eq = equilibrium(np.full(SPEC.n, ell), SPEC.material, poses, loads, SPEC.gravity)
        x = np.array(eq.nodes)
        true = []
        for ld in loads:
            e = x[ld.piece + 1] - x[ld.piece]
            point = x[ld.piece] + ld.fraction * e
            true.append(TrueContact(ld.piece, point, ld.force, e / np.linalg.norm(e)))
        truth.append((x, true))
        y = x.copy()
        y[~keep] += rng.normal(0.0, SIGMA, (int((~keep).sum()), 3))
        out.append(y)
    return out, truth


def errors(ests: list[ds.Estimate], truth: list[Truth]) -> list[float]:
    """Relative force error of every true contact of every frame (1 when missed)."""
    out = []
    for est, (nodes, true) in zip(ests, truth, strict=True):
        score = score_estimate(est, true, nodes)
        out += [1.0 if e is None else e.relative for e in score.errors]
    return out


def timed(fn: Callable[[], Any]) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument(
        "--repeats", type=int, default=3, help="new estimators timed on the first frame"
    )
    ap.add_argument(
        "--methods", nargs="+", default=None, help="rows to run (default all): svd convex fit ..."
    )
    args = ap.parse_args()
    mat, g, clamps = SPEC.material, np.array(SPEC.gravity), SPEC.clamp_pieces
    cframes = zero_twist_frames(initial_nodes(SPEC))[list(clamps)]
    methods: dict[str, tuple[str, dict[str, Any]]] = {
        "svd": ("svd", {}),
        "convex": ("convex", {}),
        "fit": ("fit", {}),
        "fit+frames": ("fit", {"clamp_frames": cframes}),
    }
    if args.methods is not None:
        unknown = set(args.methods) - set(methods)
        if unknown:
            ap.error(f"unknown --methods {sorted(unknown)}; choose from {list(methods)}")
        methods = {label: methods[label] for label in args.methods}
    seqs = {k: sequence(k, args.frames) for k in CONTACTS}
    warnings.simplefilter("ignore")
    for name, opts in methods.values():  # warm-up: kernels, imports
        ds.estimate(ds.Rod(seqs[1][0][0]), mat, name, g, clamps=clamps, noise=SIGMA, **opts)
    print(machine_state())
    print(f"n = {SPEC.n}, σ = {SIGMA * 1e3:g} mm, {args.frames} frames")
    targets: list[tuple[str, float, float]] = []
    header = (
        f"{'method':11s} {'K':>2s} {'one-shot ms':>12s} {'first frame ms':>15s} "
        f"{'warm frames ms':>15s} {'speed-up':>9s} {'warm':>5s} {'err one-shot':>13s} "
        f"{'err stream':>11s}"
    )
    print(header)
    print("-" * len(header))
    for label, (name, opts) in methods.items():
        for k, (frames, truth) in seqs.items():
            kw = dict(gravity=g, clamps=clamps, noise=SIGMA, **opts)
            shots = [
                timed(lambda y=y, m=name, kw=kw: ds.estimate(ds.Rod(y), mat, m, **kw))
                for y in frames
            ]
            one = [t for _, t in shots]
            tracker = ds.Estimator(mat, name, **kw)
            runs = [timed(lambda y=y, tr=tracker: tr.update(ds.Rod(y))) for y in frames]
            cold = [runs[0][1]] + [
                timed(
                    lambda m=name, kw=kw, y=frames[0]: ds.Estimator(mat, m, **kw).update(ds.Rod(y))
                )[1]
                for _ in range(args.repeats - 1)
            ]
            t_cold = float(np.median(cold))
            later = [t for _, t in runs[1:]]
            share = np.mean([e.diagnostics.get("init") == "initial" for e, _ in runs[1:]])
            # svd is stateless; convex re-solves its program (no warm start of Clarabel).
            warm = {"svd": "-", "convex": "prog"}.get(name, f"{100 * share:.0f}%")
            t_one, t_warm = float(np.median(one)), float(np.median(later))
            err_one = np.median(errors([e for e, _ in shots[1:]], truth[1:]))
            err_warm = np.median(errors([e for e, _ in runs[1:]], truth[1:]))
            print(
                f"{label:11s} {k:2d} {1e3 * t_one:12.1f} {1e3 * t_cold:15.1f} "
                f"{1e3 * t_warm:15.1f} {t_one / t_warm:8.2f}x {warm:>5s} "
                f"{100 * err_one:12.1f}% {100 * err_warm:10.1f}%",
                flush=True,
            )
            if name == "fit":  # issue 15: the fit at camera rate
                targets.append((f"{label} K = {k} warm frames", 33.0, 1e3 * t_warm))
                targets.append((f"{label} K = {k} first frame", 150.0, 1e3 * t_cold))
    print()
    print(target_table(targets))


if __name__ == "__main__":
    main()
