"""Curved rest shapes: the elastic model relative to the rest shape, its MuJoCo ground truth,
the methods and the forward model with ``rest=``.

Fast tests use three settled MuJoCo curved-rest scenes stored in tests/data/mujoco
(``experiments/rest_shapes.py --save-fixtures``: 0.5 m, 32 pieces, both ends clamped, RMS rest
curvature 1.5-3 1/m, K = 0, 1, 2 contacts); the slow ones simulate a larger matrix.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import pytest

import ds2f_opt as ds
from ds2f_opt import elastic
from ds2f_opt.problem import make_problem
from ds2f_opt.registry import get
from ds2f_opt.rod import zero_twist_frames
from ds2f_opt.sim import GroundTruth, SceneSpec, initial_nodes
from ds2f_opt.sim.scene import rest_nodes
from ds2f_opt.so3 import exp_so3, joint_rotation_vectors
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium

DATA = Path(__file__).parent / "data" / "mujoco"
FIXTURES = ("curved_rest_0", "curved_rest_1", "curved_rest_2")
MAT = ds.Material(bend_stiffness=2e-3, twist_stiffness=1.5e-3, mass_per_length=0.05)


def _curve(seed: int, n: int = 10, ell: float = 0.03) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.cumsum(0.3 * rng.normal(size=(n, 3)), axis=0) + np.array([1.0, 0.0, 0.0])
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    return np.vstack([np.zeros((1, 3)), np.cumsum(ell * t, axis=0)])


def _load(name: str) -> GroundTruth:
    return GroundTruth.load(DATA / f"{name}.npz")


def _relative_force_errors(est: ds.Estimate, gt: GroundTruth) -> list[float]:
    """Relative force error of each section against the loads it covers (adjacent loads form
    one section); asserts that no section is invented and no load missed."""
    loads = {int(p): f for p, f in zip(gt.load_pieces, gt.load_forces, strict=True)}
    errors, found = [], set()
    for c in est.external_contacts:
        hit = [p for p in loads if c.first_piece <= p <= c.last_piece]
        assert hit, f"invented section {c.first_piece}-{c.last_piece}"
        found.update(hit)
        f = sum(loads[p] for p in hit)
        errors.append(float(np.linalg.norm(c.force - f) / np.linalg.norm(f)))
    assert found == set(loads)
    return errors


# --- the elastic model ---------------------------------------------------------------------


@pytest.mark.parametrize("model", ["cable", "der"])
def test_rest_none_is_todays_model(model: str) -> None:
    rod = ds.Rod(_curve(0), zero_twist_frames(_curve(0), twist=np.full(9, 0.05)))
    a = ds.elastic_torques(rod, MAT, model)
    b = ds.elastic_torques(rod, MAT, model=model, rest=None)
    assert np.array_equal(a, b)
    straight = np.column_stack([np.linspace(0, 0.3, 11), np.zeros(11), np.zeros(11)])
    # A straight rest shape is the straight-rest model (to rounding).
    c = ds.elastic_torques(rod, MAT, model, rest=straight)
    assert np.allclose(c, a, rtol=0, atol=1e-14 * np.abs(a).max())


@pytest.mark.parametrize("model", ["cable", "der"])
def test_the_rest_shape_itself_has_no_couples(model: str) -> None:
    x = _curve(1)
    q = exp_so3(np.array([0.3, -1.0, 0.5]))[0]
    c = ds.elastic_torques(ds.Rod(x), MAT, model, rest=x @ q.T + 1.0)  # any placement
    assert np.abs(c).max() < 1e-13
    # With a rest twist given by frames, the rod in those frames is stress-free too.
    frames = zero_twist_frames(x, twist=np.linspace(-0.1, 0.2, 9))
    rod = ds.Rod(x, frames)
    rest = ds.Rod(x @ q.T, np.einsum("ij,njk->nik", q, frames))
    assert np.abs(ds.elastic_torques(rod, MAT, model, rest=rest)).max() < 1e-13
    assert np.abs(ds.elastic_torques(rod, MAT, model)).max() > 1e-3


def test_cable_couples_subtract_rest_rotation_vectors() -> None:
    x, xr = _curve(2), _curve(3)
    frames = zero_twist_frames(x, twist=np.full(9, 0.03))
    omega = joint_rotation_vectors(frames) - joint_rotation_vectors(zero_twist_frames(xr))
    k = np.array([MAT.twist_stiffness, MAT.bend_stiffness, MAT.bend_stiffness])
    ell = np.linalg.norm(np.diff(x, axis=0), axis=1)
    m = np.einsum("nij,nj->ni", frames[:-1], k * omega / ell[:-1, None])
    want = np.zeros((10, 3))
    want[:-1] += m
    want[1:] -= m
    got = ds.elastic_torques(ds.Rod(x, frames), MAT, rest=xr)
    assert np.allclose(got, want, rtol=0, atol=1e-15)


def test_der_rest_couples_are_the_energy_gradient() -> None:
    """DER with a rest shape: -dE/dδ for a rotation δ of one piece (edge and frame)."""
    x, xr = _curve(4), _curve(5)
    rod = ds.Rod(x, zero_twist_frames(x, twist=np.linspace(0, 0.1, 9)))
    rs = elastic.rest_shape(xr, rod)
    kb_rest, _ = elastic._curvature_binormals(np.diff(rs.nodes, axis=0))
    local = np.einsum("nki,nk->ni", rs.frames[:-1], kb_rest)

    def energy(edges: np.ndarray, frames: np.ndarray) -> float:
        kb, _ = elastic._curvature_binormals(edges)
        u = np.einsum("nij,nj->ni", frames[:-1], local)
        ell = np.linalg.norm(edges, axis=1)
        return float(MAT.bend_stiffness * np.sum(np.sum((kb - u) ** 2, 1) / (ell[:-1] + ell[1:])))

    c = elastic._der_bending_couples(
        rod.edges, rod.lengths, MAT.bend_stiffness, elastic._der_rest_binormals(rod, rs)
    )
    h = 1e-6
    for i in (0, 4, 9):
        grad = np.zeros(3)
        for a in range(3):
            vals = []
            for sign in (1.0, -1.0):
                r = exp_so3(sign * h * np.eye(3)[a])[0]
                e, f = rod.edges.copy(), rod.frames.copy()
                e[i], f[i] = r @ e[i], r @ f[i]
                vals.append(energy(e, f))
            grad[a] = (vals[0] - vals[1]) / (2 * h)
        assert np.allclose(-grad, c[i], rtol=1e-6, atol=1e-10)


def test_rest_shape_validation() -> None:
    rod = ds.Rod(_curve(0))
    with pytest.raises(ValueError, match=r"rest must have shape \(11, 3\).*got \(10, 3\)"):
        ds.elastic_torques(rod, MAT, rest=_curve(0)[:-1])
    bad = _curve(0)
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="rest"):
        ds.estimate(rod, MAT, twist="zero", rest=bad)
    with pytest.raises(ValueError, match="rest= has no effect"):
        ds.estimate(rod, MAT, torques=np.zeros((10, 3)), rest=_curve(1))


def test_capabilities_say_where_rest_is_honoured() -> None:
    caps = {name: m.capabilities.rest for name, m in ds.methods().items()}
    assert caps == {
        "svd": ("given", "zero"),
        "convex": ("given", "zero"),
        "fit": ("given", "solve"),
    }
    rod = ds.Rod(_curve(0))
    for name in ("svd", "convex"):
        with pytest.raises(ValueError, match="positions only"):
            ds.estimate(rod, MAT, method=name, rest=_curve(1))


@pytest.mark.parametrize("name", FIXTURES)
def test_fit_positions_only_with_the_rest_shape_is_exact(name: str) -> None:
    """Positions only, noise-free, the true rest nodes given: the fit (first clamp's roll
    against the rest shape fitted) finds every load; the only approximation left is the
    fit's noise floor and forward tolerance (relative force error ≤ 1e-4)."""
    gt = _load(name)
    clamps = tuple(int(c) for c in gt.clamp_pieces)
    est = ds.estimate(
        ds.Rod(gt.nodes),
        gt.material,
        method="fit",
        gravity=gt.gravity,
        clamps=clamps,
        noise=0.0,
        rest=gt.rest().nodes,
    )
    assert est.success
    errors = _relative_force_errors(est, gt)
    assert max(errors, default=0.0) < 1e-4


