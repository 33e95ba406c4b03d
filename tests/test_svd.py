"""method="svd" on exact synthetic balance cases (tests/synthetic.py): known answers.

The couples of :func:`synthetic.synthetic_case` make every piece balanced to rounding, so the
paper's pipeline must return the chosen loads to ~1e-9 relative (the normal equations of a
window lose at most a few digits on these well-conditioned shapes).
"""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import synthetic_case

import ds2f_opt as ds
from ds2f_opt.problem import make_problem
from ds2f_opt.solvers import svd

#: Relative force tolerance on exact data (rounding of 3×3 normal equations, cond ≲ 1e3).
EXACT = 1e-8


def estimate(rod, mat, torques, truth, **kw):
    return ds.estimate(
        rod, mat, torques=torques, gravity=truth.gravity, clamps=truth.clamp_pieces, **kw
    )


def contact_on(est: ds.Estimate, piece: int, fraction: float = 0.5) -> ds.Contact:
    """The one external contact covering ``piece`` (or its node for fractions 0 and 1)."""
    pieces = {piece}
    if fraction == 0.0:
        pieces.add(piece - 1)
    if fraction == 1.0:
        pieces.add(piece + 1)
    hits = [c for c in est.external_contacts if pieces & set(c.pieces)]
    assert len(hits) == 1, [(c.first_piece, c.last_piece) for c in est.contacts]
    return hits[0]


def check_truth(est: ds.Estimate, truth, *, points: bool = True) -> None:
    assert est.success, est.status
    assert len(est.external_contacts) == len(truth.contact_pieces)
    scale = max(1.0, float(np.abs(truth.contact_forces).max()))
    for k, piece in enumerate(truth.contact_pieces):
        c = contact_on(est, piece, float(truth.contact_fractions[k]))
        f = truth.contact_forces[k]
        assert np.linalg.norm(c.force - f) <= EXACT * scale
        if points:
            assert np.linalg.norm(c.point - truth.contact_points[k]) <= 1e-8
    clamps = [c for c in est.contacts if c.clamp]
    assert len(clamps) == len(truth.clamp_pieces)
    for c, f in zip(clamps, truth.clamp_forces, strict=True):
        assert np.linalg.norm(c.force - f) <= EXACT * scale


CASES = [
    # (n, contacts, free_ends, unequal, gravity)
    (32, [(12, (0.0, 0.5, -0.3), 0.5)], False, False, (0, 0, -9.81)),
    (32, [(8, (0.3, 0.5, -0.3), 0.5), (14, (-0.2, -0.4, 0.5), 0.3)], False, False, (0, 0, -9.81)),
    (40, [(6, (0.9, 0.1, 0.2), 0.2), (12, (0.0, 0.0, 1.2), 0.7), (20, (-0.4, 0.6, 0.0), 0.5),
          (27, (0.3, -0.3, 0.3), 0.9), (33, (1.5, 0.0, -0.5), 0.4)],
     False, True, (3.0, -2.0, -9.0)),
    (36, [(3, (0.2, 0.4, 0.1), 0.5), (16, (0.5, -0.2, 0.4), 0.6), (33, (0.0, 0.3, -0.6), 0.4)],
     True, False, (0, 0, -9.81)),
    (50, [(20, (-0.7, 0.2, 0.5), 0.5), (26, (0.1, 0.8, 0.0), 0.1)], True, True, (0, 9.81, 0)),
]  # fmt: skip


@pytest.mark.parametrize("case", range(len(CASES)))
def test_known_answers(case: int) -> None:
    n, contacts, free_ends, unequal, gravity = CASES[case]
    rod, mat, torques, truth = synthetic_case(
        n, contacts, free_ends=free_ends, unequal=unequal, gravity=gravity, seed=case
    )
    est = estimate(rod, mat, torques, truth)
    check_truth(est, truth)
    # The folded internal force of undisturbed pieces is the truth's.
    und = ~est.disturbed
    assert np.abs(est.internal_forces[und] - truth.internal_forces[und]).max() <= 1e-8


