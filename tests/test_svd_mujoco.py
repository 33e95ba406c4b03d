"""method="svd" on noise-free MuJoCo equilibria (ds2f_opt.sim): the acceptance of issue 3.

The default run simulates one clamped 32-piece scene (~3 s) and checks it with simulator
frames, from positions only (exact twist solve), with the paper's zero-twist couples and
under a model mismatch (DER couples on the MuJoCo cable shape).  The full matrix — both
scenes, K = 1..5 contacts, 3D directions including nearly tangential ones, off-centre points,
forces at nodes, the 0.05 N detection limit — is marked slow (~3 min).

Tolerances: MuJoCo settles to max|qvel| < 1e-7, which leaves balance residuals ~1e-8 of the
couple scale, so with the simulator's frames (our cable couples match the plugin to 1e-15) the
forces come back to ~1e-7; the issue's bounds (1e-3 with frames, 3% from positions) are
asserted per contact, not only in the median.
"""

from __future__ import annotations

import itertools
from functools import cache

import numpy as np
import pytest

import ds2f_opt as ds

sim = pytest.importorskip("ds2f_opt.sim")


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def matches(est: ds.Estimate, gt) -> list[ds.Contact]:
    """The external contact of each load (exactly one each, and nothing else)."""
    ext = list(est.external_contacts)
    assert len(ext) == len(gt.load_pieces), [(c.first_piece, c.last_piece) for c in ext]
    out = []
    for p, r in zip(gt.load_pieces, gt.load_fractions, strict=True):
        near = (
            {int(p)} | ({int(p) - 1} if r == 0.0 else set()) | ({int(p) + 1} if r == 1.0 else set())
        )
        hits = [c for c in ext if near & set(c.pieces)]
        assert len(hits) == 1, (p, [(c.first_piece, c.last_piece) for c in ext])
        out.append(hits[0])
    assert len({id(c) for c in out}) == len(out)
    return out


def run(gt, frames: bool, **kw) -> ds.Estimate:
    return ds.estimate(
        gt.rod(frames=frames), gt.material, gravity=gt.gravity, clamps=tuple(gt.clamp_pieces), **kw
    )


def true_twist(gt) -> np.ndarray:
    """Twist angle of each joint of the simulated frames (parallel transport → frame j)."""
    from ds2f_opt.rod import minimal_rotations

    rod = gt.rod()
    t = rod.tangents
    ref = minimal_rotations(t[:-1], t[1:]) @ rod.frames[:-1]
    d1r, d1 = ref[:, :, 1], rod.frames[1:, :, 1]
    return np.arctan2(
        np.einsum("ij,ij->i", np.cross(d1r, d1), t[1:]), np.einsum("ij,ij->i", d1r, d1)
    )


# --------------------------------------------------------------------------------------------
# Default run: one clamped 32-piece scene, two 3D contacts six pieces apart.
# --------------------------------------------------------------------------------------------


@cache
def two_contacts():
    spec = sim.SceneSpec(kind="clamped", n_pieces=32)
    loads = [
        sim.Load(piece=12, force=(0.3, 0.5, -0.3), fraction=0.5),
        sim.Load(piece=18, force=(-0.2, -0.4, 0.5), fraction=0.3),
    ]
    gt = sim.simulate(spec, loads, tol=1e-7, max_steps=40000)
    assert gt.converged
    return gt


def test_mujoco_frames_exact() -> None:
    gt = two_contacts()
    est = run(gt, frames=True)
    assert est.success and est.twist == "given"
    for c, f, p in zip(matches(est, gt), gt.load_forces, gt.load_points, strict=True):
        assert (c.first_piece, c.last_piece) in ((12, 12), (18, 18))
        assert rel_err(c.force, f) <= 1e-3
        # zero_torque mode: no couple was applied, so the line of action hits the true point.
        assert np.linalg.norm(c.point - p) <= 1e-3
    clamps = [c for c in est.contacts if c.clamp]
    for c, f in zip(clamps, gt.clamp_forces, strict=True):
        assert rel_err(c.force, f) <= 1e-3


def test_mujoco_positions_only_exact_twist() -> None:
    gt = two_contacts()
    est = run(gt, frames=False)
    assert est.success and est.twist == "solve"
    assert est.diagnostics["twist_converged"]
    for c, f in zip(matches(est, gt), gt.load_forces, strict=True):
        assert rel_err(c.force, f) <= 0.03
    # The solved angles are the simulator's (noise-free: to the settling accuracy).
    assert est.twist_angles is not None and est.twist_angles.shape == (gt.n - 1,)
    psi = true_twist(gt)
    assert np.abs(psi).max() > 1e-3  # the 3D loads between two clamps do twist the wire
    assert np.abs(est.twist_angles - psi).max() <= 1e-5