def test_problem_keeps_the_rest_shape_through_smoothing() -> None:
    x, xr = _curve(6), _curve(7)
    rod = ds.Rod(x, zero_twist_frames(x))
    p = make_problem(rod, MAT, rest=xr, method=get("svd"))
    assert p.rest is not None and np.array_equal(p.couples, ds.elastic_torques(rod, MAT, rest=xr))
    q = p.with_nodes(x + 1e-6, noise=1e-6)
    assert q.rest is p.rest
    assert np.allclose(q.couples, p.couples, rtol=0, atol=1e-3 * np.abs(p.couples).max())


# --- MuJoCo ground truth --------------------------------------------------------------------


def test_straight_scene_json_and_rest_shape() -> None:
    spec = SceneSpec(n_pieces=32)
    assert "rest" not in spec.to_json()
    assert SceneSpec.from_json(spec.to_json()) == spec
    curved = SceneSpec(n_pieces=32, rest_curvature=2.0, rest_seed=4)
    assert SceneSpec.from_json(curved.to_json()) == curved
    x = rest_nodes(curved)
    ell = np.linalg.norm(np.diff(x, axis=0), axis=1)
    assert np.allclose(ell, curved.piece_length, rtol=1e-12)
    omega = joint_rotation_vectors(zero_twist_frames(x))
    rms = np.sqrt(np.mean(np.sum(omega**2, axis=1))) / curved.piece_length
    assert abs(rms - 2.0) < 0.02  # the turning angle is 2 atan(κℓ/2)-like, not exactly κℓ
    assert np.array_equal(rest_nodes(spec), initial_nodes(spec))


