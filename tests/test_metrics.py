"""Known-answer tests of ds2f_opt.metrics (paper metrics, matching rule, scores)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ds2f_opt.metrics import (
    DetectionCounts,
    TrueContact,
    angle_difference,
    arc_coordinate,
    force_error,
    match_sections,
    paper_table_row,
    position_difference,
    position_difference_pieces,
    relative_force_error,
    score_estimate,
    section_distance,
    tangential_split,
    time_summary,
)
from ds2f_opt.results import Contact, Estimate, Status, StatusCode

# A straight rod of 10 pieces of 10 mm along x.
NODES = np.column_stack([np.linspace(0.0, 0.1, 11), np.zeros(11), np.zeros(11)])
X = np.array([1.0, 0.0, 0.0])


def contact(first, last, force, point=None, clamp=False, at_node=False):
    if point is None:
        point = 0.5 * (NODES[first] + NODES[last + 1])
    return Contact(first, last, point, force, np.zeros(3), clamp=clamp, at_node=at_node)


def estimate(contacts, success=True):
    n = NODES.shape[0] - 1
    return Estimate(
        contacts=tuple(contacts),
        disturbed=np.zeros(n, dtype=bool),
        internal_forces=np.zeros((n, 3)),
        status=Status(StatusCode.OK if success else StatusCode.SOLVER_FAILED),
        method="test",
    )


def truth(piece, force, fraction=0.5):
    point = NODES[piece] + fraction * (NODES[piece + 1] - NODES[piece])
    return TrueContact(piece, point, force, X)


# --- force, angle and position --------------------------------------------------------------


def test_relative_error_known_answer():
    # |(0,0,5)| / (|(3,4,0)| + eps) = 5 / 5
    assert relative_force_error([3, 4, 5], [3, 4, 0]) == pytest.approx(1.0, abs=1e-9)
    assert relative_force_error([3, 4, 0], [3, 4, 0]) == 0.0
    assert force_error([1, 2, 2], [0, 0, 0]) == pytest.approx(3.0, rel=1e-15)
    # ε keeps a zero actual force finite: |f_est| / ε
    assert relative_force_error([1e-9, 0, 0], [0, 0, 0], eps=1e-9) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="shape"):
        relative_force_error([1, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="eps"):
        relative_force_error([1, 2, 3], [1, 2, 3], eps=0.0)


def test_angle_difference():
    assert angle_difference([1, 0, 0], [1, 1, 0]) == pytest.approx(45.0, rel=1e-14)
    assert angle_difference([1, 0, 0], [-2, 0, 0]) == pytest.approx(180.0, rel=1e-14)
    assert angle_difference([0, 1, 0], [0, 0, 3], degrees=False) == pytest.approx(math.pi / 2)
    # atan2 form resolves tiny angles where arccos of the dot product rounds to 0.
    assert angle_difference([1, 1e-9, 0], [1, 0, 0], degrees=False) == pytest.approx(1e-9, rel=1e-6)
    assert math.isnan(angle_difference([0, 0, 0], [1, 0, 0]))


def test_positions():
    assert position_difference([0, 0.003, 0.004], [0, 0, 0]) == pytest.approx(0.005)
    # L-shaped polyline: 0.1 m along x then 0.1 m along y.
    nodes = np.array([[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0]], dtype=float)
    assert arc_coordinate(nodes, [0.05, 0.01, 0]) == pytest.approx(0.05)
    assert arc_coordinate(nodes, [0.2, 0.03, 0]) == pytest.approx(0.13)
    assert arc_coordinate(nodes, [-1.0, 0, 0]) == 0.0
    # points 3.5 pieces apart along a straight 10 mm rod
    assert position_difference_pieces(NODES, [0.015, 0, 0], [0.05, 0.001, 0]) == pytest.approx(3.5)


def test_tangential_split():
    along, across = tangential_split([1.0, 2.0, 0.0], [0.0, 0.0, 2.0], [2.0, 0.0, 0.0])
    assert along == pytest.approx(1.0)
    assert across == pytest.approx(math.sqrt(8.0))
    with pytest.raises(ValueError, match="non-zero"):
        tangential_split([1, 0, 0], [0, 0, 0], [0, 0, 0])


# --- matching rule ----------------------------------------------------------------------------


def test_section_distance():
    assert section_distance(4, 6, 5) == 0
    assert section_distance(4, 6, 3) == 1
    assert section_distance(4, 6, 8) == 2


def test_match_on_and_neighbour_pieces():
    # on the section, one piece before, one after: all admissible; two pieces away: not.
    assert match_sections([(4, 6)], [5]) == [(0, 0)]
    assert match_sections([(4, 6)], [3]) == [(0, 0)]
    assert match_sections([(4, 6)], [7]) == [(0, 0)]
    assert match_sections([(4, 6)], [2]) == []
    assert match_sections([(4, 6)], [8]) == []
    assert match_sections([(4, 6)], [8], neighbour=2) == [(0, 0)]
    assert match_sections([(4, 6)], [3], neighbour=0) == []
    assert match_sections([], [3]) == []
    assert match_sections([(1, 2)], []) == []


def test_match_is_one_to_one():
    # one section spanning two true contacts matches only one of them
    assert len(match_sections([(3, 7)], [4, 6])) == 1
    # two sections competing for one true contact: one pair
    assert len(match_sections([(3, 3), (5, 5)], [4])) == 1


def test_match_prefers_more_pairs_over_tie_cost():
    # sections A=(5,5), B=(6,6); truths at 5 and 7.  A admits only t0, B admits both.
    # The tie cost makes B-t0 the cheapest single pair, a greedy choice that would leave A
    # unmatched; the rule takes the two-pair matching A-t0, B-t1.
    tie = np.array([[0.9, 1.0], [0.0, 0.9]])
    assert match_sections([(5, 5), (6, 6)], [5, 7], tie_cost=tie) == [(0, 0), (1, 1)]


def test_match_prefers_distance_over_tie_cost():
    # one section on piece 5; truths on 5 (distance 0) and 6 (distance 1): the nearer wins even
    # when its force error is larger.
    tie = np.array([[1.0, 0.0]])
    assert match_sections([(5, 5)], [5, 6], tie_cost=tie) == [(0, 0)]
    # with equal distance the tie cost decides
    tie = np.array([[0.8, 0.2]])
    assert match_sections([(5, 5)], [4, 6], tie_cost=tie) == [(0, 1)]


def _brute_force_max_pairs(sections, pieces, neighbour):
    best = 0
    for perm in itertools.permutations(range(len(pieces)), min(len(sections), len(pieces))):
        count = sum(
            section_distance(*sections[i], pieces[j]) <= neighbour for i, j in enumerate(perm)
        )
        best = max(best, count)
    if len(sections) > len(pieces):  # permutations over sections instead
        for perm in itertools.permutations(range(len(sections)), len(pieces)):
            count = sum(
                section_distance(*sections[i], pieces[j]) <= neighbour for j, i in enumerate(perm)
            )
            best = max(best, count)
    return best


@settings(max_examples=40, deadline=None)
@given(
    st.lists(st.tuples(st.integers(0, 12), st.integers(0, 2)), min_size=0, max_size=4),
    st.lists(st.integers(0, 14), min_size=0, max_size=4),
)
def test_match_has_maximum_cardinality(raw_sections, pieces):
    sections = [(a, a + w) for a, w in raw_sections]
    pairs = match_sections(sections, pieces)
    assert len({s for s, _ in pairs}) == len(pairs) == len({t for _, t in pairs})
    assert all(section_distance(*sections[s], pieces[t]) <= 1 for s, t in pairs)
    assert len(pairs) == _brute_force_max_pairs(sections, pieces, 1)


# --- frame scores ------------------------------------------------------------------------------


def test_detection_counts_conventions():
    c = DetectionCounts(tp=3, fp=1, fn=2)
    assert c.precision == pytest.approx(0.75)
    assert c.recall == pytest.approx(0.6)
    assert c.f1 == pytest.approx(2 * 0.75 * 0.6 / 1.35)
    total = c + DetectionCounts(tp=1, fp=1, fn=0)
    assert (total.tp, total.fp, total.fn) == (4, 2, 2)
    empty = DetectionCounts()
    assert (empty.precision, empty.recall) == (1.0, 1.0)
    assert DetectionCounts(tp=0, fp=2, fn=1).f1 == 0.0


def test_score_estimate_counts_and_errors():
    f1, f2 = np.array([0.0, 0.6, -0.8]), np.array([0.0, 0.0, 0.5])
    t = [truth(3, f1), truth(7, f2)]
    est = estimate(
        [
            contact(0, 0, [0, 0, 1.0], clamp=True),  # clamp: scored separately
            contact(2, 2, f1 + np.array([0, 0, 0.1])),  # neighbour of piece 3
            contact(5, 5, [0.3, 0, 0]),  # spurious
            contact(9, 9, [0, 0, 0.01]),  # below min_force
        ]
    )
    clamp_truth = [TrueContact(0, NODES[0], [0, 0, 1.0], X)]
    score = score_estimate(est, t, NODES, clamps=clamp_truth, min_force=0.05)
    assert (score.contacts.tp, score.contacts.fp, score.contacts.fn) == (1, 1, 1)
    assert (score.clamps.tp, score.clamps.fp, score.clamps.fn) == (1, 0, 0)
    err = score.errors[0]
    assert score.errors[1] is None
    assert err.relative == pytest.approx(0.1, rel=1e-8)
    assert err.absolute == pytest.approx(0.1)
    assert err.piece_offset == 1
    # estimated point: centre of piece 2 (25 mm), true: centre of piece 3 (35 mm)
    assert err.position_m == pytest.approx(0.01)
    assert err.position_pieces == pytest.approx(1.0)
    assert err.along == pytest.approx(0.0, abs=1e-15)
    assert err.across == pytest.approx(0.1)
    assert score.clamp_errors[0].absolute == pytest.approx(0.0)
    # without min_force the 0.01 N section counts as a false positive
    loose = score_estimate(est, t, NODES, clamps=clamp_truth)
    assert loose.contacts.fp == 2


def test_score_at_node_contact_and_failure():
    # a force found at node x_4 between two runs: first_piece=3, last_piece=4
    t = [truth(4, [0, 0, 1.0], fraction=0.0)]
    est = estimate([contact(3, 4, [0, 0, 1.0], point=NODES[4], at_node=True)])
    s = score_estimate(est, t, NODES)
    assert s.contacts == DetectionCounts(1, 0, 0)
    assert s.errors[0].position_m == pytest.approx(0.0, abs=1e-15)
    # a failed estimate detects nothing
    s = score_estimate(estimate(est.contacts, success=False), t, NODES)
    assert s.contacts == DetectionCounts(0, 0, 1)


def test_unmatched_clamp_section_is_a_clamp_false_positive_not_a_contact():
    est = estimate([contact(9, 9, [0, 0, 1.0], clamp=True)])
    s = score_estimate(est, [], NODES, clamps=[TrueContact(0, NODES[0], [0, 0, 1.0], X)])
    assert s.contacts == DetectionCounts(0, 0, 0)
    assert s.clamps == DetectionCounts(0, 1, 1)


def test_paper_table_row_uses_largest_force_and_radians():
    f_act, p_act = np.array([0.0, 0.0, -1.0]), NODES[5]
    est = estimate(
        [
            contact(0, 0, [0, 0, 9.0], clamp=True),  # clamps are not compared
            contact(2, 2, [0.1, 0, 0]),
            contact(5, 5, [0.0, 1.0, -1.0], point=NODES[5] + [0, 0, 0.002]),
        ]
    )
    row = paper_table_row(est, f_act, p_act)
    assert row.detected
    assert row.absolute_n == pytest.approx(1.0)
    assert row.relative == pytest.approx(1.0)
    assert row.angle_rad == pytest.approx(math.pi / 4)
    assert row.angle_deg == pytest.approx(45.0)
    assert row.position_mm == pytest.approx(2.0)
    none = paper_table_row(estimate([]), f_act, p_act)
    assert not none.detected and math.isnan(none.absolute_n)


def test_time_summary():
    s = time_summary([0.1, 0.2, 0.3, float("nan")])
    assert s["count"] == 3
    assert s["mean"] == pytest.approx(0.2)
    assert s["median"] == pytest.approx(0.2)
    assert s["max"] == pytest.approx(0.3)
    assert time_summary([])["count"] == 0


def test_true_contacts_from_a_ground_truth_record() -> None:
    from types import SimpleNamespace

    from ds2f_opt.metrics import true_contacts

    nodes = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [2, 1, 0], [2, 2, 0.0]])
    gt = SimpleNamespace(
        nodes=nodes,
        load_pieces=np.array([1]),
        load_points=np.array([[1.5, 0, 0]]),
        load_forces=np.array([[0, 0, 1.0]]),
        clamp_pieces=np.array([0, 3]),
        clamp_forces=np.array([[0, 0, -0.4], [0, 0, -0.6]]),
    )
    loads, clamps = true_contacts(gt)
    assert [c.piece for c in loads] == [1] and [c.piece for c in clamps] == [0, 3]
    np.testing.assert_array_equal(loads[0].tangent, [1, 0, 0])
    np.testing.assert_array_equal(clamps[1].point, [2, 1.5, 0])  # centre of piece 3
    np.testing.assert_array_equal(clamps[1].tangent, [0, 1, 0])
