"""Property-based tests of ``estimate()`` for every method (issue 8).

1. Arbitrary input (shapes, couples, gravity, clamps, noise, twist modes, options): a
   ``ValueError`` naming what was expected, or an :class:`~ds2f_opt.Estimate` whose numbers are
   finite when it succeeds; the same input gives the same output bit for bit; inputs are never
   mutated; no warning is emitted.
2. Physical invariances on exact synthetic cases (``synthetic.synthetic_case``: couples that
   balance chosen loads, passed as ``torques=``): rigid motions (forces rotate with the rod,
   gravity rotated with it), reversed node order, stiffness and load scaling (forces scale by
   ``k``), superposing a gravity-only equilibrium (external contacts unchanged, the clamps
   take the weight) — and recovery of the true loads on every such case.
3. The same for positions only on true cable equilibria (:mod:`ds2f_opt.statics`), which
   exercises the twist solve (svd, convex) and the shape fit.

Example counts come from the Hypothesis profile (``tests/conftest.py``): every property here
runs estimations, so it gets ``CI_EXAMPLES_SLOW`` examples (fit, ~0.5 s a case, fewer).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from conftest import examples
from hypothesis import event, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation
from synthetic import synthetic_case
from test_degenerate import MAT, assert_finite, assert_matches_truth, forward_case, true_loads

import ds2f_opt as ds

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

TORQUE_METHODS = ("svd", "convex")
SLOW = settings(max_examples=examples())
#: The shape fit costs ~0.2–5 s per case: 3 examples in CI, 60 in the long profile.
FIT = settings(max_examples=max(3, round(settings.default.max_examples * 0.03)))

# --- strategies ------------------------------------------------------------------------------

any_array = st.one_of(
    hnp.arrays(
        np.float64,
        hnp.array_shapes(min_dims=0, max_dims=3, max_side=5),
        elements=st.floats(allow_nan=True, allow_infinity=True),
    ),
    st.sampled_from([None, "x", [1, 2], [[0.0, 0.0]], 1e300, object()]),
)


@st.composite
def contact_sets(draw: st.DrawFn, n: int, first: int, last: int) -> list[tuple]:
    """Up to three contacts on pieces first..last, at least four pieces apart (separable)."""
    slots = list(range(first, last + 1, 4))
    k = draw(st.integers(0, min(3, len(slots))))
    chosen = sorted(draw(st.permutations(slots))[:k])
    out = []
    for p in chosen:
        f = draw(hnp.arrays(np.float64, 3, elements=st.floats(-1.0, 1.0)))
        if np.linalg.norm(f) < 0.05:
            f = f + np.array([0.0, 0.1, -0.05])
        frac = draw(st.floats(0.1, 0.9))
        out.append((p, tuple(float(v) for v in f), frac))
    return out


@st.composite
def synthetic_cases(draw: st.DrawFn, max_pieces: int = 40):
    """An exactly balanced case: (rod, material, torques, truth, gravity)."""
    n = draw(st.integers(12, max_pieces))
    free = draw(st.booleans())
    clamps = (n // 5, n - 1 - n // 5) if free else (0, n - 1)
    lo, hi = (1, n - 2) if free else (4, n - 5)
    contacts = [c for c in draw(contact_sets(n, lo, hi)) if all(abs(c[0] - k) >= 4 for k in clamps)]
    gravity = draw(st.sampled_from([(0.0, 0.0, -9.81), (0.0, 0.0, 0.0), (3.0, -2.0, -8.0)]))
    rod, mat, tq, truth = synthetic_case(
        n,
        contacts=contacts,
        clamps=clamps,
        gravity=gravity,
        max_turn=draw(st.floats(0.1, 0.4)),
        unequal=draw(st.booleans()),
        twist=draw(st.floats(0.0, 0.3)),
        seed=draw(st.integers(0, 10_000)),
    )
    return rod, mat, tq, truth, np.asarray(gravity)


def _strict_estimate(*args, **kwargs):
    """The estimate, or the TypeError/ValueError it raised; any other warning is an error
    (the estimate's own EstimationWarning repeats its status, checked by the callers)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.simplefilter("ignore", ds.EstimationWarning)
        try:
            return ds.estimate(*args, **kwargs)
        except (TypeError, ValueError) as exc:
            assert str(exc)
            return exc


def _same(a: ds.Estimate, b: ds.Estimate) -> None:
    """Bit-for-bit equality of two estimates (the wall-clock time aside)."""
    da, db = a.to_dict(), b.to_dict()
    for d in (da["diagnostics"], db["diagnostics"]):
        for key in [k for k in d if k.endswith("time_s") or k == "time"]:
            d.pop(key)
    assert da == db
    assert np.array_equal(a.internal_forces, b.internal_forces, equal_nan=True)


# --- 1. arbitrary input ----------------------------------------------------------------------


@st.composite
def rods(draw: st.DrawFn) -> ds.Rod:
    n = draw(st.integers(3, 24))
    steps = draw(hnp.arrays(np.float64, (n, 3), elements=st.floats(-1.0, 1.0)))
    steps[:, 0] += draw(st.sampled_from([0.0, 1.0, 3.0]))  # from tangled to nearly straight
    x = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)]) * draw(
        st.sampled_from([1e-4, 1e-2, 1.0, 100.0])
    )
    try:
        return ds.Rod(x)
    except ValueError:
        return ds.Rod(np.linspace(0, 1, n + 1)[:, None] * np.array([1.0, 0.1, 0.0]))


