"""method="convex" on noise-free MuJoCo equilibria (ds2f_opt.sim): the acceptance of issue 4.

Every contact found, no spurious section, median relative force error <= 1e-3, for both
penalties, with the simulator's frames and from positions only (twist solved), with and without
the clamps named.  MuJoCo settles to max|qvel| < 1e-8, which leaves balance residuals ~1e-9 of
the couple scale: the forces come back to ~1e-8 (measured), so 1e-3 is the issue's bound, not
a tuned tolerance.  The default run simulates one clamped 32-piece scene (~5 s) with a contact
3 pieces from a clamp; the full matrix (both scene kinds, K = 1..6 contacts >= 4 pieces apart,
contacts 3 pieces from a clamp and on free ends) is marked slow (~4 min).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_convex_cases import match_contacts, rel_err, scene

import ds2f_opt as ds

pytest.importorskip("mujoco")

QUICK = (
    (3, (0.2, 0.3, 0.1), 0.3),
    (15, (0.0, 0.5, -0.3), 0.5),
    (24, (-0.3, -0.2, 0.4), 0.7),
)


def check(gt, est: ds.Estimate, median_tol: float = 1e-3) -> list[float]:
    assert est.success, est.status
    found = match_contacts(est, gt.load_pieces, gt.clamp_pieces)
    errs = [rel_err(c.force, f) for c, f in zip(found, gt.load_forces, strict=True)]
    assert float(np.median(errs)) <= median_tol, errs
    return errs


def run(gt, frames: bool, clamps: bool, **kw) -> ds.Estimate:
    return ds.estimate(
        gt.rod(frames=frames),
        gt.material,
        method="convex",
        gravity=gt.gravity,
        clamps=tuple(int(c) for c in gt.clamp_pieces) if clamps else None,
        **kw,
    )


@pytest.mark.parametrize("penalty", ["group", "l1"])
def test_quick_clamped_scene_with_frames(penalty: str) -> None:
    gt = scene("clamped", 32, QUICK)
    for clamps in (True, False):
        errs = check(gt, run(gt, True, clamps, penalty=penalty, backend="clarabel"))
        assert max(errs) < 1e-6  # measured ~1e-8: the settling residual


def test_quick_clamped_scene_positions_only() -> None:
    """No frames: the twist is solved (two stages, exact refit) — the with-frames accuracy."""
    gt = scene("clamped", 32, QUICK)
    est = run(gt, False, True, backend="clarabel")
    errs = check(gt, est)
    assert max(errs) < 1e-6
    assert est.twist == "solve" and est.twist_angles is not None


def test_quick_agrees_with_svd_where_svd_separates_the_contacts() -> None:
    """svd cannot separate the contact 3 pieces from the clamp (its windows need 3 pieces);
    on the other two both pool the same runs and agree to rounding."""
    gt = scene("clamped", 32, QUICK)
    a = run(gt, True, True)
    b = ds.estimate(
        gt.rod(), gt.material, method="svd", gravity=gt.gravity, clamps=tuple(gt.clamp_pieces)
    )
    for piece in (15, 24):
        (ca,) = [c for c in a.external_contacts if piece in c.pieces]
        (cb,) = [c for c in b.external_contacts if piece in c.pieces]
        # rtol on the vector (a component ~1e-10 N of a 0.6 N force is rounding).
        assert rel_err(ca.force, cb.force) < 1e-4


def _loads(pieces: list[int], seed: int) -> tuple:
    rng = np.random.default_rng(seed)
    out = []
    for p in pieces:
        f = rng.normal(size=3)
        f *= rng.uniform(0.3, 0.8) / np.linalg.norm(f)
        out.append((p, tuple(float(v) for v in f), float(rng.uniform(0.1, 0.9))))
    return tuple(out)


# Clamped: clamps at 0 and 31.  Dangling (58 pieces): clamps at 13 and 44, free ends beyond.
MATRIX = [
    ("clamped", 32, [15]),
    ("clamped", 32, [3, 20]),
    ("clamped", 32, [3, 12, 22]),
    ("clamped", 32, [3, 10, 17, 28]),
    ("clamped", 32, [3, 9, 15, 21, 28]),
    ("clamped", 32, [3, 8, 13, 18, 23, 28]),
    ("dangling", 58, [16, 41]),
    ("dangling", 58, [5, 10, 16, 23, 30, 41]),
    ("dangling", 58, [16, 22, 29, 35, 41, 50]),
]


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "n", "pieces"), MATRIX)
def test_matrix(kind: str, n: int, pieces: list[int]) -> None:
    gt = scene(kind, n, _loads(pieces, seed=sum(pieces)))
    errors = []
    for penalty in ("group", "l1"):
        for frames, clamps in ((True, True), (True, False), (False, True)):
            errors += check(gt, run(gt, frames, clamps, penalty=penalty, backend="clarabel"))
    assert max(errors) < 1e-4  # measured <= 3e-8
