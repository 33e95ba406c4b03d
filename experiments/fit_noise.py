"""Accuracy of ``method="fit"`` on noisy positions-only shapes (MuJoCo ground truth).

Scenes: the MuJoCo clamped wire (32 pieces of 15.6 mm, both end pieces welded; ``--kind
dangling``: the paper's 58-piece wire welded at pieces 13 and 44, both ends free, loads on
pieces 3–55 but not on or next to a clamp), one or two contacts of 0.3–1.5 N on pieces 5–26
(two contacts at least 6 pieces apart), uniformly random
directions at least 10° from the loaded piece's tangent, random points of application (fraction
0.2–0.8 along the piece).  Each scene is settled once (``tol=1e-8``) and cached as ``.npz``.

A frame is the settled nodes plus iid Gaussian noise σ on every coordinate of every node except
the clamp pieces' nodes (their poses are known), positions only (no frames).  The fit gets
``clamps=`` the clamp pieces, ``noise=σ`` and, with ``--twist known`` (default), the clamp
pieces' orientations (``clamp_frames=``, a gripper's known pose); ``--twist fit`` fits the
twist between the clamps instead.

Scores (:func:`ds2f_opt.metrics.score_estimate`, a contact matches a true one on its piece or a
neighbouring one): relative force error and angle of the matched contacts (a missed contact
counts as error 1 and angle 90°), the fraction located, the fraction of frames with a spurious
(unmatched) contact, the fraction flagged ``tangential_weak``, the time per fit, and the
efficiency of the matched contacts: the RMS of the force errors in units of the fit's own
standard errors (``Contact.force_std``: 1 when the reported uncertainty is right) and the
median of ``|force_std| / |F|`` (the relative error the data allow at that noise).

Run::

    .venv/bin/python experiments/fit_noise.py                        # the full table
    .venv/bin/python experiments/fit_noise.py --quick                # 2 scenes per K, 1 draw
    .venv/bin/python experiments/fit_noise.py --sigmas 0.5 --contacts 1 --scenes 20 --draws 1

Prints a markdown table and writes ``--out`` (JSON) if given.

Measured (24 scenes per contact count, 2 noise draws per scene and σ > 0; 2-core shared
machine, times under load; σ = 0 rows: median relative error 1.9e-8 / 6.4e-9, the svd
method's 5.8e-9 / 4.0e-9 on the same frames):

``--twist known`` (clamp orientations given)

| σ mm | K | frames | median err | p90 | angle ° | located | spurious | weak | χ²/dof | time s |
|---|---|---|---|---|---|---|---|---|---|---|
| 0 | 1 | 24 | 0.0% | 0.0% | 0.00 | 100% | 0% | 0% | 0.00 | 0.11 |
| 0.5 | 1 | 48 | 3.5% | 25.2% | 1.33 | 100% | 0% | 12% | 0.98 | 0.39 |
| 1 | 1 | 48 | 8.0% | 48.0% | 2.79 | 98% | 0% | 26% | 0.99 | 0.44 |
| 0 | 2 | 24 | 0.0% | 0.0% | 0.00 | 100% | 0% | 0% | 0.00 | 0.50 |
| 0.5 | 2 | 48 | 14.3% | 65.7% | 5.28 | 98% | 4% | 18% | 1.04 | 0.98 |
| 1 | 2 | 48 | 24.1% | 100.0% | 10.74 | 92% | 8% | 52% | 0.97 | 1.12 |

``--twist fit`` (positions only, the twist between the clamps fitted)

| σ mm | K | frames | median err | p90 | angle ° | located | spurious | weak | χ²/dof | time s |
|---|---|---|---|---|---|---|---|---|---|---|
| 0 | 1 | 24 | 0.0% | 0.0% | 0.00 | 100% | 0% | 0% | 0.00 | 0.18 |
| 0.5 | 1 | 48 | 7.5% | 42.2% | 2.59 | 100% | 2% | 25% | 0.97 | 0.40 |
| 1 | 1 | 48 | 9.3% | 69.6% | 3.71 | 100% | 0% | 42% | 0.98 | 0.35 |
| 0 | 2 | 24 | 0.0% | 0.0% | 0.00 | 100% | 0% | 0% | 0.00 | 0.76 |
| 0.5 | 2 | 48 | 18.2% | 72.3% | 8.03 | 96% | 2% | 24% | 1.02 | 1.41 |
| 1 | 2 | 48 | 29.8% | 100.0% | 13.13 | 92% | 8% | 57% | 0.97 | 1.39 |

The errors are at the information limit of the data: the reported standard errors are
calibrated (median |error| / standard error per component 0.68 at σ = 0.5 mm one contact and
0.64 at σ = 1 mm two contacts, 0.674 for a Gaussian), and fixing the contact pieces at the
true ones changes the two-contact σ = 1 mm error only from 24 % to 20 %.  Large errors come from
contacts whose force along the wire is weakly determined (near the vertical clamp pieces, or
taut stretches), which are flagged ``tangential_weak``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from pathlib import Path
from typing import Any

import numpy as np

import ds2f_opt as ds
from ds2f_opt import metrics
from ds2f_opt.sim import GroundTruth, Load, SceneSpec, simulate

#: Scene generation parameters (see the module docstring).
FORCE_RANGE = (0.3, 1.5)
PIECE_RANGE = (5, 26)
MIN_GAP = 6
MIN_TANGENT_ANGLE = 10.0


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def make_scene(
    n_contacts: int, seed: int, cache: Path, n_pieces: int = 32, kind: str = "clamped"
) -> GroundTruth:
    """A settled scene with ``n_contacts`` random loads (cached by seed).  ``kind``:
    ``"clamped"`` (``n_pieces``, loads on :data:`PIECE_RANGE`) or ``"dangling"`` (the paper's
    58-piece scene, clamps on pieces 13 and 44, ends free: loads on pieces 3 to n - 3, not
    on or next to a clamp)."""
    if kind == "clamped":
        path = cache / f"fit_clamped_n{n_pieces}_k{n_contacts}_s{seed}.npz"
        spec = SceneSpec(kind="clamped", n_pieces=n_pieces)
        allowed = list(range(PIECE_RANGE[0], PIECE_RANGE[1] + 1))
    else:
        path = cache / f"fit_{kind}_k{n_contacts}_s{seed}.npz"
        spec = SceneSpec(kind=kind)
        near = {c + d for c in spec.clamp_pieces for d in (-1, 0, 1)}
        allowed = [p for p in range(3, spec.n_pieces - 2) if p not in near]
    if path.exists():
        return GroundTruth.load(path)
    rng = np.random.default_rng([seed, n_contacts, spec.n_pieces])
    for _attempt in range(30):
        pieces: list[int] = []
        while len(pieces) < n_contacts:
            # (clamped: the draw of the scenes cached before the dangling kind was added)
            p = int(
                rng.integers(allowed[0], allowed[-1] + 1)
                if kind == "clamped"
                else rng.choice(allowed)
            )
            if all(abs(p - q) >= MIN_GAP for q in pieces):
                pieces.append(p)
        loads = [
            Load(
                piece=p,
                force=tuple(_unit(rng.normal(size=3)) * rng.uniform(*FORCE_RANGE)),
                fraction=float(rng.uniform(0.2, 0.8)),
            )
            for p in sorted(pieces)
        ]
        gt = simulate(spec, loads, tol=1e-8, max_steps=60000)
        t = gt.rod(frames=False).tangents
        angles = [
            math.degrees(math.acos(min(1.0, abs(float(_unit(f) @ t[p])))))
            for p, f in zip(gt.load_pieces, gt.load_forces, strict=True)
        ]
        if gt.converged and min(angles) >= MIN_TANGENT_ANGLE:
            cache.mkdir(parents=True, exist_ok=True)
            gt.save(path)
            return gt
    raise RuntimeError(f"no admissible scene for seed {seed}")


def noisy_nodes(gt: GroundTruth, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Settled nodes + N(0, σ²) per coordinate; the clamp pieces' nodes exact."""
    x = np.array(gt.nodes, dtype=np.float64)
    keep = np.zeros(x.shape[0], dtype=bool)
    for c in gt.clamp_pieces:
        keep[c] = keep[c + 1] = True
    return x + np.where(keep[:, None], 0.0, rng.normal(scale=sigma, size=x.shape))


