"""Convex vs svd on noisy positions-only shapes: detection F1 and force error against σ.

Scenes: MuJoCo clamped wires (32 pieces of 15.6 mm, both end pieces welded), one or two
contacts of 0.5–1 N on pieces 5–26 (two contacts >= 6 pieces apart), directions at least
10° from the loaded piece's tangent.  Each scene is settled once (cached as ``.npz``).  A
frame is the settled nodes plus Gaussian node noise σ per coordinate, except the clamp pieces'
nodes (their poses are known), smoothed by :func:`ds2f_opt.io.smooth` (bending-energy fit,
discrepancy rule, clamp nodes kept) and estimated from positions only with
``clamps=`` the clamp pieces.  Every method sees the same smoothed nodes.

Scores (:func:`ds2f_opt.metrics.score_estimate`, a section matches a contact on it or on a
neighbouring piece): micro-averaged F1 of the external contacts, recall (fraction of contacts
found) and the median relative force error of the found ones.

Run::

    .venv/bin/python experiments/convex_noise.py                  # full curve (~15 min)
    .venv/bin/python experiments/convex_noise.py --quick          # 3 scenes, 2 draws
    .venv/bin/python experiments/convex_noise.py --sigmas 0.25 --contacts 1 --draws 10

Prints a markdown table and writes ``--out`` (JSON) if given; ``--per-scene`` adds the
contacts found per scene and :func:`tangent_stretch`; ``--smoother`` picks another method of
:func:`ds2f_opt.io.smooth`.

Measured (December 2026, default bending smoother; F1 / recall / median relative force error
of ``convex``; ``svd`` found no contact at any σ on these smoothed frames, F1 0; columns:
contacts, seed offset, scenes × draws)::

    .venv/bin/python experiments/convex_noise.py --scenes 24 --draws 5 --methods convex svd \
        --seed-offset 5000                                                      # 3.9 min
    .venv/bin/python experiments/convex_noise.py --scenes 8 --draws 5 --methods convex svd \
        --seed-offset 7000                                                      # 2.3 min

| σ mm | K=1, 5000, 24×5 | K=1, 7000, 8×5 | K=2, 5000, 24×5 | K=2, 7000, 8×5 |
|---|---|---|---|---|
| 0.1 | 0.94 / 0.97 / 10 % | 0.98 / 1.00 / 9 % | 0.95 / 0.94 / 21 % | 0.99 / 0.99 / 16 % |
| 0.25 | 0.90 / 0.94 / 20 % | 0.98 / 1.00 / 15 % | 0.86 / 0.85 / 36 % | 0.97 / 1.00 / 27 % |
| 0.5 | 0.88 / 0.90 / 21 % | 0.96 / 0.98 / 16 % | 0.77 / 0.73 / 49 % | 0.93 / 0.93 / 34 % |
| 1 | 0.87 / 0.86 / 28 % | 0.99 / 1.00 / 32 % | 0.67 / 0.61 / 51 % | 0.86 / 0.85 / 37 % |
| 2 | 0.67 / 0.62 / 35 % | 0.85 / 0.80 / 36 % | 0.57 / 0.48 / 54 % | 0.68 / 0.63 / 55 % |

K = 1, σ = 0.25 mm, offset 7000 with 24 scenes × 5 draws: 0.94 / 0.99 / 18 %.  With 8 scenes
the offset-5000 set gives 0.81 / 0.85 / 26 %: its scene 6005 (a 0.93 N contact on piece 9
whose force lies within 4–9° of the tangents of the five pieces between it and the clamp,
``tangent_stretch``) is missed in every draw, and is missed even on the exact nodes with
``noise=σ`` (the noise floor of the convex program places the jump on piece 4), so no
smoother can recover it; 8 scenes make one such scene 12.5 % of the recall.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path
from typing import Any

import numpy as np

import ds2f_opt as ds
from ds2f_opt import io, metrics
from ds2f_opt.sim import GroundTruth, Load, SceneSpec, simulate

#: Methods compared: label -> (method, options).  "convex" gets the node noise σ (the
#: known camera noise), "convex-data" estimates it from the data.
METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "convex": ("convex", {"pass_noise": True}),
    "convex-data": ("convex", {}),
    "svd": ("svd", {"pass_noise": True}),
    "svd-data": ("svd", {}),
}


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def make_scene(n_contacts: int, seed: int, cache: Path, n_pieces: int = 32) -> GroundTruth:
    """A settled clamped scene with ``n_contacts`` random loads (cached by seed)."""
    path = cache / f"clamped_n{n_pieces}_k{n_contacts}_s{seed}.npz"
    if path.exists():
        return GroundTruth.load(path)
    rng = np.random.default_rng(seed)
    spec = SceneSpec(kind="clamped", n_pieces=n_pieces)
    for _attempt in range(20):
        pieces: list[int] = []
        while len(pieces) < n_contacts:
            p = int(rng.integers(5, n_pieces - 5))
            if all(abs(p - q) >= 6 for q in pieces):
                pieces.append(p)
        loads = [
            Load(
                piece=p,
                force=tuple(_unit(rng.normal(size=3)) * rng.uniform(0.5, 1.0)),
                fraction=float(rng.uniform(0.2, 0.8)),
            )
            for p in sorted(pieces)
        ]
        gt = simulate(spec, loads, tol=1e-8)
        t = gt.rod(frames=False).tangents
        angles = [
            math.degrees(math.acos(min(1.0, abs(float(_unit(f) @ t[p])))))
            for p, f in zip(gt.load_pieces, gt.load_forces, strict=True)
        ]
        if gt.converged and min(angles) >= 10.0:
            cache.mkdir(parents=True, exist_ok=True)
            gt.save(path)
            return gt
    raise RuntimeError(f"no admissible scene for seed {seed}")


def noisy_nodes(
    gt: GroundTruth, sigma: float, rng: np.random.Generator, smoother: str = "bending"
) -> np.ndarray:
    """Settled nodes + N(0, σ²) per coordinate, clamp-piece nodes exact, then smoothed."""
    x = np.array(gt.nodes, dtype=np.float64)
    keep = np.zeros(x.shape[0], dtype=bool)
    for c in gt.clamp_pieces:
        keep[c] = keep[c + 1] = True
    y = x + np.where(keep[:, None], 0.0, rng.normal(scale=sigma, size=x.shape))
    return io.smooth(y, smoother, noise=sigma, clamps=tuple(int(c) for c in gt.clamp_pieces))


def tangent_stretch(gt: GroundTruth) -> list[tuple[int, float, int]]:
    """Per contact: how parallel its force is to the wire between it and the nearest clamp.

    Returns ``(piece, angle, count)``: the smallest angle (degrees) between the contact force
    and the tangents of the pieces strictly between the contact piece and the nearest clamp
    piece, and how many of those pieces lie within 10° of the force.  A force nearly along
    that stretch changes the couples there very little wherever along it it acts, so its
    location is weakly determined by positions (the scene filter checks only the loaded
    piece's own tangent).
    """
    t = gt.rod(frames=False).tangents
    clamps = [int(c) for c in gt.clamp_pieces]
    out = []
    for p, f in zip(gt.load_pieces, gt.load_forces, strict=True):
        p = int(p)
        u = _unit(np.asarray(f, dtype=np.float64))
        c = min(clamps, key=lambda q: abs(q - p)) if clamps else p
        lo, hi = (c + 1, p) if c < p else (p + 1, c)
        angles = [math.degrees(math.acos(min(1.0, abs(float(u @ t[i]))))) for i in range(lo, hi)]
        out.append((p, min(angles) if angles else math.nan, sum(a < 10.0 for a in angles)))
    return out


def run_method(
    label: str, gt: GroundTruth, nodes: np.ndarray, sigma: float
) -> tuple[metrics.FrameScore, float]:
    method, opts = METHODS[label]
    opts = dict(opts)
    pass_noise = opts.pop("pass_noise", False)
    t0 = time.perf_counter()
    est = ds.estimate(
        ds.Rod(nodes),
        gt.material,
        method=method,
        gravity=gt.gravity,
        clamps=tuple(int(c) for c in gt.clamp_pieces),
        noise=sigma if pass_noise and sigma > 0 else None,
        **opts,
    )
    elapsed = time.perf_counter() - t0
    loads, clamps = metrics.true_contacts(gt)
    return metrics.score_estimate(est, loads, gt.nodes, clamps=clamps), elapsed


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.1, 0.25, 0.5, 1.0, 2.0])
    ap.add_argument("--contacts", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--scenes", type=int, default=8, help="scenes per contact count")
    ap.add_argument("--draws", type=int, default=5, help="noise draws per scene and σ")
    ap.add_argument("--methods", nargs="+", default=list(METHODS))
    ap.add_argument(
        "--seed-offset",
        type=int,
        default=5000,
        help="scene seeds are offset + 1000 K + s (1000 K + s were used to tune the defaults)",
    )
    ap.add_argument("--smoother", choices=list(io.SMOOTHERS), default="bending")
    ap.add_argument(
        "--per-scene",
        action="store_true",
        help="also print contacts found per scene and the force-tangent angle (tangent_stretch)",
    )
    ap.add_argument("--cache", type=Path, default=Path("/tmp/ds2f_convex_noise"))
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        args.scenes, args.draws = 3, 2
    results: dict[str, Any] = {"config": {k: str(v) for k, v in vars(args).items()}, "rows": []}
    print("| K | σ (mm) | method | F1 | recall | precision | median rel. error | time (ms) |")
    print("|---|---|---|---|---|---|---|---|")
    for k in args.contacts:
        seeds = [args.seed_offset + 1000 * k + s for s in range(args.scenes)]
        scenes = [make_scene(k, seed, args.cache) for seed in seeds]
        for sigma_mm in args.sigmas:
            sigma = sigma_mm * 1e-3
            rng = np.random.default_rng(int(sigma_mm * 1e4) + 7 * k)
            frames = [
                (gt, noisy_nodes(gt, sigma, rng, args.smoother))
                for gt in scenes
                for _ in range(args.draws)
            ]
            for label in args.methods:
                counts = metrics.DetectionCounts()
                errors: list[float] = []
                times: list[float] = []
                found: dict[int, int] = {}
                for gt, nodes in frames:
                    score, dt = run_method(label, gt, nodes, sigma)
                    counts = counts + score.contacts
                    found[id(gt)] = found.get(id(gt), 0) + score.contacts.tp
                    errors += [e.relative for e in score.errors if e is not None]
                    times.append(dt)
                med = float(np.median(errors)) if errors else math.nan
                row = {
                    "contacts": k,
                    "sigma_mm": sigma_mm,
                    "method": label,
                    "frames": len(frames),
                    "f1": counts.f1,
                    "recall": counts.recall,
                    "precision": counts.precision,
                    "median_rel_error": med,
                    "median_time_ms": 1e3 * float(np.median(times)),
                }
                results["rows"].append(row)
                print(
                    f"| {k} | {sigma_mm:g} | {label} | {counts.f1:.3f} | {counts.recall:.3f} | "
                    f"{counts.precision:.3f} | {med:.3f} | {row['median_time_ms']:.1f} |",
                    flush=True,
                )
                if args.per_scene:
                    for seed, gt in zip(seeds, scenes, strict=True):
                        info = ", ".join(
                            f"piece {p}: {a:.0f}° min, {m} within 10°"
                            for p, a, m in tangent_stretch(gt)
                        )
                        print(
                            f"|   | seed {seed} | {label} | found {found.get(id(gt), 0)}/"
                            f"{k * args.draws} | {info} |||||"
                        )
    if args.out is not None:
        args.out.write_text(json.dumps(results, indent=2))
    return results


if __name__ == "__main__":
    main()
