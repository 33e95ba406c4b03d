"""Forward model: static equilibrium of the discrete cable rod (ds2f_opt.statics)."""

from __future__ import annotations

import numpy as np
import pytest

import ds2f_opt as ds
from ds2f_opt.mechanics import balance_residual, folded_rhs, piece_weights
from ds2f_opt.rod import zero_twist_frames
from ds2f_opt.sim import SceneSpec, initial_nodes
from ds2f_opt.so3 import exp_so3, log_so3
from ds2f_opt.statics import ClampPose, PointLoad, StaticRod, equilibrium

SPEC = SceneSpec(kind="clamped", n_pieces=16)
MAT = SPEC.material
GRAVITY = np.array(SPEC.gravity)


def clamped_setup(spec: SceneSpec = SPEC) -> tuple[np.ndarray, list[ClampPose], np.ndarray]:
    """Piece lengths, clamp poses and the start shape of a scene (no MuJoCo)."""
    x0 = initial_nodes(spec)
    f0 = zero_twist_frames(x0)
    ell = np.full(spec.n, spec.piece_length)
    return ell, [ClampPose(c, x0[c], f0[c]) for c in spec.clamp_pieces], x0


def balance_of(eq, spec: SceneSpec) -> tuple[np.ndarray, float, np.ndarray]:
    """The pieces' balance residuals (n, 3) of an equilibrium with mechanics.elastic_torques
    (cable), the largest couple (their scale, N·m) and the piece weights (n, 3), N."""
    couples = ds.elastic_torques(eq.rod, spec.material, "cable")
    w = piece_weights(eq.rod, spec.material, spec.gravity)
    res = balance_residual(eq.rod, eq.internal_forces, folded_rhs(eq.rod, couples, w))
    return res, float(np.abs(couples).max()), w


def test_so3_log_inverts_exp() -> None:
    rng = np.random.default_rng(0)
    v = rng.normal(size=(50, 3))
    v *= (rng.uniform(0, 3.0, 50) / np.linalg.norm(v, axis=1))[:, None]
    v[0] = 0.0
    v[1] = [1e-9, 0, 0]
    assert np.allclose(log_so3(exp_so3(v)), v, atol=1e-12)


def test_jacobian_matches_finite_differences() -> None:
    ell, clamps, x0 = clamped_setup()
    model = StaticRod(ell, MAT, clamps, GRAVITY)
    la = model.load_arrays([PointLoad(7, np.array([0.2, 0.5, -0.4]), 0.3, np.array([0, 1e-3, 0]))])
    rng = np.random.default_rng(1)
    frames = model.initial_frames(x0)
    frames[model.free] = frames[model.free] @ exp_so3(rng.normal(0, 0.2, (model.n_free, 3)))
    run_forces = rng.normal(0, 0.5, (model.n_inner, 3))
    jac = model.jacobian(frames, run_forces, la)
    num = np.zeros_like(jac)
    h = 1e-6
    for k in range(model.size):
        step = np.zeros(model.size)
        step[k] = h
        rp = model.residual(*model.apply_step(frames, run_forces, step), la)
        rm = model.residual(*model.apply_step(frames, run_forces, -step), la)
        num[:, k] = (rp - rm) / (2 * h)
    # Central differences: truncation ~h² |r'''| and rounding ~eps/h relative to |J| ~ 1-10.
    assert np.abs(jac - num).max() < 1e-7 * max(1.0, np.abs(jac).max())


@pytest.mark.parametrize("kind", ["clamped", "dangling"])
def test_equilibrium_balances_every_free_piece(kind: str) -> None:
    """The solution satisfies DESIGN.md section 4 with mechanics.elastic_torques (cable)."""
    spec = SceneSpec(kind=kind, n_pieces=16)
    ell, clamps, _x0 = clamped_setup(spec)
    piece = 8
    force = np.array([0.3, 0.6, -0.2])
    eq = equilibrium(ell, spec.material, clamps, [PointLoad(piece, force, 0.25)], spec.gravity)
    assert eq.converged
    rod = eq.rod
    res, scale, w = balance_of(eq, spec)
    free = [i for i in range(spec.n) if i not in spec.clamp_pieces and i != piece]
    assert np.abs(res[free]).max() < 1e-10 * scale
    # On the loaded piece the residual is minus the load's own moment about x_piece.
    arm = 0.25 * rod.edges[piece]
    assert np.allclose(res[piece], -np.cross(arm, force), atol=1e-10 * scale)
    # G jumps by the load across its piece.
    assert np.allclose(eq.internal_forces[piece - 1] - eq.internal_forces[piece], force, atol=1e-10)
    # Clamp nodes are held exactly, piece lengths kept.
    for c in clamps:
        assert np.allclose(eq.nodes[c.piece], c.origin, atol=1e-14)
    assert np.allclose(rod.lengths, ell, rtol=1e-12)
    # Total force balance: clamps + load + weight = 0.
    total = eq.clamp_forces.sum(axis=0) + force + w.sum(axis=0)
    assert np.abs(total).max() < 1e-10


