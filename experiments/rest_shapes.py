"""Curved rest shapes on MuJoCo ground truth: plugin agreement, method errors, invented sections.

Clamped 0.5 m wires of 32 pieces (both ends clamped) with a random smooth rest curvature (RMS
1-3 1/m, :func:`ds2f_opt.sim.scene.rest_nodes`) and K = 0-2 contacts.  For every case: the
cable model's couples with the true rest shape against the plugin's, the svd and convex
estimates (frames given) with and without the rest shape, and the number of sections the
estimate invents (external sections on pieces without a load).

Usage::

    PYTHONPATH=. python experiments/rest_shapes.py [--cases 48] [--save-fixtures DIR]
"""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

import ds2f_opt as ds
from ds2f_opt.sim import GroundTruth, Load, SceneSpec, simulate

#: The cached fixtures of tests/test_rest.py: (name, RMS rest curvature, seed, loads).
FIXTURES = (
    ("curved_rest_0", 2.0, 11, ()),
    ("curved_rest_1", 1.5, 12, ((12, (0.1, 0.2, -0.3)),)),
    ("curved_rest_2", 3.0, 13, ((9, (0.2, -0.1, 0.25)), (21, (-0.15, 0.1, 0.2)))),
)


def case(index: int) -> tuple[SceneSpec, list[Load]]:
    """Held-out case ``index``: rest curvature, seed and 0-2 random contacts."""
    rng = np.random.default_rng(1000 + index)
    spec = SceneSpec(
        n_pieces=32, rest_curvature=float(rng.uniform(1.0, 3.0)), rest_seed=1000 + index
    )
    k = index % 3
    pieces = sorted(rng.choice(np.arange(5, 27), size=k, replace=False)) if k else []
    if k == 2 and pieces[1] - pieces[0] < 5:
        pieces[1] = min(pieces[0] + 5, 26)
    loads = [
        Load(piece=int(p), force=tuple(float(v) for v in rng.uniform(-0.3, 0.3, size=3)))
        for p in pieces
    ]
    return spec, loads


def evaluate(gt: GroundTruth) -> dict[str, float]:
    """Plugin agreement, the methods' worst relative force error with the rest shape, and
    the sections they invent with and without it (frames given)."""
    rod, mat = gt.rod(), gt.material
    c = ds.elastic_torques(rod, mat, rest=gt.rest())
    out = {"plugin": float(np.abs(c - gt.couples).max() / np.abs(gt.couples).max())}
    loads = {int(p): f for p, f in zip(gt.load_pieces, gt.load_forces, strict=True)}
    clamps = tuple(int(c) for c in gt.clamp_pieces)
    for method in ("svd", "convex"):
        for label, rest in (("rest", gt.rest()), ("straight", None)):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                est = ds.estimate(
                    rod, mat, method=method, gravity=gt.gravity, clamps=clamps, rest=rest
                )
            invented, err = 0, 0.0
            found = set()
            for ct in est.external_contacts:
                hit = [p for p in loads if ct.first_piece <= p <= ct.last_piece]
                if not hit:
                    invented += 1
                    continue
                found.update(hit)
                f = sum(loads[p] for p in hit)
                err = max(err, float(np.linalg.norm(ct.force - f) / np.linalg.norm(f)))
            if set(loads) - found:
                err = float("inf")
            out[f"{method}_{label}_invented"] = invented
            out[f"{method}_{label}_error"] = err
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=48)
    ap.add_argument("--save-fixtures", type=Path, default=None)
    args = ap.parse_args()
    if args.save_fixtures is not None:
        for name, rms, seed, loads in FIXTURES:
            spec = SceneSpec(n_pieces=32, rest_curvature=rms, rest_seed=seed)
            gt = simulate(spec, [Load(p, f) for p, f in loads], tol=1e-8, max_steps=60000)
            print(name, gt, gt.save(args.save_fixtures / f"{name}.npz"))
        return
    rows = []
    for i in range(args.cases):
        spec, loads = case(i)
        gt = simulate(spec, loads, tol=1e-8, max_steps=60000)
        r = evaluate(gt)
        rows.append(r)
        print(
            i,
            f"K={len(loads)} rms={spec.rest_curvature:.2f}",
            {k: f"{v:.3g}" for k, v in r.items()},
        )
    keys = rows[0].keys()
    print("--- totals over", len(rows), "cases")
    for k in keys:
        v = np.array([r[k] for r in rows], dtype=float)
        print(
            k,
            "sum" if k.endswith("invented") else "max",
            v.sum() if k.endswith("invented") else v.max(),
        )


if __name__ == "__main__":
    main()
