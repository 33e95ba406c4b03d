"""svd's compiled path for known couples (``solvers.svd._given_pipeline``) and its stream.

The compiled path must give the general path's estimate to the last bit (it does the same
arithmetic in the same order), on every input it takes; the inputs it does not take go the
general way; a stream's estimates are the one-shot ones.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from synthetic import synthetic_case

import ds2f_opt as ds
from ds2f_opt.problem import make_problem
from ds2f_opt.sections import _pairwise_sum
from ds2f_opt.solvers import svd
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium

MAT = ds.Material.round(radius=3e-3, youngs_modulus=3e7, shear_modulus=1e7, density=2000)


def _clamped(n: int, loads: list[PointLoad]) -> ds.Rod:
    """A wire clamped at both end pieces, 0.5 m long, ends 0.42 m apart, under ``loads``."""
    ell = np.full(n, 0.5 / n)
    held = [
        ClampPose(0, np.zeros(3), np.eye(3)),
        ClampPose(n - 1, [0.42 - ell[-1], 0.0, 0.0], np.eye(3)),
    ]
    eq = equilibrium(ell, MAT, held, loads)
    assert eq.converged
    return ds.Rod(eq.nodes, eq.frames)


def _cantilever(n: int) -> ds.Rod:
    """A 0.5 m wire clamped at piece 0 (tilted 30°) with two 3D loads."""
    th = np.radians(30.0)
    pose = np.array([[np.cos(th), 0, -np.sin(th)], [0, 1, 0], [np.sin(th), 0, np.cos(th)]])
    loads = [
        PointLoad(int(n * 0.35), (0.03, 0.05, -0.03), 0.5),
        PointLoad(int(n * 0.6), (-0.02, -0.04, 0.05), 0.3),
    ]
    eq = equilibrium(np.full(n, 0.5 / n), MAT, [ClampPose(0, np.zeros(3), pose)], loads)
    assert eq.converged
    return ds.Rod(eq.nodes, eq.frames)


def _same(a: ds.Estimate, b: ds.Estimate) -> None:
    """Equal to the last bit: every field, every contact, every diagnostic."""
    da, db = a.to_dict(), b.to_dict()
    for d in (da, db):
        d["diagnostics"].pop("time_s", None)
        d["diagnostics"].pop("smooth_time_s", None)
    assert repr(da) == repr(db)
    assert np.array_equal(a.internal_forces, b.internal_forces)
    assert np.array_equal(a.disturbed, b.disturbed)
    for ca, cb in zip(a.contacts, b.contacts, strict=True):
        for name in ("point", "force", "torque", "tangent"):
            assert np.array_equal(getattr(ca, name), getattr(cb, name)), name


def _general(problem: Any) -> ds.Estimate:
    """The general path on the same problem (smoothing as solve() does it)."""
    o = problem.options
    p, smoother, seconds = svd.smooth_input(problem, o["smooth"], o["smooth_weight"])
    diag: dict[str, Any] = {}
    if smoother != "none":
        p = dataclasses.replace(p, noise=None)  # as solve(): the noise rule left out
        diag.update(smooth=smoother, smooth_time_s=seconds)
    return svd._solve_general(p, o, diag)


CASES: dict[str, tuple[str, dict[str, Any]]] = {
    "cantilever-32": ("cantilever", dict(clamps=(0,))),
    "cantilever-100-no-clamps": ("cantilever100", {}),
    "clamped-both": ("clamped", dict(clamps=(0, 31))),
    "clamped-one-named": ("clamped", dict(clamps=(0,))),
    "absolute": ("cantilever", dict(clamps=(0,), tol_c3=1e-6)),
    "noise-rule": ("cantilever", dict(clamps=(0,), noise=1e-4, smooth="none")),
    "midpoint": ("clamped", dict(clamps=(0, 31), position="midpoint")),
    "no-pins": ("cantilever", dict(clamps=(0,), pin_ends=False)),
    "parallel-cos": ("clamped", dict(clamps=(0, 31), parallel_cos=0.9999)),
    "rule-constants": (
        "cantilever",
        dict(clamps=(0,), tol_floor=1e-3, tol_multiple=5.0, tol_percentile=30.0, tol_neighbours=1),
    ),
    "zero-twist": ("positions", dict(clamps=(0, 31), twist="zero")),
    "smoothed": ("noisy", dict(clamps=(0, 31), noise=2e-4)),
    "torques": ("synthetic", {}),
}


@pytest.fixture(scope="module")
def rods() -> dict[str, tuple[ds.Rod, dict[str, Any]]]:
    rod, mat, torques, truth = synthetic_case(
        32, contacts=[(8, (0.1, 0.4, -0.2), 0.5), (20, (0.3, -0.1, 0.2), 0.3)]
    )
    clamped = _clamped(32, [PointLoad(12, (0.0, 0.4, -0.2), 0.5)])
    noisy = clamped.nodes + np.random.default_rng(0).normal(0.0, 2e-4, clamped.nodes.shape)
    noisy[[0, 1, 31, 32]] = clamped.nodes[[0, 1, 31, 32]]
    return {
        "cantilever": (_cantilever(32), {}),
        "cantilever100": (_cantilever(100), {}),
        "clamped": (clamped, {}),
        "positions": (ds.Rod(clamped.nodes), {}),
        "noisy": (ds.Rod(noisy, clamped.frames), {}),
        "synthetic": (rod, dict(torques=torques, clamps=truth.clamp_pieces, material=mat)),
    }


@pytest.mark.parametrize("case", list(CASES))
def test_compiled_path_is_the_general_path_to_the_bit(
    case: str, rods: dict[str, tuple[ds.Rod, dict[str, Any]]], monkeypatch: pytest.MonkeyPatch
) -> None:
    which, options = CASES[case]
    rod, extra = rods[which]
    kw = {**extra, **options}
    mat = kw.pop("material", MAT)
    problem = make_problem(rod, mat, method=svd.METHOD, **_split(kw))
    general = _general(problem)
    calls: list[str] = []
    monkeypatch.setattr(svd, "_solve_general", lambda *a: calls.append("general"))
    fast = svd.solve(problem)
    assert calls == []  # the compiled path answered
    _same(fast, general)
    assert fast.success and fast.contacts


def _split(kw: dict[str, Any]) -> dict[str, Any]:
    """make_problem's keywords with the method options under ``options``."""
    common = {"gravity", "torques", "model", "twist", "noise", "clamps", "rest"}
    out = {k: v for k, v in kw.items() if k in common}
    out["options"] = {k: v for k, v in kw.items() if k not in common}
    return out


