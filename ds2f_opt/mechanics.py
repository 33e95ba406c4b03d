"""Rod mechanics: elastic couples, gravity folding and the balance equations.

Pure functions, arrays in and arrays out (DESIGN.md sections 3 and 4).  Notation follows the
paper (``ds2f_paper.tex``, section "Formulation"): ``c^i`` is the elastic couple ON piece ``i``
from its two joints, ``F^i`` the force ON piece ``i`` from everything beyond node ``x_{i+1}``.

Balance of piece ``i`` about ``x_i`` (the paper's torque balance, eq. for ``τ_total``, with the
weight ``w_i`` at the piece centre)::

    e^i × F^i + (p_i - x_i) × f_i + τ_i + (e^i / 2) × w_i + c^i = 0,   F^{i-1} = F^i + f_i + w_i.

Folding gravity, ``G^i = F^i - Σ_{j>i} w_j`` (sum of non-gravity forces beyond piece ``i``) and
an undisturbed piece satisfies ``e^i × G^i = g^i`` with
``g^i = -c^i - e^i × (Σ_{j>i} w_j + w_i / 2)``.  ``G`` is piecewise constant and jumps by the
contact force: ``G^{i-1} = G^i + f_i``.  Boundary values: ``G^{n-1} = 0`` beyond the last node
(nothing is beyond it; a clamp there is a force on piece ``n-1`` itself) and ``G^{-1} = -W``
before the first node, ``W`` the rod's total weight.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._jit import kernel
from .rod import MAX_MAGNITUDE, FloatArray, Material, Rod, as_float_array

__all__ = [
    "ElasticModel",
    "balance_residual",
    "boundary_forces",
    "der_bending_energy",
    "elastic_torques",
    "folded_rhs",
    "joint_rotation_vectors",
    "piece_weights",
    "section_moment",
    "skew",
    "weight_beyond",
]

ElasticModel = Literal["cable", "der"]
_MODELS = ("cable", "der")


def skew(v: ArrayLike) -> NDArray[np.float64]:
    """Skew-symmetric matrices ``[v]_×`` with ``[v]_× u = v × u``.

    Parameters
    ----------
    v : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    v = np.asarray(v, dtype=np.float64)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def cross(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """``a × b`` over the last axis (size 3), broadcasting; ``np.cross`` without its overhead.

    Parameters
    ----------
    a, b : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (broadcast of ..., 3)
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape))
    np.subtract(a1 * b2, a2 * b1, out=out[..., 0])
    np.subtract(a2 * b0, a0 * b2, out=out[..., 1])
    np.subtract(a0 * b1, a1 * b0, out=out[..., 2])
    return out


@kernel
def _joint_rotvecs(frames: FloatArray) -> FloatArray:
    """Rotation vectors ``Log(R_{j-1}^T R_j)`` (n-1, 3) of frames (n, 3, 3), angle in [0, π].

    For angles up to π/2 (``1 + tr`` the largest pivot, the rule for the joints of a rod):
    ``R - Rᵀ = 2 sin θ [a]_×`` gives ``v = 2 sin θ a`` and ``θ = atan2(|v|, tr - 1)``, so
    ``ω = θ v / |v|`` (``atan2`` is exact for small ``|v|``; ``ω = 0`` for ``v = 0``).  Larger
    angles: the unit quaternion by Shepperd's method (the largest of ``1 + 2 r_kk - tr`` as
    pivot), ``w >= 0``, then ``θ = 2 atan2(|q_v|, w)`` (as scipy's ``as_rotvec``).
    """
    m = frames.shape[0] - 1
    out = np.empty((m, 3))
    r = np.empty((3, 3))
    q = np.empty(4)
    for j in range(m):
        a, b = frames[j], frames[j + 1]
        for i in range(3):
            for k in range(3):
                r[i, k] = a[0, i] * b[0, k] + a[1, i] * b[1, k] + a[2, i] * b[2, k]
        tr = r[0, 0] + r[1, 1] + r[2, 2]
        big = 0
        if r[1, 1] > r[big, big]:
            big = 1
        if r[2, 2] > r[big, big]:
            big = 2
        if r[big, big] <= tr:
            v0, v1, v2 = r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]
            s = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
            ratio = math.atan2(s, tr - 1.0) / s if s > 0 else 0.5
            out[j, 0], out[j, 1], out[j, 2] = v0 * ratio, v1 * ratio, v2 * ratio
        else:  # a diagonal pivot is better conditioned (angle > π/2)
            i, k, l = big, (big + 1) % 3, (big + 2) % 3
            q[i] = 1.0 + 2.0 * r[i, i] - tr
            q[k] = r[k, i] + r[i, k]
            q[l] = r[l, i] + r[i, l]
            q[3] = r[l, k] - r[k, l]
            qn = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
            if q[3] < 0:
                qn = -qn
            for c in range(4):
                q[c] /= qn
            sq = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2])  # > 1/√2 here
            ratio = 2.0 * math.atan2(sq, q[3]) / sq
            out[j, 0], out[j, 1], out[j, 2] = q[0] * ratio, q[1] * ratio, q[2] * ratio
    return out


def joint_rotation_vectors(frames: FloatArray) -> FloatArray:
    """Rotation vectors ``ω_j = Log(R_{j-1}^T R_j)`` of the joints, in the frame of piece ``j-1``.

    Parameters
    ----------
    frames : ndarray, shape (n, 3, 3)

    Returns
    -------
    ndarray, shape (n-1, 3)
        Component 0 is twist, components 1 and 2 bending (rad), angle wrapped to ``(-π, π]``.
    """
    return _joint_rotvecs(np.ascontiguousarray(frames, dtype=np.float64))


@kernel
def _couples_from_rotvecs(
    frames: FloatArray, omega: FloatArray, lengths: FloatArray, twist: float, bend: float
) -> FloatArray:
    """Cable couples ``c`` (n, 3): the joint moments ``R_{j-1} (K ω_j / l_{j-1})`` (world),
    ``+`` on piece ``j-1`` and ``-`` on piece ``j``."""
    n = frames.shape[0]
    c = np.zeros((n, 3))
    for j in range(n - 1):
        inv = 1.0 / lengths[j]
        l0, l1, l2 = twist * omega[j, 0] * inv, bend * omega[j, 1] * inv, bend * omega[j, 2] * inv
        f = frames[j]
        for k in range(3):
            m = f[k, 0] * l0 + f[k, 1] * l1 + f[k, 2] * l2
            c[j, k] += m
            c[j + 1, k] -= m
    return c


def _cable_couples(rod: Rod, material: Material) -> FloatArray:
    """MuJoCo cable-plugin couples (straight rest shape), DESIGN.md section 3."""
    return _couples_from_rotvecs(
        rod.frames,
        joint_rotation_vectors(rod.frames),
        rod.lengths,
        float(material.twist_stiffness),
        float(material.bend_stiffness),
    )


def _curvature_binormals(edges: FloatArray) -> tuple[FloatArray, FloatArray]:
    e0, e1 = edges[:-1], edges[1:]
    denom = np.linalg.norm(e0, axis=1) * np.linalg.norm(e1, axis=1) + np.einsum("ij,ij->i", e0, e1)
    kb = 2.0 * np.cross(e0, e1) / denom[:, None]
    return kb, denom


def der_bending_energy(rod: Rod, material: Material) -> float:
    """DER bending energy ``Σ_j EI |κb_j|² / (l_{j-1} + l_j)`` in J (Bergou et al. 2008)."""
    kb, _ = _curvature_binormals(rod.edges)
    ell = rod.lengths
    return float(material.bend_stiffness * np.sum(np.sum(kb**2, axis=1) / (ell[:-1] + ell[1:])))


def _der_couples(rod: Rod, material: Material) -> FloatArray:
    """DER couples: ``c^i = -e^i × ∇_{e^i} E`` for bending, plus twist from given frames."""
    e = rod.edges
    ell = rod.lengths
    kb, denom = _curvature_binormals(e)
    e0, e1 = e[:-1], e[1:]
    k = material.bend_stiffness / (ell[:-1] + ell[1:])
    kb_u = np.einsum("ij,ij->i", kb, np.cross(e0, e1))  # κb · (e0 × e1)
    coef = (2.0 * k)[:, None]
    dd0 = (ell[1:] / ell[:-1])[:, None] * e0 + e1  # ∂D/∂e0
    dd1 = (ell[:-1] / ell[1:])[:, None] * e1 + e0  # ∂D/∂e1
    g0 = coef * (2.0 * np.cross(e1, kb) / denom[:, None] - (2.0 * kb_u / denom**2)[:, None] * dd0)
    g1 = coef * (2.0 * np.cross(kb, e0) / denom[:, None] - (2.0 * kb_u / denom**2)[:, None] * dd1)
    grad = np.zeros_like(e)
    grad[:-1] += g0
    grad[1:] += g1
    c = -np.cross(e, grad)
    if rod.frames_given:
        c += _der_twist_couples(rod, material, kb)
    return c


def _der_twist_couples(rod: Rod, material: Material, kb: FloatArray) -> FloatArray:
    """Twist part of the DER couples for given material frames.

    Twist ``m_j`` is the angle about ``t^j`` from the parallel transport of frame ``j-1`` to
    frame ``j``; energy ``Σ_j GJ m_j² / (l_{j-1} + l_j)``.  A rotation ``θ a`` of piece ``j``
    changes ``m_j`` by ``θ a·(t^j + t^j × κb_j / 2)`` (material rotation plus the change of the
    reference frame, Bergou et al. 2008, ``∂m/∂e = κb / (2|e|)``); of piece ``j-1`` by
    ``θ a·(-t^{j-1} + t^{j-1} × κb_j / 2)``.
    """
    from .rod import minimal_rotations

    t = rod.tangents
    frames = rod.frames
    transport = minimal_rotations(t[:-1], t[1:])
    ref = np.einsum("nij,njk->nik", transport, frames[:-1])  # parallel transport of frame j-1
    # Angle from ref column 1 to frame column 1 about t^j.
    d1_ref, d1 = ref[:, :, 1], frames[1:, :, 1]
    m = np.arctan2(
        np.einsum("ij,ij->i", np.cross(d1_ref, d1), t[1:]), np.einsum("ij,ij->i", d1_ref, d1)
    )
    ell = rod.lengths
    dE_dm = 2.0 * material.twist_stiffness * m / (ell[:-1] + ell[1:])
    c = np.zeros((rod.n, 3))
    c[1:] -= dE_dm[:, None] * (t[1:] + 0.5 * np.cross(t[1:], kb))
    c[:-1] -= dE_dm[:, None] * (-t[:-1] + 0.5 * np.cross(t[:-1], kb))
    return c


def elastic_torques(rod: Rod, material: Material, model: ElasticModel = "cable") -> FloatArray:
    """Elastic couple ``c^i`` acting ON each piece from its two joints, world frame.

    Parameters
    ----------
    rod : Rod
        Nodes and frames (zero twist when the rod was built without frames).
    material : Material
    model : {"cable", "der"}
        ``"cable"``: MuJoCo's (<= 3.x) cable plugin with a straight rest shape — joint moment
        ``M_j = diag(GJ, EI, EI) Log(R_{j-1}^T R_j) / l_{j-1}`` in the frame of piece ``j-1``,
        ``c^b = m_{b+1} - m_b``.  ``"der"``: discrete elastic rods (Bergou et al. 2008), bending
        from the curvature binormal ``κb``, twist from the frames when they were given.

    Returns
    -------
    ndarray, shape (n, 3)
        Couples in N·m.
    """
    if not isinstance(rod, Rod):
        raise ValueError(f"rod must be a ds2f_opt.Rod, got {type(rod).__name__}")
    if not isinstance(material, Material):
        raise ValueError(f"material must be a ds2f_opt.Material, got {type(material).__name__}")
    if model == "cable":
        return _cable_couples(rod, material)
    if model == "der":
        return _der_couples(rod, material)
    raise ValueError(f"model must be one of {_MODELS}, got {model!r}")


def _gravity_vector(gravity: ArrayLike) -> FloatArray:
    try:
        g = as_float_array(gravity, "gravity")
    except ValueError as exc:
        raise ValueError(f"gravity must be a finite 3-vector in m/s²: {exc}") from exc
    if g.shape != (3,):
        raise ValueError(f"gravity must be a finite 3-vector in m/s², got shape {g.shape}")
    if float(np.abs(g).max()) > MAX_MAGNITUDE:
        raise ValueError(f"gravity must be at most {MAX_MAGNITUDE:g} m/s², got {g!r}")
    return g


def piece_weights(
    rod: Rod, material: Material, gravity: ArrayLike = (0.0, 0.0, -9.81)
) -> FloatArray:
    """Weight of each piece, ``w_i = μ l_i g``, shape (n, 3), N (acting at the piece centre)."""
    g = _gravity_vector(gravity)
    return material.mass_per_length * rod.lengths[:, None] * g[None, :]


def weight_beyond(weights: FloatArray) -> FloatArray:
    """``Σ_{j>i} w_j`` for each piece, shape (n, 3), N."""
    total = np.cumsum(weights[::-1], axis=0)[::-1]
    return total - weights


def folded_rhs(rod: Rod, couples: FloatArray, weights: FloatArray) -> FloatArray:
    """Right-hand sides ``g^i = -c^i - e^i × (Σ_{j>i} w_j + w_i / 2)`` (DESIGN.md section 4).

    An undisturbed piece satisfies ``e^i × G^i = g^i`` (the paper's ``[e^i]_× F^i = -c^i`` with
    the gravity term of the paper's section "Formulation" folded in).

    Parameters
    ----------
    rod : Rod
    couples : ndarray, shape (n, 3)
        Elastic couples ``c^i`` in N·m.
    weights : ndarray, shape (n, 3)
        Piece weights ``w_i`` in N.

    Returns
    -------
    ndarray, shape (n, 3)
        N·m.
    """
    return _folded_rhs(rod.edges, np.asarray(couples, np.float64), np.asarray(weights, np.float64))


@kernel
def _folded_rhs(edges: FloatArray, couples: FloatArray, weights: FloatArray) -> FloatArray:
    n = edges.shape[0]
    out = np.empty((n, 3))
    b0 = b1 = b2 = 0.0  # Σ_{j>i} w_j
    for i in range(n - 1, -1, -1):
        a0 = b0 + 0.5 * weights[i, 0]
        a1 = b1 + 0.5 * weights[i, 1]
        a2 = b2 + 0.5 * weights[i, 2]
        e0, e1, e2 = edges[i, 0], edges[i, 1], edges[i, 2]
        out[i, 0] = -couples[i, 0] - (e1 * a2 - e2 * a1)
        out[i, 1] = -couples[i, 1] - (e2 * a0 - e0 * a2)
        out[i, 2] = -couples[i, 2] - (e0 * a1 - e1 * a0)
        b0 += weights[i, 0]
        b1 += weights[i, 1]
        b2 += weights[i, 2]
    return out


def balance_residual(rod: Rod, internal_forces: FloatArray, rhs: FloatArray) -> FloatArray:
    """Torque balance residual ``e^i × G^i - g^i`` of every piece, shape (n, 3), N·m.

    Zero on undisturbed pieces at equilibrium; on a disturbed piece it equals
    ``-((p_i - x_i) × f_i + τ_i)`` with ``G^i`` the force beyond the piece.
    """
    return cross(rod.edges, internal_forces) - rhs


def boundary_forces(weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Folded internal force before the first node and beyond the last one.

    Returns
    -------
    before : ndarray, shape (3,)
        ``G^{-1} = -W`` (minus the total weight), N.
    beyond : ndarray, shape (3,)
        ``G^{n-1} = 0``: nothing lies beyond the last node (a clamp there is a force on piece
        ``n-1`` itself), N.
    """
    return -weights.sum(axis=0), np.zeros(3)


def section_moment(
    rod: Rod,
    couples: FloatArray,
    weights: FloatArray,
    first: int,
    last: int,
    force_beyond: FloatArray,
) -> FloatArray:
    """Moment the section's own contact loads must supply, about ``x_first``.

    For a disturbed section ``first .. last`` carrying one resultant force ``f`` at point ``p``
    and a couple ``τ``, its moment balance about ``x_s`` (the paper's equation for ``τ_{D_j}``)
    reads ``(p - x_s) × f + τ = h`` with::

        h = -(x_{last+1} - x_s) × F^{last} - Σ_i (x̄_i - x_s) × w_i - Σ_i c^i,

    ``F^{last} = G^{last} + Σ_{j>last} w_j`` the (unfolded) force from beyond the section.

    Parameters
    ----------
    rod : Rod
    couples : ndarray, shape (n, 3)
    weights : ndarray, shape (n, 3)
    first, last : int
        Inclusive piece range of the section.
    force_beyond : ndarray, shape (3,)
        Folded internal force ``G^{last}`` beyond the section, N.

    Returns
    -------
    ndarray, shape (3,)
        ``h`` in N·m.
    """
    xs = rod.nodes[first]
    sl = slice(first, last + 1)
    w_after = weights[last + 1 :].sum(axis=0)
    f_beyond = np.asarray(force_beyond, dtype=np.float64) + w_after
    arm_end = rod.nodes[last + 1] - xs
    h = -cross(arm_end, f_beyond)
    nodes = rod.nodes[first : last + 2]
    centres = 0.5 * (nodes[:-1] + nodes[1:])
    h -= cross(centres - xs, weights[sl]).sum(axis=0)
    h -= couples[sl].sum(axis=0)
    return h
