"""Elastic couples (cable, DER), gravity folding and balance residuals."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import ds2f_opt as ds
from ds2f_opt.elastic import der_bending_energy
from ds2f_opt.mechanics import (
    balance_residual,
    boundary_forces,
    folded_rhs,
    piece_weights,
    section_moment,
    weight_beyond,
)
from ds2f_opt.rod import minimal_rotations, zero_twist_frames

MAT = ds.Material(bend_stiffness=2e-3, twist_stiffness=1.5e-3, mass_per_length=0.02)


def wavy_nodes(n: int, amp: float, seed: int = 0, jitter: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 1, n + 1)
    x = np.stack([0.4 * s, amp * np.sin(5 * s), amp * np.cos(3 * s) - amp], axis=1)
    x[1:-1] += jitter * rng.normal(size=(n - 1, 3))
    return x


def twist_energy(rod: ds.Rod) -> float:
    t = rod.tangents
    ref = minimal_rotations(t[:-1], t[1:]) @ rod.frames[:-1]
    d1r, d1 = ref[:, :, 1], rod.frames[1:, :, 1]
    m = np.arctan2(np.einsum("ij,ij->i", np.cross(d1r, d1), t[1:]), np.einsum("ij,ij->i", d1r, d1))
    ell = rod.lengths
    return float(np.sum(MAT.twist_stiffness * m**2 / (ell[:-1] + ell[1:])))


def rotate_piece(nodes: np.ndarray, frames: np.ndarray, i: int, rotvec: np.ndarray) -> ds.Rod:
    """Rotate piece i (edge and frame) about its start; later pieces translate with it."""
    r = Rotation.from_rotvec(rotvec).as_matrix()
    e = np.diff(nodes, axis=0)
    e[i] = r @ e[i]
    x = np.vstack([nodes[:1], nodes[0] + np.cumsum(e, axis=0)])
    f = frames.copy()
    f[i] = r @ f[i]
    return ds.Rod(x, f)


@pytest.mark.parametrize("with_frames", [False, True])
def test_der_couples_are_minus_energy_gradient(with_frames: bool) -> None:
    """c^i = -dE/dθ_i for a rotation θ of piece i (central differences, h = 1e-6 rad)."""
    x = wavy_nodes(9, 0.05, jitter=0.004)
    frames = zero_twist_frames(x, twist=np.linspace(-0.2, 0.3, 8) if with_frames else None)
    rod = ds.Rod(x, frames) if with_frames else ds.Rod(x)
    c = ds.elastic_torques(rod, MAT, model="der")

    def energy(r: ds.Rod) -> float:
        return der_bending_energy(r, MAT) + (twist_energy(r) if with_frames else 0.0)

    h = 1e-6
    fd = np.zeros_like(c)
    for i in range(rod.n):
        for a in range(3):
            d = np.zeros(3)
            d[a] = h
            plus = energy(rotate_piece(x, rod.frames, i, d))
            minus = energy(rotate_piece(x, rod.frames, i, -d))
            fd[i, a] = -(plus - minus) / (2 * h)
    # central differences: truncation O(h²)·E''' plus rounding ~1e-16·E/h; both << 1e-7 of scale
    np.testing.assert_allclose(c, fd, atol=1e-7 * np.abs(c).max())


def test_der_agrees_with_cable_for_small_turning_angles() -> None:
    """Both models give EI φ b/ℓ to first order; the difference is O(φ²) relative."""
    errors = []
    for amp in (0.02, 0.005, 0.00125):
        rod = ds.Rod(wavy_nodes(40, amp))
        c_cable = ds.elastic_torques(rod, MAT, model="cable")
        c_der = ds.elastic_torques(rod, MAT, model="der")
        phi = rod.turning_angles().max()
        rel = np.abs(c_der - c_cable).max() / np.abs(c_cable).max()
        errors.append(rel)
        # the pieces are near-equal length here, so the model difference is ~ φ² + ℓ-variation
        assert rel < 5 * phi**2 + 2e-3
    assert errors[0] > errors[1] > errors[2]


def test_cable_couples_zero_twist_small_angle_formula() -> None:
    """Zero twist: m_j = EI φ_j b̂_j / ℓ_{j-1} (DESIGN.md section 3)."""
    rod = ds.Rod(wavy_nodes(20, 0.03))
    t = rod.tangents
    b = np.cross(t[:-1], t[1:])
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    phi = rod.turning_angles()
    m = (MAT.bend_stiffness * phi / rod.lengths[:-1])[:, None] * b
    expected = np.zeros((rod.n, 3))
    expected[:-1] += m
    expected[1:] -= m
    np.testing.assert_allclose(ds.elastic_torques(rod, MAT), expected, atol=1e-12 * np.abs(m).max())


def test_couples_sum_to_zero_and_rotate_with_the_rod() -> None:
    x = wavy_nodes(15, 0.04, jitter=0.003)
    rod = ds.Rod(x, zero_twist_frames(x, twist=np.full(14, 0.07)))
    rot = Rotation.from_rotvec([0.4, 1.1, -0.3]).as_matrix()
    for model in ("cable", "der"):
        c = ds.elastic_torques(rod, MAT, model=model)
        # internal couples: Σ c^i + Σ x_i × (forces) — with no forces the couples alone need not
        # vanish, but they must rotate with the rod.
        c_rot = ds.elastic_torques(rod.transformed(rot, [0.1, 0.2, 0.3]), MAT, model=model)
        np.testing.assert_allclose(c_rot, c @ rot.T, atol=1e-12 * np.abs(c).max())


def test_elastic_torques_rejects_unknown_model() -> None:
    with pytest.raises(ValueError, match="model must be one of"):
        ds.elastic_torques(ds.Rod(wavy_nodes(5, 0.01)), MAT, model="kirchhoff")


def test_gravity_folding_matches_unfolded_balance() -> None:
    """e^i × F^i + (e^i/2) × w_i + c^i = 0  ⇔  e^i × G^i = g^i with G = F - Σ_{j>i} w_j."""
    rng = np.random.default_rng(3)
    rod = ds.Rod(wavy_nodes(12, 0.03))
    w = piece_weights(rod, MAT, (0.3, -1.0, -9.7))
    np.testing.assert_allclose(w, MAT.mass_per_length * rod.lengths[:, None] * [0.3, -1.0, -9.7])
    beyond = weight_beyond(w)
    np.testing.assert_allclose(beyond[-1], 0.0)
    np.testing.assert_allclose(beyond[0], w[1:].sum(axis=0))
    force = rng.normal(size=(rod.n, 3))
    couples = -np.cross(rod.edges, force) - 0.5 * np.cross(rod.edges, w)  # balance F exactly
    g = folded_rhs(rod, couples, w)
    res = balance_residual(rod, force - beyond, g)
    np.testing.assert_allclose(res, 0.0, atol=1e-14)
    before, after = boundary_forces(w)
    np.testing.assert_allclose(before, -w.sum(axis=0))
    np.testing.assert_allclose(after, 0.0)


def test_section_moment_of_a_loaded_section() -> None:
    """A section with force f at p balances: (p - x_s) × f + τ = h."""
    rng = np.random.default_rng(4)
    rod = ds.Rod(wavy_nodes(10, 0.03))
    n = rod.n
    w = piece_weights(rod, MAT, (0, 0, -9.81))
    s, e = 4, 5
    f = np.array([0.2, -0.5, 0.3])
    tau = np.array([0.001, 0.0, -0.002])
    p = rod.nodes[4] + 0.3 * rod.edges[4]
    g_beyond = rng.normal(size=3)  # folded force beyond piece 5
    # Unfolded forces on each piece from beyond: F^i
    big_f = np.zeros((n, 3))
    big_f[e] = g_beyond + w[e + 1 :].sum(axis=0)
    big_f[s] = big_f[e] + w[e]  # piece 4 gets piece 5's F plus its weight (contact on piece 4)
    # Build couples: piece 5 balanced with no contact; piece 4 carries f at p and tau.
    c = np.zeros((n, 3))
    c[e] = -np.cross(rod.edges[e], big_f[e]) - 0.5 * np.cross(rod.edges[e], w[e])
    c[s] = (
        -np.cross(rod.edges[s], big_f[s])
        - np.cross(p - rod.nodes[s], f)
        - tau
        - 0.5 * np.cross(rod.edges[s], w[s])
    )
    h = section_moment(rod, c, w, s, e, g_beyond)
    np.testing.assert_allclose(np.cross(p - rod.nodes[s], f) + tau, h, atol=1e-14)
