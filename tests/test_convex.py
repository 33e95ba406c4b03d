"""method="convex" on exactly balanced synthetic cases (tests/synthetic.py): known answers.

The synthetic couples balance every piece to rounding, so a correct support makes the
unpenalised refit exact: forces come back to ~1e-12 relative (we assert 1e-8, far above
rounding and far below any modelling error).  The convex program itself is only solved to the
solver's tolerance (~1e-8 relative), which is why the two backends are compared at 1e-5.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from synthetic import synthetic_case
from test_convex_cases import match_contacts, rel_err

import ds2f_opt as ds
from ds2f_opt.problem import make_problem
from ds2f_opt.solvers import convex as cv
from ds2f_opt.solvers.convex import backends, noise, system

cp = pytest.importorskip("cvxpy")

#: Three contacts on a 32-piece rod clamped at both ends; piece 3 is 3 pieces from a clamp.
CONTACTS = [
    (3, (0.2, -0.3, 0.25), 0.4),
    (14, (0.0, 0.5, -0.3), 0.5),
    (23, (-0.35, 0.1, 0.2), 0.7),
]
GROUP_SOLVERS = [s for s in ("CLARABEL", "ECOS", "SCS") if s in cp.installed_solvers()]
L1_SOLVERS = [s for s in ("CLARABEL", "OSQP", "ECOS", "SCS") if s in cp.installed_solvers()]


def case(contacts=CONTACTS, n: int = 32, **kw):
    return synthetic_case(n, contacts, **kw)


def check_exact(est: ds.Estimate, truth, tol: float = 1e-8) -> None:
    assert est.success, est.status
    found = match_contacts(est, truth.contact_pieces, truth.clamp_pieces)
    for c, f in zip(found, truth.contact_forces, strict=True):
        assert rel_err(c.force, f) < tol
    clamps = [c for c in est.contacts if set(c.pieces) & set(truth.clamp_pieces)]
    for k, f in zip(truth.clamp_pieces, truth.clamp_forces, strict=True):
        (c,) = [c for c in clamps if k in c.pieces]
        assert rel_err(c.force, f) < tol


def test_import_does_not_load_cvxpy() -> None:
    code = (
        "import sys, ds2f_opt; assert 'cvxpy' not in sys.modules and 'clarabel' not in sys.modules"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("solver", GROUP_SOLVERS)
def test_known_answer_group_every_solver(solver: str) -> None:
    rod, mat, torques, truth = case()
    est = ds.estimate(rod, mat, method="convex", torques=torques, solver=solver)
    check_exact(est, truth)
    assert est.diagnostics["solver"] == solver


@pytest.mark.parametrize("solver", L1_SOLVERS)
def test_known_answer_l1_every_solver(solver: str) -> None:
    rod, mat, torques, truth = case()
    est = ds.estimate(rod, mat, method="convex", torques=torques, penalty="l1", solver=solver)
    check_exact(est, truth)


@pytest.mark.parametrize("penalty", ["group", "l1"])
@pytest.mark.parametrize("clamps", [True, False])
def test_contact_three_pieces_from_clamp_direct_backend(penalty: str, clamps: bool) -> None:
    """The clamp couple spreads as slack next to the clamp; the clean-up separates it."""
    rod, mat, torques, truth = case()
    est = ds.estimate(
        rod,
        mat,
        method="convex",
        torques=torques,
        penalty=penalty,
        backend="clarabel",
        clamps=truth.clamp_pieces if clamps else None,
    )
    check_exact(est, truth)


def test_free_ends_and_gravity_along_the_rod() -> None:
    """Dangling ends (G = 0 beyond the last node, -W before the first), gravity not vertical."""
    contacts = [(2, (0.1, 0.2, -0.3), 0.5), (16, (0.3, 0.0, 0.2), 0.2), (29, (0.0, -0.2, 0.1), 0.6)]
    rod, mat, torques, truth = case(contacts, free_ends=True, gravity=(3.0, -1.0, -9.0))
    est = ds.estimate(
        rod, mat, method="convex", torques=torques, gravity=truth.gravity, clamps=truth.clamp_pieces
    )
    check_exact(est, truth)
    # Runs at the free ends carry exactly the boundary values.
    g = est.internal_forces
    assert np.allclose(g[-1], 0.0, atol=1e-12)
    assert not est.disturbed[0] and not est.disturbed[-1]


def test_six_contacts_four_pieces_apart() -> None:
    rng = np.random.default_rng(3)
    pieces = [4, 8, 12, 16, 20, 24]
    contacts = [(p, tuple(rng.normal(size=3) * 0.4), float(rng.uniform(0.1, 0.9))) for p in pieces]
    rod, mat, torques, truth = case(contacts)
    for penalty in ("group", "l1"):
        est = ds.estimate(rod, mat, method="convex", torques=torques, penalty=penalty)
        check_exact(est, truth)


def test_agrees_with_svd_on_well_posed_case() -> None:
    """Both methods pool the same undisturbed runs: identical forces to rounding."""
    from ds2f_opt.sections import Run  # noqa: F401  (the shared result path)

    contacts = [(9, (0.2, 0.3, -0.4), 0.5), (20, (-0.3, 0.2, 0.1), 0.3)]
    rod, mat, torques, truth = case(contacts, seed=5)
    a = ds.estimate(rod, mat, method="convex", torques=torques, clamps=truth.clamp_pieces)
    b = ds.estimate(rod, mat, method="svd", torques=torques, clamps=truth.clamp_pieces)
    assert [(c.first_piece, c.last_piece) for c in a.contacts] == [
        (c.first_piece, c.last_piece) for c in b.contacts
    ]
    for ca, cb in zip(a.contacts, b.contacts, strict=True):
        np.testing.assert_allclose(ca.force, cb.force, rtol=1e-4, atol=1e-9)
        np.testing.assert_allclose(ca.point, cb.point, rtol=1e-4, atol=1e-9)


def test_reweighting_and_refit_remove_the_shrinkage() -> None:
    """A large λ shrinks the jumps (plain group lasso); reweighting shrinks the bias and the
    refit on the support removes it."""
    contacts = [(15, (0.0, 0.5, -0.3), 0.5)]
    rod, mat, torques, truth = case(contacts)
    f_true = truth.contact_forces[0]
    lam = 0.1 * float(np.linalg.norm(f_true))

    def error(**kw) -> float:
        est = ds.estimate(
            rod, mat, method="convex", torques=torques, lam=lam, clamps=truth.clamp_pieces, **kw
        )
        (c,) = match_contacts(est, [15], truth.clamp_pieces)
        return rel_err(c.force, f_true)

    plain = error(reweight=0, refit=False)
    reweighted = error(reweight=4, refit=False)
    refit = error(reweight=0, refit=True)
    # The lasso bias ~ λ / (2 × the curvature of the fit along the jump): measured 1.4% here.
    assert plain > 0.005
    assert reweighted < plain / 10  # weights λ ε/(|ΔG| + ε): the jump is nearly unpenalised
    assert refit < 1e-8


def test_direct_clarabel_program_equals_cvxpy_program() -> None:
    """The conic assembly is the same program as the CVXPY formulation (same weights): equal
    optimal values to the solvers' tolerance (1e-8 relative; asserted 1e-6); the minimisers
    agree to 1e-4 of the force scale (the group penalty leaves nearly flat directions, measured
    differences 3e-5)."""
    rod, mat, torques, truth = case()
    for twist in ("given", "solve"):
        tq = torques if twist == "given" else None
        prob = make_problem(rod.with_frames(None), mat, torques=tq, clamps=truth.clamp_pieces)
        sys_ = system.System.from_problem(prob, "auto")
        unit = sys_.unit()  # as the pipeline solves it
        n = sys_.n
        w = np.linspace(1e-3, 3e-3, n)
        for penalty in ("group", "l1"):
            progs = (
                backends.ClarabelProgram(sys_.structure, penalty, {}),
                backends.CvxpyProgram(sys_.structure, penalty, "CLARABEL", {}, "constants"),
            )
            a, b = (backends.solve_unit(p, unit, w, 2 * w, sys_.force_scale) for p in progs)
            assert a.ok and b.ok
            scale = sys_.force_scale
            assert np.abs(a.g - b.g).max() < 1e-4 * scale, (twist, penalty)
            assert np.abs(a.u - b.u).max() < 1e-4 * scale
            assert abs(a.objective - b.objective) < 1e-6 * max(abs(b.objective), 1e-12)


def test_estimator_stream_matches_one_shot() -> None:
    rods = [case(CONTACTS, seed=s) for s in range(3)]
    mat = rods[0][1]
    clamps = rods[0][3].clamp_pieces
    for backend, opts in (("clarabel", {}), ("cvxpy", {}), ("cvxpy", {"dpp_max_n": 0})):
        est = cv.ConvexEstimator(32, mat, clamps=clamps, backend=backend, **opts)
        for rod, _, torques, truth in rods:
            stream = est.estimate(rod, torques=torques)
            check_exact(stream, truth)
            one = ds.estimate(rod, mat, method="convex", torques=torques, clamps=clamps)
            for c1, c2 in zip(stream.contacts, one.contacts, strict=True):
                np.testing.assert_allclose(c1.force, c2.force, rtol=1e-8, atol=1e-12)
        assert est.programs == 1  # one program, re-solved


def test_positions_modes() -> None:
    rod, mat, torques, truth = case()
    mid = ds.estimate(rod, mat, method="convex", torques=torques, position="midpoint")
    zt = ds.estimate(rod, mat, method="convex", torques=torques, position="zero_torque")
    for k, p_true in zip(truth.contact_pieces, truth.contact_points, strict=True):
        (c_mid,) = [c for c in mid.contacts if k in c.pieces]
        (c_zt,) = [c for c in zt.contacts if k in c.pieces]
        np.testing.assert_allclose(c_mid.point, rod.centres[k], atol=1e-12)
        # Zero torque: the true point is on the line of action and on the piece.
        np.testing.assert_allclose(c_zt.point, p_true, atol=1e-9)
        np.testing.assert_allclose(c_zt.torque, 0.0, atol=1e-9)


def test_diagnostics() -> None:
    rod, mat, torques, _ = case()
    est = ds.estimate(rod, mat, method="convex", torques=torques)
    d = est.diagnostics
    for key in ("objective", "solver_status", "solve_time_s", "iterations", "conditioning"):
        assert key in d
    assert d["solver_status"] == "optimal"
    # 1 + up to 2 reweighted passes (a pass that keeps the support ends the reweighting).
    assert 2 <= d["passes"] <= 3 and d["iterations"] > 0 and d["solve_time_s"] > 0
    assert 0 < d["conditioning"] <= 1
    assert est.to_dict()["method"] == "convex"


# --- the noise rule ------------------------------------------------------------------------
def test_noise_rule() -> None:
    rod, mat, torques, _ = case()
    n = rod.n
    prob = make_problem(rod, mat, torques=torques)
    scale = system.System.from_problem(prob).force_scale
    est = ds.estimate(rod, mat, method="convex", torques=torques)
    # Noise-free couples: the data estimate sits at its floor.
    assert est.diagnostics["sigma_source"] == "data"
    assert est.diagnostics["sigma"] == pytest.approx(noise.SIGMA_FLOOR * scale)
    # torque_noise: σ = σ_c / ℓ̄, λ = α 2σ√n, μ = α 2σ(√3 + √(2 ln n)).
    sc = 1e-4
    est = ds.estimate(rod, mat, method="convex", torques=torques, torque_noise=sc, alpha=1.0)
    sigma = sc / rod.lengths.mean()
    assert est.diagnostics["sigma"] == pytest.approx(sigma)
    assert est.diagnostics["lam"] == pytest.approx(2 * sigma * np.sqrt(n))
    assert est.diagnostics["mu"] == pytest.approx(2 * sigma * (np.sqrt(3) + np.sqrt(2 * np.log(n))))
    # noise= (node σ) floors the data estimate at the couple noise a smoother leaves:
    # κ × the raw couple noise EI √6 σ / ℓ̄³ × sqrt(ρ_ref / (σ / ℓ̄)).
    ell = rod.lengths.mean()
    for sx in (1e-3, 4e-3):
        est = ds.estimate(rod, mat, method="convex", torques=torques, noise=sx)
        raw = mat.bend_stiffness * np.sqrt(6) * sx / ell**3
        floor = noise.SMOOTHED_FRACTION * raw * np.sqrt(noise.SMOOTHED_REF / (sx / ell))
        assert est.diagnostics["sigma_source"] == "noise"
        assert est.diagnostics["sigma"] == pytest.approx(floor)
    # lam / mu override.
    est = ds.estimate(rod, mat, method="convex", torques=torques, lam=0.01, mu=0.02)
    assert (est.diagnostics["lam"], est.diagnostics["mu"]) == (0.01, 0.02)


# --- failure paths -------------------------------------------------------------------------
def test_unknown_and_missing_solvers_list_the_installed_ones() -> None:
    rod, mat, torques, _ = case()
    installed = cp.installed_solvers()
    for name in ("NOT_A_SOLVER", "MOSEK", "GUROBI"):
        if name in installed:
            continue
        with pytest.raises(ValueError, match="installed") as info:
            ds.estimate(rod, mat, method="convex", torques=torques, solver=name)
        assert "CLARABEL" in str(info.value)
    with pytest.raises(ValueError, match="cannot solve"):
        ds.estimate(rod, mat, method="convex", torques=torques, solver="OSQP")  # group: SOCP
    with pytest.raises(ValueError, match="needs solver='CLARABEL'"):
        ds.estimate(rod, mat, method="convex", torques=torques, solver="ECOS", backend="clarabel")


@pytest.mark.parametrize(
    "options",
    [
        {"penalty": "l2"},
        {"reweight": -1},
        {"lam": -1.0},
        {"alpha": 0.0},
        {"backend": "gpu"},
        {"twist_method": "fast"},
        {"axial_couples": "none"},
        {"position": "left"},
    ],
)
def test_bad_options(options: dict) -> None:
    rod, mat, torques, _ = case()
    with pytest.raises(ValueError):
        ds.estimate(rod, mat, method="convex", torques=torques, **options)


@pytest.mark.parametrize(
    "options",
    [
        {"reweight": 1.5},
        {"refit": "yes"},
        {"solver_options": 3},
        {"solver": 3},
        {"no_such_option": 1},
    ],
)
def test_options_of_the_wrong_type_or_unknown(options: dict) -> None:
    """Python's convention for bad keyword arguments: TypeError."""
    rod, mat, torques, _ = case()
    with pytest.raises(TypeError):
        ds.estimate(rod, mat, method="convex", torques=torques, **options)