def test_free_dangling_ends_under_gravity() -> None:
    """Contacts on both dangling ends and between the clamps; heavy wire (weight ≫ contacts)."""
    mat = ds.Material(2e-4, 1.5e-4, mass_per_length=0.4)
    contacts = [(2, (0.2, 0.1, 0.3), 0.5), (16, (0.1, -0.3, 0.2), 0.5), (31, (0.0, 0.2, 0.4), 0.4)]
    rod, mat, torques, truth = synthetic_case(34, contacts, free_ends=True, material=mat, seed=7)
    assert truth.clamp_pieces == (6, 27)
    est = estimate(rod, mat, torques, truth)
    check_truth(est, truth)
    # Two unloaded end pieces beyond a contact are too few for a window: end sections.
    assert contact_on(est, 2).at_end and contact_on(est, 31).at_end


def test_runs_at_free_ends_are_pinned() -> None:
    """Runs containing the first / last piece have G = -W / G = 0 exactly (pin_ends)."""
    mat = ds.Material(2e-4, 1.5e-4, mass_per_length=0.4)
    contacts = [(3, (0.2, 0.1, 0.3), 0.5), (20, (0.1, -0.3, 0.2), 0.5), (36, (0.0, 0.2, 0.4), 0.4)]
    rod, mat, torques, truth = synthetic_case(40, contacts, free_ends=True, material=mat, seed=8)
    est = estimate(rod, mat, torques, truth)
    check_truth(est, truth)
    assert not est.disturbed[0] and not est.disturbed[-1]
    assert np.array_equal(est.internal_forces[-1], np.zeros(3))
    assert np.array_equal(est.internal_forces[0], -truth.weights.sum(axis=0))
    free = estimate(rod, mat, torques, truth, pin_ends=False)
    check_truth(free, truth)


def test_pooling_average_matches_on_exact_data() -> None:
    rod, mat, torques, truth = synthetic_case(32, [(10, (0.3, 0.4, -0.5), 0.5)], seed=3)
    a = estimate(rod, mat, torques, truth, pooling="average", pin_ends=False)
    check_truth(a, truth)


@pytest.mark.parametrize("fraction", [0.0, 1.0])
def test_force_at_a_node(fraction: float) -> None:
    """A force at a node shows as a jump between two adjacent runs: an at_node contact."""
    rod, mat, torques, truth = synthetic_case(30, [(14, (0.2, -0.5, 0.4), fraction)], seed=5)
    est = estimate(rod, mat, torques, truth)
    c = contact_on(est, 14, fraction)
    assert c.at_node
    node = 14 if fraction == 0.0 else 15
    assert (c.first_piece, c.last_piece) == (node - 1, node)
    assert np.linalg.norm(c.point - rod.nodes[node]) < 1e-15
    assert np.linalg.norm(c.force - truth.contact_forces[0]) <= EXACT


def test_force_at_an_end_node() -> None:
    """A force at a free end node (x_0 or x_n) is not absorbed by pinning the end run.

    The run containing the end piece then balances with G = -W - f (x_0) or G = f (x_n), not
    the pinned boundary value: the load is reported at that node (at_node and at_end).
    """
    mat = ds.Material(2e-4, 1.5e-4, mass_per_length=0.4)
    n = 36
    contacts = [
        (0, (0.2, 0.1, 0.3), 0.0),
        (18, (0.1, -0.3, 0.2), 0.5),
        (n - 1, (0.0, 0.2, 0.4), 1.0),
    ]
    rod, mat, torques, truth = synthetic_case(n, contacts, free_ends=True, material=mat, seed=9)
    est = estimate(rod, mat, torques, truth)
    check_truth(est, truth)
    for piece, node in ((0, 0), (n - 1, n)):
        c = contact_on(est, piece, 0.0 if node == 0 else 1.0)
        assert c.at_node and c.at_end
        assert (c.first_piece, c.last_piece) == (piece, piece)
        assert np.linalg.norm(c.point - rod.nodes[node]) < 1e-15
    assert not est.disturbed[0] and not est.disturbed[-1]


