"""Time per ``method="fit"`` estimate at n = 32, cold and warm-started (a frame sequence).

Run::

    .venv/bin/python benchmarks/bench_fit.py                 # 1 and 2 contacts, σ = 0.5 mm
    .venv/bin/python benchmarks/bench_fit.py --frames 20 --sigma 1.0 --init svd

Frames are exact cable equilibria of the MuJoCo clamped scene (32 pieces of 15.6 mm, both end
pieces clamped) from :mod:`ds2f_opt.statics` (the same mechanics as MuJoCo to ~3e-9 m, so no
simulator is needed), a contact force turning slowly from frame to frame, plus Gaussian node
noise σ off the clamp nodes.  Every frame is estimated twice: cold (no prior) and warm
(``initial=`` the previous frame's estimate).  The clamp orientations are given
(``clamp_frames=``).  Wall-clock times on a shared machine: compare within one run.  The first
estimate of a process also pays imports (and, with ``init="convex"``, CVXPY's set-up); it is
run once before timing.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from bench_common import machine_state, target_table

import ds2f_opt as ds
from ds2f_opt.rod import zero_twist_frames
from ds2f_opt.sim import SceneSpec, initial_nodes
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium


def sequence(n_contacts: int, frames: int, sigma: float, seed: int = 0):
    """Noisy frames of a slowly changing load; yields (nodes, clamp frames, true forces)."""
    spec = SceneSpec(kind="clamped", n_pieces=32)
    x0 = initial_nodes(spec)
    f0 = zero_twist_frames(x0)
    poses = [ClampPose(c, x0[c], f0[c]) for c in spec.clamp_pieces]
    cframes = np.stack([p.frame for p in poses])
    ell = np.full(spec.n, spec.piece_length)
    rng = np.random.default_rng(seed)
    pieces = [15] if n_contacts == 1 else [9, 21]
    base = [np.array([0.3, 0.6, -0.4]), np.array([-0.4, 0.5, 0.2])][:n_contacts]
    keep = np.zeros(spec.n + 1, dtype=bool)
    for c in spec.clamp_pieces:
        keep[c] = keep[c + 1] = True
    prev = x0
    for k in range(frames):
        ang = 0.05 * k
        rot = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
        forces = [rot @ f for f in base]
        loads = [PointLoad(p, f, 0.4) for p, f in zip(pieces, forces, strict=True)]
        eq = equilibrium(ell, spec.material, poses, loads, spec.gravity, initial=prev)
        prev = eq.nodes
        y = np.array(eq.nodes)
        y[~keep] += rng.normal(0.0, sigma, (int((~keep).sum()), 3))
        yield y, cframes, spec, forces


def run(n_contacts: int, frames: int, sigma: float, init: str) -> dict[str, float]:
    cold, warm, errs_c, errs_w = [], [], [], []
    previous = None
    kwargs = {}
    for i, (y, cframes, spec, forces) in enumerate(sequence(n_contacts, frames + 1, sigma)):
        common = dict(
            method="fit",
            gravity=spec.gravity,
            clamps=spec.clamp_pieces,
            noise=sigma,
            clamp_frames=cframes,
            init=init,
        )
        t0 = time.perf_counter()
        est = ds.estimate(ds.Rod(y), spec.material, **common)
        t_cold = time.perf_counter() - t0
        t0 = time.perf_counter()
        if previous is not None:
            kwargs = {"initial": previous}
        est_w = ds.estimate(ds.Rod(y), spec.material, **common, **kwargs)
        t_warm = time.perf_counter() - t0
        previous = est_w
        if i == 0:
            continue  # warm-up frame (imports, first calls)
        cold.append(t_cold)
        warm.append(t_warm)
        for e, errs in ((est, errs_c), (est_w, errs_w)):
            fs = [c.force for c in e.external_contacts]
            if len(fs) == len(forces):
                fs = sorted(fs, key=lambda f: -f[0]) if n_contacts == 2 else fs
                tr = sorted(forces, key=lambda f: -f[0]) if n_contacts == 2 else forces
                errs.extend(
                    np.linalg.norm(a - b) / np.linalg.norm(b) for a, b in zip(fs, tr, strict=True)
                )
    return {
        "cold_median_s": statistics.median(cold),
        "cold_max_s": max(cold),
        "warm_median_s": statistics.median(warm),
        "warm_max_s": max(warm),
        "cold_median_err": statistics.median(errs_c) if errs_c else float("nan"),
        "warm_median_err": statistics.median(errs_w) if errs_w else float("nan"),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--sigma", type=float, default=0.5, help="node noise (mm)")
    ap.add_argument("--contacts", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--init", default="auto", choices=("auto", "convex", "svd", "none"))
    args = ap.parse_args()
    print(machine_state())
    targets: list[tuple[str, float, float]] = []
    print(
        f"n = 32, σ = {args.sigma} mm, {args.frames} frames, init = {args.init}\n"
        f"{'K':>2} {'cold median s':>14} {'cold max s':>11} {'warm median s':>14} "
        f"{'warm max s':>11} {'cold err':>9} {'warm err':>9}"
    )
    for k in args.contacts:
        r = run(k, args.frames, args.sigma * 1e-3, args.init)
        print(
            f"{k:>2} {r['cold_median_s']:>14.3f} {r['cold_max_s']:>11.3f} "
            f"{r['warm_median_s']:>14.3f} {r['warm_max_s']:>11.3f} "
            f"{100 * r['cold_median_err']:>8.1f}% {100 * r['warm_median_err']:>8.1f}%",
            flush=True,
        )
        # Issue 15: <= 33 ms per warm frame (median), <= 150 ms for a cold one.
        targets.append((f"fit warm frame, K = {k}", 33.0, r["warm_median_s"] * 1e3))
        targets.append((f"fit cold frame, K = {k}", 150.0, r["cold_median_s"] * 1e3))
    print()
    print(target_table(targets))


if __name__ == "__main__":
    main()