def run_fit(
    gt: GroundTruth, nodes: np.ndarray, sigma: float, twist: str, **options: Any
) -> tuple[ds.Estimate, float]:
    """The fit of one frame; returns the estimate and its wall time (s)."""
    clamps = tuple(int(c) for c in gt.clamp_pieces)
    opts = dict(options)
    if twist == "known":
        opts["clamp_frames"] = np.asarray(gt.frames)[list(clamps)]
    t0 = time.perf_counter()
    est = ds.estimate(
        ds.Rod(nodes),
        gt.material,
        method="fit",
        gravity=gt.gravity,
        clamps=clamps,
        noise=sigma,
        **opts,
    )
    return est, time.perf_counter() - t0


def score(gt: GroundTruth, est: ds.Estimate) -> dict[str, Any]:
    """Per-frame scores: errors per true contact, located, spurious, flags."""
    loads, clamps = metrics.true_contacts(gt)
    fs = metrics.score_estimate(est, loads, gt.nodes, clamps=clamps)
    rel, ang, located, weak = [], [], [], []
    for e in fs.errors:
        if e is None:
            rel.append(1.0)
            ang.append(90.0)
            located.append(False)
        else:
            rel.append(e.relative)
            ang.append(e.angle_deg)
            located.append(True)
    matched = {ci for ci, _ in fs.matches}
    for ci, c in enumerate(est.contacts):
        if ci in matched and not c.clamp:
            weak.append(c.tangential_weak)
    # The errors in units of the fit's own standard errors, and those relative to the load.
    z, rel_std = [], []
    for ci, ti in fs.matches:
        c = est.contacts[ci]
        if c.clamp:  # (a clamp's match indexes the true clamps)
            continue
        true = loads[ti]
        if c.force_std is not None and np.all(c.force_std > 0):
            z.extend(((c.force - true.force) / c.force_std).tolist())
            rel_std.append(float(np.linalg.norm(c.force_std) / np.linalg.norm(true.force)))
    return {
        "rel": rel,
        "angle": ang,
        "located": located,
        "spurious": fs.contacts.fp,
        "weak": weak,
        "z": z,
        "rel_std": rel_std,
        "chi2_dof": float(est.diagnostics.get("chi2_dof", math.nan)),
        "success": est.success,
    }