def test_force_at_the_tip_from_positions_only() -> None:
    """Positions only (twist solved): a pull at the tip of a cantilever is found at x_n."""
    from ds2f_opt import statics

    n = 24
    mat = ds.Material.round(radius=3e-3, youngs_modulus=3e7, shear_modulus=1e7, density=2000)
    f_tip, f_mid = np.array([0.02, 0.03, 0.04]), np.array([-0.03, 0.05, 0.02])
    loads = [statics.PointLoad(n - 1, f_tip, 1.0), statics.PointLoad(10, f_mid, 0.5)]
    eq = statics.equilibrium(
        np.full(n, 0.4 / n), mat, [statics.ClampPose(0, np.zeros(3), np.eye(3))], loads
    )
    assert eq.converged
    est = ds.estimate(ds.Rod(eq.nodes), mat, gravity=(0, 0, -9.81), clamps=[0])
    assert est.success, est.status
    assert [(c.first_piece, c.last_piece, c.at_node) for c in est.external_contacts] == [
        (10, 10, False),
        (n - 1, n - 1, True),
    ]
    tip = est.external_contacts[1]
    # The forward model's equilibrium is solved to ~1e-9 of the couples.
    assert np.linalg.norm(tip.force - f_tip) <= 1e-6 * np.linalg.norm(f_tip)
    assert np.linalg.norm(est.external_contacts[0].force - f_mid) <= 1e-6 * np.linalg.norm(f_mid)
    assert np.linalg.norm(tip.point - eq.nodes[-1]) < 1e-15


def test_position_modes_and_contact_couple() -> None:
    """A contact with an external couple: known point → couple; midpoint → shifted couple."""
    tau = np.array([0.002, -0.001, 0.003])
    rod, mat, torques, truth = synthetic_case(30, [(12, (0.4, 0.2, -0.3), 0.3, tau)], seed=9)
    given = estimate(rod, mat, torques, truth, position=truth.contact_points[0])
    c = contact_on(given, 12)
    assert np.allclose(c.point, truth.contact_points[0])
    assert np.linalg.norm(c.torque - tau) <= 1e-10
    mid = estimate(rod, mat, torques, truth, position="midpoint")
    c = contact_on(mid, 12)
    assert np.allclose(c.point, rod.centres[12], atol=1e-15)
    # Same moment about any point: τ_mid + (p_mid - p) × f = τ.
    f = truth.contact_forces[0]
    assert np.linalg.norm(c.torque + np.cross(c.point - truth.contact_points[0], f) - tau) < 1e-10


def test_rigid_motion_rotates_forces() -> None:
    rod, mat, torques, truth = synthetic_case(
        32, [(9, (0.3, 0.5, -0.3), 0.5), (20, (-0.6, 0.1, 0.2), 0.4)], seed=11
    )
    base = estimate(rod, mat, torques, truth)
    a = np.array([0.3, -1.1, 0.7])
    th = np.linalg.norm(a)
    k = ds.so3.skew(a / th)
    r = np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * k @ k
    moved = rod.transformed(r, (0.4, -2.0, 1.5))
    est = ds.estimate(
        moved, mat, torques=torques @ r.T, gravity=r @ truth.gravity, clamps=truth.clamp_pieces
    )
    assert len(est.contacts) == len(base.contacts)
    for c0, c1 in zip(base.contacts, est.contacts, strict=True):
        assert (c0.first_piece, c0.last_piece) == (c1.first_piece, c1.last_piece)
        assert np.linalg.norm(c1.force - r @ c0.force) <= 1e-10
        assert np.linalg.norm(c1.point - (r @ c0.point + (0.4, -2.0, 1.5))) <= 1e-9


def test_reversed_node_order_gives_the_same_forces() -> None:
    rod, mat, torques, truth = synthetic_case(
        32, [(9, (0.3, 0.5, -0.3), 0.5), (20, (-0.6, 0.1, 0.2), 0.4)], free_ends=True, seed=12
    )
    fwd = estimate(rod, mat, torques, truth)
    n = rod.n
    rev = ds.estimate(
        rod.reversed(),
        mat,
        torques=torques[::-1],
        gravity=truth.gravity,
        clamps=[n - 1 - c for c in truth.clamp_pieces],
    )
    assert len(rev.contacts) == len(fwd.contacts)
    for c0, c1 in zip(fwd.contacts, rev.contacts[::-1], strict=True):
        assert (c1.first_piece, c1.last_piece) == (n - 1 - c0.last_piece, n - 1 - c0.first_piece)
        assert np.linalg.norm(c1.force - c0.force) <= 1e-10
        assert np.linalg.norm(c1.point - c0.point) <= 1e-9