#: Valid and invalid values of each argument of estimate(); an example breaks at most one.
ARGUMENTS = {
    "method": (st.sampled_from(sorted(ds.methods())), st.sampled_from(["SVD", "paper", 3])),
    "torques": (st.none(), any_array),
    "gravity": (
        st.sampled_from([(0.0, 0.0, -9.81), (0.0, 0.0, 0.0), (1.0, 2.0, -3.0)]),
        any_array,
    ),
    "clamps": (
        st.one_of(st.none(), st.lists(st.integers(0, 2), min_size=1, max_size=2)),
        st.one_of(st.lists(st.integers(-3, 40), min_size=1, max_size=3), any_array),
    ),
    "noise": (
        st.one_of(st.none(), st.floats(0.0, 1e-3)),
        st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.just("1mm")),
    ),
    "twist": (st.sampled_from([None, "solve", "zero"]), st.just("exact")),
    "model": (st.sampled_from(["cable", "der"]), st.just("elastica")),
    "options": (
        st.just({}),
        st.dictionaries(
            st.sampled_from(["position", "tol_c3", "penalty", "max_contacts", "bogus"]),
            st.one_of(st.floats(allow_nan=True), st.text(max_size=3), st.integers(-2, 5)),
            min_size=1,
            max_size=2,
        ),
    ),
}


@given(
    rod=rods(),
    broken=st.sampled_from([*ARGUMENTS, None, None, None, None]),
    data=st.data(),
)
@SLOW
def test_estimate_on_arbitrary_input(rod, broken, data) -> None:
    args = {
        name: data.draw(invalid if name == broken else valid, label=name)
        for name, (valid, invalid) in ARGUMENTS.items()
    }
    options = dict(args.pop("options"))
    if args["method"] == "fit":
        options.setdefault("max_nfev", 8)  # keep the shape fit cheap on these inputs
    est = _strict_estimate(rod, MAT, **args, **options)
    outcome = type(est).__name__ if isinstance(est, Exception) else est.status.code
    event(f"broken {broken}: {outcome}")
    if isinstance(est, Exception):
        return
    assert isinstance(est, ds.Estimate)
    assert est.disturbed.shape == (rod.n,) and est.internal_forces.shape == (rod.n, 3)
    assert isinstance(est.status.code, str) and est.success == est.status.success
    assert_finite(est)
    for c in est.contacts:
        assert 0 <= c.first_piece <= c.last_piece < rod.n


@given(case=synthetic_cases(), method=st.sampled_from(TORQUE_METHODS), data=st.data())
@SLOW
def test_estimate_is_deterministic_and_leaves_inputs_alone(case, method, data) -> None:
    rod, mat, tq, truth, g = case
    clamps = list(truth.clamp_pieces) if data.draw(st.booleans()) else None
    position = data.draw(st.sampled_from(["zero_torque", "midpoint"]))
    args = (tq.copy(), g.copy(), None if clamps is None else list(clamps))
    a = ds.estimate(
        rod, mat, method=method, torques=tq, gravity=g, clamps=clamps, position=position
    )
    b = ds.estimate(
        rod, mat, method=method, torques=tq, gravity=g, clamps=clamps, position=position
    )
    _same(a, b)
    np.testing.assert_array_equal(tq, args[0])
    np.testing.assert_array_equal(g, args[1])
    assert clamps == args[2]
    assert_finite(a)


# --- 2. invariances on exact cases -----------------------------------------------------------


def _estimate(rod, mat, tq, truth, g, method, **kw) -> ds.Estimate:
    return ds.estimate(
        rod, mat, method=method, torques=tq, gravity=g, clamps=truth.clamp_pieces, **kw
    )