def _cat(rows: list[dict[str, Any]], key: str) -> np.ndarray:
    return np.array([v for r in rows for v in r[key]], dtype=np.float64)


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    rel = np.concatenate([r["rel"] for r in rows])
    ang = np.concatenate([r["angle"] for r in rows])
    loc = np.concatenate([r["located"] for r in rows])
    weak = [w for r in rows for w in r["weak"]]
    times = np.array([r["time"] for r in rows])
    return {
        "frames": len(rows),
        "contacts": int(rel.size),
        "median_rel": float(np.median(rel)),
        "p90_rel": float(np.quantile(rel, 0.9)),
        "median_angle": float(np.median(ang)),
        "located": float(np.mean(loc)),
        "spurious_frames": float(np.mean([r["spurious"] > 0 for r in rows])),
        "weak": float(np.mean(weak)) if weak else 0.0,
        "median_chi2_dof": float(np.median([r["chi2_dof"] for r in rows])),
        "z_rms": float(np.sqrt(np.mean(np.square(z)))) if (z := _cat(rows, "z")).size else math.nan,
        "median_rel_std": float(np.median(rs)) if (rs := _cat(rows, "rel_std")).size else math.nan,
        "median_time_s": float(np.median(times)),
        "max_time_s": float(times.max()),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sigmas", type=float, nargs="+", default=[0.0, 0.5, 1.0], help="mm")
    ap.add_argument("--contacts", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--scenes", type=int, default=20, help="scenes per contact count")
    ap.add_argument("--draws", type=int, default=2, help="noise draws per scene and σ > 0")
    ap.add_argument("--twist", choices=("known", "fit"), default="known")
    ap.add_argument("--kind", choices=("clamped", "dangling"), default="clamped", help="scene")
    ap.add_argument(
        "--init", choices=("auto", "convex", "svd", "none"), default=None, help="fit's init="
    )
    ap.add_argument(
        "--cache", type=Path, default=Path(os.environ.get("DS2F_FIT_CACHE", "/tmp/ds2f_fit_noise"))
    )
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--verbose", action="store_true")
    args = ap.parse_args(argv)
    if args.quick:
        args.scenes, args.draws = 2, 1
    results: dict[str, Any] = {"config": {k: str(v) for k, v in vars(args).items()}, "rows": []}
    table = [
        "| σ (mm) | contacts | frames | median rel. error | p90 rel. error | median angle (°) "
        "| located | spurious frames | weak flag | median χ²/dof | median time (s) "
        "| error / std (RMS) | median std / load |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k in args.contacts:
        scenes = [make_scene(k, seed, args.cache, kind=args.kind) for seed in range(args.scenes)]
        for sigma_mm in args.sigmas:
            sigma = sigma_mm * 1e-3
            rows = []
            draws = 1 if sigma == 0 else args.draws
            for si, gt in enumerate(scenes):
                for d in range(draws):
                    rng = np.random.default_rng([si, d, k, round(sigma_mm * 1000)])
                    nodes = noisy_nodes(gt, sigma, rng) if sigma > 0 else np.array(gt.nodes)
                    extra = {} if args.init is None else {"init": args.init}
                    est, elapsed = run_fit(gt, nodes, sigma, args.twist, **extra)
                    row = score(gt, est)
                    row["time"] = elapsed
                    row.update({"scene": si, "draw": d, "sigma_mm": sigma_mm, "k": k})
                    rows.append(row)
                    if args.verbose:
                        print(
                            f"k={k} σ={sigma_mm} scene {si} draw {d}: rel "
                            f"{np.round(row['rel'], 3)} loc {row['located']} spur "
                            f"{row['spurious']} t {elapsed:.2f}s",
                            flush=True,
                        )
            s = summarise(rows)
            s.update({"sigma_mm": sigma_mm, "k": k, "twist": args.twist})
            results["rows"].append({"summary": s, "frames": rows})
            table.append(
                f"| {sigma_mm:g} | {k} | {s['frames']} | {100 * s['median_rel']:.1f}% | "
                f"{100 * s['p90_rel']:.1f}% | {s['median_angle']:.2f} | "
                f"{100 * s['located']:.0f}% | {100 * s['spurious_frames']:.0f}% | "
                f"{100 * s['weak']:.0f}% | {s['median_chi2_dof']:.2f} | "
                f"{s['median_time_s']:.2f} | {s['z_rms']:.2f} | {100 * s['median_rel_std']:.1f}% |"
            )
            print(table[-1], flush=True)
    print()
    print(f"twist: {args.twist}")
    print("\n".join(table))
    results["table"] = "\n".join(table)
    if args.out is not None:
        args.out.write_text(json.dumps(results, indent=1, default=float))
    return results


if __name__ == "__main__":
    main()