def test_twist_solve_from_known_runs() -> None:
    """solve_twist(problem, runs) alone: the simulator's twist and internal forces."""
    from ds2f_opt import sections
    from ds2f_opt.mechanics import weight_beyond
    from ds2f_opt.problem import make_problem
    from ds2f_opt.solvers import twist

    gt = two_contacts()
    p = make_problem(gt.rod(frames=False), gt.material, gravity=gt.gravity)
    runs = sections.runs_from_mask(gt.unloaded_pieces)
    sol = twist.solve_twist(p, runs)
    assert sol.converged and sol.method == "exact"
    folded = gt.internal_forces - weight_beyond(p.weights)
    for (a, _), g in zip(runs, sol.forces, strict=True):
        assert np.linalg.norm(g - folded[a]) <= 1e-6
    psi = true_twist(gt)
    known = np.zeros(gt.n - 1, dtype=bool)
    for a, b in runs:
        known[max(a, 1) - 1 : min(b + 1, gt.n - 1)] = True
    assert np.abs(sol.angles - psi)[known].max() <= 1e-5
    assert np.abs(sol.couples - gt.couples).max() <= 1e-6 * np.abs(gt.couples).max()
    lin = twist.linear_twist(p, runs)
    assert np.abs(lin.angles - psi)[known].max() < 0.2 * np.abs(psi).max()


def test_mujoco_zero_twist_and_linear_twist_are_worse() -> None:
    """The paper's literal zero-twist couples and the linear twist model lose accuracy."""
    gt = two_contacts()

    def worst(est: ds.Estimate) -> float:
        return max(
            rel_err(c.force, f) for c, f in zip(matches(est, gt), gt.load_forces, strict=True)
        )

    exact = worst(run(gt, frames=False))
    zero = run(gt, frames=False, twist="zero")
    assert zero.twist == "zero" and zero.twist_angles is None
    err_zero = worst(zero)
    err_lin = worst(run(gt, frames=False, twist_method="linear"))
    assert err_zero > 100 * exact and err_lin > 10 * exact
    assert err_lin < err_zero


@pytest.mark.parametrize("frames", [True, False], ids=["frames", "positions"])
def test_model_mismatch_keeps_contacts_apart(frames: bool) -> None:
    """DER couples on a MuJoCo cable shape (~1e-2 of the couple scale off): the default rule
    still separates two contacts six pieces apart (an absolute 1e-5 of scale would not)."""
    gt = two_contacts()
    est = run(gt, frames=frames, model="der")
    cs = matches(est, gt)
    assert [(c.first_piece, c.last_piece) for c in cs] == [(12, 12), (18, 18)]
    for c, f in zip(cs, gt.load_forces, strict=True):
        assert rel_err(c.force, f) <= 0.15  # mismatch error, measured 5-8 %
    strict = run(gt, frames=frames, model="der", tol_c3=1e-5 * est.diagnostics["torque_scale"])
    assert len(strict.external_contacts) < 2 or strict.disturbed.sum() > est.disturbed.sum()


# --------------------------------------------------------------------------------------------
# Slow: the acceptance matrix.
# --------------------------------------------------------------------------------------------


def make_loads(spec, k: int, seed: int) -> list:
    """K loads ≥ 4 pieces apart and ≥ 4 from the clamps, 0.3–1.5 N, random 3D directions; the
    first 10° off the (initial) tangent, every other one off-centre."""
    rng = np.random.default_rng(seed)
    n = spec.n
    x0 = sim.initial_nodes(spec)
    t0 = np.diff(x0, axis=0)
    t0 /= np.linalg.norm(t0, axis=1)[:, None]
    cands = [p for p in range(1, n - 2) if all(abs(p - c) >= 4 for c in spec.clamp_pieces)]
    for _ in range(1000):
        ps = sorted(rng.choice(cands, size=k, replace=False).tolist())
        if all(b - a >= 4 for a, b in itertools.pairwise(ps)):
            break
    loads = []
    for j, p in enumerate(ps):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        if j == 0:
            t = t0[p]
            perp = d - (d @ t) * t
            d = np.cos(np.radians(10)) * t + np.sin(np.radians(10)) * perp / np.linalg.norm(perp)
        frac = 0.5 if j % 2 == 0 else float(rng.uniform(0.15, 0.85))
        loads.append(sim.Load(piece=p, force=tuple(rng.uniform(0.3, 1.5) * d), fraction=frac))
    return loads