@given(case=synthetic_cases(), method=st.sampled_from(TORQUE_METHODS))
@SLOW
def test_exact_cases_are_recovered(case, method) -> None:
    rod, mat, tq, truth, g = case
    est = _estimate(rod, mat, tq, truth, g, method)
    assert est.success, est.status
    assert_matches_truth(est, true_loads(truth), rtol=1e-6)
    assert len(est.external_contacts) == len(truth.contact_pieces)


def _pieces_and_forces(est: ds.Estimate) -> tuple[list[tuple[int, int]], np.ndarray]:
    return (
        [(c.first_piece, c.last_piece) for c in est.contacts],
        np.array([c.force for c in est.contacts]).reshape(-1, 3),
    )


@given(
    case=synthetic_cases(),
    method=st.sampled_from(TORQUE_METHODS),
    rotvec=hnp.arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)),
    shift=hnp.arrays(np.float64, 3, elements=st.floats(-2.0, 2.0)),
)
@SLOW
def test_rigid_motion(case, method, rotvec, shift) -> None:
    """Move the rod rigidly, rotate its couples and gravity: forces and points follow."""
    rod, mat, tq, truth, g = case
    q = Rotation.from_rotvec(rotvec).as_matrix()
    a = _estimate(rod, mat, tq, truth, g, method)
    b = _estimate(rod.transformed(q, shift), mat, tq @ q.T, truth, q @ g, method)
    pa, fa = _pieces_and_forces(a)
    pb, fb = _pieces_and_forces(b)
    assert pa == pb and a.status.code == b.status.code
    scale = max(float(np.abs(fa).max(initial=0.0)), 1e-3)
    np.testing.assert_allclose(fb, fa @ q.T, atol=1e-7 * scale)
    for ca, cb in zip(a.contacts, b.contacts, strict=True):
        np.testing.assert_allclose(cb.point, q @ ca.point + shift, atol=1e-7)


@given(case=synthetic_cases(), method=st.sampled_from(TORQUE_METHODS))
@SLOW
def test_reversed_node_order(case, method) -> None:
    """Number the pieces from the other end: the same physical sections and forces."""
    rod, mat, tq, truth, g = case
    n = rod.n
    a = _estimate(rod, mat, tq, truth, g, method)
    b = ds.estimate(
        rod.reversed(),
        mat,
        method=method,
        torques=tq[::-1],
        gravity=g,
        clamps=[n - 1 - k for k in truth.clamp_pieces],
    )
    pa, fa = _pieces_and_forces(a)
    pb, fb = _pieces_and_forces(b)
    assert sorted(pa) == sorted((n - 1 - last, n - 1 - first) for first, last in pb)
    assert a.status.code == b.status.code
    if not a.success:
        # e.g. "unobservable": the minimum-norm choice along a straight run's tangent is not
        # reversal-covariant (reversed, G becomes -W - G), and it is not a result.
        return
    order = np.argsort([n - 1 - last for _, last in pb])
    scale = max(float(np.abs(fa).max(initial=0.0)), 1e-3)
    np.testing.assert_allclose(fb[order], fa, atol=1e-7 * scale)


@given(
    case=synthetic_cases(),
    method=st.sampled_from(TORQUE_METHODS),
    k=st.sampled_from([1e-6, 1e-3, 0.37, 3.0, 1e3, 1e6]),
)
@SLOW
def test_stiffness_and_load_scaling(case, method, k) -> None:
    """Couples, stiffness and weight all × k (the same shape under k × the loads): forces × k."""
    rod, mat, tq, truth, g = case
    mat_k = ds.Material(k * mat.bend_stiffness, k * mat.twist_stiffness, k * mat.mass_per_length)
    a = _estimate(rod, mat, tq, truth, g, method)
    b = _estimate(rod, mat_k, k * tq, truth, g, method)
    pa, fa = _pieces_and_forces(a)
    pb, fb = _pieces_and_forces(b)
    assert pa == pb and a.status.code == b.status.code
    scale = max(float(np.abs(fa).max(initial=0.0)), 1e-3)
    np.testing.assert_allclose(fb, k * fa, atol=1e-7 * k * scale)