@pytest.mark.parametrize(
    ("backend", "solver", "options"),
    [
        ("cvxpy", "CLARABEL", {"max_iter": 1}),
        ("clarabel", "CLARABEL", {"max_iter": 1}),
        ("cvxpy", "ECOS", {"max_iters": 1}),
        ("cvxpy", "SCS", {"max_iters": 2}),
    ],
)
def test_failed_or_inaccurate_solve_is_reported_not_raised(
    backend: str, solver: str, options: dict
) -> None:
    rod, mat, torques, _ = case()
    est = ds.estimate(
        rod,
        mat,
        method="convex",
        torques=torques,
        backend=backend,
        solver=solver,
        solver_options=options,
    )
    assert not est.success
    assert est.status.code in ("solver_failed", "inaccurate")
    assert solver in est.status.message
    assert est.diagnostics["solver_status"] not in ("optimal", "Solved")


def test_unknown_clarabel_setting_is_a_value_error() -> None:
    rod, mat, torques, _ = case()
    with pytest.raises(ValueError, match="Clarabel setting"):
        ds.estimate(
            rod, mat, method="convex", torques=torques, backend="clarabel", solver_options={"x": 1}
        )


def test_estimator_input_validation() -> None:
    _, mat, _, _ = case()
    with pytest.raises(ValueError, match="n must be"):
        cv.ConvexEstimator(2, mat)
    with pytest.raises(TypeError, match="n must be"):
        cv.ConvexEstimator(32.0, mat)
    with pytest.raises(TypeError, match="material"):
        cv.ConvexEstimator(32, "steel")
    with pytest.raises(TypeError, match="unknown option"):
        cv.ConvexEstimator(32, mat, lambda_=1.0)
    with pytest.raises(ValueError, match="needs solver='CLARABEL'"):
        cv.ConvexEstimator(32, mat, solver="ECOS", backend="clarabel")
