"""MuJoCo ground truth (ds2f_opt.sim): scene, couples, frames, statics, repeatability, files.

The checks of DESIGN.md section 7 against the installed MuJoCo 3.x cable plugin:

1. ``elastic_torques(model="cable")`` equals the plugin's own couples on random deformed and
   twisted shapes (uneven piece lengths, so the length convention is tested too).
2. ``Rod(nodes)`` zero-twist frames equal MuJoCo's initial composite frames; under an in-plane
   load, zero-twist couples equal the simulator's.
3. At settled equilibria every unloaded, unclamped piece satisfies ``e × G = g`` with the
   simulator's couples and internal forces; loaded and clamped pieces carry exactly the
   moment of their loads.
4. The settling aids do not change the equilibrium.
5. Ground-truth files round-trip exactly; bad inputs raise ValueError.

Default-run cases use 12–16 pieces (one settle ≈ 0.3 s); the 32-piece, three-force and
dangling cases are marked slow.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import ds2f_opt as ds
from ds2f_opt.mechanics import folded_rhs, piece_weights, weight_beyond
from ds2f_opt.sim import (
    CableSim,
    GroundTruth,
    Load,
    SceneSpec,
    SettleAids,
    SettleError,
    initial_nodes,
    simulate,
    simulator_couples,
)

#: Settling tolerance for the statics checks: the balance then holds to ~1e-9 of max|c|.
TIGHT = 1e-8


def random_qpos(model: mujoco.MjModel, rng: np.random.Generator, bend: float) -> np.ndarray:
    """A random configuration: random free-joint pose, random ball rotations (bend + twist)."""
    q = model.qpos0.copy()
    for j in range(model.njnt):
        adr = model.jnt_qposadr[j]
        if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE:
            q[adr : adr + 3] = rng.normal(0.0, 0.1, 3)
            q[adr + 3 : adr + 7] = Rotation.random(rng=rng).as_quat(scalar_first=True)
        else:
            rotvec = rng.normal(0.0, bend, 3)
            q[adr : adr + 4] = Rotation.from_rotvec(rotvec).as_quat(scalar_first=True)
    return q


def folded_residual(gt: GroundTruth) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(``e × G - g`` per piece, ``G`` per piece, weights) with the simulator's couples."""
    rod = gt.rod()
    w = piece_weights(rod, gt.material, gt.gravity)
    big_g = gt.internal_forces - weight_beyond(w)
    g = folded_rhs(rod, gt.couples, w)
    return np.cross(rod.edges, big_g) - g, big_g, w


# --- 0. import hygiene and scene construction ---------------------------------------------


