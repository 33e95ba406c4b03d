"""Degenerate and hard geometry: each case has a documented outcome (issue 8, docs/results.md).

Known answers come from two generators:

- ``synthetic.synthetic_case``: any shape, chosen loads, the couples that balance every piece
  exactly, passed as ``torques=`` (methods ``svd`` and ``convex``; ``fit`` computes its own
  couples and refuses ``torques=``);
- :func:`ds2f_opt.statics.equilibrium`: a true static equilibrium of the discrete cable rod
  between two clamps, given to the estimators as positions only (all three methods).

The universal "no invented forces" check on exact data: every reported section's force equals
the sum of the true loads (contacts and clamp reactions) on its pieces, and every true load
lies in a reported section — unless the estimate says it failed (``success`` false).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from synthetic import synthetic_case

import ds2f_opt as ds
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

TORQUE_METHODS = ("svd", "convex")
ALL_METHODS = ("svd", "convex", "fit")
MAT = ds.Material(bend_stiffness=2.0e-4, twist_stiffness=1.5e-4, mass_per_length=0.04)
F1, F2 = (0.0, 0.4, -0.2), (0.2, 0.0, 0.1)


# --- helpers ---------------------------------------------------------------------------------


def true_loads(truth) -> list[tuple[int, np.ndarray]]:
    """(piece, force) of every contact and clamp of a synthetic case."""
    loads = [
        (int(p), np.asarray(f))
        for p, f in zip(truth.contact_pieces, truth.contact_forces, strict=True)
    ]
    loads += [
        (int(p), np.asarray(f)) for p, f in zip(truth.clamp_pieces, truth.clamp_forces, strict=True)
    ]
    return loads


def assert_finite(est: ds.Estimate) -> None:
    """Every number of a successful estimate is finite (and of a failed one where present)."""
    for c in est.contacts:
        for v in (c.point, c.force, c.torque, c.tangent):
            assert v.dtype == np.float64 and np.all(np.isfinite(v))
        assert np.isfinite(c.residual) and np.isfinite(c.conditioning)
    if est.success:
        assert np.all(np.isfinite(est.internal_forces))
        assert np.isfinite(est.diagnostics["min_run_conditioning"])


def assert_matches_truth(
    est: ds.Estimate, loads: list[tuple[int, np.ndarray]], rtol: float = 1e-6
) -> None:
    """No invented forces, no missed load: sections carry exactly the loads on their pieces."""
    assert_finite(est)
    scale = max(float(np.linalg.norm(f)) for _, f in loads)
    covered: set[int] = set()
    for c in est.contacts:
        inside = [f for p, f in loads if c.first_piece <= p <= c.last_piece]
        expected = np.sum(inside, axis=0) if inside else np.zeros(3)
        np.testing.assert_allclose(
            c.force, expected, atol=rtol * scale, err_msg=f"section {c.first_piece}-{c.last_piece}"
        )
        covered.update(range(c.first_piece, c.last_piece + 1))
    missed = [p for p, f in loads if p not in covered and np.linalg.norm(f) > rtol * scale]
    assert not missed, f"loads on pieces {missed} not reported"


def forward_case(
    n: int,
    loads: list[tuple[int, tuple[float, float, float], float]],
    *,
    length: float = 0.5,
    span: float = 0.85,
    sag: float = 0.3,
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81),
    lengths: np.ndarray | None = None,
):
    """A static equilibrium of the cable rod clamped at pieces 0 and n-1, with its true loads."""
    ell = np.full(n, length / n) if lengths is None else np.asarray(lengths, dtype=np.float64)
    r0 = Rotation.from_rotvec([0.0, sag, 0.0]).as_matrix()
    r1 = Rotation.from_rotvec([0.0, -sag, 0.0]).as_matrix()
    end = np.array([span * ell.sum(), 0.0, 0.0])
    clamps = [ClampPose(0, np.zeros(3), r0), ClampPose(n - 1, end - ell[-1] * r1[:, 0], r1)]
    eq = equilibrium(ell, MAT, clamps, [PointLoad(p, f, fr) for p, f, fr in loads], gravity)
    assert eq.converged and eq.residual < 1e-9
    truth = [(p, np.asarray(f, dtype=np.float64)) for p, f, _ in loads]
    truth += [(0, eq.clamp_forces[0]), (n - 1, eq.clamp_forces[1])]
    return eq, truth


def straight_nodes(n: int, direction=(1.0, 2.0, -0.5), length: float = 0.5) -> np.ndarray:
    d = np.asarray(direction) / np.linalg.norm(direction)
    return np.array([0.1, -0.2, 0.3]) + np.linspace(0.0, length, n + 1)[:, None] * d


# --- 1. a straight, taut wire ----------------------------------------------------------------


@pytest.mark.parametrize("method", ["svd", "convex"])
@pytest.mark.parametrize("twist", ["solve", "zero"])
def test_straight_wire_without_clamps_is_unobservable(method: str, twist: str) -> None:
    """Nodes on a line (any direction), zero gravity: a tension would be invisible."""
    rod = ds.Rod(straight_nodes(24))
    est = ds.estimate(rod, MAT, method=method, gravity=(0, 0, 0), twist=twist)
    assert est.status.code == "unobservable" and not est.success
    assert est.contacts == ()
    assert_finite(est)


@pytest.mark.parametrize("method", ALL_METHODS)
def test_straight_wire_between_clamps_is_unobservable(method: str) -> None:
    """Held taut by two clamps: the shape says nothing about the tension between them."""
    n = 24
    rod = ds.Rod(straight_nodes(n))
    est = ds.estimate(rod, MAT, method=method, gravity=(0, 0, 0), clamps=(0, n - 1))
    assert est.status.code == "unobservable" and not est.success
    assert est.external_contacts == ()
    assert_finite(est)


@pytest.mark.parametrize("method", TORQUE_METHODS)
def test_straight_wire_with_given_zero_couples_is_unobservable(method: str) -> None:
    n = 16
    rod = ds.Rod(straight_nodes(n, direction=(0.3, -0.2, 1.0)))
    est = ds.estimate(
        rod, MAT, method=method, gravity=(0, 0, 0), torques=np.zeros((n, 3)), clamps=(0, n - 1)
    )
    assert est.status.code == "unobservable" and not est.success
    assert est.external_contacts == ()


# --- 2. nearly parallel runs -----------------------------------------------------------------


@pytest.mark.parametrize("method", TORQUE_METHODS)
@pytest.mark.parametrize("max_turn", [0.005, 0.05])
def test_nearly_parallel_runs(method: str, max_turn: float) -> None:
    """A nearly straight wire (turning ≤ max_turn rad per joint) with one contact.

    The force across the wire is recovered; the one along it is weakly determined but, on
    exact data, still determined: the contact is flagged ``tangential_weak``, the conditioning
    (≈ the tangent spread) is reported and the whole force comes out.  With the paper's
    parallel test (svd ``parallel_cos=0.9999``, 0.014 rad) svd drops the tangential direction
    below it and says ``unobservable``.
    """
    rod, mat, tq, truth = synthetic_case(32, contacts=[(16, F1, 0.5)], max_turn=max_turn)
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=truth.clamp_pieces)
    assert_finite(est)
    cond = est.diagnostics["min_run_conditioning"]
    assert 0 < cond < 2 * max_turn
    (contact,) = est.external_contacts
    assert contact.first_piece == contact.last_piece == 16
    assert contact.tangential_weak
    assert est.success
    assert_matches_truth(est, true_loads(truth), rtol=1e-6)
    if method == "svd":
        paper = ds.estimate(rod, mat, torques=tq, clamps=truth.clamp_pieces, parallel_cos=0.9999)
        (contact,) = paper.external_contacts
        t = contact.tangent
        normal = contact.force - (contact.force @ t) * t
        true_normal = np.asarray(F1) - (np.asarray(F1) @ t) * t
        if max_turn < 0.014:
            # The dropped direction is the run's mean tangent, off the local one by ~max_turn.
            assert paper.status.code == "unobservable" and not paper.success
            np.testing.assert_allclose(normal, true_normal, atol=max_turn * np.linalg.norm(F1))
        else:
            assert paper.success
            assert_matches_truth(paper, true_loads(truth), rtol=1e-6)


def _straight_stretch_nodes(n: int, first: int, last: int, turn: float) -> np.ndarray:
    """A smooth 3D curve whose pieces first..last turn by only ``turn`` rad per joint."""
    rng = np.random.default_rng(5)
    t = np.empty((n, 3))
    t[0] = [1.0, 0.0, 0.0]
    for i in range(1, n):
        axis = np.cross(t[i - 1], rng.normal(size=3))
        angle = turn if first < i <= last else 0.25
        t[i] = Rotation.from_rotvec(angle * axis / np.linalg.norm(axis)).apply(t[i - 1])
    return np.vstack([np.zeros(3), np.cumsum(0.02 * t, axis=0)])


@pytest.mark.parametrize("method", TORQUE_METHODS)
@pytest.mark.parametrize("turn", [0.0, 1e-3])
def test_straight_stretch_between_contact_and_clamp(method: str, turn: float) -> None:
    """Pieces 14..16 (between a contact on 13 and a clamp on 17) turn by ``turn`` rad: the
    contact's force along them is not determined by them.  Exactly straight: every method
    says ``unobservable``.  1e-3 rad: every method solves it exactly, flagged
    ``tangential_weak``; svd with the paper's parallel test (below it) drops the direction and
    says ``unobservable``."""
    n = 22
    x = _straight_stretch_nodes(n, 14, 16, turn)
    rod, mat, tq, truth = synthetic_case(n, contacts=[(13, F1, 0.5)], clamps=(4, 17), nodes=x)
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=truth.clamp_pieces)
    assert_finite(est)
    if method == "svd":
        paper = ds.estimate(rod, mat, torques=tq, clamps=truth.clamp_pieces, parallel_cos=0.9999)
        assert paper.status.code == "unobservable" and not paper.success
    if turn == 0.0:
        assert est.status.code == "unobservable" and not est.success
    else:
        assert est.success
        assert_matches_truth(est, true_loads(truth), rtol=1e-6)
        assert all(c.tangential_weak for c in est.contacts if 13 <= c.first_piece <= 17)


# --- 3. contacts closer than the three-piece rule --------------------------------------------


@pytest.mark.parametrize("method", TORQUE_METHODS)
@pytest.mark.parametrize("gap", [1, 2])
def test_contacts_closer_than_three_pieces_are_one_flagged_section(method: str, gap: int) -> None:
    """Contacts on pieces 10 and 10 + gap + 1 (``gap`` undisturbed pieces between, < 3).

    svd (the paper's windows) reports one section 10..(11+gap) carrying the sum, flagged
    ``multiple``; convex separates them once two pieces lie between (measured) and otherwise
    reports the same flagged section.
    """
    second = 10 + gap + 1
    rod, mat, tq, truth = synthetic_case(32, contacts=[(10, F1, 0.5), (second, F2, 0.5)])
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=truth.clamp_pieces)
    assert est.success
    assert_matches_truth(est, true_loads(truth))
    ext = est.external_contacts
    if len(ext) == 1:
        (c,) = ext
        assert (c.first_piece, c.last_piece) == (10, second)
        assert c.multiple
        np.testing.assert_allclose(c.force, np.add(F1, F2), atol=1e-6)
    else:
        assert method == "convex" and gap == 2
        assert [(c.first_piece, c.last_piece) for c in ext] == [(10, 10), (second, second)]
        assert not any(c.multiple for c in ext)


@pytest.mark.parametrize("method", TORQUE_METHODS)
def test_contacts_three_pieces_apart_are_separated(method: str) -> None:
    rod, mat, tq, truth = synthetic_case(32, contacts=[(10, F1, 0.5), (14, F2, 0.5)])
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=truth.clamp_pieces)
    assert est.success
    assert_matches_truth(est, true_loads(truth))
    assert [(c.first_piece, c.last_piece) for c in est.external_contacts] == [(10, 10), (14, 14)]
    assert not any(c.multiple for c in est.contacts)


# --- 4. contacts on the first or last interior pieces ----------------------------------------


@pytest.mark.parametrize("method", TORQUE_METHODS)
def test_contacts_next_to_end_clamps(method: str) -> None:
    """Clamps on pieces 0 and n-1, contacts on pieces 1 and n-2: each contact merges with its
    clamp into one flagged clamp section carrying clamp reaction + contact."""
    n = 32
    rod, mat, tq, truth = synthetic_case(n, contacts=[(1, F1, 0.5), (n - 2, F2, 0.5)])
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=truth.clamp_pieces)
    assert est.success
    assert_matches_truth(est, true_loads(truth))
    first, last = est.contacts[0], est.contacts[-1]
    assert (first.first_piece, first.last_piece) == (0, 1) and first.clamp and first.multiple
    assert (last.first_piece, last.last_piece) == (n - 2, n - 1) and last.clamp and last.multiple


@pytest.mark.parametrize("method", TORQUE_METHODS)
def test_contacts_next_to_free_ends(method: str) -> None:
    """Free ends, contacts on pieces 1 and n-2: forces exact (the free end pins G), the
    section may include the end piece (svd) or not (convex)."""
    n = 32
    rod, mat, tq, truth = synthetic_case(
        n, contacts=[(1, F1, 0.5), (n - 2, F2, 0.5)], free_ends=True
    )
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=truth.clamp_pieces)
    assert est.success
    assert_matches_truth(est, true_loads(truth))
    ext = est.external_contacts
    assert len(ext) == 2
    assert ext[0].first_piece in (0, 1) and ext[0].last_piece == 1
    assert ext[1].first_piece == n - 2 and ext[1].last_piece in (n - 2, n - 1)
    np.testing.assert_allclose(ext[0].force, F1, atol=1e-9)
    np.testing.assert_allclose(ext[1].force, F2, atol=1e-9)


@pytest.mark.parametrize("method", ALL_METHODS)
def test_contact_next_to_clamp_positions_only(method: str) -> None:
    """A true cable equilibrium, contact on piece 2 (one piece from the clamp), positions
    only: svd merges it with the clamp (0..2, flagged), convex and fit may separate it."""
    eq, loads = forward_case(24, [(2, (0.0, 0.05, -0.02), 0.5), (14, (0.02, -0.03, 0.0), 0.5)])
    est = ds.estimate(ds.Rod(eq.nodes), MAT, method=method, clamps=(0, 23))
    assert est.success
    assert_matches_truth(est, loads, rtol=2e-2 if method == "fit" else 1e-5)
    if method == "svd":
        c = est.contacts[0]
        assert (c.first_piece, c.last_piece) == (0, 2) and c.clamp and c.multiple


# --- 5. very small and very large forces -----------------------------------------------------


@pytest.mark.parametrize("method", TORQUE_METHODS)
@pytest.mark.parametrize("scale", [1e-9, 1e-4, 1e4, 1e9])
def test_tiny_and_huge_loads(method: str, scale: float) -> None:
    """All loads (contacts, weight) scaled by 1e-9 .. 1e9: same sections, forces × scale."""
    contacts = [(9, np.multiply(F1, scale), 0.4), (20, np.multiply(F2, scale), 0.6)]
    mat = ds.Material(2.0e-4, 1.5e-4, 0.04 * scale)
    rod, mat, tq, truth = synthetic_case(32, contacts=contacts, material=mat)
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=truth.clamp_pieces)
    assert est.success
    assert_matches_truth(est, true_loads(truth), rtol=1e-7)
    assert [c.first_piece for c in est.external_contacts] == [9, 20]


@pytest.mark.parametrize("method", TORQUE_METHODS)
@pytest.mark.parametrize("ratio", [1e-7, 1e-4])
def test_small_contact_beside_large_clamp_loads(method: str, ratio: float) -> None:
    """A contact ``ratio`` times the other loads: detected exactly, or not at all (svd's floor
    is 1e-5 of the torque scale) — never a wrong force."""
    rod, mat, tq, truth = synthetic_case(
        32, contacts=[(16, np.multiply(F1, ratio), 0.5), (8, F2, 0.5)]
    )
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=truth.clamp_pieces)
    assert est.success
    loads = true_loads(truth)
    found = [c for c in est.external_contacts if c.first_piece <= 16 <= c.last_piece]
    if found:
        np.testing.assert_allclose(found[0].force, np.multiply(F1, ratio), atol=1e-9)
    else:
        loads = [(p, f) for p, f in loads if p != 16]
    assert_matches_truth(est, loads, rtol=1e-7 if found else 1e-6)


# --- 6. strongly unequal piece lengths -------------------------------------------------------


@pytest.mark.parametrize("method", TORQUE_METHODS)
@pytest.mark.parametrize("ratio", [10.0, 100.0])
def test_strongly_unequal_pieces(method: str, ratio: float) -> None:
    """Alternating short and long pieces (length ratio up to 100) on a smooth 3D curve."""
    n = 30
    rng = np.random.default_rng(3)
    lengths = np.where(np.arange(n) % 2 == 0, 1.0, ratio) * rng.uniform(0.8, 1.2, n)
    lengths *= 0.6 / lengths.sum()
    s = np.concatenate([[0.0], np.cumsum(lengths)]) / lengths.sum()
    x = np.stack([0.6 * s, 0.08 * np.sin(5 * s), 0.05 * np.cos(3 * s + 1) + 0.03 * s**2], axis=1)
    rod, mat, tq, truth = synthetic_case(n, contacts=[(9, F1, 0.5), (20, F2, 0.3)], nodes=x)
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=truth.clamp_pieces)
    assert est.success
    assert_matches_truth(est, true_loads(truth), rtol=1e-6)


@pytest.mark.parametrize("method", ALL_METHODS)
def test_unequal_pieces_positions_only(method: str) -> None:
    """Pieces alternating 1:5 in a true cable equilibrium.  svd and convex are exact; fit's
    default shared piece length cannot describe them (it invented a 0.7 N contact before):
    it refuses with a ValueError, and with ``lengths="data"`` it is exact."""
    n = 20
    lengths = np.where(np.arange(n) % 2 == 0, 1.0, 5.0)
    lengths *= 0.5 / lengths.sum()
    eq, loads = forward_case(n, [(10, (0.0, 0.04, -0.03), 0.5)], lengths=lengths)
    rod = ds.Rod(eq.nodes)
    options = {}
    if method == "fit":
        with pytest.raises(ValueError, match="near-equal pieces"):
            ds.estimate(rod, MAT, method="fit", clamps=(0, n - 1))
        options = {"lengths": "data"}
    est = ds.estimate(rod, MAT, method=method, clamps=(0, n - 1), **options)
    assert est.success
    assert_matches_truth(est, loads, rtol=1e-4)


# --- 7. n from 4 to 2000 ---------------------------------------------------------------------


@pytest.mark.parametrize("method", TORQUE_METHODS)
def test_four_pieces_clamp_only(method: str) -> None:
    """n = 4, one clamp, gravity only: the clamp carries the whole weight."""
    rod, mat, tq, truth = synthetic_case(4, clamps=(0,))
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=(0,))
    assert est.success
    assert_matches_truth(est, true_loads(truth), rtol=1e-9)
    np.testing.assert_allclose(est.contacts[0].force, -truth.weights.sum(axis=0), rtol=1e-9)


@pytest.mark.parametrize("method", TORQUE_METHODS)
@pytest.mark.parametrize(
    ("n", "contacts", "clamps"),
    [
        (4, [(2, F1, 0.5)], (0,)),
        (5, [(2, F1, 0.5)], (0, 4)),
        (10, [(3, F1, 0.5), (6, F2, 0.5)], (0, 9)),
    ],
)
def test_too_few_pieces_never_invent(method: str, n: int, contacts, clamps) -> None:
    """Too few undisturbed pieces to separate the loads (fewer than three between): the
    estimate either fails (``success`` false) or reports exactly the true loads."""
    rod, mat, tq, truth = synthetic_case(n, contacts=contacts, clamps=clamps)
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=clamps)
    assert_finite(est)
    if est.success:
        assert_matches_truth(est, true_loads(truth))


@pytest.mark.parametrize("method", TORQUE_METHODS)
def test_many_contacts_at_the_three_piece_limit(method: str) -> None:
    """Seven contacts, three undisturbed pieces between each: most windows are disturbed."""
    contacts = [(k, (0.0, 0.4 * (-1) ** k, -0.2), 0.5) for k in range(3, 30, 4)]
    rod, mat, tq, truth = synthetic_case(32, contacts=contacts)
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=truth.clamp_pieces)
    assert_finite(est)
    if est.success:
        assert_matches_truth(est, true_loads(truth))


@pytest.mark.parametrize(("method", "options"), [("svd", {}), ("convex", {"backend": "clarabel"})])
def test_two_thousand_pieces(method: str, options: dict) -> None:
    """n = 2000 (a 31 m wire of 15.6 mm pieces), three contacts: exact, in seconds."""
    n = 2000
    contacts = [(500, F1, 0.5), (1000, F2, 0.3), (1500, (0.0, -0.3, 0.1), 0.7)]
    rod, mat, tq, truth = synthetic_case(n, contacts=contacts, length=n * 0.5 / 32)
    est = ds.estimate(rod, mat, method=method, torques=tq, clamps=truth.clamp_pieces, **options)
    assert est.success
    assert_matches_truth(est, true_loads(truth), rtol=1e-6)
    assert [c.first_piece for c in est.external_contacts] == [500, 1000, 1500]


@pytest.mark.slow
def test_two_thousand_pieces_positions_only_svd() -> None:
    """The positions-only twist solve on n = 2000 (svd, 0.7 s).  Slow only because the test's
    own generator, the forward equilibrium, takes ~11 s at n = 2000 (~n², dense structure)."""
    n = 2000
    eq, loads = forward_case(n, [(700, (0.0, 0.02, -0.01), 0.5)], length=n * 0.5 / 32, sag=0.2)
    est = ds.estimate(ds.Rod(eq.nodes), MAT, method="svd", clamps=(0, n - 1))
    assert est.success
    assert_matches_truth(est, loads, rtol=1e-5)


# --- 8. float32 input ------------------------------------------------------------------------


@pytest.mark.parametrize("method", TORQUE_METHODS)
def test_float32_input_is_computed_in_float64(method: str) -> None:
    """float32 nodes, couples and gravity give exactly the estimate of their float64 values."""
    rod, mat, tq, _ = synthetic_case(32, contacts=[(12, F1, 0.5)])
    x32 = rod.nodes.astype(np.float32)
    t32 = tq.astype(np.float32)
    g32 = np.array([0.0, 0.0, -9.81], dtype=np.float32)
    a = ds.estimate(ds.Rod(x32), mat, method=method, torques=t32, gravity=g32, clamps=(0, 31))
    b = ds.estimate(
        ds.Rod(x32.astype(np.float64)),
        mat,
        method=method,
        torques=t32.astype(np.float64),
        gravity=g32.astype(np.float64),
        clamps=(0, 31),
    )
    assert a.internal_forces.dtype == np.float64
    assert a.to_dict() == {**b.to_dict(), "diagnostics": a.to_dict()["diagnostics"]}
    assert [c.first_piece for c in a.external_contacts] == [12]
    # float32 rounding of the couples (~6e-8 relative) limits the force to ~1e-5 N here.
    np.testing.assert_allclose(a.external_contacts[0].force, F1, atol=1e-4)


def test_float32_positions_only_all_methods() -> None:
    eq, loads = forward_case(16, [(8, (0.0, 0.05, -0.03), 0.5)])
    x32 = eq.nodes.astype(np.float32)
    for method in ALL_METHODS:
        est = ds.estimate(ds.Rod(x32), MAT, method=method, clamps=(0, 15))
        assert est.internal_forces.dtype == np.float64
        assert_finite(est)
        assert est.success
        (c,) = est.external_contacts
        assert c.first_piece == 8
        np.testing.assert_allclose(c.force, loads[0][1], atol=5e-3)


# --- numerical hygiene -----------------------------------------------------------------------


@pytest.mark.parametrize("method", ALL_METHODS)
def test_conditioning_in_diagnostics(method: str) -> None:
    eq, _ = forward_case(16, [(8, (0.0, 0.05, -0.03), 0.5)])
    est = ds.estimate(ds.Rod(eq.nodes), MAT, method=method, clamps=(0, 15))
    cond = est.diagnostics["min_run_conditioning"]
    assert 0.0 < cond <= 1.0
    assert est.diagnostics["unobservable_runs"] == []
    for c in est.contacts:
        assert 0.0 <= c.conditioning <= 1.0


# --- the outcomes table of docs/results.md ("Robustness") -----------------------------------


def _outcomes() -> None:  # pragma: no cover - a report, run as a script
    """Print the degenerate-case outcomes: ``python tests/test_degenerate.py``."""
    import time

    def fmt(est: ds.Estimate) -> str:
        secs = [
            f"{c.first_piece}-{c.last_piece}{'*' if c.multiple else ''}"
            f"{'W' if c.tangential_weak else ''}"
            for c in est.contacts
        ]
        return f"{est.status.code} [{', '.join(secs)}]" if len(secs) < 12 else est.status.code

    def err(est: ds.Estimate, loads) -> float:
        scale = max(np.linalg.norm(f) for _, f in loads)
        worst = 0.0
        for c in est.contacts:
            inside = [f for p, f in loads if c.first_piece <= p <= c.last_piece]
            exp = np.sum(inside, axis=0) if inside else np.zeros(3)
            worst = max(worst, float(np.linalg.norm(c.force - exp)) / scale)
        return worst

    def row(tag: str, n: int, contacts, **kw) -> None:
        rod, mat, tq, truth = synthetic_case(n, contacts=contacts, **kw)
        for m in TORQUE_METHODS:
            opts = {"backend": "clarabel"} if m == "convex" and n > 500 else {}
            t0 = time.perf_counter()
            est = ds.estimate(rod, mat, method=m, torques=tq, clamps=truth.clamp_pieces, **opts)
            dt = time.perf_counter() - t0
            print(f"{tag} | {m} | {fmt(est)} | err {err(est, true_loads(truth)):.1e} | {dt:.2f} s")

    row("contacts 10, 12", 32, [(10, F1, 0.5), (12, F2, 0.5)])
    row("contacts 10, 13", 32, [(10, F1, 0.5), (13, F2, 0.5)])
    row("contacts 10, 14", 32, [(10, F1, 0.5), (14, F2, 0.5)])
    row("contacts 1, n-2, end clamps", 32, [(1, F1, 0.5), (30, F2, 0.5)])
    row("contacts 1, n-2, free ends", 32, [(1, F1, 0.5), (30, F2, 0.5)], free_ends=True)
    row("turning <= 0.005 rad", 32, [(16, F1, 0.5)], max_turn=0.005)
    row("turning <= 0.05 rad", 32, [(16, F1, 0.5)], max_turn=0.05)
    for r in (1e-7, 1e-4):
        row(f"contact {r:g} of the others", 32, [(16, np.multiply(F1, r), 0.5), (8, F2, 0.5)])
    for s in (1e-9, 1e9):
        mat = ds.Material(2.0e-4, 1.5e-4, 0.04 * s)
        contacts = [(9, np.multiply(F1, s), 0.4), (20, np.multiply(F2, s), 0.6)]
        row(f"loads x {s:g}", 32, contacts, material=mat)
    row("n=4, clamp only", 4, [], clamps=(0,))
    row("n=4, contact", 4, [(2, F1, 0.5)], clamps=(0,))
    row("n=5, contact", 5, [(2, F1, 0.5)], clamps=(0, 4))
    row("n=10, two contacts", 10, [(3, F1, 0.5), (6, F2, 0.5)], clamps=(0, 9))
    row("seven contacts", 32, [(k, (0.0, 0.4 * (-1) ** k, -0.2), 0.5) for k in range(3, 30, 4)])
    row("n=2000", 2000, [(500, F1, 0.5), (1000, F2, 0.3)], length=2000 * 0.5 / 32)
    eq, loads = forward_case(24, [(2, (0.0, 0.05, -0.02), 0.5), (14, (0.02, -0.03, 0.0), 0.5)])
    for m in ALL_METHODS:
        est = ds.estimate(ds.Rod(eq.nodes), MAT, method=m, clamps=(0, 23))
        print(f"positions, contact next to clamp | {m} | {fmt(est)} | err {err(est, loads):.1e}")
    for m in ALL_METHODS:
        for cl in ((0, 23), None):
            if m == "fit" and cl is None:
                continue
            est = ds.estimate(
                ds.Rod(straight_nodes(24)), MAT, method=m, gravity=(0, 0, 0), clamps=cl
            )
            print(f"straight wire, clamps={cl} | {m} | {fmt(est)}")


if __name__ == "__main__":
    _outcomes()
