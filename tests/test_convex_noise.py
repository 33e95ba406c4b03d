"""method="convex" on noisy positions-only MuJoCo shapes (issue 4, noise acceptance).

Measurement model (tests/test_convex_cases.noisy_frame): node noise σ per coordinate except
on the clamp pieces, whose poses are known; the methods get these raw nodes with ``clamps=``
and ``noise=σ``, positions only, and handle them themselves (``smooth="auto"``: the bending
smoother of ds2f_opt.io with the clamp nodes kept and the given σ; convex then keeps σ for its
noise rule, svd drops it from its threshold).  The convex estimates are the same, bit for bit,
as those of the explicit pipeline these tests used before (``io.smooth`` with the clamps and
σ, then ``noise=σ``).  The scenes here use their own seeds (not those the defaults were tuned
on).

- slow: at σ = 0.25 mm on one-contact 32-piece clamped scenes (0.5–1 N, directions at least
  10° from the tangent) the contact is found in >= 90% of the frames with a median relative
  force error <= 30% (16 scenes × 4 draws; measured 95% and 20%, the first 8 scenes alone
  100% and 22%; experiments/convex_noise.py: 94% / 20% and 99% / 18% on 24 scenes × 5 draws
  of two other seed sets).  Sixteen scenes, because one scene whose force lies along the
  wire between it and a clamp (``tangent_stretch`` in experiments/convex_noise.py) is missed
  in every draw and would be 12.5% of an 8-scene recall;
- slow: at every σ in 0.1–2 mm convex F1 >= svd F1 on the same raw frames (measured: convex
  1.00, 0.98, 0.98, 0.77, 0.63 and svd, smoothing itself, 0.50, 0.45, 0.38, 0.44, 0.31 at
  σ = 0.1, 0.25, 0.5, 1, 2 mm; svd given the smoothed frames and ``noise=σ`` found nothing);
- slow: three frames at σ = 0.25 mm on one scene (a quick look while editing; the default run
  covers MuJoCo noise-free in test_convex_mujoco.py).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_convex_cases import noisy_frame, scene

import ds2f_opt as ds
from ds2f_opt import metrics

pytest.importorskip("mujoco")


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def scenes(n_contacts: int, count: int, seed0: int) -> list:
    """``count`` settled clamped scenes with random loads 10° or more off the tangent."""
    out = []
    seed = seed0
    while len(out) < count:
        rng = np.random.default_rng(seed)
        seed += 1
        pieces: list[int] = []
        while len(pieces) < n_contacts:
            p = int(rng.integers(5, 27))
            if all(abs(p - q) >= 6 for q in pieces):
                pieces.append(p)
        loads = tuple(
            (
                p,
                tuple(float(v) for v in _unit(rng.normal(size=3)) * rng.uniform(0.5, 1.0)),
                float(rng.uniform(0.2, 0.8)),
            )
            for p in sorted(pieces)
        )
        gt = scene("clamped", 32, loads)
        t = gt.rod(frames=False).tangents
        angles = [
            math.degrees(math.acos(min(1.0, abs(float(_unit(f) @ t[p])))))
            for p, f in zip(gt.load_pieces, gt.load_forces, strict=True)
        ]
        if min(angles) >= 10.0:
            out.append(gt)
    return out


def score(gt, nodes: np.ndarray, sigma: float, method: str) -> metrics.FrameScore:
    est = ds.estimate(
        ds.Rod(nodes),
        gt.material,
        method=method,
        gravity=gt.gravity,
        clamps=tuple(int(c) for c in gt.clamp_pieces),
        noise=sigma,
    )
    loads, clamps = metrics.true_contacts(gt)
    return metrics.score_estimate(est, loads, gt.nodes, clamps=clamps)


@pytest.mark.slow
def test_one_scene_quarter_millimetre() -> None:
    gt = scene("clamped", 32, ((15, (0.0, 0.5, -0.3), 0.5),))
    rng = np.random.default_rng(11)
    errors = []
    for _ in range(3):
        s = score(gt, noisy_frame(gt, 0.25e-3, rng), 0.25e-3, "convex")
        assert s.contacts.fp == 0 and s.contacts.tp == 1
        errors.append(s.errors[0].relative)
    assert float(np.median(errors)) <= 0.3


@pytest.mark.slow
def test_quarter_millimetre_one_contact_found_with_30_percent_error() -> None:
    sigma = 0.25e-3
    rng = np.random.default_rng(25)
    found, errors, frames = 0, [], 0
    for gt in scenes(1, 16, seed0=9000):
        for _ in range(4):
            s = score(gt, noisy_frame(gt, sigma, rng), sigma, "convex")
            frames += 1
            if s.errors[0] is not None:
                found += 1
                errors.append(s.errors[0].relative)
    assert found / frames >= 0.9, (found, frames)
    assert float(np.median(errors)) <= 0.3, errors


@pytest.mark.slow
@pytest.mark.parametrize("sigma_mm", [0.1, 0.25, 0.5, 1.0, 2.0])
def test_convex_f1_at_least_svd_f1(sigma_mm: float) -> None:
    sigma = sigma_mm * 1e-3
    rng = np.random.default_rng(int(sigma_mm * 100))
    counts = {"convex": metrics.DetectionCounts(), "svd": metrics.DetectionCounts()}
    for k, seed0 in ((1, 9100), (2, 9200)):
        for gt in scenes(k, 4, seed0=seed0):
            for _ in range(2):
                nodes = noisy_frame(gt, sigma, rng)
                for method in counts:
                    counts[method] = counts[method] + score(gt, nodes, sigma, method).contacts
    assert counts["convex"].f1 >= counts["svd"].f1, counts