@pytest.mark.parametrize("k", [1e-3, 7.0, 1e4])
def test_stiffness_scaling_scales_forces(k: float) -> None:
    """Couples and weights ×k (stiffer and heavier wire, same shape): forces ×k, same pieces."""
    rod, mat, torques, truth = synthetic_case(32, [(12, (0.3, 0.5, -0.3), 0.6)], seed=13)
    base = estimate(rod, mat, torques, truth)
    mat_k = ds.Material(mat.bend_stiffness * k, mat.twist_stiffness * k, mat.mass_per_length * k)
    est = estimate(rod, mat_k, torques * k, truth)
    assert np.array_equal(est.disturbed, base.disturbed)
    for c0, c1 in zip(base.contacts, est.contacts, strict=True):
        assert np.linalg.norm(c1.force - k * c0.force) <= 1e-9 * k


@pytest.mark.parametrize("lam", [1e-3, 1e3])
def test_detection_does_not_depend_on_units(lam: float) -> None:
    """Lengths ×λ with the same forces (couples ×λ, mass per length /λ): the same answer.

    Includes a weak contact (0.05 N) that an absolute threshold would lose at some scale.
    """
    contacts = [(10, (0.3, 0.5, -0.3), 0.5), (20, (0.0, 0.04, -0.03), 0.5)]
    rod, mat, torques, truth = synthetic_case(32, contacts, seed=14)
    base = estimate(rod, mat, torques, truth)
    check_truth(base, truth)
    rod_l = ds.Rod(rod.nodes * lam)
    mat_l = ds.Material(mat.bend_stiffness, mat.twist_stiffness, mat.mass_per_length / lam)
    est = estimate(rod_l, mat_l, torques * lam, truth)
    assert np.array_equal(est.disturbed, base.disturbed)
    for c0, c1 in zip(base.contacts, est.contacts, strict=True):
        assert np.linalg.norm(c1.force - c0.force) <= 1e-9


def test_absolute_threshold_option() -> None:
    """tol_c3 in N·m replaces the default rule; a huge value finds only the clamps."""
    rod, mat, torques, truth = synthetic_case(32, [(12, (0.3, 0.5, -0.3), 0.5)], seed=15)
    est = estimate(rod, mat, torques, truth, tol_c3=1e-6, tol_c2=1e-6)
    check_truth(est, truth)
    assert est.diagnostics["threshold_rule"] == "absolute"
    loose = estimate(rod, mat, torques, truth, tol_c3=1e3)
    assert np.flatnonzero(loose.disturbed).tolist() == list(truth.clamp_pieces)
    assert not loose.external_contacts


def test_condition_a_is_implied_by_condition_b() -> None:
    """|A| ≤ √2 |A G* - C| for the normalised condition A, so tol_c2 = √2 tol_c3 changes nothing."""
    rod, mat, torques, truth = synthetic_case(32, [(12, (0.3, 0.5, -0.3), 0.5)], seed=16)
    p = make_problem(rod, mat, torques=torques, gravity=truth.gravity)
    _, rows = svd.window_fit(rod.edges, p.rhs)
    cond_a = svd._condition_a(rod.edges, rod.lengths, rows)
    res = np.sqrt(np.einsum("wkc,wkc->w", rows, rows))
    assert np.all(cond_a <= np.sqrt(2) * res * (1 + 1e-9) + 1e-18)
    a = estimate(rod, mat, torques, truth, tol_c3=1e-6)
    b = estimate(rod, mat, torques, truth, tol_c3=1e-6, tol_c2=np.sqrt(2) * 1e-6)
    assert np.array_equal(a.disturbed, b.disturbed)


def test_window_fit_matches_pseudo_inverse() -> None:
    """The windows' normal equations equal the paper's SVD pseudo-inverse G* = A⁺C."""
    rod, mat, torques, truth = synthetic_case(20, [(8, (0.3, 0.5, -0.3), 0.5)], seed=17)
    p = make_problem(rod, mat, torques=torques, gravity=truth.gravity)
    forces, rows = svd.window_fit(rod.edges, p.rhs)
    e, g = rod.edges, p.rhs
    for w in range(rod.n - 2):
        a = np.vstack([ds.so3.skew(e[w + k]) for k in range(3)])
        c = g[w : w + 3].ravel()
        gs = np.linalg.pinv(a) @ c
        assert np.linalg.norm(forces[w] - gs) <= 1e-9 * max(1.0, np.linalg.norm(gs))
        assert np.allclose(rows[w].ravel(), a @ forces[w] - c, atol=1e-15)


