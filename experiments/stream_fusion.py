"""Temporal fusion of a static wire: force error against the number of fused frames.

Scenes: the MuJoCo clamped wire of ``experiments/fit_noise.py`` (32 pieces of 15.6 mm, both
end pieces welded, one contact of 0.3–1.5 N on pieces 5–26, or ``--contacts 2`` two at least
6 pieces apart, settled once and cached).  A
sequence is ``--frames`` independent noisy views of the same settled shape (iid Gaussian noise
σ on every coordinate except the clamp pieces' nodes, positions only).  One
``ds.Estimator(..., noise=σ, fuse=True)`` runs over each sequence; the estimate of frame ``k``
(counting from 1) is that of the mean of ``k`` frames, with ``noise=σ/√k`` passed to the method
(``diagnostics["fused_frames"]`` confirms ``k``: the motion test did not restart the window).
``--twist known`` gives the fit the clamp pieces' orientations (``clamp_frames=``, a
gripper's known pose); by default (``fit``) the twist between the clamps is fitted.

Scores (:func:`fit_noise.score`): relative force error of each true contact (a missed contact
counts 1); the table gives the median and the root mean square over scenes and draws, the RMS
relative to ``k = 1`` (``÷ k=1``) and the ``1/√k`` of independent noise.

Run::

    .venv/bin/python experiments/stream_fusion.py                  # the table of docs/results.md
    .venv/bin/python experiments/stream_fusion.py --twist known --methods fit
    .venv/bin/python experiments/stream_fusion.py --contacts 2 --methods fit
    .venv/bin/python experiments/stream_fusion.py --quick          # 2 scenes, 1 draw

Prints a markdown table and writes ``--out`` (JSON) if given.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np
from fit_noise import make_scene, noisy_nodes, score

import ds2f_opt as ds

#: The numbers of fused frames reported.
KS = (1, 2, 4, 8, 16)


def run_sequence(
    gt: Any, method: str, sigma: float, frames: int, seed: int, twist: str = "fit"
) -> list[dict[str, Any]]:
    """One fused sequence of ``frames`` noisy views; the scores at the frames of :data:`KS`.
    ``twist="known"`` gives the fit the clamp pieces' orientations (``clamp_frames=``)."""
    rng = np.random.default_rng(seed)
    clamps = tuple(int(c) for c in gt.clamp_pieces)
    opts: dict[str, Any] = {}
    if twist == "known" and method == "fit":
        opts["clamp_frames"] = np.asarray(gt.frames)[list(clamps)]
    tracker = ds.Estimator(
        gt.material,
        method=method,
        gravity=gt.gravity,
        clamps=clamps,
        noise=sigma,
        fuse=True,
        **opts,
    )
    out = []
    for t in range(1, frames + 1):
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            est = tracker.update(ds.Rod(noisy_nodes(gt, sigma, rng)))
        elapsed = time.perf_counter() - t0
        if t in KS:
            row = score(gt, est)
            row.update(k=t, fused=int(est.diagnostics["fused_frames"]), time=elapsed)
            out.append(row)
    return out


def table(rows: list[dict[str, Any]], methods: list[str]) -> str:
    lines = [
        "| method | k fused | fused as asked | median err | ÷ k=1 | RMS err | ÷ k=1 | 1/√k | "
        "located | time s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for m in methods:
        base = None
        for k in KS:
            sel = [r for r in rows if r["method"] == m and r["k"] == k]
            if not sel:
                continue
            rel = np.concatenate([r["rel"] for r in sel])
            rms = float(np.sqrt(np.mean(rel**2)))
            med = float(np.median(rel))
            base = (med, rms) if k == 1 else base
            r_med = med / base[0] if base else math.nan
            r_rms = rms / base[1] if base else math.nan
            asked = np.mean([r["fused"] == k for r in sel])
            loc = np.mean(np.concatenate([r["located"] for r in sel]))
            lines.append(
                f"| {m} | {k} | {100 * asked:.0f}% | {100 * med:.1f}% | {r_med:.2f} | "
                f"{100 * rms:.1f}% | {r_rms:.2f} | {1 / math.sqrt(k):.2f} | {100 * loc:.0f}% | "
                f"{np.median([r['time'] for r in sel]):.2f} |"
            )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="2 scenes, 1 draw")
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--draws", type=int, default=2, help="noise sequences per scene")
    ap.add_argument("--sigma", type=float, default=0.5, help="node noise σ in mm")
    ap.add_argument("--contacts", type=int, default=1, help="loads per scene (fit_noise's)")
    ap.add_argument("--methods", nargs="+", default=["fit", "convex"])
    ap.add_argument(
        "--twist",
        choices=("fit", "known"),
        default="fit",
        help="fit: positions only (the twist between the clamps fitted); known: the fit gets "
        "the clamp pieces' orientations",
    )
    ap.add_argument(
        "--cache", type=Path, default=Path(os.environ.get("DS2F_FIT_CACHE", "/tmp/ds2f_fit_noise"))
    )
    ap.add_argument("--out", type=Path, default=None, help="JSON of every row")
    args = ap.parse_args()
    if args.quick:
        args.scenes, args.draws = 2, 1
    sigma = args.sigma * 1e-3
    scenes = [make_scene(args.contacts, seed, args.cache) for seed in range(args.scenes)]
    rows: list[dict[str, Any]] = []
    for m in args.methods:
        for s, gt in enumerate(scenes):
            for d in range(args.draws):
                for r in run_sequence(gt, m, sigma, max(KS), 1000 * s + d, args.twist):
                    rows.append({"method": m, "scene": s, "draw": d, **r})
    what = "positions only" if args.twist == "fit" else "clamp orientations known (fit)"
    print(f"σ = {args.sigma:g} mm, {args.scenes} scenes x {args.draws} draws, one contact, {what}")
    print(table(rows, args.methods))
    if args.out is not None:
        args.out.write_text(json.dumps(rows, default=float, indent=1))


if __name__ == "__main__":
    main()
