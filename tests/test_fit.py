"""method="fit": equilibrium-shape fit of noisy measured nodes (ds2f_opt.solvers.fit).

Data come from the forward model itself (exact cable equilibria, no MuJoCo) so that these
tests are fast; tests/test_fit_mujoco.py checks against MuJoCo.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import ds2f_opt as ds
from ds2f_opt.rod import zero_twist_frames
from ds2f_opt.sim import SceneSpec, initial_nodes
from ds2f_opt.solvers import fit as fit_solver
from ds2f_opt.solvers.fit import FitState
from ds2f_opt.solvers.fit.model import point_loads
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium

SPEC = SceneSpec(kind="clamped", n_pieces=16)
MAT = SPEC.material
GRAVITY = np.array(SPEC.gravity)
CLAMPS = SPEC.clamp_pieces


def make_case(loads: list[tuple[int, tuple[float, float, float], float]]):
    """Exact equilibrium of the 16-piece clamped scene under point loads."""
    x0 = initial_nodes(SPEC)
    f0 = zero_twist_frames(x0)
    poses = [ClampPose(c, x0[c], f0[c]) for c in CLAMPS]
    ell = np.full(SPEC.n, SPEC.piece_length)
    eq = equilibrium(ell, MAT, poses, [PointLoad(p, f, r) for p, f, r in loads], GRAVITY)
    assert eq.converged
    return eq, np.stack([p.frame for p in poses])


def noisy(eq, sigma: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    y = np.array(eq.nodes)
    keep = np.zeros(len(y), dtype=bool)
    for c in CLAMPS:
        keep[c] = keep[c + 1] = True
    y[~keep] += rng.normal(0.0, sigma, (int((~keep).sum()), 3))
    return y


def fit(nodes: np.ndarray, noise: float | None, **options) -> ds.Estimate:
    return ds.estimate(
        ds.Rod(nodes), MAT, method="fit", gravity=GRAVITY, noise=noise, clamps=CLAMPS, **options
    )


LOAD = (8, (0.1, 0.35, -0.2), 0.3)


def test_noise_free_recovers_the_load_exactly() -> None:
    eq, cframes = make_case([LOAD])
    est = fit(eq.nodes, 0.0, clamp_frames=cframes)
    assert est.success
    ext = est.external_contacts
    assert len(ext) == 1
    c = ext[0]
    assert c.first_piece == c.last_piece == LOAD[0]
    # Exact model and data: limited by the forward tolerance and the σ floor (~1e-9 m).
    assert np.linalg.norm(c.force - LOAD[1]) < 1e-6 * np.linalg.norm(LOAD[1])
    assert est.diagnostics["fit_fractions"] == pytest.approx([LOAD[2]], abs=1e-5)
    assert np.allclose(c.point, eq.nodes[8] + LOAD[2] * (eq.nodes[9] - eq.nodes[8]), atol=1e-8)
    assert np.allclose(c.torque, 0.0)
    # Clamps are contacts too (conventions of build_estimate): ends, flagged, reactions.
    clamps = [k for k in est.contacts if k.clamp]
    assert [(k.first_piece, k.last_piece, k.at_end) for k in clamps] == [
        (0, 0, True),
        (15, 15, True),
    ]
    assert np.allclose(np.stack([k.force for k in clamps]), eq.clamp_forces, atol=1e-6)
    assert [k.first_piece for k in est.contacts] == sorted(k.first_piece for k in est.contacts)
    assert est.disturbed.tolist() == [i in (0, 8, 15) for i in range(16)]
    assert np.allclose(est.internal_forces, eq.internal_forces, atol=1e-6)
    assert est.twist == "solve"


def test_noise_free_positions_only_fits_the_twist() -> None:
    """Without clamp frames the roll between the clamps is a parameter; exact data fix it."""
    eq, _ = make_case([(6, (0.2, 0.5, 0.1), 0.6)])
    est = fit(eq.nodes, 0.0)
    ext = est.external_contacts
    assert len(ext) == 1 and ext[0].first_piece == 6
    assert np.linalg.norm(ext[0].force - np.array([0.2, 0.5, 0.1])) < 1e-5
    assert len(est.diagnostics["fit_rolls"]) == 1
    assert est.twist_angles is not None and est.twist_angles.shape == (15,)


def buckled_push() -> tuple[ds.Rod, ds.Material, tuple[float, float, float]]:
    """The README's wire: 0.5 m in 32 pieces between identity clamps 0.42 m apart (buckled
    under gravity), pushed on piece 12; the exact equilibrium with its frames."""
    mat = ds.Material(bend_stiffness=2e-3, twist_stiffness=1.5e-3, mass_per_length=0.05)
    ell = np.full(32, 0.5 / 32)
    g = (0.0, 0.0, -9.81)
    poses = [ClampPose(0, np.zeros(3), np.eye(3)), ClampPose(31, (0.42 - ell[-1], 0, 0), np.eye(3))]
    eq = equilibrium(ell, mat, poses, [PointLoad(12, (0.0, 0.4, -0.2), 0.5)], g)
    assert eq.converged
    return ds.Rod(eq.nodes, eq.frames), mat, g


@pytest.mark.parametrize("frames", [True, False])
@pytest.mark.parametrize("noise", [0.0, 1e-6])
def test_exact_buckled_wire_recovers_the_push(frames: bool, noise: float) -> None:
    """The loaded wire sits on another buckled branch than the unloaded one: a forward solve
    continued from the contact-free equilibrium fails, and the fit must still reach it (it
    found no contact, χ²/dof 1e9, with the clamp frames known)."""
    rod, mat, g = buckled_push()
    if not frames:
        rod = ds.Rod(rod.nodes)
    est = ds.estimate(rod, mat, method="fit", gravity=g, clamps=(0, 31), noise=noise)
    assert est.success, est.status
    (c,) = est.external_contacts
    assert c.first_piece == 12
    assert np.linalg.norm(c.force - (0.0, 0.4, -0.2)) < 1e-5 * np.linalg.norm((0.0, 0.4, -0.2))


def test_a_load_taken_up_by_two_neighbouring_contacts_is_merged() -> None:
    """Exact shape, positions only: the load on piece 3 was fitted as two contacts on pieces
    2 and 4, each at the node it shares with piece 3 (χ² ~ 1e-9 either way, one contact
    more, reported ok); the search must join them into the one load."""
    mat = ds.Material(bend_stiffness=2e-3, twist_stiffness=1.5e-3, mass_per_length=0.05)
    far = np.array(
        [
            [0.7813072953108582, 0.31593152539674213, 0.5382807646150097],
            [-0.4131856440231533, 0.9082019115071133, 0.0666851670763283],
            [-0.4677996727951012, -0.2745114919184868, 0.840123149864044],
        ]
    )
    poses = [
        ClampPose(0, np.zeros(3), np.eye(3)),
        ClampPose(15, (0.4043520740296392, 0.01141936947634453, 0.012928758251487059), far),
    ]
    loads = [
        PointLoad(3, (0.014716384147593495, 0.6007177750935765, 0.056555757753739666), 0.67147),
        PointLoad(10, (-0.11326905156984246, -0.3273438352857586, -0.3833040499159824), 0.75924),
    ]
    g = (0.0, 0.0, -9.81)
    eq = equilibrium(np.full(16, 0.4421981118280918 / 16), mat, poses, loads, g)
    assert eq.converged
    est = ds.estimate(ds.Rod(eq.nodes), mat, method="fit", gravity=g, clamps=(0, 15), noise=0.0)
    assert est.success, est.status
    assert [c.first_piece for c in est.external_contacts] == [3, 10]
    for c, load in zip(est.external_contacts, loads, strict=True):
        assert np.linalg.norm(c.force - load.force) < 1e-6 * np.linalg.norm(load.force)


def test_noise_free_declared_on_noisy_nodes_is_inaccurate() -> None:
    """``noise=0`` declares exact nodes: a fit that leaves 0.2 mm of residual is not "ok"."""
    eq, cframes = make_case([LOAD])
    est = fit(noisy(eq, 2e-4, 3), 0.0, clamp_frames=cframes, pieces=(8,))
    assert est.status.code is ds.StatusCode.INACCURATE
    assert "noise=0" in est.status.message
    assert est.diagnostics["rms_node_residual"] > 1e-4


def test_a_stated_noise_the_residual_far_exceeds_is_inaccurate() -> None:
    """A stated σ 40 % below the nodes' (χ² 2.8 times its expectation): χ²/dof below 4 but
    far outside the χ² of 35 degrees of freedom (sd √70 ≈ 8.4): not "ok"; at the true σ the
    same fit is."""
    eq, cframes = make_case([LOAD])
    y = noisy(eq, 5e-4, seed=6)
    assert fit(y, 5e-4, clamp_frames=cframes, pieces=(8,)).success
    est = fit(y, 3e-4, clamp_frames=cframes, pieces=(8,))
    assert est.status.code is ds.StatusCode.INACCURATE
    assert "standard deviations of chi2" in est.status.message
    dof = est.diagnostics["dof"]
    excess = (est.diagnostics["chi2_dof"] - 1.0) * dof / np.sqrt(2.0 * dof)
    assert est.diagnostics["chi2_dof"] < fit_solver.CHI2_INACCURATE
    assert excess > fit_solver.CHI2_EXCESS_INACCURATE


def test_noisy_single_contact_within_its_standard_errors() -> None:
    """σ = 0.5 mm: located on the right piece or a neighbour, force within 4 standard errors."""
    eq, cframes = make_case([LOAD])
    est = fit(noisy(eq, 5e-4, seed=3), 5e-4, clamp_frames=cframes)
    assert est.success
    ext = est.external_contacts
    assert len(ext) == 1
    c = ext[0]
    assert abs(c.first_piece - LOAD[0]) <= 1
    assert c.force_std is not None and np.all(c.force_std > 0)
    err = np.abs(c.force - LOAD[1])
    assert np.all(err < 4 * c.force_std + 1e-3)
    # χ²/dof near 1 for the right model at the true σ (87 dof: 1 ± 0.15 at 1σ).
    assert 0.5 < est.diagnostics["chi2_dof"] < 1.6
    for k in est.contacts:
        if k.clamp:
            assert k.force_std is not None and np.all(np.isfinite(k.force_std))


def test_noise_estimated_when_not_given() -> None:
    eq, cframes = make_case([LOAD])
    est = fit(noisy(eq, 5e-4, seed=4), None, clamp_frames=cframes)
    assert not est.diagnostics["noise_given"]
    # Third-difference estimate of σ: within a factor 2 for 14 free nodes.
    assert 2.5e-4 < est.diagnostics["noise"] < 1e-3
    assert len(est.external_contacts) == 1


def test_no_contact_without_load() -> None:
    eq, cframes = make_case([])
    est = fit(noisy(eq, 5e-4, seed=5), 5e-4, clamp_frames=cframes)
    assert est.external_contacts == ()
    assert len(est.contacts) == 2


def tangential_case(piece: int, degrees: float, seed: int) -> tuple[ds.Estimate, np.ndarray]:
    eq0, _ = make_case([])
    t = eq0.frames[piece][:, 0]
    n = np.cross(t, [0.0, 0.0, 1.0])
    n /= np.linalg.norm(n)
    f = 0.6 * (np.cos(np.radians(degrees)) * t + np.sin(np.radians(degrees)) * n)
    eq, cframes = make_case([(piece, tuple(f), 0.5)])
    return fit(noisy(eq, 5e-4, seed=seed), 5e-4, clamp_frames=cframes, max_contacts=1), f


def test_nearly_tangential_force_is_reported_with_its_larger_tangential_error() -> None:
    """5° from the wire on a curved stretch: found, with a larger error along the tangent."""
    est, f = tangential_case(7, 5.0, seed=6)
    (c,) = est.external_contacts
    assert abs(c.first_piece - 7) <= 1
    std_t = est.diagnostics["fit_tangential_std"][0]
    std_n = est.diagnostics["fit_normal_std"][0]
    assert std_t > std_n > 0
    assert np.linalg.norm(c.force - f) < 4 * np.linalg.norm(c.force_std)


def test_poorly_determined_tangential_force_is_flagged() -> None:
    """5° from the wire two pieces from a clamp (a nearly straight, vertical stretch): the
    tangential standard error exceeds a quarter of the force and the contact is flagged."""
    est, _f = tangential_case(3, 5.0, seed=6)
    (c,) = est.external_contacts
    assert c.tangential_weak
    assert est.diagnostics["fit_tangential_std"][0] > 0.25 * np.linalg.norm(c.force)


def test_warm_start_from_previous_frame() -> None:
    eq1, cframes = make_case([LOAD])
    eq2, _ = make_case([(8, (0.12, 0.36, -0.2), 0.3)])
    first = fit(noisy(eq1, 5e-4, seed=7), 5e-4, clamp_frames=cframes)
    cold = fit(noisy(eq2, 5e-4, seed=8), 5e-4, clamp_frames=cframes)
    warm = fit(noisy(eq2, 5e-4, seed=8), 5e-4, clamp_frames=cframes, initial=first)
    assert warm.diagnostics["init"] == "initial"
    fc, fw = cold.external_contacts[0].force, warm.external_contacts[0].force
    assert warm.external_contacts[0].first_piece == cold.external_contacts[0].first_piece
    assert np.linalg.norm(fw - fc) < 1e-4
    assert warm.diagnostics["evaluations"] <= cold.diagnostics["evaluations"]


def test_fixed_pieces_and_max_contacts() -> None:
    eq, cframes = make_case([LOAD])
    y = noisy(eq, 5e-4, seed=9)
    est = fit(y, 5e-4, clamp_frames=cframes, pieces=[8], fraction=0.5)
    assert [c.first_piece for c in est.external_contacts] == [8]
    assert est.diagnostics["fit_fractions"] == [0.5]
    # Straight at rest (known): without contacts the load is not explained.
    none = fit(y, 5e-4, clamp_frames=cframes, max_contacts=0, rest_curvature=0.0)
    assert none.external_contacts == ()
    assert none.diagnostics["chi2_dof"] > 10


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"max_contacts": -1}, "max_contacts"),
        ({"fraction": 2.0}, "fraction"),
        ({"lengths": "stretchy"}, "lengths"),
        ({"pieces": [0]}, "pieces"),
        ({"clamp_frames": np.eye(3)}, "clamp_frames"),
        ({"max_force": 0.0}, "max_force"),
        ({"smooth": "spline"}, "smooth"),
    ],
)
def test_invalid_options(kwargs, match) -> None:
    eq, _ = make_case([LOAD])
    with pytest.raises(ValueError, match=match):
        fit(eq.nodes, 0.0, **kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"bogus": 1}, "unknown option"),
        ({"smoothing": "bending"}, "unknown option"),  # renamed to smooth=
        ({"initial": "previous"}, "initial"),
        ({"max_contacts": 1.5}, "max_contacts"),
    ],
)
def test_unknown_options_and_wrong_types(kwargs, match) -> None:
    eq, _ = make_case([LOAD])
    with pytest.raises(TypeError, match=match):
        fit(eq.nodes, 0.0, **kwargs)


def test_warm_start_state_and_its_checks() -> None:
    """A fit's estimate carries its FitState (not serialised); another method's cannot start
    a fit, nor one of a rod with other pieces."""
    eq, cframes = make_case([LOAD])
    est = fit(eq.nodes, 0.0, clamp_frames=cframes)
    state = est.warm_start
    assert isinstance(state, FitState)
    assert state.pieces == (LOAD[0],)
    assert state.fractions == pytest.approx(est.diagnostics["fit_fractions"])
    assert np.array_equal(state.forces, [est.external_contacts[0].force])
    assert state.rolls.shape == (0,) and state.length_scale == 1.0
    assert "warm_start" not in est.to_dict()
    svd = ds.estimate(ds.Rod(eq.nodes), MAT, method="svd", gravity=GRAVITY, clamps=CLAMPS)
    with pytest.raises(ValueError, match="warm_start"):
        fit(eq.nodes, 0.0, initial=svd)
    other = dataclasses.replace(est, disturbed=np.zeros(20, dtype=bool))
    with pytest.raises(ValueError, match="16 pieces"):
        fit(eq.nodes, 0.0, initial=other)


def test_requirements() -> None:
    eq, _ = make_case([LOAD])
    rod = ds.Rod(eq.nodes)
    with pytest.raises(ValueError, match="clamps="):
        ds.estimate(rod, MAT, method="fit", gravity=GRAVITY)
    with pytest.raises(ValueError, match="cable"):
        ds.estimate(rod, MAT, method="fit", gravity=GRAVITY, clamps=CLAMPS, model="der")
    with pytest.raises(ValueError, match="torques"):
        ds.estimate(
            rod, MAT, method="fit", gravity=GRAVITY, clamps=CLAMPS, torques=np.zeros((16, 3))
        )


def test_twist_zero_mode_fixes_the_clamps_at_zero_twist() -> None:
    """twist="zero" (the paper's literal mode): no twist parameter is fitted."""
    eq, _ = make_case([LOAD])
    est = fit(noisy(eq, 5e-4, seed=10), 5e-4, twist="zero", max_contacts=1)
    assert est.twist == "zero"
    assert est.diagnostics["fit_rolls"] == []
    free = fit(noisy(eq, 5e-4, seed=10), 5e-4, max_contacts=1)
    # Fitting the twist can only lower the misfit of the same contact model.
    assert free.diagnostics["chi2"] <= est.diagnostics["chi2"] + 1e-6


def test_a_fitted_shape_that_is_no_rod_is_a_failure(monkeypatch: pytest.MonkeyPatch) -> None:
    """A diverged fit whose shape folds back is reported as not converged, never raised."""
    from ds2f_opt.solvers import fit as fit_method

    def folds(*args, **kwargs):  # type: ignore[no-untyped-def]
        raise ValueError("the rod folds back on itself at node 5 (turning angle π)")

    monkeypatch.setattr(fit_method, "fit_estimate", folds)
    n = 12
    ell = np.full(n, 0.3 / n)
    held = [
        ClampPose(0, np.zeros(3), np.eye(3)),
        ClampPose(n - 1, [0.25 - ell[-1], 0, 0], np.eye(3)),
    ]
    eq = equilibrium(ell, MAT, held, [PointLoad(5, (0.0, 0.02, 0.0), 0.5)])
    with pytest.warns(ds.EstimationWarning, match="not a valid rod"):
        est = ds.estimate(ds.Rod(eq.nodes), MAT, method="fit", clamps=(0, n - 1), max_nfev=4)
    assert est.status.code is ds.StatusCode.NOT_CONVERGED and est.contacts == ()


def test_a_search_that_hits_its_cap_says_so() -> None:
    """Two clear loads, max_contacts=1: the estimate is not a success and names the cap."""
    eq, cframes = make_case([LOAD, (3, (0.0, -0.4, 0.3), 0.5)])
    est = fit(noisy(eq, 5e-4, seed=11), 5e-4, clamp_frames=cframes, max_contacts=1)
    assert not est.success
    assert "max_contacts" in est.status.message
    both = fit(noisy(eq, 5e-4, seed=11), 5e-4, clamp_frames=cframes, max_contacts=2)
    assert both.success and len(both.external_contacts) == 2


def test_a_force_on_its_bound_is_not_a_success() -> None:
    """A bound far below the load (0.05 N per component for a 0.41 N push): the fitted force
    sits on it, and the estimate says the force is not determined by the data."""
    eq, cframes = make_case([LOAD])
    est = fit(noisy(eq, 5e-4, seed=12), 5e-4, clamp_frames=cframes, pieces=[8], max_force=0.05)
    assert not est.success
    assert "bound" in est.status.message


def test_every_fit_contact_carries_its_significance() -> None:
    """A 0.41 N push at σ = 0.5 mm is many standard errors strong: its look-elsewhere corrected
    p-value is tiny; clamps carry none."""
    eq, cframes = make_case([LOAD])
    est = fit(noisy(eq, 5e-4, seed=13), 5e-4, clamp_frames=cframes)
    (c,) = est.external_contacts
    assert c.significance is not None and 0.0 <= c.significance < 1e-6
    assert all(k.significance is None for k in est.contacts if k.clamp)


def test_model_error_is_not_taken_for_contacts() -> None:
    """Noise not given, the shape off the model by a smooth error correlated along the wire
    (a 3 mm bow of half a wavelength over the free nodes, as a rest curvature or a camera's
    calibration gives, plus 0.05 mm white noise): the best model at the data's own σ cannot
    reach it, the fit says so and reports no contact; the same bow on a loaded wire keeps its
    contact (a 0.41 N push moves the nodes by centimetres)."""
    rng = np.random.default_rng(21)

    def bowed(eq) -> np.ndarray:
        y = np.array(eq.nodes)
        s = np.linspace(0.0, 1.0, len(y))
        free = np.ones(len(y), dtype=bool)
        for c in CLAMPS:
            free[c] = free[c + 1] = False
        bow = 3e-3 * np.sin(np.pi * s)[:, None] * np.array([0.0, 0.6, 0.8])
        y[free] += bow[free] + rng.normal(0.0, 5e-5, (int(free.sum()), 3))
        return y

    eq0, cframes = make_case([])
    est = fit(bowed(eq0), None, clamp_frames=cframes)
    assert est.diagnostics.get("model_error") is True
    assert "model error" in est.status.message
    assert [c for c in est.external_contacts if c.magnitude > 0.02] == []
    eq1, _ = make_case([LOAD])
    loaded = fit(bowed(eq1), None, clamp_frames=cframes)
    (c,) = [c for c in loaded.external_contacts if c.magnitude > 0.02]
    assert abs(c.first_piece - LOAD[0]) <= 1
    assert np.linalg.norm(c.force - LOAD[1]) < 0.25 * np.linalg.norm(LOAD[1])


def test_continuation_reaches_the_equilibrium_newton_misses() -> None:
    """A large load change from the contact-free equilibrium: Newton alone fails, the
    forward solve's continuation (predicted steps of at most HOMOTOPY_ROTATION) converges to
    the equilibrium that statics.equilibrium finds."""
    from ds2f_opt import registry
    from ds2f_opt.problem import make_problem
    from ds2f_opt.solvers.fit.model import Fitter
    from ds2f_opt.solvers.fit.options import check_problem

    force, piece, fraction = np.array([0.0, 1.6, -1.0]), 8, 0.5
    eq, frames = make_case([(piece, tuple(force), fraction)])
    problem = make_problem(
        ds.Rod(eq.nodes),
        MAT,
        gravity=GRAVITY,
        clamps=CLAMPS,
        method=registry.get("fit"),
        options={"clamp_frames": frames},
        noise=1e-4,
    )
    fitter = Fitter(problem, 1e-4, eq.nodes, check_problem(problem).replace(lengths="data"))
    start = fitter.start_state
    la = point_loads(SPEC.n, (piece,), force[None], np.array([fraction]))
    *_, direct_ok, _, _ = start.rod.newton(
        la, start.frames, start.run_forces, tol=fitter.tol, max_iter=25
    )
    assert not direct_ok  # the case needs the continuation
    p = fitter.pack(force[None], np.array([fraction]), np.zeros(0), 1.0)
    state, ok = fitter.evaluate(p, (piece,))
    assert ok and fitter.homotopy_steps > 0
    assert np.abs(state.rod.nodes(state.frames) - eq.nodes).max() < 1e-8


def floppy_cantilever(seed: int) -> tuple[np.ndarray, np.ndarray, ds.Material, np.ndarray]:
    """A floppy 32-piece cantilever (0.5 m, EI = 1.9e-3 N m², its weight 0.28 N; wql³/EI ≈ 36)
    bent by two small loads (0.065 N on pieces 11 and 19), seen with 0.5 mm of node noise
    (the clamp's two nodes exact): noisy nodes, exact nodes, material, gravity."""
    mat = ds.Material.round(radius=3e-3, youngs_modulus=3e7, shear_modulus=1e7, density=2000)
    th = np.radians(30.0)
    frame = np.array([[np.cos(th), 0, -np.sin(th)], [0, 1, 0], [np.sin(th), 0, np.cos(th)]])
    loads = [
        PointLoad(11, (0.03, 0.05, -0.03), 0.5),
        PointLoad(19, (-0.02, -0.04, 0.05), 0.3),
    ]
    gravity = np.array([0.0, 0.0, -9.81])
    eq = equilibrium(np.full(32, 0.5 / 32), mat, [ClampPose(0, np.zeros(3), frame)], loads)
    assert eq.converged
    y = eq.nodes + np.random.default_rng(seed).normal(0.0, 5e-4, eq.nodes.shape)
    y[:2] = eq.nodes[:2]
    return y, np.asarray(eq.nodes), mat, gravity


def test_the_pair_score_test_finds_two_loads_the_single_one_puts_at_the_tip() -> None:
    """Far from the data (the contact-free cantilever misses it by ~40 σ per node) the best
    single new contact of the score test is at the free end, where it takes up the two
    loads' net effect; the two-contact score test puts its best pair at both loads."""
    from ds2f_opt import registry
    from ds2f_opt.problem import make_problem
    from ds2f_opt.solvers.fit.model import Fitter
    from ds2f_opt.solvers.fit.options import check_problem
    from ds2f_opt.solvers.fit.search import Search

    y, _, mat, gravity = floppy_cantilever(1)
    problem = make_problem(
        ds.Rod(y), mat, gravity=gravity, clamps=(0,), method=registry.get("fit"), noise=5e-4
    )
    fitter = Fitter(problem, 5e-4, y, check_problem(problem).replace(lengths="clamps"))
    search = Search(fitter, max_contacts=4, min_separation=2, max_moves=8, max_fits=40)
    empty = search.fit((), None, {})
    cands = search.candidates(())
    single, _ = search.scores(empty, cands)
    drops, pairs, forces = fitter.pair_scores(empty, cands, 2)
    assert cands[int(np.argmax(single))] >= 26
    assert drops[0] > single.max() + fitter.penalty_per_contact()
    assert np.all(drops[:-1] >= drops[1:])
    a, b = (cands[int(k)] for k in pairs[0])
    assert abs(a - 11) <= 1 and abs(b - 19) <= 1
    assert forces.shape == (len(drops), 2, 3)


@pytest.mark.parametrize("seed", [1, 4, 9])
def test_a_floppy_cantilever_with_two_loads_is_fitted_with_both(seed: int) -> None:
    """Seeds 1, 4: forward selection alone from the contact-free fit ends in a wrong local
    minimum (contacts near the clamp and the tip carrying ~1.5 N along the wire, not
    converged); the search from the best pair finds both loads, each within a piece, with a
    lower criterion.  Seed 9: the right contacts, but the least squares creep along a flat
    valley until ``max_nfev`` (χ² 76.39 → 76.31 in the last 60 evaluations); a Gauss-Newton
    step would gain less than ``DECREMENT_TOL`` of χ², so the fit has converged.  The wire is
    straight at rest and said to be (``rest_curvature=0``): with the default ``"auto"``, seed
    4's two 0.065 N loads are explained as well by a rest curvature (the evidences differ by
    3.1, reported as an ambiguous rest shape)."""
    y, _, mat, gravity = floppy_cantilever(seed)
    est = ds.estimate(
        ds.Rod(y), mat, method="fit", noise=5e-4, gravity=gravity, clamps=(0,), rest_curvature=0.0
    )
    assert est.success, est.status
    pieces = sorted(c.first_piece for c in est.external_contacts)
    assert len(pieces) == 2 and abs(pieces[0] - 11) <= 1 and abs(pieces[1] - 19) <= 1
    assert est.diagnostics["chi2_dof"] < 1.5