@pytest.mark.parametrize(
    "options",
    [dict(tol_c2=1e-5), dict(pooling="average"), dict(position=[0.2, 0.1, -0.1])],
    ids=["tol_c2", "average", "given-points"],
)
def test_options_the_compiled_path_does_not_take_go_the_general_way(
    options: dict[str, Any], rods: dict[str, tuple[ds.Rod, dict[str, Any]]]
) -> None:
    rod, _ = rods["cantilever"]
    problem = make_problem(rod, MAT, method=svd.METHOD, clamps=(0,), options=options)
    assert svd._fast_options(problem.options) is None
    _same(svd.solve(problem), _general(problem))


def test_a_rounding_gap_goes_the_general_way() -> None:
    """A straight unloaded wire without gravity, a clamp on piece 5: the jumps across the
    clamp section are rounding, so the compiled path declines (build_estimate merges such a
    gap) and the general path answers: one straight run, unobservable."""
    x = np.zeros((33, 3))
    x[:, 0] = np.linspace(0.0, 0.5, 33)
    rod = ds.Rod(x, np.tile(np.eye(3), (32, 1, 1)))
    problem = make_problem(rod, MAT, method=svd.METHOD, gravity=(0.0, 0.0, 0.0), clamps=(5,))
    scalars = svd._fast_options(problem.options)
    assert scalars is not None
    assert svd._solve_given(problem, scalars, svd._clamp_array((5,)), {}) is None
    est = svd.solve(problem)
    _same(est, _general(problem))
    assert not est.external_contacts and est.status.code.value == "unobservable"