@pytest.mark.parametrize("name", FIXTURES)
def test_cable_couples_match_the_plugin(name: str) -> None:
    gt = _load(name)
    assert gt.rest_nodes is not None and gt.converged
    scale = np.abs(gt.couples).max()
    for rest in (gt.rest(), gt.rest_nodes):  # rest frames, or the nodes' zero-twist ones
        c = ds.elastic_torques(gt.rod(), gt.material, rest=rest)
        assert np.abs(c - gt.couples).max() < 1e-12 * scale
    straight = ds.elastic_torques(gt.rod(), gt.material)
    assert np.abs(straight - gt.couples).max() > 0.1 * scale


@pytest.mark.parametrize("method", ["svd", "convex", "fit"])
@pytest.mark.parametrize("name", FIXTURES)
def test_methods_are_exact_with_the_rest_shape(name: str, method: str) -> None:
    gt = _load(name)
    est = ds.estimate(
        gt.rod(), gt.material, method=method, gravity=gt.gravity, clamps=(0, 31), rest=gt.rest()
    )
    assert est.success, est.status
    errors = _relative_force_errors(est, gt)
    # fit: its noise-free floor (2e-2, tests/test_degenerate.py); it reaches ~1e-6 here.
    assert max(errors, default=0.0) < (2e-2 if method == "fit" else 1e-6)


