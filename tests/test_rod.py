"""Rod and Material: validation, geometry, frames."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import ds2f_opt as ds
from ds2f_opt.rod import minimal_rotations, zero_twist_frames


def helix(n: int = 10, length: float = 0.3) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n + 1)
    return np.stack([0.05 * np.cos(3 * s), 0.05 * np.sin(3 * s), length * s], axis=1)


def test_material_round_constants() -> None:
    mat = ds.Material.round(radius=1e-3, youngs_modulus=2e9, shear_modulus=7e8, density=1200)
    i = math.pi * 1e-12 / 4
    assert mat.bend_stiffness == pytest.approx(2e9 * i, rel=1e-14)
    assert mat.twist_stiffness == pytest.approx(7e8 * 2 * i, rel=1e-14)
    assert mat.mass_per_length == pytest.approx(1200 * math.pi * 1e-6, rel=1e-14)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"bend_stiffness": -1.0, "twist_stiffness": 1.0}, "bend_stiffness"),
        ({"bend_stiffness": 1.0, "twist_stiffness": 0.0}, "twist_stiffness"),
        (
            {"bend_stiffness": 1.0, "twist_stiffness": 1.0, "mass_per_length": -0.1},
            "mass_per_length",
        ),
        ({"bend_stiffness": float("nan"), "twist_stiffness": 1.0}, "finite"),
        ({"bend_stiffness": "stiff", "twist_stiffness": 1.0}, "real number"),
    ],
)
def test_material_rejects_bad_values(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ds.Material(**kwargs)


def test_rod_geometry() -> None:
    x = helix()
    rod = ds.Rod(x)
    assert rod.n == 10
    np.testing.assert_allclose(rod.edges, np.diff(x, axis=0))
    np.testing.assert_allclose(np.linalg.norm(rod.tangents, axis=1), 1.0, rtol=1e-15)
    assert rod.arc_length[-1] == pytest.approx(rod.lengths.sum())
    assert not rod.frames_given


def test_rod_copies_and_freezes_input() -> None:
    x = helix()
    rod = ds.Rod(x)
    x[0, 0] = 99.0
    assert rod.nodes[0, 0] != 99.0
    with pytest.raises(ValueError):
        rod.nodes[0, 0] = 1.0


@pytest.mark.parametrize(
    ("nodes", "match"),
    [
        (np.zeros((5, 2)), r"shape \(n\+1, 3\)"),
        (np.zeros((3, 3)) + np.arange(3)[:, None], "at least 3 pieces"),
        (np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [2, 0, 0.0], [3, 0, 0]]), "non-zero length"),
        (np.array([[0, 0, 0], [1, 0, 0], [np.nan, 0, 0], [2, 0, 0.0]]), "finite"),
        (np.array([[0, 0, 0], [1, 0, 0], [0, 0, 0], [2, 0, 0.0]]), "folds back"),
    ],
)
def test_rod_rejects_bad_nodes(nodes: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ds.Rod(nodes)


def test_zero_twist_frames_are_rotations_along_tangents() -> None:
    rod = ds.Rod(helix(30))
    f = rod.frames
    np.testing.assert_allclose(
        np.einsum("nki,nkj->nij", f, f), np.broadcast_to(np.eye(3), f.shape), atol=1e-13
    )
    np.testing.assert_allclose(f[:, :, 0], rod.tangents, atol=1e-13)
    # zero twist: the relative rotation between neighbours has no component along the tangent
    rel = np.einsum("nki,nkj->nij", f[:-1], f[1:])
    omega = Rotation.from_matrix(rel).as_rotvec()
    np.testing.assert_allclose(omega[:, 0], 0.0, atol=1e-13)


def test_twisted_frames_carry_the_twist_angle() -> None:
    x = helix(12)
    twist = np.linspace(-0.3, 0.4, 11)
    f = zero_twist_frames(x, twist=twist)
    rel = np.einsum("nki,nkj->nij", f[:-1], f[1:])
    omega = Rotation.from_matrix(rel).as_rotvec()
    # Log of (bend ∘ twist) has twist component ≈ the angle for small bending.
    np.testing.assert_allclose(omega[:, 0], twist, atol=5e-3)


def test_minimal_rotation_maps_a_to_b() -> None:
    rng = np.random.default_rng(1)
    a = rng.normal(size=(50, 3))
    b = rng.normal(size=(50, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    r = minimal_rotations(a, b)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", r, a), b, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)


def test_frames_validation_and_misalignment_correction() -> None:
    x = helix(8)
    rod0 = ds.Rod(x)
    f = rod0.frames.copy()
    with pytest.raises(ValueError, match=r"shape \(8, 3, 3\)"):
        ds.Rod(x, f[:-1])
    bad = f.copy()
    bad[2] *= 1.1
    with pytest.raises(ValueError, match="rotation matrices"):
        ds.Rod(x, bad)
    refl = f.copy()
    refl[3][:, 2] *= -1
    with pytest.raises(ValueError, match="proper rotations"):
        ds.Rod(x, refl)
    far = f.copy()
    far[1] = Rotation.from_rotvec([0, 0, 0.5]).as_matrix() @ far[1]
    with pytest.raises(ValueError, match="tangent"):
        ds.Rod(x, far)
    # A small misalignment (shearable simulator) is corrected by the minimal rotation.
    near = f.copy()
    near[4] = Rotation.from_rotvec([0, 0.01, 0.01]).as_matrix() @ near[4]
    rod = ds.Rod(x, near)
    np.testing.assert_allclose(rod.frames[:, :, 0], rod.tangents, atol=1e-12)
    # the correction is minimal: the frame turned by the misalignment angle only
    ang = Rotation.from_matrix(rod.frames[4].T @ near[4]).magnitude()
    misalignment = np.arccos(near[4][:, 0] @ rod.tangents[4])
    assert ang == pytest.approx(misalignment, rel=1e-6)


def test_frames_from_quaternions_matches_scipy() -> None:
    rng = np.random.default_rng(2)
    q = rng.normal(size=(20, 4))
    r = ds.frames_from_quaternions(q)
    expected = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(r, expected, atol=1e-13)
    with pytest.raises(ValueError, match=r"\(n, 4\)"):
        ds.frames_from_quaternions(np.ones((3, 3)))


def test_reversed_and_transformed() -> None:
    x = helix(9)
    rod = ds.Rod(x, zero_twist_frames(x, twist=np.full(8, 0.05)))
    rev = rod.reversed()
    np.testing.assert_allclose(rev.nodes, x[::-1])
    np.testing.assert_allclose(rev.frames[:, :, 0], rev.tangents, atol=1e-12)
    rot = Rotation.from_rotvec([0.3, -0.2, 1.0]).as_matrix()
    moved = rod.transformed(rot, [1.0, 2.0, 3.0])
    np.testing.assert_allclose(moved.nodes, x @ rot.T + [1, 2, 3], atol=1e-14)
    np.testing.assert_allclose(moved.frames, rot[None] @ rod.frames, atol=1e-13)