def test_scene_classes_and_files_do_not_import_mujoco() -> None:
    code = (
        "import sys, ds2f_opt; from ds2f_opt.sim import SceneSpec, Load, GroundTruth; "
        "SceneSpec(); assert 'mujoco' not in sys.modules, 'mujoco imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("kind", ["clamped", "dangling"])
def test_initial_shape_geometry(kind: str) -> None:
    spec = SceneSpec(kind=kind)
    x = initial_nodes(spec)
    n = spec.n_pieces
    assert x.shape == (n + 1, 3)
    ell = np.linalg.norm(np.diff(x, axis=0), axis=1)
    np.testing.assert_allclose(ell, spec.piece_length, rtol=1e-12)
    np.testing.assert_allclose(ell.sum(), spec.wire_length, rtol=1e-12)
    a, b = spec.clamp_pieces
    # Clamp outer nodes 0.3 m apart horizontally at the clamp height, 0.5 m of wire between.
    np.testing.assert_allclose(x[a], [-0.15, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(x[b + 1], [0.15, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(ell[a : b + 1].sum(), 0.5, rtol=1e-12)
    # Planar start in xz, the span hanging below the clamps, mirror symmetric about x = 0.
    assert np.all(x[:, 1] == 0.0)
    assert x[a : b + 2, 2].max() <= 1e-12 and x[a : b + 2, 2].min() < -0.05
    np.testing.assert_allclose(x[::-1, 0], -x[:, 0], atol=1e-12)
    np.testing.assert_allclose(x[::-1, 2], x[:, 2], atol=1e-12)
    t_a = (x[a + 1] - x[a]) / ell[a]
    if kind == "clamped":
        assert spec.clamp_pieces == (0, 31) and spec.piece_length == pytest.approx(0.015625)
        np.testing.assert_allclose(t_a, [0.0, 0.0, -1.0], atol=0.01)  # U: clamps vertical
    else:
        assert spec.clamp_pieces == (13, 44) and spec.piece_length == 0.015625
        np.testing.assert_allclose(t_a, [1.0, 0.0, 0.0], atol=1e-3)  # horizontal clamps
        assert np.all(np.diff(x[: a + 1, 0]) > 0) and np.all(np.diff(x[b + 1 :, 0]) > 0)


def test_model_structure_masses_and_nodes() -> None:
    spec = SceneSpec(n_pieces=12)
    sim = CableSim(spec)
    m, d = sim.model, sim.data
    assert sim.n == 12 and len(sim.bodies) == 12
    # One parent->child chain, first body free (welded), others ball joints.
    assert np.all(m.body_parentid[sim.bodies[1:]] == sim.bodies[:-1])
    types = m.jnt_type[m.body_jntadr[sim.bodies]]
    assert types[0] == mujoco.mjtJoint.mjJNT_FREE
    assert np.all(types[1:] == mujoco.mjtJoint.mjJNT_BALL)
    # Cylinder pieces: uniform mass rho*pi*r^2*l, no end-cap mass, centre of mass mid-piece.
    np.testing.assert_allclose(
        m.body_mass[sim.bodies], spec.material.mass_per_length * spec.piece_length, rtol=1e-6
    )
    np.testing.assert_allclose(m.body_ipos[sim.bodies, 0], spec.piece_length / 2, rtol=1e-6)
    # Nodes at qpos0 are the vertex list (MuJoCo parses vertices in single precision).
    np.testing.assert_allclose(sim.nodes(), initial_nodes(spec), atol=1e-7)
    np.testing.assert_allclose(sim.lengths, spec.piece_length, rtol=1e-6)
    # Body <-> piece mapping.
    for i in (0, 5, 11):
        assert sim.piece_of_body(sim.body_of_piece(i)) == i
        assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, sim.body_name(i)) == sim.bodies[i]
    assert sim.piece_of_body(0) is None  # the world
    # The plugin couples are forces of the passive stage; MuJoCo's xml is kept.
    assert "mujoco.elasticity.cable" in sim.xml
    mujoco.mj_forward(m, d)
    assert np.all(np.isfinite(sim.couples()))
    # Dangling scene: interior clamp pieces welded to the world, free ends.
    dang = CableSim(SceneSpec(kind="dangling", n_pieces=30, wire_length=0.75))
    welded = [dang.piece_of_body(b) for b in dang.model.eq_obj1id[: dang.model.neq]]
    assert welded == list(dang.spec.clamp_pieces) == [5, 24]
    assert np.all(dang.model.eq_obj2id[: dang.model.neq] == 0)  # the world


# --- 1. elastic couples: numpy cable model == the plugin ----------------------------------


def test_cable_model_matches_plugin_on_random_twisted_shapes() -> None:
    rng = np.random.default_rng(20261201)
    # Uneven piece lengths (1.5-6 cm) in a random 3D start: the plugin's length convention
    # (moment / length of the previous piece) must match too.
    steps = np.column_stack([rng.uniform(0.015, 0.06, 13), rng.normal(0, 0.01, (13, 2))])
    vertices = np.cumsum(steps, axis=0)
    spec = SceneSpec(n_pieces=12)
    sim = CableSim(spec, vertices=vertices)
    m, d = sim.model, sim.data
    assert np.ptp(sim.lengths) > 0.02
    worst = 0.0
    for _ in range(12):
        d.qpos[:] = random_qpos(m, rng, bend=0.35)
        d.qvel[:] = rng.normal(0.0, 0.1, m.nv)  # damping must not leak into the couples
        mujoco.mj_forward(m, d)
        rod = ds.Rod(sim.nodes(), sim.frames())
        twist = ds.so3.joint_rotation_vectors(rod.frames)[:, 0]
        assert np.abs(twist).max() > 0.2  # really twisted
        c_sim = simulator_couples(m, d)
        c = ds.elastic_torques(rod, spec.material, model="cable")
        worst = max(worst, float(np.abs(c - c_sim).max() / np.abs(c_sim).max()))
    # Measured ~5e-15: the same formula in double precision.
    assert worst <= 1e-9


def test_plugin_couples_are_free_of_net_force_and_balance_in_total() -> None:
    """Internal couples: Σ_i (c^i + x_i × 0) = 0 for pure couples between neighbours."""
    rng = np.random.default_rng(5)
    sim = CableSim(SceneSpec(n_pieces=12))
    sim.data.qpos[:] = random_qpos(sim.model, rng, bend=0.3)
    mujoco.mj_forward(sim.model, sim.data)
    c = sim.couples()
    # Couples act in action-reaction pairs at the joints: their sum vanishes.
    assert np.abs(c.sum(axis=0)).max() <= 1e-12 * np.abs(c).max()


# --- 2. frames --------------------------------------------------------------------------


def test_zero_twist_frames_equal_mujoco_initial_frames() -> None:
    rng = np.random.default_rng(7)
    spec = SceneSpec(n_pieces=10)
    s = np.linspace(0.0, 1.0, 11)
    for trial in range(6):
        phase = rng.uniform(0, 2 * np.pi, 3)
        vertices = np.column_stack(
            [0.3 * s, 0.05 * np.sin(3 * s + phase[0]), 0.05 * np.cos(2 * s + phase[1])]
        ) + rng.normal(0, 0.004, (11, 3))
        vertices = Rotation.from_rotvec(rng.normal(0, 1.5, 3)).apply(vertices)
        sim = CableSim(spec, vertices=vertices)
        frames_mj = sim.frames()
        rod = ds.Rod(sim.nodes())  # zero twist, default first frame
        assert np.abs(rod.frames - frames_mj).max() <= 1e-9, trial


@pytest.mark.parametrize(
    "direction", [(1, 0, 0), (-1, 0, 0), (0, 0, 1), (0, 0, -1), (0.3, 0.4, 0.5), (-0.8, 0.5, 0.3)]
)
def test_straight_start_first_frame_matches_mujoco(direction: tuple[float, float, float]) -> None:
    t = np.asarray(direction, dtype=float) / np.linalg.norm(direction)
    vertices = np.linspace(0.0, 0.3, 11)[:, None] * t
    sim = CableSim(SceneSpec(n_pieces=10), vertices=vertices)
    rod = ds.Rod(sim.nodes())
    assert np.abs(rod.frames - sim.frames()).max() <= 1e-6  # single-precision vertices


def test_planar_load_zero_twist_couples_equal_simulator_couples() -> None:
    spec = SceneSpec(n_pieces=16)
    gt = simulate(spec, [Load(piece=6, force=(0.4, 0.0, -0.6))], tol=TIGHT)
    assert gt.converged
    # In-plane load on the planar scene: no twist, so positions alone give the couples.
    assert np.abs(gt.nodes[:, 1]).max() <= 1e-9
    c_zero = ds.elastic_torques(gt.rod(frames=False), gt.material)
    c_given = ds.elastic_torques(gt.rod(frames=True), gt.material)
    scale = np.abs(gt.couples).max()
    assert np.abs(c_given - gt.couples).max() <= 1e-9 * scale
    assert np.abs(c_zero - gt.couples).max() <= 1e-9 * scale
    # And the frames themselves: MuJoCo's settled frames are still zero-twist.
    assert np.abs(gt.rod(frames=False).frames - gt.frames).max() <= 1e-8


# --- 3. statics at settled equilibria ------------------------------------------------------


def check_statics(gt: GroundTruth, rel: float) -> None:
    """All of section 4's balance statements, with MuJoCo's couples and internal forces."""
    res, big_g, w = folded_residual(gt)
    scale = float(np.abs(gt.couples).max())
    free = gt.unloaded_pieces
    # Undisturbed pieces: e × G = g.
    assert np.abs(res[free]).max() <= rel * scale
    assert gt.balance_residual <= rel
    # Loaded and clamped pieces: e × G - g = -(moment of the piece's own loads about x_i).
    own = np.zeros((gt.n, 3))
    own_force = np.zeros((gt.n, 3))
    for i, p, f, tau in zip(
        gt.load_pieces, gt.load_points, gt.load_forces, gt.load_couples, strict=True
    ):
        own[i] += np.cross(p - gt.nodes[i], f) + tau
        own_force[i] += f
    for i, f, tau in zip(gt.clamp_pieces, gt.clamp_forces, gt.clamp_couples, strict=True):
        own[i] += tau  # clamp couples are about x_i
        own_force[i] += f
    np.testing.assert_allclose(res, -own, rtol=0, atol=rel * scale)
    # G jumps by the piece's own non-gravity force: G^{i-1} = G^i + f_i, G^{-1} = -W.
    before = np.concatenate([-w.sum(axis=0, keepdims=True), big_g[:-1]])
    fscale = float(np.abs(own_force).max())
    np.testing.assert_allclose(before, big_g + own_force, rtol=0, atol=rel * fscale)
    # Loads sit on their pieces.
    for i, r, p in zip(gt.load_pieces, gt.load_fractions, gt.load_points, strict=True):
        np.testing.assert_allclose(p, gt.nodes[i] + r * (gt.nodes[i + 1] - gt.nodes[i]), atol=1e-12)


def test_settled_balance_one_force_with_couple() -> None:
    spec = SceneSpec(n_pieces=16)
    load = Load(piece=9, force=(0.2, 0.5, -0.3), fraction=0.3, couple=(0.0, 0.004, 0.002))
    gt = simulate(spec, [load], tol=TIGHT)
    assert gt.converged and gt.max_qvel < TIGHT
    # Measured ~1e-9 of max|c| at tol 1e-8.
    check_statics(gt, rel=1e-8)
    # The 3D load twists the wire: the check is not a planar special case.
    twist = ds.so3.joint_rotation_vectors(gt.frames)[:, 0]
    assert np.abs(twist).max() > 1e-3
    # Exact clamps: the clamp pieces sit at their start poses (welds' compliance cancelled).
    assert gt.clamp_position_error <= 1e-9 and gt.clamp_angle_error <= 1e-9
    x0 = initial_nodes(spec)
    for i in spec.clamp_pieces:
        np.testing.assert_allclose(gt.nodes[i : i + 2], x0[i : i + 2], atol=1e-7)  # float32 xml


def test_settle_records_or_raises_non_convergence() -> None:
    spec = SceneSpec(n_pieces=12)
    gt = simulate(spec, [Load(piece=4, force=(0, 1.0, 0))], tol=TIGHT, max_steps=20)
    assert not gt.converged and gt.steps == 20 and gt.max_qvel >= TIGHT
    with pytest.raises(SettleError, match="did not settle"):
        simulate(spec, [], tol=TIGHT, max_steps=20, on_failure="raise")


@pytest.mark.slow
def test_settled_balance_three_forces_32_pieces() -> None:
    spec = SceneSpec(kind="clamped", n_pieces=32)
    loads = [
        Load(piece=7, force=(0.3, 0.5, -0.2), fraction=0.2),
        Load(piece=15, force=(0.0, -0.6, -0.4), fraction=0.5),
        Load(piece=24, force=(-0.4, 0.3, 0.3), fraction=0.9, couple=(0.0, 0.0, 0.003)),
    ]
    gt = simulate(spec, loads, tol=TIGHT)
    assert gt.converged
    check_statics(gt, rel=1e-8)


@pytest.mark.slow
def test_settled_balance_dangling_scene() -> None:
    spec = SceneSpec(kind="dangling", n_pieces=30, wire_length=30 * 0.025)
    assert spec.clamp_pieces == (5, 24)
    gt = simulate(spec, [Load(piece=14, force=(0.0, 0.4, -0.5))], tol=TIGHT)
    assert gt.converged
    check_statics(gt, rel=1e-8)
    # Free ends: beyond the second clamp G = 0; before the first clamp G = -W (the clamps and
    # the load hold the whole weight).
    _, big_g, w = folded_residual(gt)
    a, b = spec.clamp_pieces
    np.testing.assert_allclose(big_g[b + 1 :], 0.0, atol=1e-9)
    np.testing.assert_allclose(big_g[:a], np.broadcast_to(-w.sum(axis=0), (a, 3)), atol=1e-9)


@pytest.mark.slow
def test_default_material_bends_visibly_without_folding() -> None:
    spec = SceneSpec(kind="clamped")
    base = simulate(spec, [], tol=1e-6)
    for f in (0.3, 1.5):
        gt = simulate(spec, [Load(piece=15, force=(0.0, f, 0.0))], tol=1e-6)
        dturn = np.abs(gt.rod().turning_angles() - base.rod().turning_angles()).max()
        assert 0.05 <= dturn <= 0.5, (f, dturn)
        assert gt.rod().turning_angles().max() < 1.0  # far from folding


# --- 4. repeatability ---------------------------------------------------------------------


def test_settling_aids_do_not_change_equilibrium_quick() -> None:
    spec = SceneSpec(n_pieces=12)
    loads = [Load(piece=5, force=(0.3, 0.4, -0.2))]
    a = simulate(spec, loads, tol=TIGHT)
    b = simulate(spec, loads, tol=TIGHT, aids=SettleAids(armature=3e-5, timestep=1e-3))
    assert a.converged and b.converged
    # Required: < 1e-4 m.  Measured ~1e-10 m with exact clamps (plain welds: ~1e-5 m, their
    # compliance depends on the armature and, through MuJoCo's timeconst floor, the timestep).
    assert np.abs(a.nodes - b.nodes).max() < 1e-7


@pytest.mark.slow
def test_settling_aids_do_not_change_equilibrium_32_pieces() -> None:
    spec = SceneSpec(kind="clamped", n_pieces=32)
    loads = [Load(piece=10, force=(0.2, 0.6, -0.3)), Load(piece=22, force=(0.0, -0.3, 0.2))]
    ref = simulate(spec, loads, tol=TIGHT)
    variants = (
        SettleAids(armature=1e-6),
        SettleAids(armature=1e-4),
        SettleAids(timestep=1e-3),
        SettleAids(timestep=4e-3),
        SettleAids(damping=1e-2),
    )
    for aids in variants:
        gt = simulate(spec, loads, tol=TIGHT, aids=aids, max_steps=40000)
        assert gt.converged
        assert np.abs(gt.nodes - ref.nodes).max() < 1e-7, aids  # required < 1e-4 m


# --- 5. files and validation ----------------------------------------------------------------


def test_groundtruth_roundtrip_is_exact(tmp_path: Path) -> None:
    spec = SceneSpec(n_pieces=12)
    loads = [Load(piece=3, force=(0, 0.3, 0)), Load(piece=8, force=(0.1, 0, -0.2), fraction=1.0)]
    gt = simulate(spec, loads, tol=1e-6)
    path = gt.save(tmp_path / "case")
    assert path.suffix == ".npz" and path.exists()
    back = GroundTruth.load(path)
    assert back == gt and back is not gt
    for name in ("nodes", "frames", "couples", "internal_forces", "clamp_forces"):
        assert np.array_equal(getattr(back, name), getattr(gt, name))
        assert getattr(back, name).dtype == np.float64
    assert back.spec == spec and back.aids == SettleAids()
    assert back.material == spec.material
    np.testing.assert_allclose(back.rod().frames, gt.frames, atol=1e-12)  # re-orthonormalised
    assert not back.rod(frames=False).frames_given
    # Plain npz without pickled objects.
    with np.load(path, allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
    # A changed value breaks equality.
    other = simulate(spec, loads[:1], tol=1e-6)
    assert other != gt


def test_groundtruth_rejects_wrong_shapes(tmp_path: Path) -> None:
    gt = simulate(SceneSpec(n_pieces=12), [], tol=1e-6)
    kwargs = {f: getattr(gt, f) for f in gt.__dataclass_fields__}
    kwargs["couples"] = gt.couples[:-1]
    with pytest.raises(ValueError, match="couples must have shape"):
        GroundTruth(**kwargs)
    bad = tmp_path / "bad.npz"
    np.savez(bad, format_version=np.array(99))
    with pytest.raises(ValueError, match="format version"):
        GroundTruth.load(bad)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_pieces": 2}, "n_pieces must be >= 3"),
        ({"kind": "dangling", "n_pieces": 5}, "n_pieces must be >= 7"),
        ({"n_pieces": 12.0}, "n_pieces must be an int"),
        ({"radius": -1e-3}, "radius must be > 0"),
        ({"radius": 0.01}, "radius must be < half the piece length"),
        ({"youngs_modulus": 0.0}, "youngs_modulus must be > 0"),
        ({"density": -1.0}, "density must be >= 0"),
        ({"gravity": (0, -9.81)}, r"gravity must have shape \(3,\)"),
        ({"kind": "hanging"}, "kind must be one of"),
        ({"clamp_distance": 0.6}, "clamp_distance must be shorter"),
        ({"clamp_angle": 2.0}, "clamp_angle must be in"),
    ],
)
def test_bad_scene_values_raise(kwargs: dict[str, object], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        SceneSpec(**kwargs)  # type: ignore[arg-type]


def test_bad_loads_and_aids_raise() -> None:
    with pytest.raises(ValueError, match=r"fraction must be in \[0, 1\]"):
        Load(piece=3, force=(0, 0, 1), fraction=1.5)
    with pytest.raises(ValueError, match=r"fraction must be in \[0, 1\]"):
        Load(piece=3, force=(0, 0, 1), fraction=-0.1)
    with pytest.raises(ValueError, match=r"force must have shape \(3,\)"):
        Load(piece=3, force=(0, 1))
    with pytest.raises(ValueError, match="piece must be >= 0"):
        Load(piece=-1)
    with pytest.raises(ValueError, match="integrator must be one of"):
        SettleAids(integrator="leapfrog")
    with pytest.raises(ValueError, match="timestep must be > 0"):
        SettleAids(timestep=0.0)
    spec = SceneSpec(n_pieces=12)
    with pytest.raises(ValueError, match=r"load piece must be in \[0, 12\)"):
        simulate(spec, [Load(piece=12, force=(0, 0, 1))], max_steps=1)
    with pytest.raises(ValueError, match=r"vertices must have shape \(13, 3\)"):
        CableSim(spec, vertices=np.zeros((12, 3)))


def test_massless_wire_has_no_weight() -> None:
    spec = SceneSpec(n_pieces=12, density=0.0)
    gt = simulate(spec, [Load(piece=5, force=(0.0, 0.0, -0.5))], tol=1e-7)
    assert gt.material.mass_per_length == 0.0 and gt.converged
    # With no weight the clamps carry exactly the applied force.
    np.testing.assert_allclose(gt.clamp_forces.sum(axis=0), [0.0, 0.0, 0.5], atol=1e-7)