def test_methods_go_wrong_without_the_rest_shape() -> None:
    """Straight-rest couples on a curved-rest wire: invented or merged sections, or a wrong
    force (experiments/rest_shapes.py counts them over 48 cases)."""
    gt = _load("curved_rest_1")
    for method in ("svd", "convex"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            est = ds.estimate(
                gt.rod(), gt.material, method=method, gravity=gt.gravity, clamps=(0, 31)
            )
        sections = [(c.first_piece, c.last_piece) for c in est.external_contacts]
        right = sections == [(12, 12)] and np.allclose(
            est.external_contacts[0].force, gt.load_forces[0], rtol=1e-3, atol=0
        )
        assert not right, (method, sections)


# --- the forward model ----------------------------------------------------------------------


def test_equilibrium_of_an_unloaded_rest_shape_is_the_rest_shape() -> None:
    xr = _curve(8, n=16)
    rest = ds.Rod(xr, zero_twist_frames(xr, twist=np.full(15, 0.02)))
    clamps = [ClampPose(c, xr[c], rest.frames[c]) for c in (0, 15)]
    ell = np.linalg.norm(np.diff(xr, axis=0), axis=1)
    eq = equilibrium(ell, MAT, clamps, (), (0.0, 0.0, 0.0), initial=xr + 1e-3, rest=rest)
    assert eq.converged
    assert np.abs(eq.nodes - xr).max() < 1e-12
    assert np.abs(ds.elastic_torques(eq.rod, MAT, rest=rest)).max() < 1e-12
    assert np.abs(eq.clamp_forces).max() < 1e-12
    # One clamp: the free end keeps the rest shape too.
    one = equilibrium(ell, MAT, clamps[:1], (), (0.0, 0.0, 0.0), rest=rest)
    assert np.abs(one.nodes - xr).max() < 1e-12


@pytest.mark.parametrize("name", FIXTURES)
def test_equilibrium_matches_the_settled_scene(name: str) -> None:
    gt = _load(name)
    ell = np.linalg.norm(np.diff(gt.nodes, axis=0), axis=1)
    clamps = [ClampPose(int(c), gt.nodes[c], gt.frames[c]) for c in gt.clamp_pieces]
    loads = [
        PointLoad(int(p), f, float(r))
        for p, f, r in zip(gt.load_pieces, gt.load_forces, gt.load_fractions, strict=True)
    ]
    start = rest_nodes(dataclasses.replace(gt.spec, rest_curvature=0.0))  # the U start shape
    eq = equilibrium(ell, gt.material, clamps, loads, gt.gravity, initial=start, rest=gt.rest())
    assert eq.converged
    assert np.abs(eq.nodes - gt.nodes).max() < 1e-8


# --- the larger matrix ----------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("index", range(9))
def test_curved_rest_matrix(index: int) -> None:
    """RMS rest curvature 1-3 1/m, K = 0-2 contacts (experiments/rest_shapes.py's cases)."""
    from ds2f_opt.sim import simulate
    from experiments.rest_shapes import case

    spec, loads = case(index)
    gt = simulate(spec, loads, tol=1e-8, max_steps=60000)
    assert gt.converged
    c = ds.elastic_torques(gt.rod(), gt.material, rest=gt.rest())
    assert np.abs(c - gt.couples).max() < 1e-12 * np.abs(gt.couples).max()
    for method in ("svd", "convex"):
        est = ds.estimate(
            gt.rod(),
            gt.material,
            method=method,
            gravity=gt.gravity,
            clamps=(0, 31),
            rest=gt.rest(),
        )
        assert est.success, est.status
        assert max(_relative_force_errors(est, gt), default=0.0) < 1e-6


def test_ground_truth_roundtrip_of_rest_fields(tmp_path: Path) -> None:
    gt = _load("curved_rest_0")
    again = GroundTruth.load(gt.save(tmp_path / "g.npz"))
    assert again == gt and again.rest_frames is not None
    straight = GroundTruth.load(DATA / "dangling_5_a.npz")
    assert straight.rest() is None


def test_rest_curvature_basis_is_a_partition_of_unity_times_the_lengths() -> None:
    """Clamped cubic B-splines sum to one everywhere: a unit coefficient on each gives a
    uniform rest curvature of 1 1/m, i.e. joint angles equal to the previous piece's length."""
    ell = np.linspace(0.01, 0.02, 20)
    basis = elastic.rest_curvature_basis(ell, 8)
    assert basis.shape == (19, 8)
    assert np.allclose(basis.sum(axis=1), ell[:-1], rtol=1e-12)
    with pytest.raises(ValueError, match="at least 4"):
        elastic.rest_curvature_basis(ell, 3)


def test_rest_from_rotations_inverts_rest_shape() -> None:
    rng = np.random.default_rng(5)
    omega = rng.normal(0.0, 0.05, (24, 3))
    ell = np.full(25, 0.02)
    rest = elastic.rest_from_rotations(omega, ell)
    assert rest.frames_given
    back = elastic.rest_shape(ds.Rod(rest.nodes, rest.frames))
    assert np.abs(back.rotations - omega).max() < 1e-12
    assert np.allclose(np.linalg.norm(np.diff(rest.nodes, axis=0), axis=1), ell)


def _noisy_frame(gt: GroundTruth, draw: int, sigma: float = 5e-4) -> np.ndarray:
    """The settled nodes plus N(0, σ²) per coordinate, the clamp pieces' nodes exact."""
    rng = np.random.default_rng([7, draw])
    noise = rng.normal(scale=sigma, size=np.shape(gt.nodes))
    for c in gt.clamp_pieces:
        noise[[c, c + 1]] = 0.0
    return np.asarray(gt.nodes) + noise


def _fit_noisy(gt: GroundTruth, nodes: np.ndarray, **options: object) -> ds.Estimate:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ds.WeakEstimateWarning)
        return ds.estimate(
            ds.Rod(nodes),
            gt.material,
            method="fit",
            gravity=gt.gravity,
            clamps=tuple(int(c) for c in gt.clamp_pieces),
            noise=5e-4,
            **options,
        )


