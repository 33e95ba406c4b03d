"""Scenario generation: the seeded random design, its constraints, scenario keys."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ds2f_opt.lab.design import (
    LoadSpec,
    Reference,
    Scenario,
    allowed_pieces,
    pick_pieces,
    random_design,
    random_direction,
)

_N = 32
# A fake unloaded shape: a planar arc, clamps at both ends (the clamped scene's layout).
_ARC = np.column_stack(
    [np.sin(np.linspace(0, 2.5, _N + 1)), np.zeros(_N + 1), -np.cos(np.linspace(0, 2.5, _N + 1))]
)
_TAN = np.diff(_ARC, axis=0)
_TAN /= np.linalg.norm(_TAN, axis=1, keepdims=True)
_REF = Reference(clamp_pieces=(0, _N - 1), free_ends=(False, False), tangents=_TAN)


def _cfg(**scenes):
    base = {
        "kinds": ["clamped"],
        "n_pieces": [_N],
        "contacts": [1, 3, 5],
        "repeats": 6,
        "min_gap": 3,
        "clamp_gap": 3,
        "tangential_fraction": 0.3,
    }
    base.update(scenes)
    return {"seed": 11, "scenes": base}


def test_random_design_is_seeded_and_respects_its_constraints():
    sc, skipped = random_design(_cfg(), lambda kind, n: _REF)
    again, _ = random_design(_cfg(), lambda kind, n: _REF)
    assert skipped == []
    assert [s.spec_dict() for s in sc] == [s.spec_dict() for s in again]
    other, _ = random_design({**_cfg(), "seed": 12}, lambda kind, n: _REF)
    assert [s.spec_dict() for s in sc] != [s.spec_dict() for s in other]
    n_tang = 0
    for s in sc:
        k = dict(s.tags)["K"]
        pieces = [ld.piece for ld in s.loads]
        assert len(pieces) == k
        assert pieces == sorted(pieces)
        assert np.all(np.diff(pieces) > 3)
        assert all(3 < p < _N - 1 - 3 for p in pieces)
        for ld in s.loads:
            m = float(np.linalg.norm(ld.force))
            assert 0.3 <= m <= 1.5
            assert 0.1 <= ld.fraction <= 0.9
            cosang = abs(np.dot(ld.force, _TAN[ld.piece])) / m
            if cosang > math.cos(math.radians(20.0)) - 1e-12:
                n_tang += 1
        assert dict(s.tags)["n_tangential"] <= k
    # 30% of the loads are drawn within 5-20° of the tangent (a random direction falls within
    # 20° of the tangent line with probability 1 - cos 20° = 6%): expect clearly more than 6%.
    total = sum(len(s.loads) for s in sc)
    assert n_tang / total > 0.15


def test_adding_grid_values_keeps_the_other_scenarios():
    small, _ = random_design(_cfg(contacts=[3]), lambda kind, n: _REF)
    large, _ = random_design(_cfg(contacts=[1, 3, 5]), lambda kind, n: _REF)
    k3 = [s.spec_dict() for s in large if dict(s.tags)["K"] == 3]
    assert k3 == [s.spec_dict() for s in small]


def test_infeasible_contact_counts_are_skipped_and_reported():
    sc, skipped = random_design(_cfg(n_pieces=[_N], contacts=[7]), lambda kind, n: _REF)
    # 24 allowed pieces (4..27) hold at most 1 + 23 // 4 = 6 contacts 4 pieces apart
    assert sc == []
    assert len(skipped) == 6 and "K=7" in skipped[0]


def test_pick_pieces_and_allowed_pieces_edge_cases():
    rng = np.random.default_rng(0)
    assert pick_pieces(rng, [1, 2, 3], 0, 3) == []
    assert pick_pieces(rng, [5], 2, 3) is None
    assert pick_pieces(rng, [0, 4, 8], 3, 3) == [0, 4, 8]
    dangling = Reference(clamp_pieces=(7, 24), free_ends=(True, True))
    allowed = allowed_pieces(dangling, 32, 3, 2)
    assert allowed == [2, 3, *range(11, 21), 28, 29]


def test_nearly_tangential_direction_lies_in_its_cone():
    rng = np.random.default_rng(3)
    t = np.array([0.0, 0.6, 0.8])
    for _ in range(200):
        d = random_direction(rng, t, True, (5.0, 20.0))
        assert np.linalg.norm(d) == pytest.approx(1.0)
        ang = math.degrees(math.acos(min(1.0, abs(float(d @ t)))))
        assert 5.0 - 1e-9 <= ang <= 20.0 + 1e-9
    with pytest.raises(ValueError, match="tangents"):
        random_direction(rng, None, True, (5.0, 20.0))


def test_scenario_key_depends_on_content_and_simulator_only():
    a = Scenario(0, "clamped", 32, (LoadSpec(10, (0.0, 0.5, -0.3), 0.5),), tags=(("K", 1),))
    b = Scenario(5, "clamped", 32, (LoadSpec(10, (0.0, 0.5, -0.3), 0.5),), tags=(("K", 9),))
    c = Scenario(0, "clamped", 32, (LoadSpec(10, (0.0, 0.5, -0.3), 0.6),))
    assert a.key() == b.key()  # index and tags do not change the equilibrium
    assert a.key() != c.key()
    assert a.key("sim-v1") != a.key("sim-v2")


def test_pick_pieces_is_uniform_over_valid_sets():
    # pieces 0..7, two pieces more than 3 apart: the 10 sets (0,4) (0,5) (0,6) (0,7) (1,5)
    # (1,6) (1,7) (2,6) (2,7) (3,7).  5000 draws: each set 500 ± 21 (binomial σ); a χ² of the
    # 10 counts above 27.9 (p = 0.001 for 9 degrees of freedom) would reject uniformity.
    rng = np.random.default_rng(5)
    counts: dict[tuple[int, ...], int] = {}
    for _ in range(5000):
        key = tuple(pick_pieces(rng, range(8), 2, 3))
        counts[key] = counts.get(key, 0) + 1
    assert len(counts) == 10
    assert all(b - a > 3 for a, b in counts)
    chi2 = sum((c - 500) ** 2 / 500 for c in counts.values())
    assert chi2 < 27.9