def test_streamed_estimates_are_the_one_shot_estimates() -> None:
    """A load sliding along a clamped wire, frame after frame: ds.Estimator gives each
    frame's ds.estimate (both are exact on noise-free equilibria, so any difference would
    be the stream's own)."""
    tracker = ds.Estimator(MAT, method="svd", clamps=(0, 31))
    forces = []
    for k in range(4):
        rod = _clamped(32, [PointLoad(12 + k, (0.0, 0.4 + 0.05 * k, -0.2), 0.5)])
        one = ds.estimate(rod, MAT, method="svd", clamps=(0, 31))
        streamed = tracker.update(rod)
        assert len(streamed.contacts) == len(one.contacts) == 3
        for a, b in zip(streamed.contacts, one.contacts, strict=True):
            assert (a.first_piece, a.last_piece) == (b.first_piece, b.last_piece)
            for name in ("point", "force", "torque"):
                va, vb = getattr(a, name), getattr(b, name)
                assert np.allclose(va, vb, rtol=1e-12, atol=1e-12 * np.abs(vb).max()), name
        np.testing.assert_allclose(streamed.internal_forces, one.internal_forces, rtol=1e-12)
        forces.append(one.external_contacts[0].force)
    # The frames differ (the stream does not repeat its first estimate).
    assert np.linalg.norm(forces[-1] - forces[0]) > 0.1


def test_pairwise_sum_is_numpys_sum() -> None:
    rng = np.random.default_rng(3)
    for n in [*range(1, 300), 1000, 1001, 4099, 100_003]:
        a = rng.random(n) * 10.0 ** rng.integers(-3, 5)
        assert _pairwise_sum(a) == a.sum(), n


def test_kth_smallest_is_numpys_sorted_element() -> None:
    """The threshold's order statistics without numba's sort: np.sort(a)[k] for every k, on
    ties, signed zeros, infinities and NaN (sorted last)."""
    rng = np.random.default_rng(4)
    cases = [rng.random(n) for n in (1, 2, 3, 7, 30, 101)]
    cases.append(rng.integers(0, 4, 50).astype(float))  # many ties
    with_specials = rng.random(40)
    with_specials[[3, 9, 17]] = np.nan
    with_specials[[5, 21]] = np.inf
    with_specials[[7, 30]] = -np.inf
    cases.append(with_specials)
    cases.append(np.full(5, np.nan))
    for a in cases:
        a = np.ascontiguousarray(a)
        before = a.copy()
        expected = np.sort(a)
        for k in range(a.size):
            got = svd._kth_smallest(a, k)
            assert got == expected[k] or (np.isnan(got) and np.isnan(expected[k])), (a, k)
        np.testing.assert_array_equal(a, before)  # the input is not reordered


def test_the_compiled_paths_estimate_is_what_estimate_makes_of_its_parts(
    rods: dict[str, tuple[ds.Rod, dict[str, Any]]],
) -> None:
    """Estimate.from_parts (no checks, no copies) on the compiled path's parts gives what
    Estimate(...) gives: the same arrays kept (they are read-only and frozen already)."""
    rod, _ = rods["clamped"]
    est = svd.solve(make_problem(rod, MAT, method=svd.METHOD, clamps=(0, 31)))
    again = ds.Estimate(
        contacts=est.contacts,
        disturbed=est.disturbed,
        internal_forces=est.internal_forces,
        status=est.status,
        method=est.method,
        twist=est.twist,
        diagnostics=est.diagnostics,
    )
    assert again.disturbed is est.disturbed and again.internal_forces is est.internal_forces
    assert again.contacts == est.contacts and type(est.contacts) is tuple
    assert again.to_dict() == est.to_dict()
    assert est.twist_angles is None and est.warm_start is None