@given(case=synthetic_cases(), method=st.sampled_from(TORQUE_METHODS))
@SLOW
def test_adding_a_gravity_only_equilibrium_changes_nothing(case, method) -> None:
    """Couples of the same shape hanging in its clamps under gravity alone, added to a
    weightless case, with gravity on: the external contacts are those of the weightless case;
    the clamps also carry the weight."""
    rod, mat, _, truth, _ = case
    n = rod.n
    contacts = list(
        zip(
            truth.contact_pieces,
            map(tuple, truth.contact_forces),
            truth.contact_fractions,
            strict=True,
        )
    )
    kw = dict(clamps=truth.clamp_pieces, material=mat, nodes=rod.nodes)
    _, _, tq0, truth0 = synthetic_case(n, contacts=contacts, gravity=(0.0, 0.0, 0.0), **kw)
    _, _, tqg, truthg = synthetic_case(n, contacts=(), gravity=(0.0, 0.0, -9.81), **kw)
    a = ds.estimate(rod, mat, method=method, torques=tq0, gravity=(0, 0, 0), clamps=kw["clamps"])
    b = ds.estimate(
        rod, mat, method=method, torques=tq0 + tqg, gravity=(0, 0, -9.81), clamps=kw["clamps"]
    )
    assert a.success and b.success
    ext_a = [(c.first_piece, c.last_piece, c.force) for c in a.external_contacts]
    ext_b = [(c.first_piece, c.last_piece, c.force) for c in b.external_contacts]
    assert [x[:2] for x in ext_a] == [x[:2] for x in ext_b]
    for (_, _, fa), (_, _, fb) in zip(ext_a, ext_b, strict=True):
        np.testing.assert_allclose(fb, fa, atol=1e-7 * max(float(np.abs(fa).max()), 1e-3))
    # The clamps take the weight on top (a weightless case with no contact has no clamp load,
    # so its clamps need not show as sections at all).
    assert_matches_truth(b, true_loads(truthg) + true_loads(truth0), rtol=1e-6)


# --- 3. positions only: true cable equilibria -------------------------------------------------


@st.composite
def forward_cases(draw: st.DrawFn, max_pieces: int = 28):
    n = draw(st.integers(14, max_pieces))
    contacts = draw(contact_sets(n, 5, n - 6))
    # 0.03–0.08 N: clearly bending the 3 mm cable (the clamp reactions are ~0.1 N).
    loads = []
    for p, f, frac in contacts:
        mag = float(np.linalg.norm(f))
        loads.append((p, tuple((0.03 + 0.05 * min(mag, 1.0)) / mag * np.asarray(f)), frac))
    sag = draw(st.floats(0.15, 0.5))
    eq, truth = forward_case(n, loads, sag=sag, span=draw(st.floats(0.7, 0.9)))
    return eq, truth


@given(
    case=forward_cases(),
    method=st.sampled_from(TORQUE_METHODS),
    rotvec=hnp.arrays(np.float64, 3, elements=st.floats(-3.0, 3.0)),
)
@SLOW
def test_positions_only_recovery_and_rigid_motion(case, method, rotvec) -> None:
    """A true equilibrium given as nodes only (twist solved): recovered, and rotating nodes
    and gravity rotates the forces."""
    eq, truth = case
    n = eq.nodes.shape[0] - 1
    q = Rotation.from_rotvec(rotvec).as_matrix()
    g = np.array([0.0, 0.0, -9.81])
    a = ds.estimate(ds.Rod(eq.nodes), MAT, method=method, clamps=(0, n - 1), gravity=g)
    b = ds.estimate(ds.Rod(eq.nodes @ q.T), MAT, method=method, clamps=(0, n - 1), gravity=q @ g)
    assert a.success and b.success
    assert_matches_truth(a, truth, rtol=1e-5)
    pa, fa = _pieces_and_forces(a)
    pb, fb = _pieces_and_forces(b)
    assert pa == pb
    np.testing.assert_allclose(fb, fa @ q.T, atol=1e-6 * float(np.abs(fa).max()))


@given(case=forward_cases(max_pieces=16))
@FIT
def test_fit_positions_only_recovery_and_determinism(case) -> None:
    eq, truth = case
    n = eq.nodes.shape[0] - 1
    nodes = eq.nodes.copy()
    # The shapes are exact: say so.  Left to estimate it from third differences, the fit took
    # the curvature of a coarse 15-piece rod for 0.4 mm of noise and put a contact one piece
    # off with a 20 % error (and a standard error of 1 %).
    kw = dict(method="fit", clamps=(0, n - 1), noise=1e-6)
    a = ds.estimate(ds.Rod(nodes), MAT, **kw)
    b = ds.estimate(ds.Rod(nodes), MAT, **kw)
    np.testing.assert_array_equal(nodes, eq.nodes)
    _same(a, b)
    assert a.success, a.status
    # Exact shapes, but the fit's shared piece length and noise floor leave ~1 % of the
    # largest load (measured on these cases); 3 % keeps the check sharp.
    assert_matches_truth(a, truth, rtol=3e-2)
