"""method="convex", positions only, on settled MuJoCo wires with contacts between two clamps.

Four scenes of the multicontact study (experiments/multicontact.toml: 32 pieces, clamps on
pieces 7 and 24, free ends beyond them, two or five 3D contacts, two or three of them between
the clamps, about 2.4 rad of twist between the clamps), stored as ground truth in
tests/data/mujoco.  From positions only the convex method once merged the whole span between
the clamps into one section with status ``ok`` (11 of the study's 382 contacts missed).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import ds2f_opt as ds
from ds2f_opt import metrics
from ds2f_opt.sim import GroundTruth

DATA = Path(__file__).parent / "data" / "mujoco"
SCENES = ["dangling_2_between_clamps", "dangling_5_a", "dangling_5_b", "dangling_5_c"]


@pytest.mark.parametrize("penalty", ["group", "l1"])
@pytest.mark.parametrize("name", SCENES)
def test_contacts_between_clamps_from_positions(name: str, penalty: str) -> None:
    gt = GroundTruth.load(DATA / f"{name}.npz")
    est = ds.estimate(
        gt.rod(frames=False),
        gt.material,
        method="convex",
        gravity=gt.gravity,
        clamps=tuple(int(c) for c in gt.clamp_pieces),
        penalty=penalty,
    )
    assert est.success, est.status
    loads, clamps = metrics.true_contacts(gt)
    score = metrics.score_estimate(est, loads, gt.nodes, clamps=clamps)
    found = [(c.first_piece, c.last_piece) for c in est.external_contacts]
    assert score.contacts.fn == 0 and score.contacts.fp == 0, found
    # Settled to 1e-8 (balance ~5e-10 of the couples): the twist solve and the refit recover
    # the loads to ~1e-8 (measured 2.4e-8 at most over the study's 340 contacts, n <= 50).
    errors = [e.relative for e in score.errors if e is not None]
    assert len(errors) == len(loads)
    assert max(errors) < 1e-6
    assert np.all(np.isfinite(est.internal_forces))