def _external(est: ds.Estimate, floor: float = 0.02) -> list[ds.Contact]:
    return [c for c in est.contacts if not c.clamp and np.linalg.norm(c.force) > floor]


@pytest.mark.parametrize("draw", [0, 1])
def test_fit_auto_rest_does_not_take_a_curved_rest_for_contacts(draw: int) -> None:
    """A wire curved at rest (RMS 2 1/m), nothing touching it, σ = 0.5 mm, positions only,
    rest shape not given.  The straight-rest fit (``rest_curvature=0``) explains the rest
    curvature by contacts of 0.06-0.27 N; ``rest_curvature="auto"`` selects the
    rest-curvature nuisance by the evidence and reports no external force above 0.02 N
    (three draws measured: none)."""
    gt = _load("curved_rest_0")
    nodes = _noisy_frame(gt, draw)
    straight = _fit_noisy(gt, nodes, rest_curvature=0.0)
    assert _external(straight), "the straight-rest fit was expected to invent a contact"
    est = _fit_noisy(gt, nodes, rest_curvature="auto")
    assert est.diagnostics["rest_nuisance"] is True
    assert est.diagnostics["rest_curvature_prior"] > 0
    assert not _external(est)


def test_fit_auto_rest_finds_a_contact_on_a_curved_wire() -> None:
    """One 0.37 N contact on a wire curved at rest, σ = 0.5 mm, rest not given: the
    straight-rest fit (``rest_curvature=0``) adds a second, invented contact of 0.6-1.7 N near
    a clamp; ``rest_curvature="auto"`` finds the one contact within one piece, with a force error of
    6-12 % on three draws (bound 30 %: a few standard errors at this noise).  It is the
    default: the call without ``rest_curvature`` gives the same contact."""
    gt = _load("curved_rest_1")
    nodes = _noisy_frame(gt, 0)
    est = _fit_noisy(gt, nodes)
    found = _external(est)
    assert len(found) == 1
    (p,) = gt.load_pieces
    assert abs(found[0].first_piece - int(p)) <= 1
    f_true = np.asarray(gt.load_forces[0])
    assert np.linalg.norm(found[0].force - f_true) / np.linalg.norm(f_true) < 0.3
    assert len(_external(_fit_noisy(gt, nodes, rest_curvature=0.0))) == 2


