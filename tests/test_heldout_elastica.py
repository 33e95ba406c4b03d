"""Held-out check from an independent simulator: PyElastica (Cosserat rod) equilibria.

The scenes in ``tests/data/elastica`` were produced by ``experiments/heldout/elastica_scenes.py``
(PyElastica 1.0, shearable and extensible rods, node forces, lumped node masses).  Nothing in
ds2f_opt was tuned on them; they check that the estimators work on the physics, not on our own
simulator.  A force on node ``k`` disturbs pieces ``k-1`` and ``k``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import ds2f_opt as ds

DATA = Path(__file__).parent / "data" / "elastica"
SCENES = sorted(p.stem for p in DATA.glob("*.npz"))
# Curved scenes (the paper's U-shaped wire, with and without dangling ends), a taut wire and a
# nearly straight cantilever (0.35° per joint: below the paper's parallel test, whose forces
# along the wire are weakly but still determined on exact data).
OBSERVABLE = SCENES


def load(name: str) -> tuple[dict, ds.Material]:
    d = dict(np.load(DATA / f"{name}.npz"))
    mat = ds.Material.round(
        float(d["radius"]),
        float(d["youngs_modulus"]),
        float(d["shear_modulus"]),
        float(d["density"]),
    )
    return d, mat


def match(est: ds.Estimate, nodes: np.ndarray) -> list[ds.Contact | None]:
    """For each loaded node, the external section containing one of its two pieces."""
    ext = [c for c in est.contacts if not c.clamp and c.magnitude > 0.01]
    out = []
    for k in nodes:
        hits = [c for c in ext if c.first_piece <= k <= c.last_piece + 1]
        out.append(hits[0] if len(hits) == 1 else None)
    return out


def test_scenes_present() -> None:
    assert len(SCENES) >= 8


@pytest.mark.parametrize("frames", [True, False], ids=["frames", "positions"])
@pytest.mark.parametrize("method", ["svd", "convex"])
@pytest.mark.parametrize("name", OBSERVABLE)
def test_node_forces_are_recovered(name: str, method: str, frames: bool) -> None:
    d, mat = load(name)
    rod = ds.Rod(d["nodes"], d["frames"] if frames else None)
    est = ds.estimate(rod, mat, method=method, gravity=d["gravity"], clamps=d["clamp_pieces"])
    assert est.success, est.status
    smallest = float(np.linalg.norm(d["forces"], axis=1).min())
    # Sections beyond the true loads may only carry rounding-sized forces along a nearly
    # straight wire (the taut scene: < 1 % of the smallest load, flagged or not).
    ext = [c for c in est.contacts if not c.clamp and c.magnitude > 0.01 * smallest]
    assert len(ext) == len(d["force_nodes"]), [(c.first_piece, c.last_piece) for c in ext]
    for contact, force in zip(match(est, d["force_nodes"]), d["forces"], strict=True):
        assert contact is not None
        # Model mismatch (shear, extension, Voronoi curvature) is ~1e-4 of the couple scale;
        # measured errors are 0.1–1.2 %.  3 % leaves room without hiding a real regression.
        err = np.linalg.norm(contact.force - force) / np.linalg.norm(force)
        assert err < 0.03, (contact.force, force)
