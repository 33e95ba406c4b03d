"""The fit on floppy cantilevers: one clamp, a free end, one or two loads, noisy positions.

A 32-piece wire of 0.5 m (radius 3 mm, E = 30 MPa, 2000 kg/m³: EI = 1.9e-3 N m², weight
0.28 N, ``w L³ / EI ≈ 36``: it droops far) clamped at piece 0, the clamp tilted by a random
angle in [-17°, 46°] about y, under gravity and ``K`` point loads of 0.05–0.4 N (random
direction, piece 5–29, at least 6 pieces apart, random point on the piece).  The shapes are
exact equilibria of the package's own forward model (:func:`ds2f_opt.statics.equilibrium`;
no MuJoCo), with N(0, σ²) on every node but the clamp's two.  The fit runs positions only,
``noise=σ``, the clamp known, everything else default.

Columns: frames; not ok (status other than "ok"); frames with an invented contact (not
within one piece of a load); median and 90th percentile of the relative force error over
the loads (1 for a missed load); missed loads; median and largest time per frame.

Run::

    PYTHONPATH=. python experiments/fit_cantilever.py [--scenes 12] [--sigmas 0.001 0.5]
"""

from __future__ import annotations

import argparse
import time
import warnings
from multiprocessing import Pool
from typing import Any

import numpy as np

import ds2f_opt as ds
from ds2f_opt import metrics, statics

N_PIECES = 32
LENGTH = 0.5
MATERIAL = ds.Material.round(radius=3e-3, youngs_modulus=3e7, shear_modulus=1e7, density=2000)
GRAVITY = np.array([0.0, 0.0, -9.81])
FORCE_RANGE = (0.05, 0.4)
PIECE_RANGE = (5, 29)
MIN_GAP = 6


def make_scene(seed: int, k: int) -> tuple[statics.Equilibrium, list[statics.PointLoad]]:
    """The exact equilibrium of scene ``seed`` with ``k`` loads, and the loads."""
    rng = np.random.default_rng([seed, k, 7])
    for _attempt in range(20):
        th = rng.uniform(-0.3, 0.8)
        frame = np.array([[np.cos(th), 0, -np.sin(th)], [0, 1, 0], [np.sin(th), 0, np.cos(th)]])
        pieces: list[int] = []
        while len(pieces) < k:
            p = int(rng.integers(PIECE_RANGE[0], PIECE_RANGE[1] + 1))
            if all(abs(p - q) >= MIN_GAP for q in pieces):
                pieces.append(p)
        loads = []
        for p in sorted(pieces):
            d = rng.normal(size=3)
            f = d / np.linalg.norm(d) * rng.uniform(*FORCE_RANGE)
            loads.append(statics.PointLoad(p, f, float(rng.uniform(0.2, 0.8))))
        eq = statics.equilibrium(
            np.full(N_PIECES, LENGTH / N_PIECES),
            MATERIAL,
            [statics.ClampPose(0, np.zeros(3), frame)],
            loads,
            gravity=GRAVITY,
            max_iter=200,
        )
        if eq.converged:
            return eq, loads
    raise RuntimeError(f"no converged cantilever for seed {seed}")


def run_frame(job: tuple[int, int, float]) -> dict[str, Any]:
    """Fit one noisy frame; its scores."""
    seed, k, sigma = job
    warnings.simplefilter("ignore")
    eq, loads = make_scene(seed, k)
    rng = np.random.default_rng([seed, k, 99])
    x = eq.nodes + sigma * rng.normal(size=eq.nodes.shape)
    x[:2] = eq.nodes[:2]
    t0 = time.perf_counter()
    est = ds.estimate(ds.Rod(x), MATERIAL, method="fit", noise=sigma, gravity=GRAVITY, clamps=(0,))
    elapsed = time.perf_counter() - t0
    tangents = np.diff(eq.nodes, axis=0)
    tangents /= np.linalg.norm(tangents, axis=1)[:, None]
    truth = [
        metrics.TrueContact(
            ld.piece,
            eq.nodes[ld.piece] + ld.fraction * (eq.nodes[ld.piece + 1] - eq.nodes[ld.piece]),
            np.asarray(ld.force, float),
            tangents[ld.piece],
        )
        for ld in loads
    ]
    fs = metrics.score_estimate(est, truth, eq.nodes)
    return {
        "k": k,
        "ok": est.status.code.value == "ok",
        "rel": [1.0 if e is None else e.relative for e in fs.errors],
        "missed": [e is None for e in fs.errors],
        "invented": fs.contacts.fp > 0,
        "time": elapsed,
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=12, help="scenes per load count")
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.001, 0.5], help="mm")
    ap.add_argument("--contacts", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--processes", type=int, default=2)
    args = ap.parse_args(argv)
    print(
        "| σ (mm) | loads | frames | not ok | invented | median rel. error | p90 | missed "
        "| median time (s) | max time (s) |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    with Pool(args.processes) as pool:
        for sigma_mm in args.sigmas:
            for k in args.contacts:
                jobs = [(s, k, sigma_mm * 1e-3) for s in range(args.scenes)]
                rows = pool.map(run_frame, jobs, chunksize=1)
                rel = np.concatenate([r["rel"] for r in rows])
                missed = np.concatenate([r["missed"] for r in rows])
                times = np.array([r["time"] for r in rows])
                print(
                    f"| {sigma_mm:g} | {k} | {len(rows)} | {sum(not r['ok'] for r in rows)} "
                    f"| {sum(r['invented'] for r in rows)} | {100 * np.median(rel):.1f}% "
                    f"| {100 * np.quantile(rel, 0.9):.1f}% | {100 * missed.mean():.0f}% "
                    f"| {np.median(times):.2f} | {times.max():.2f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