def test_fit_auto_rest_stream_keeps_the_first_frames_choice() -> None:
    """Over the frames of one wire (``ds.Estimator``) the straight-or-curved choice of
    ``rest_curvature="auto"`` is made on the first frame and kept: a later frame runs only the
    chosen model (no second evidence comparison) and still invents no contact."""
    gt = _load("curved_rest_0")
    tracker = ds.Estimator(
        gt.material,
        method="fit",
        gravity=gt.gravity,
        clamps=tuple(int(c) for c in gt.clamp_pieces),
        noise=5e-4,
        rest_curvature="auto",
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ds.WeakEstimateWarning)
        first = tracker.update(ds.Rod(_noisy_frame(gt, 0)))
        second = tracker.update(ds.Rod(_noisy_frame(gt, 1)))
    assert first.diagnostics["rest_nuisance"] is True
    assert "rest_evidence" not in second.diagnostics
    assert second.diagnostics["rest_curvature_prior"] == first.diagnostics["rest_curvature_prior"]
    assert not _external(second)


def test_log_evidence_of_a_linear_gaussian_model_is_its_marginal_likelihood() -> None:
    """For a model linear in its parameters with Gaussian priors (forces ``N(0, F0²)``, the
    rest nuisance ``N(0, prior²)``), Laplace's ``-2 ln p(y)`` is exact: evaluated at the
    posterior mode it equals ``yᵀ C⁻¹ y + ln det C`` with ``C = I + J Σ Jᵀ`` (whitened data),
    plus the placement prior ``2 ln P`` of one contact, up to round-off."""
    from ds2f_opt.solvers.fit.model import FitResult, Fitter
    from ds2f_opt.solvers.fit.options import check_problem

    n = 12
    x = np.column_stack([np.linspace(0.0, 0.3, n + 1), np.zeros(n + 1), np.zeros(n + 1)])
    rod = ds.Rod(x, zero_twist_frames(x))
    mat = ds.Material.round(radius=1e-3, youngs_modulus=1e8, shear_modulus=4e7, density=1e3)
    options = {"fraction": "midpoint", "rest_curvature": 2.0, "force_prior": 0.3}
    method = get("fit")
    problem = make_problem(
        rod, mat, gravity=(0, 0, 0), clamps=(0, n - 1), noise=1e-4, method=method, options=options
    )
    fitter = Fitter(problem, 1e-4, x, check_problem(problem))
    q_z = fitter.n_rest
    assert fitter.n_roll == 0 and not fitter.fit_scale and q_z > 0
    rng = np.random.default_rng(3)
    m = fitter.m
    jd = rng.normal(size=(m, 3 + q_z))
    y = rng.normal(size=m)
    cov = np.diag(np.r_[np.full(3, 0.3**2), fitter.rest_prior**2])
    # The posterior mode, and the fit's residual rows (data, then the nuisance's prior rows).
    a = np.vstack([jd, np.diag(1.0 / np.sqrt(np.diag(cov)))])
    theta = np.linalg.lstsq(a, np.r_[y, np.zeros(3 + q_z)], rcond=None)[0]
    jac = np.vstack([jd, np.hstack([np.zeros((q_z, 3)), np.diag(1.0 / fitter.rest_prior)])])
    res = np.r_[jd @ theta - y, theta[3:] / fitter.rest_prior]
    r = FitResult((5,), theta, float(res @ res), res, jac, None, True, 0)  # type: ignore[arg-type]
    c = np.eye(m) + jd @ cov @ jd.T
    exact = float(y @ np.linalg.solve(c, y)) + np.linalg.slogdet(c)[1] + 2 * np.log(9)
    assert fitter.log_evidence(r, placements=9) == pytest.approx(exact, rel=1e-10)