@cache
def scene(kind: str, k: int):
    spec = sim.SceneSpec(kind=kind, n_pieces=32 if kind == "clamped" else None)
    gt = sim.simulate(spec, make_loads(spec, k, seed=100 + k), tol=1e-7, max_steps=40000)
    assert gt.converged
    return gt


MATRIX = [(kind, k) for kind in ("clamped", "dangling") for k in range(1, 6)]


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "k"), MATRIX)
def test_acceptance_frames(kind: str, k: int) -> None:
    gt = scene(kind, k)
    est = run(gt, frames=True)
    assert est.success
    for c, f, p in zip(matches(est, gt), gt.load_forces, gt.load_points, strict=True):
        assert rel_err(c.force, f) <= 1e-3
        assert np.linalg.norm(c.point - p) <= 1e-3


@pytest.mark.slow
@pytest.mark.parametrize(("kind", "k"), MATRIX)
def test_acceptance_positions_only(kind: str, k: int) -> None:
    gt = scene(kind, k)
    est = run(gt, frames=False)
    assert est.success and est.diagnostics["twist_converged"]
    for c, f in zip(matches(est, gt), gt.load_forces, strict=True):
        assert rel_err(c.force, f) <= 0.03


@pytest.mark.slow
def test_acceptance_medians() -> None:
    """The issue's aggregate bounds over the whole matrix."""
    errs: dict[bool, list[float]] = {True: [], False: []}
    for kind, k in MATRIX:
        gt = scene(kind, k)
        for frames in (True, False):
            cs = matches(run(gt, frames=frames), gt)
            errs[frames] += [rel_err(c.force, f) for c, f in zip(cs, gt.load_forces, strict=True)]
    assert np.median(errs[True]) <= 1e-3
    assert np.median(errs[False]) <= 0.03


@pytest.mark.slow
def test_weak_force_detected_by_default_rule() -> None:
    """0.05 N on a 15.6 mm piece: found by the default rule with a wide margin (its windows'
    residuals ~2e-4 N·m, the threshold 1e-5 of the torque scale ~1e-7 N·m)."""
    spec = sim.SceneSpec(kind="clamped", n_pieces=32)
    assert abs(spec.piece_length - 0.015625) < 1e-12
    f = np.array([0.0, 0.04, -0.03])
    gt = sim.simulate(spec, [sim.Load(piece=15, force=tuple(f))], tol=1e-7, max_steps=40000)
    for frames in (True, False):
        est = run(gt, frames=frames)
        (c,) = matches(est, gt)
        assert (c.first_piece, c.last_piece) == (15, 15) and rel_err(c.force, f) <= 1e-3
        assert est.diagnostics["min_failing_residual"] > 100 * est.diagnostics["threshold"]


@pytest.mark.slow
@pytest.mark.parametrize("fraction", [0.0, 1.0])
def test_force_at_node(fraction: float) -> None:
    spec = sim.SceneSpec(kind="clamped", n_pieces=32)
    f = np.array([0.2, 0.6, -0.4])
    gt = sim.simulate(
        spec, [sim.Load(piece=14, force=tuple(f), fraction=fraction)], tol=1e-7, max_steps=40000
    )
    node = 14 if fraction == 0.0 else 15
    for frames in (True, False):
        (c,) = matches(run(gt, frames=frames), gt)
        assert c.at_node and (c.first_piece, c.last_piece) == (node - 1, node)
        assert rel_err(c.force, f) <= (1e-3 if frames else 0.03)
        assert np.linalg.norm(c.point - gt.nodes[node]) < 1e-12


@pytest.mark.slow
def test_rigid_motion_of_a_mujoco_scene() -> None:
    """Rotate and translate the settled scene (frames and gravity too): forces rotate."""
    gt = scene("dangling", 2)
    a = np.array([0.4, 0.9, -0.3])
    th = np.linalg.norm(a)
    k = ds.so3.skew(a / th)
    r = np.eye(3) + np.sin(th) * k + (1 - np.cos(th)) * k @ k
    base = run(gt, frames=True)
    for frames in (True, False):
        rod = gt.rod(frames=frames).transformed(r, (1.0, -0.5, 2.0))
        est = ds.estimate(rod, gt.material, gravity=r @ gt.gravity, clamps=tuple(gt.clamp_pieces))
        assert len(est.contacts) == len(base.contacts)
        for c0, c1 in zip(base.contacts, est.contacts, strict=True):
            assert rel_err(c1.force, r @ c0.force) <= (1e-9 if frames else 1e-6)