def test_straight_taut_run_is_reported_unobservable() -> None:
    """A straight wire between two clamps hides its tension: not a success."""
    n = 20
    x = np.zeros((n + 1, 3))
    x[:, 0] = np.linspace(0, 0.5, n + 1)
    rod = ds.Rod(x)
    mat = ds.Material(2e-4, 1.5e-4, 0.0)
    est = ds.estimate(rod, mat, torques=np.zeros((n, 3)), clamps=(0, n - 1))
    assert not est.success
    assert est.status.code == "unobservable"


def test_classify_windows() -> None:
    # One failing window between chains: the shared piece is disturbed (a tangential load).
    p = np.array([1, 1, 1, 0, 1, 1, 1], dtype=bool)
    assert svd.classify_windows(p, 9) == [(0, 3), (5, 8)]
    # Two failing windows: adjacent runs (a force at node 4).
    p = np.array([1, 1, 0, 0, 1, 1, 1], dtype=bool)
    assert svd.classify_windows(p, 9) == [(0, 3), (4, 8)]
    # Three: one disturbed piece.
    p = np.array([1, 0, 0, 0, 1, 1, 1], dtype=bool)
    assert svd.classify_windows(p, 9) == [(0, 2), (4, 8)]
    assert svd.classify_windows(np.zeros(7, dtype=bool), 9) == []


def test_unknown_option_is_a_type_error() -> None:
    # As Python's own error for an unexpected keyword argument.
    rod, mat, torques, truth = synthetic_case(20, [(8, (0.3, 0.5, -0.3), 0.5)], seed=18)
    with pytest.raises(TypeError, match="unknown option"):
        estimate(rod, mat, torques, truth, tol=1.0)
    with pytest.raises(TypeError, match="pin_ends"):
        estimate(rod, mat, torques, truth, pin_ends="yes")


@pytest.mark.parametrize(
    ("options", "match"),
    [
        ({"pooling": "mean"}, "pooling"),
        ({"parallel_cos": 1.5}, "parallel_cos"),
        ({"tol_c3": -1.0}, "tol_c3"),
        ({"twist_method": "fast"}, "twist_method"),
        ({"max_iter": 0}, "max_iter"),
        ({"tol_neighbours": -2}, "tol_neighbours"),
        ({"position": "centre"}, "position"),
    ],
)
def test_bad_options_raise(options: dict, match: str) -> None:
    rod, mat, torques, truth = synthetic_case(20, [(8, (0.3, 0.5, -0.3), 0.5)], seed=18)
    with pytest.raises(ValueError, match=match):
        estimate(rod, mat, torques, truth, **options)


def test_synthetic_case_is_balanced() -> None:
    """The helper itself: Σ c = 0 and every unloaded piece satisfies e × G = g."""
    rod, _, torques, truth = synthetic_case(
        25, [(7, (0.1, 0.2, 0.3), 0.4), (15, (0.0, -0.3, 0.1), 1.0)], free_ends=True, seed=19
    )
    assert np.abs(torques.sum(axis=0)).max() < 1e-15
    g = ds.folded_rhs(rod, torques, truth.weights)
    res = np.cross(rod.edges, truth.internal_forces) - g
    loaded = set(truth.contact_pieces) | set(truth.clamp_pieces)
    free = [i for i in range(rod.n) if i not in loaded]
    assert np.abs(res[free]).max() < 1e-15
    assert np.abs(res[list(loaded)]).max() > 1e-4


def test_clamp_pieces_are_always_disturbed() -> None:
    """A piece named in clamps= is a disturbed section even when its load is negligible."""
    rod, mat, torques, truth = synthetic_case(32, [(12, (0.3, 0.5, -0.3), 0.5)], seed=20)
    # Declare an extra, unloaded piece as clamped: it is reported, with ~zero force.
    est = ds.estimate(rod, mat, torques=torques, gravity=truth.gravity, clamps=(0, 20, 31))
    c20 = [c for c in est.contacts if 20 in c.pieces]
    assert len(c20) == 1 and c20[0].clamp and c20[0].first_piece == c20[0].last_piece == 20
    assert np.linalg.norm(c20[0].force) <= 1e-9
    free = ds.estimate(rod, mat, torques=torques, gravity=truth.gravity, clamps=(0, 31))
    assert not free.disturbed[20]