def test_cold_start_and_warm_start_agree() -> None:
    ell, clamps, x0 = clamped_setup()
    loads = [PointLoad(5, np.array([0.0, 0.9, 0.4]), 0.5), PointLoad(11, np.array([0.5, -0.3, 0]))]
    cold = equilibrium(ell, MAT, clamps, loads, GRAVITY)
    warm = equilibrium(ell, MAT, clamps, loads, GRAVITY, initial=x0)
    assert cold.converged and warm.converged
    assert np.abs(cold.nodes - warm.nodes).max() < 1e-9


def test_node_sensitivities_match_finite_differences() -> None:
    """dx/df by the implicit function theorem (what the fit uses) against re-solving."""
    ell, clamps, x0 = clamped_setup()
    model = StaticRod(ell, MAT, clamps, GRAVITY)
    f0 = np.array([0.2, 0.4, -0.3])

    def solve(f: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        la = model.load_arrays([PointLoad(6, f, 0.4)])
        fr, rf, ok, _, _ = model.solve(la, frames, tol=1e-13)
        assert ok
        return fr, rf, model.nodes(fr)

    fr, rf, _x = solve(f0, model.initial_frames(x0))
    la = model.load_arrays([PointLoad(6, f0, 0.4)])
    dz = -model.factor(fr, rf, la).solve(model.load_jacobian(fr, [6], 0.4))
    dx = model.node_jacobian(fr) @ dz
    h = 1e-5
    for d in range(3):
        e = np.zeros(3)
        e[d] = h
        xp = solve(f0 + e, fr)[2]
        xm = solve(f0 - e, fr)[2]
        num = ((xp - xm) / (2 * h)).ravel()
        assert np.abs(dx[:, d] - num).max() < 1e-6 * np.abs(num).max()


def test_invalid_inputs() -> None:
    ell, clamps, _ = clamped_setup()
    with pytest.raises(ValueError, match="at least one clamped piece"):
        StaticRod(ell, MAT, [], GRAVITY)
    with pytest.raises(ValueError, match="lengths"):
        StaticRod(-ell, MAT, clamps, GRAVITY)
    with pytest.raises(ValueError, match="frame must be a rotation"):
        ClampPose(0, np.zeros(3), 2 * np.eye(3))
    with pytest.raises(ValueError, match="initial must be"):
        equilibrium(ell, MAT, clamps, (), GRAVITY, initial=np.zeros((3, 3)))
    model = StaticRod(ell, MAT, clamps, GRAVITY)
    with pytest.raises(ValueError, match="load piece"):
        model.load_arrays([PointLoad(99, np.ones(3))])


def test_reproduces_mujoco_equilibrium() -> None:
    """Same loads and clamp poses as a settled MuJoCo cable: same nodes to well below 1e-6 m."""
    from ds2f_opt.sim import Load, simulate

    gt = simulate(SPEC, [Load(piece=7, force=(0.1, 0.4, -0.25), fraction=0.3)], tol=1e-9)
    assert gt.converged
    clamps = [ClampPose(int(c), gt.nodes[c], gt.frames[c]) for c in gt.clamp_pieces]
    loads = [
        PointLoad(int(p), f, r)
        for p, f, r in zip(gt.load_pieces, gt.load_forces, gt.load_fractions, strict=True)
    ]
    ell = np.full(SPEC.n, SPEC.piece_length)
    eq = equilibrium(ell, gt.material, clamps, loads, gt.gravity)
    assert eq.converged
    # Measured 2.9e-9 m at 32 pieces (MuJoCo settled to max|qvel| < 1e-9).
    assert np.abs(eq.nodes - gt.nodes).max() < 1e-7
    assert np.abs(eq.clamp_forces - gt.clamp_forces).max() < 1e-5


def test_rest_jacobian_matches_finite_differences() -> None:
    """∂residual/∂ω^rest (the fit's rest-curvature nuisance) against central differences."""
    ell, clamps, x0 = clamped_setup()
    model = StaticRod(ell, MAT, clamps, GRAVITY)
    la = model.load_arrays([PointLoad(7, np.array([0.2, 0.5, -0.4]), 0.3)])
    rng = np.random.default_rng(3)
    frames = model.initial_frames(x0)
    frames[model.free] = frames[model.free] @ exp_so3(rng.normal(0, 0.2, (model.n_free, 3)))
    run_forces = rng.normal(0, 0.5, (model.n_inner, 3))
    rest = rng.normal(0, 0.05, (model.n - 1, 3))
    jac = model.with_rest_rotations(rest).rest_jacobian(frames)
    h = 1e-6
    for k in range(jac.shape[1]):
        d = np.zeros(rest.size)
        d[k] = h
        rp = model.with_rest_rotations(rest + d.reshape(rest.shape)).residual(
            frames, run_forces, la
        )
        rm = model.with_rest_rotations(rest - d.reshape(rest.shape)).residual(
            frames, run_forces, la
        )
        # The residual is linear in ω^rest: only rounding (~eps/h relative to |J| ~ 1).
        assert np.abs((rp - rm) / (2 * h) - jac[:, k]).max() < 1e-8


def test_rest_rotations_variant_is_the_rest_shape_model() -> None:
    """A rod built with a rest shape and the straight rod given its rotations agree."""
    ell, clamps, x0 = clamped_setup()
    rest = ds.elastic.rest_from_rotations(
        np.column_stack([np.zeros(15), 0.04 * np.sin(np.arange(15)), 0.03 * np.cos(np.arange(15))]),
        ell,
    )
    a = StaticRod(ell, MAT, clamps, GRAVITY, rest=rest)
    b = StaticRod(ell, MAT, clamps, GRAVITY).with_rest_rotations(rest.rotations)
    frames = a.initial_frames(x0)
    la = a.load_arrays(())
    rf = np.zeros((a.n_inner, 3))
    assert np.array_equal(a.residual(frames, rf, la), b.residual(frames, rf, la))


@pytest.mark.parametrize("clamp_pieces", [(0, 15), (0,), (0, 1, 8, 15)])
def test_structured_solve_equals_the_dense_solve(clamp_pieces: tuple[int, ...]) -> None:
    """The band LU with its Schur complement (compiled) solves the forward Jacobian as a
    dense solve does, for one right-hand side and for several."""
    spec = SceneSpec(kind="clamped", n_pieces=16)
    x0 = initial_nodes(spec)
    f0 = zero_twist_frames(x0)
    model = StaticRod(
        np.full(16, spec.piece_length), MAT, [ClampPose(c, x0[c], f0[c]) for c in clamp_pieces]
    )
    rng = np.random.default_rng(2)
    frames = model.initial_frames(x0)
    frames[model.free] = frames[model.free] @ exp_so3(rng.normal(0, 0.2, (model.n_free, 3)))
    run_forces = rng.normal(0, 0.5, (model.n_inner, 3))
    la = model.load_arrays([PointLoad(5, np.array([0.2, -0.1, 0.3]), 0.6)])
    jac = model.jacobian(frames, run_forces, la)
    solver = model.factor(frames, run_forces, la)
    for rhs in (rng.normal(size=model.size), rng.normal(size=(model.size, 7))):
        dense = np.linalg.solve(jac, rhs)
        assert np.abs(solver.solve(rhs) - dense).max() < 1e-10 * np.abs(dense).max()


def test_fraction_and_roll_jacobians_match_finite_differences() -> None:
    ell, clamps, x0 = clamped_setup()
    model = StaticRod(ell, MAT, clamps, GRAVITY)
    rng = np.random.default_rng(3)
    frames = model.initial_frames(x0)
    frames[model.free] = frames[model.free] @ exp_so3(rng.normal(0, 0.2, (model.n_free, 3)))
    run_forces = rng.normal(0, 0.5, (model.n_inner, 3))
    f = np.array([[0.2, 0.5, -0.4], [-0.3, 0.1, 0.2]])
    pieces, fr = [4, 11], np.array([0.3, 0.7])

    def residual(fractions: np.ndarray, roll: float = 0.0) -> np.ndarray:
        turned = model.clamp_frames.copy()
        turned[1] = turned[1] @ exp_so3(np.array([roll, 0.0, 0.0]))[0]
        m = model.variant(clamp_frames=turned)
        la = m.load_arrays(
            [PointLoad(p, fk, r) for p, fk, r in zip(pieces, f, fractions, strict=True)]
        )
        start = frames.copy()
        start[list(m.clamp_pieces)] = m.clamp_frames
        return m.residual(start, run_forces, la)

    h = 1e-6
    jf = model.fraction_jacobian(frames, pieces, f)
    for k in range(2):
        e = np.zeros(2)
        e[k] = h
        num = (residual(fr + e) - residual(fr - e)) / (2 * h)
        assert np.abs(jf[:, k] - num).max() < 1e-7 * max(1.0, np.abs(num).max())
    jr = model.roll_jacobian(frames, 1)
    num = (residual(fr, h) - residual(fr, -h)) / (2 * h)
    assert np.abs(jr - num).max() < 1e-7 * max(1.0, np.abs(num).max())


def test_solve_from_a_loaded_shape_reaches_the_unloaded_equilibrium_newton_misses() -> None:
    """From the shape of a dangling wire under three loads (ends lifted by up to 66 mm), the
    fixed-point homotopy reaches the gravity-only equilibrium (unique here: one stable
    hanging shape), where Newton from the same frames stalls."""
    spec = SceneSpec(kind="dangling")
    ell, clamps, _ = clamped_setup(spec)
    g, mat = np.array(spec.gravity), spec.material
    loads = [
        PointLoad(4, np.array([-0.051, 0.0, 0.036]), 0.5),
        PointLoad(17, np.array([0.141, 0.263, 0.077]), 0.5),
        PointLoad(53, np.array([-0.008, -0.021, 0.084]), 0.5),
    ]
    loaded = equilibrium(ell, mat, clamps, loads, g)
    hanging = equilibrium(ell, mat, clamps, (), g)
    assert loaded.converged and hanging.converged
    assert np.abs(loaded.nodes - hanging.nodes).max() > 0.05
    model = StaticRod(ell, mat, clamps, g)
    zero = model.load_arrays(())
    start = model.initial_frames(loaded.nodes)
    assert not model.newton(zero, start, None, tol=1e-10, max_iter=25)[2]
    frames, _, ok, _, res = model.solve_from(zero, start, tol=1e-10)
    assert ok and res <= 1e-10
    assert np.abs(model.nodes(frames) - hanging.nodes).max() < 1e-9
    # From an equilibrium's shape at its own loads, the path ends at that equilibrium.
    la = model.load_arrays(loads)
    frames, _, ok, _, _ = model.solve_from(la, model.initial_frames(loaded.nodes), tol=1e-10)
    assert ok and np.abs(model.nodes(frames) - loaded.nodes).max() < 1e-9


@pytest.mark.parametrize("clamp_pieces", [(0, 15), (0,), (0, 1, 8, 15)])
@pytest.mark.parametrize("curved", [False, True])
def test_newton_trial_kernel_is_the_step_then_the_residual(
    clamp_pieces: tuple[int, ...], curved: bool
) -> None:
    """Newton's one-call trial (``StaticRod._trial``) gives the state, joints, residual and
    its max-norm of apply_step, then the joints and the residual, to the bit (straight and
    curved at rest, with and without runs between clamps)."""
    spec = SceneSpec(kind="clamped", n_pieces=16)
    x0 = initial_nodes(spec)
    f0 = zero_twist_frames(x0)
    ell = np.full(spec.n, spec.piece_length)
    model = StaticRod(ell, MAT, [ClampPose(c, x0[c], f0[c]) for c in clamp_pieces], GRAVITY)
    rng = np.random.default_rng(7)
    if curved:
        model = model.with_rest_rotations(rng.normal(0, 0.05, (model.n - 1, 3)))
    la = model.load_arrays([PointLoad(6, np.array([0.2, 0.5, -0.4]), 0.3, np.array([0, 1e-3, 0]))])
    frames = model.initial_frames(x0)
    frames[model.free] = frames[model.free] @ exp_so3(rng.normal(0, 0.2, (model.n_free, 3)))
    run_forces = rng.normal(0, 0.5, (model.n_inner, 3))
    step = rng.normal(0, 0.05, model.size)
    f_ref, rf_ref = model.apply_step(frames, run_forces, step)
    jt_ref = model._joints(f_ref)
    r_ref = model._residual(f_ref, rf_ref, la, jt_ref)
    f_new, rf_new, jt_new, r_new, res = model._trial(frames, run_forces, step, la)
    assert res == float(np.abs(r_ref).max())
    assert np.array_equal(f_new, f_ref) and np.array_equal(rf_new, rf_ref)
    assert np.array_equal(jt_new.omega, jt_ref.omega) and np.array_equal(jt_new.m, jt_ref.m)
    assert np.array_equal(jt_new.mloc, jt_ref.mloc)
    assert np.array_equal(r_new, r_ref)


#: Inner loads on the paper's dangling scene (piece, force in N at the middle of the piece)
#: whose load continuation from the unloaded wire gave up before its failures were counted
#: in a row and its steps started from a secant prediction: the path needs steps of ~1 % of
#: the load where the loop between the welds swings (10-25 Newton iterations from the last
#: solution).
DANGLING_LOADS = [(35, (0.21, 0.75, 0.55)), (20, (0.54, 1.39, 0.14)), (25, (-0.08, 0.46, 0.87))]
#: A load on the same scene whose path from the unloaded wire has a fold (snap-through).
FOLD_LOAD = (26, (0.4, 0.02, 0.85))
#: A pull down on a free end of the same scene (piece 51).
END_PULL = (51, (-0.767, 0.024, -0.822))


@pytest.mark.parametrize(("piece", "force"), DANGLING_LOADS)
def test_equilibrium_of_a_dangling_loop_pushed_sideways_converges_and_balances(
    piece: int, force: tuple[float, float, float]
) -> None:
    spec = SceneSpec(kind="dangling")
    ell, clamps, _x0 = clamped_setup(spec)
    f = np.array(force)
    eq = equilibrium(ell, spec.material, clamps, [PointLoad(piece, f, 0.5)], spec.gravity)
    assert eq.converged
    res, scale, w = balance_of(eq, spec)
    free = [i for i in range(spec.n) if i not in spec.clamp_pieces and i != piece]
    assert np.abs(res[free]).max() < 1e-10 * scale
    assert np.abs(eq.clamp_forces.sum(axis=0) + f + w.sum(axis=0)).max() < 1e-10


def test_equilibrium_past_a_fold_of_the_load_path() -> None:
    """A push up on the dangling loop (piece 26, 0.94 N) whose equilibrium branch from the
    unloaded wire ends at a fold near 70 % of the load (the Jacobian's smallest singular
    value falls from 5e-3 to 1e-5): the arclength continuation passes it and converges at
    the full load on a balanced equilibrium (MuJoCo's: the slow test below)."""
    spec = SceneSpec(kind="dangling")
    ell, clamps, _x0 = clamped_setup(spec)
    f = np.array(FOLD_LOAD[1])
    eq = equilibrium(ell, spec.material, clamps, [PointLoad(FOLD_LOAD[0], f, 0.5)], spec.gravity)
    assert eq.converged
    w = piece_weights(eq.rod, spec.material, spec.gravity)
    assert np.abs(eq.clamp_forces.sum(axis=0) + f + w.sum(axis=0)).max() < 1e-10


def test_default_equilibrium_follows_the_loading_path_not_newton_from_the_guess() -> None:
    """A free end of the dangling scene pulled down (piece 51, 1.1 N down and back): Newton
    at the full load from the straight guess ends on an equilibrium with the end curled up
    against the pull (tip 0.17 m above the weld, 0.30 J against 0.13 J of elastic, gravity
    and load energy); the default path (gravity, then the load) gives the hanging one."""
    spec = SceneSpec(kind="dangling")
    ell, clamps, _x0 = clamped_setup(spec)
    load = PointLoad(END_PULL[0], np.array(END_PULL[1]), 0.5)
    eq = equilibrium(ell, spec.material, clamps, [load], spec.gravity)
    assert eq.converged
    weld = eq.nodes[spec.clamp_pieces[-1] + 1]
    assert eq.nodes[-1, 2] < weld[2] - 0.1  # hangs below the weld
    model = StaticRod(ell, spec.material, clamps, spec.gravity)
    direct = model.solve(model.load_arrays([load]), model.initial_frames(), direct=True)
    assert direct[2] and model.nodes(direct[0])[-1, 2] > weld[2]  # the unstable one


@pytest.mark.slow
@pytest.mark.parametrize(("piece", "force"), [DANGLING_LOADS[0], FOLD_LOAD, END_PULL])
def test_dangling_loop_pushed_sideways_is_mujocos_equilibrium(
    piece: int, force: tuple[float, float, float]
) -> None:
    """The equilibrium the continuation reaches is the one MuJoCo settles to (measured:
    nodes within 1e-6 m on all five loads, the fold's and the end pull's included)."""
    from ds2f_opt.sim import Load, simulate

    spec = SceneSpec(kind="dangling")
    gt = simulate(spec, [Load(piece=piece, force=force, fraction=0.5)], tol=1e-8, max_steps=60000)
    assert gt.converged
    clamps = [ClampPose(int(c), gt.nodes[c], gt.frames[c]) for c in gt.clamp_pieces]
    ell = np.full(spec.n, spec.piece_length)
    eq = equilibrium(ell, gt.material, clamps, [PointLoad(piece, np.array(force), 0.5)], gt.gravity)
    assert eq.converged
    assert np.abs(eq.nodes - gt.nodes).max() < 1e-6


def _energy_hessian_min(model: StaticRod, frames: np.ndarray, loads: list[PointLoad]) -> float:
    """Smallest eigenvalue of the Hessian of the total energy (cable joints' elastic energy,
    gravity, dead loads) in the free pieces' rotation increments, by central differences
    (one clamp: no closure constraint).  Positive: a stable equilibrium."""
    mat, ell = model.material, model.lengths
    w = mat.mass_per_length * ell * -model.gravity[2]

    def energy(d: np.ndarray) -> float:
        f = frames.copy()
        f[model.free] = frames[model.free] @ exp_so3(d.reshape(-1, 3))
        om = ds.so3.joint_rotation_vectors(f)
        k = np.array([mat.twist_stiffness, mat.bend_stiffness, mat.bend_stiffness])
        elastic = 0.5 * float(((om * om) @ k / ell[:-1]).sum())
        x = model.nodes(f)
        out = elastic + float(w @ (0.5 * (x[1:, 2] + x[:-1, 2])))
        for ld in loads:
            out -= float(ld.force @ (x[ld.piece] + ld.fraction * (x[ld.piece + 1] - x[ld.piece])))
        return out

    size, h = 3 * model.n_free, 1e-4
    eye = np.eye(size) * h
    e0 = energy(np.zeros(size))
    ep = np.array([energy(e) for e in eye])
    hess = np.empty((size, size))
    for i in range(size):
        for j in range(i, size):
            hess[i, j] = hess[j, i] = (energy(eye[i] + eye[j]) - ep[i] - ep[j] + e0) / (h * h)
    return float(np.linalg.eigvalsh(hess).min())


def test_default_equilibrium_of_a_floppy_cantilever_is_stable() -> None:
    """A 0.5 m cantilever of w L³/EI ≈ 36 clamped 28° up with a small load (scene 1 of
    experiments/fit_cantilever.py): Newton at the full load from the straight guess ends on an
    equilibrium standing up (energy Hessian with negative eigenvalues, -2e-3: unstable); the
    default path (weightless, gravity, then the load) ends on the drooping one (Hessian
    positive definite, smallest eigenvalue 1.7e-4; finite-difference error ~1e-8)."""
    th = 0.48099126430485967
    frame = np.array([[np.cos(th), 0, -np.sin(th)], [0, 1, 0], [np.sin(th), 0, np.cos(th)]])
    clamps = [ClampPose(0, np.zeros(3), frame)]
    ell = np.full(32, 0.5 / 32)
    loads = [PointLoad(9, np.array([-0.0195077, 0.0035134, -0.0624970]), 0.3709387)]
    eq = equilibrium(ell, MAT, clamps, loads, GRAVITY, max_iter=200)
    assert eq.converged
    model = StaticRod(ell, MAT, clamps, GRAVITY)
    assert _energy_hessian_min(model, eq.frames, loads) > 1e-5
    direct = model.solve(model.load_arrays(loads), model.initial_frames(), max_iter=200)
    assert direct[2] and _energy_hessian_min(model, direct[0], loads) < -1e-4