def test_default_fit_of_a_straight_pushed_wire_runs_no_rest_nuisance_search() -> None:
    """The README's pushed wire (straight at rest, 0.45 N on piece 12, no gravity), σ = 0.5 mm,
    positions only, the default call (``rest_curvature="auto"``): the linearised rest gate
    finds that a rest-curvature nuisance cannot win (gate > 0; measured 3.6-15.2 over 16 draws,
    none below 0), so only the straight-rest search runs, and the push is found."""
    mat = ds.Material.round(radius=3e-3, youngs_modulus=3e7, shear_modulus=1e7, density=2000)
    n, ell = 32, np.full(32, 0.5 / 32)
    held = [
        ClampPose(0, np.zeros(3), np.eye(3)),
        ClampPose(n - 1, [0.42 - ell[-1], 0, 0], np.eye(3)),
    ]
    force = np.array([0.0, 0.4, -0.2])
    x = np.asarray(equilibrium(ell, mat, held, [PointLoad(12, force, 0.5)]).nodes)
    for seed in (0, 1):
        nodes = x + np.random.default_rng(100 + seed).normal(0.0, 5e-4, x.shape)
        nodes[[0, 1, n - 1, n]] = x[[0, 1, n - 1, n]]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ds.WeakEstimateWarning)
            est = ds.estimate(ds.Rod(nodes), mat, method="fit", noise=5e-4, clamps=(0, n - 1))
        assert est.diagnostics["rest_gate"] > 0
        assert "rest_evidence" not in est.diagnostics
        assert est.diagnostics["rest_curvature_prior"] == 0
        (c,) = _external(est)
        assert abs(c.first_piece - 12) <= 1


@pytest.mark.parametrize("seed", [0, 3, 5])
def test_default_fit_takes_a_noisy_clamp_piece_for_a_kink_not_for_contacts(seed: int) -> None:
    """The README's pushed wire seen like a camera sees it: σ = 0.5 mm on every node, the
    clamp pieces' included, so the clamps' observed orientations are off by ~2σ/ℓ ≈ 0.06 rad.
    With the rest known straight (``rest_curvature=0``) the fit explains those kinks by
    invented contacts (8 draws measured: in all 8, above 1 N in 6, up to 8 N next to a clamp);
    the default weighs kinks next to the clamps (``"kinks"``, prior 0.05 rad) by the
    evidence and reports only the push (7 of 8 draws on its piece, 0.32-0.74 N for 0.45 N)."""
    mat = ds.Material.round(radius=3e-3, youngs_modulus=3e7, shear_modulus=1e7, density=2000)
    n, ell = 32, np.full(32, 0.5 / 32)
    held = [
        ClampPose(0, np.zeros(3), np.eye(3)),
        ClampPose(n - 1, [0.42 - ell[-1], 0, 0], np.eye(3)),
    ]
    x = np.asarray(equilibrium(ell, mat, held, [PointLoad(12, [0.0, 0.4, -0.2], 0.5)]).nodes)
    nodes = x + np.random.default_rng(200 + seed).normal(0.0, 5e-4, x.shape)

    def fit(**options: object) -> ds.Estimate:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ds.WeakEstimateWarning)
            return ds.estimate(
                ds.Rod(nodes), mat, method="fit", noise=5e-4, clamps=(0, n - 1), **options
            )

    straight = _external(fit(rest_curvature=0.0))
    assert max(c.magnitude for c in straight) > 1.0
    est = fit()
    assert est.diagnostics["rest_model"] == "kinks"
    (c,) = _external(est)
    assert abs(c.first_piece - 12) <= 1 and 0.2 < c.magnitude < 0.9
