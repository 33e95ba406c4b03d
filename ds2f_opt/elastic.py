"""The elastic model of the rod: couples of the cable and DER models and their derivatives.

Cable model (the default: MuJoCo's <= 3.x cable plugin, ``mujoco.elasticity.cable``;
DESIGN.md section 3, docs/method.md sections 1 and "Curved rest shapes").  Joint
``j = 1 .. n-1`` between pieces ``j-1`` and ``j`` has the rotation vector
``ω_j = Log(R_{j-1}ᵀ R_j)`` (:func:`ds2f_opt.so3.joint_rotation_vectors`; ``ω_x`` twist,
``ω_y, ω_z`` bending), the local moment and the world moment::

    M_j = K_j (ω_j - ω^rest_j),   K_j = diag(GJ, EI, EI) / ℓ_{j-1},   m_j = R_{j-1} M_j,

and the couple on piece ``b`` is ``c^b = m_{b+1} - m_b`` (``m_0 = m_n = 0``).  ``ω^rest`` are
the joint rotation vectors of the rest shape's material frames (:func:`rest_shape`; zero for a
straight rest shape, the plugin's ``flat="true"``; the plugin's ``flat="false"`` subtracts the
compiled configuration's joint rotation vectors the same way).

DER model (Bergou et al. 2008, as the paper's authors used it).  Curvature binormals
``κb_j = 2 e^{j-1} × e^j / (ℓ_{j-1} ℓ_j + e^{j-1}·e^j)`` (``|κb_j| = 2 tan(φ_j/2)``), bending
energy ``E_b = Σ_j EI |κb_j|² / (ℓ_{j-1} + ℓ_j)`` and couples ``c^i = -e^i × ∇_{e^i} E_b``
(isotropic, zero twist).  With material frames also the twist energy
``E_t = Σ_j GJ m_j² / (ℓ_{j-1} + ℓ_j)``, ``m_j`` the angle about ``t^j`` from the parallel
transport of frame ``j-1`` to frame ``j``.  With a rest shape ``κb_j`` becomes
``κb_j - κb^rest_j`` (the rest binormal carried by the frame of piece ``j-1``) and ``m_j``
becomes ``m_j - m^rest_j``.  It agrees with the cable model to first order in
the turning angles.

Both models are sums over joints: joint ``j`` adds ``P_j`` to the couple of piece ``j-1`` and
``Q_j`` to that of piece ``j`` (cable: ``P_j = m_j = -Q_j``; :func:`add_joint_couples`).  The
module gives the model in the three forms its callers need:

- :func:`elastic_torques`: the couples of a :class:`~ds2f_opt.Rod` (nodes and frames).
- :func:`cable_joint_moments`, :func:`cable_moment_jacobians`: the cable joint moments of a
  chain of frames and their derivatives with respect to right increments
  ``R_i <- R_i Exp(δ_i)`` of its two pieces (the forward model, :mod:`ds2f_opt.statics`)::

      ∂m_j/∂δ_j = R_{j-1} K_j J_r⁻¹(ω_j),   ∂m_j/∂δ_{j-1} = -R_{j-1} ([M_j]× + K_j J_r⁻ᵀ(ω_j)).

- :func:`twist_joints`, :func:`joint_terms`, :func:`couples_at_twist`: the couples of a rod's
  nodes as functions of an unknown twist angle ``ψ_j`` at each joint, with their derivatives
  (the positions-only twist solve, :mod:`ds2f_opt.solvers.twist`; DESIGN.md section 4,
  "Positions only").

Twist angles
------------
Frame ``j`` is the parallel transport ``T_j`` of frame ``j-1`` turned by ``ψ_j`` about the
tangent (:func:`ds2f_opt.rod.zero_twist_frames` with ``twist=ψ``).  In the cable model the
rotation from piece ``j-1`` to piece ``j`` is then ``T_j Rot(t^{j-1}, ψ_j)``, whose rotation
vector ``Ω_j`` has the closed form (unit quaternion ``q = q_T ⊗ q_ψ`` in the basis
``a = t^{j-1}``, ``b = unit(t^{j-1} × t^j)``, ``c = b × a``)::

    w = cos(φ/2) cos(ψ/2),   v = (cos(φ/2) sin(ψ/2), sin(φ/2) cos(ψ/2), sin(φ/2) sin(ψ/2)),
    Ω_j = 2 atan2(|v|, w) v / |v|,

``φ_j`` the turning angle, and the joint moment is ``m_j = [a b c] K_j Ω_j``: it depends on
``ψ_j`` alone (the bending stiffness is isotropic, so the cumulative twist before joint ``j``
drops out).  In the DER model the twist part is linear in ``ψ_j`` and the bending part does
not depend on it.  The derivatives ``dP/dψ``, ``dQ/dψ`` are analytic.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from ._jit import kernel, readonly
from .rod import FloatArray, Material, Rod, as_float_array, minimal_rotations
from .so3 import (
    _joint_rotvecs,
    cross,
    exp_so3,
    joint_rotation_vectors,
    right_jacobian_inverse,
)

__all__ = [
    "ElasticModel",
    "RestShape",
    "TwistJoints",
    "add_joint_couples",
    "cable_joint_moments",
    "cable_moment_jacobians",
    "couples_at_twist",
    "der_bending_energy",
    "der_energy",
    "elastic_torques",
    "joint_terms",
    "rest_curvature_basis",
    "rest_curvature_modes",
    "rest_from_rotations",
    "rest_shape",
    "twist_joints",
]

ElasticModel = Literal["cable", "der"]
_MODELS = ("cable", "der")

#: Below this |v| (sine of half the joint rotation) the series forms of atan2(s, w)/s are used.
_SERIES_S = 1e-2


def add_joint_couples(couples: FloatArray, on_prev: FloatArray, on_next: FloatArray) -> None:
    """Add joint contributions to piece couples in place: joint ``j`` adds ``on_prev[j-1]`` to
    ``couples[j-1]`` and ``on_next[j-1]`` to ``couples[j]``.

    Parameters
    ----------
    couples : ndarray, shape (n, 3)
        N·m, modified.
    on_prev, on_next : ndarray, shape (n-1, 3)
        N·m.
    """
    couples[:-1] += on_prev
    couples[1:] += on_next


# --------------------------------------------------------------------------------------------
# Rest shape
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class RestShape:
    """The unloaded wire, as the elastic model uses it (built by :func:`rest_shape`).

    Attributes
    ----------
    nodes : ndarray, shape (n+1, 3)
        Rest nodes (m), in the placement they were given in.
    frames : ndarray, shape (n, 3, 3)
        Material frames at rest in that placement: the given ones, else the zero-twist frames
        of the rest nodes (:func:`rest_shape`).
    rotations : ndarray, shape (n-1, 3)
        ``ω^rest_j = Log(S_{j-1}ᵀ S_j)`` (rad), in the frame of piece ``j-1``: the cable
        model's rest joint rotation vectors (twist component zero unless frames were given).
    frames_given : bool
        Whether the rest frames were given (a rest twist); else the rest twist is zero.
    """

    nodes: FloatArray
    frames: FloatArray
    rotations: FloatArray
    frames_given: bool

    @property
    def n(self) -> int:
        return self.frames.shape[0]


def rest_shape(rest: RestShape | Rod | ArrayLike, rod: Rod | None = None) -> RestShape:
    """Validate a rest shape and fix its material frames.

    Parameters
    ----------
    rest : Rod or array_like, shape (n+1, 3)
        The unloaded wire's nodes (m) in any rigid placement, with the pieces of ``rod``; a
        :class:`~ds2f_opt.Rod` with frames also gives the rest twist and the material roll.
        A :class:`RestShape` is returned unchanged (after the shape check).
    rod : Rod, optional
        The observed rod: the rest shape must have its pieces.

    Without rest frames the rest twist is zero and the material frames at rest are the
    zero-twist frames of the rest nodes (:func:`~ds2f_opt.zero_twist_frames`): column 2 of
    the first along the binormal ``t^0 × t^1`` of the first joint, as MuJoCo's cable composite
    builds them.  That is intrinsic to the curve (the same in every rigid placement) when the
    first joint is bent; a rest shape straight at its first joint leaves the roll to the
    placement (give frames).  Either way the observed rod's frames (given, or zero-twist for
    positions-only input) are taken as the same material frames.

    Returns
    -------
    RestShape

    Raises
    ------
    ValueError
        Not an (n+1, 3) array of finite reals with ``rod``'s ``n``, or a zero-length piece.
    """
    n = None if rod is None else rod.n
    if isinstance(rest, RestShape):
        if n is not None and rest.n != n:
            raise ValueError(
                f"rest must have shape ({n + 1}, 3) (the rod's {n} pieces), got ({rest.n + 1}, 3)"
            )
        return rest
    if isinstance(rest, Rod):
        nodes, given = rest.nodes, rest.frames_given
    else:
        nodes = as_float_array(rest, "rest")
        given = False
    want = "(n+1, 3), n >= 3" if n is None else f"({n + 1}, 3)"
    if nodes.ndim != 2 or nodes.shape[1] != 3 or (n is not None and nodes.shape[0] != n + 1):
        raise ValueError(f"rest must have shape {want} (the rest nodes), got {nodes.shape}")
    if not isinstance(rest, Rod):
        try:
            rest = Rod(nodes)
        except ValueError as exc:
            raise ValueError(f"rest: {exc}") from exc
    assert isinstance(rest, Rod)
    frames = np.array(rest.frames, dtype=np.float64)
    omega = joint_rotation_vectors(np.ascontiguousarray(frames))
    if not given:
        omega[:, 0] = 0.0  # parallel transport: no twist (exactly)
    nodes = np.array(rest.nodes, dtype=np.float64)
    for a in (nodes, frames, omega):
        a.setflags(write=False)
    return RestShape(nodes, frames, omega, given)


def rest_curvature_basis(lengths: ArrayLike, n_basis: int) -> FloatArray:
    """Smooth rest-curvature basis at the joints: clamped cubic B-splines in arc length.

    A rest curvature ``κ^rest(s) = Σ_b B_b(s) c_b`` (1/m, one such series per bending
    component of the material frame) gives the cable model's rest joint rotation vectors
    ``ω^rest_j = ℓ_{j-1} κ^rest(s_j)`` (the plugin's moment is ``K (ω - ω^rest) / ℓ_{j-1}``,
    so ``ω / ℓ_{j-1}`` is the joint's curvature), ``s_j`` the arc length of node ``j``.

    Parameters
    ----------
    lengths : array_like, shape (n,)
        Piece lengths (m).
    n_basis : int
        Number of B-splines (at least 4: one cubic on the whole wire; more add interior knots,
        spaced evenly in arc length).

    Returns
    -------
    ndarray, shape (n-1, n_basis)
        ``ℓ_{j-1} B_b(s_j)`` (m): the rest angle (rad) of joint ``j`` per unit coefficient.
    """
    from scipy.interpolate import BSpline

    ell = np.asarray(lengths, dtype=np.float64)
    if ell.ndim != 1 or ell.size < 3 or np.any(~(ell > 0)):
        raise ValueError(f"lengths must be positive with shape (n,), n >= 3, got {ell.shape}")
    if int(n_basis) < 4:
        raise ValueError(f"n_basis must be at least 4 (one cubic), got {n_basis}")
    nb = int(n_basis)
    total = float(ell.sum())
    s = np.cumsum(ell)[:-1]  # arc length of joints 1..n-1
    inner = np.linspace(0.0, total, nb - 2)[1:-1]
    knots = np.concatenate([np.zeros(4), inner, np.full(4, total)])
    design = BSpline.design_matrix(np.clip(s, 0.0, total), knots, 3).toarray()
    return design * ell[:-1, None]


def rest_curvature_modes(
    lengths: ArrayLike, correlation_length: float, tol: float = 1e-6
) -> FloatArray:
    """Karhunen-Loève modes of a smooth random rest curvature at the joints.

    The prior of a rest-curvature component: a Gaussian process in arc length with unit
    variance and the squared-exponential covariance ``exp(-(s - s')² / (2 λ²))``
    (``λ = correlation_length``).  Its covariance matrix over the joints, ``K = V Λ Vᵀ``, gives
    the modes ``V_k √Λ_k``: ``κ^rest(s_j) = Σ_k V_jk √Λ_k z_k`` with ``z_k`` standard normal
    has exactly that covariance (modes with ``Λ_k < tol · Λ_max`` dropped).  Kinks and
    features shorter than ``λ`` are improbable under it, which is what keeps a point force
    (a kink in the moment) apart from a rest curvature.

    Parameters
    ----------
    lengths : array_like, shape (n,)
        Piece lengths (m).
    correlation_length : float
        ``λ`` (m), positive.
    tol : float
        Relative eigenvalue cut-off.

    Returns
    -------
    ndarray, shape (n-1, q)
        ``ℓ_{j-1} V_jk √Λ_k`` (m): the rest angle (rad) of joint ``j`` per unit ``z_k`` and
        unit curvature amplitude (1/m), modes in order of decreasing variance.
    """
    ell = np.asarray(lengths, dtype=np.float64)
    if ell.ndim != 1 or ell.size < 3 or np.any(~(ell > 0)):
        raise ValueError(f"lengths must be positive with shape (n,), n >= 3, got {ell.shape}")
    if not correlation_length > 0:
        raise ValueError(f"correlation_length must be positive, got {correlation_length}")
    s = np.cumsum(ell)[:-1]
    cov = np.exp(-0.5 * ((s[:, None] - s[None, :]) / float(correlation_length)) ** 2)
    lam, vec = scipy.linalg.eigh(cov)  # numpy's can stall on its BLAS threads (~30 ms)
    order = np.argsort(lam)[::-1]
    lam, vec = lam[order], vec[:, order]
    keep = lam >= tol * lam[0]
    return vec[:, keep] * np.sqrt(lam[keep])[None, :] * ell[:-1, None]


def rest_from_rotations(
    rotations: ArrayLike, lengths: ArrayLike, frame0: ArrayLike | None = None
) -> RestShape:
    """The rest shape whose material frames have the given joint rotation vectors.

    ``S_0 = frame0``, ``S_j = S_{j-1} Exp(ω^rest_j)``, nodes ``x_0 = 0``,
    ``x_{i+1} = x_i + ℓ_i S_i e_x`` (the inverse of :func:`rest_shape` for the cable model).

    Parameters
    ----------
    rotations : array_like, shape (n-1, 3)
        ``ω^rest_j`` (rad), in the frame of piece ``j-1``.
    lengths : array_like, shape (n,)
        Piece lengths (m).
    frame0 : array_like, shape (3, 3), optional
        Material frame of piece 0 at rest (default the identity).

    Returns
    -------
    RestShape
        With ``frames_given=True`` when a rest twist is present, else False.
    """
    omega = np.asarray(rotations, dtype=np.float64)
    ell = np.asarray(lengths, dtype=np.float64)
    if ell.ndim != 1 or omega.shape != (ell.size - 1, 3):
        raise ValueError(
            f"rotations must have shape (n-1, 3) for lengths of shape (n,), got "
            f"{omega.shape} and {ell.shape}"
        )
    f0 = np.eye(3) if frame0 is None else np.asarray(frame0, dtype=np.float64)
    steps = exp_so3(omega)
    frames = np.empty((ell.size, 3, 3))
    frames[0] = f0
    for j in range(1, ell.size):
        frames[j] = frames[j - 1] @ steps[j - 1]
    nodes = np.zeros((ell.size + 1, 3))
    nodes[1:] = np.cumsum(ell[:, None] * frames[:, :, 0], axis=0)
    given = bool(np.any(omega[:, 0] != 0.0))
    out = omega.copy()
    for a in (nodes, frames, out):
        a.setflags(write=False)
    return RestShape(nodes, frames, out, given)


# --------------------------------------------------------------------------------------------
# Cable model
# --------------------------------------------------------------------------------------------


@kernel
def _joint_moments(
    frames: FloatArray, omega: FloatArray, lengths: FloatArray, twist: float, bend: float
) -> tuple[FloatArray, FloatArray]:
    """Local ``M_j = diag(GJ, EI, EI) ω_j / l_{j-1}`` and world ``R_{j-1} M_j`` moments, both
    (m, 3), of ``m = len(omega)`` joints; ``frames[j]``, ``lengths[j]`` are the previous
    piece's."""
    m = omega.shape[0]
    local = np.empty((m, 3))
    world = np.empty((m, 3))
    for j in range(m):
        inv = 1.0 / lengths[j]
        l0, l1, l2 = twist * omega[j, 0] * inv, bend * omega[j, 1] * inv, bend * omega[j, 2] * inv
        local[j, 0], local[j, 1], local[j, 2] = l0, l1, l2
        f = frames[j]
        for k in range(3):
            world[j, k] = f[k, 0] * l0 + f[k, 1] * l1 + f[k, 2] * l2
    return local, world


def cable_joint_moments(
    frames: FloatArray,
    lengths: FloatArray,
    twist_stiffness: float,
    bend_stiffness: float,
    rest: FloatArray | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Cable joint rotation vectors and moments of a chain of frames.

    Parameters
    ----------
    frames : ndarray, shape (n, 3, 3)
        World-from-piece rotations.
    lengths : ndarray, shape (n,) or (n-1,)
        Piece lengths ``ℓ_i`` (m); joint ``j`` uses ``ℓ_{j-1}``.
    twist_stiffness, bend_stiffness : float
        ``GJ`` and ``EI`` (N·m²).
    rest : ndarray, shape (n-1, 3), optional
        Rest joint rotation vectors ``ω^rest_j`` (rad, :attr:`RestShape.rotations`);
        default zero (straight at rest).

    Returns
    -------
    omega : ndarray, shape (n-1, 3)
        ``ω_j = Log(R_{j-1}ᵀ R_j)`` (rad).
    local : ndarray, shape (n-1, 3)
        ``M_j = K_j (ω_j - ω^rest_j)`` in the frame of piece ``j-1`` (N·m).
    world : ndarray, shape (n-1, 3)
        ``m_j = R_{j-1} M_j`` (N·m).
    """
    f = np.ascontiguousarray(frames, dtype=np.float64)
    omega = joint_rotation_vectors(f)
    local, world = _joint_moments(
        f,
        omega if rest is None else omega - rest,
        np.asarray(lengths, dtype=np.float64),
        float(twist_stiffness),
        float(bend_stiffness),
    )
    return omega, local, world


def cable_moment_jacobians(
    frames: FloatArray,
    omega: FloatArray,
    local: FloatArray,
    lengths: FloatArray,
    twist_stiffness: float,
    bend_stiffness: float,
) -> tuple[FloatArray, FloatArray]:
    """Derivatives of the world joint moments w.r.t. right increments of the two pieces.

    Parameters
    ----------
    frames : ndarray, shape (n, 3, 3)
    omega, local : ndarray, shape (n-1, 3)
        From :func:`cable_joint_moments` (the rest shape, if any, is in ``local``).
    lengths : ndarray, shape (n,) or (n-1,)
        m.
    twist_stiffness, bend_stiffness : float
        N·m².

    Returns
    -------
    left : ndarray, shape (n-1, 3, 3)
        ``∂m_j/∂δ_{j-1} = -R_{j-1} ([M_j]× + K_j J_r⁻ᵀ(ω_j))`` (N·m/rad).
    right : ndarray, shape (n-1, 3, 3)
        ``∂m_j/∂δ_j = R_{j-1} K_j J_r⁻¹(ω_j)`` (N·m/rad).
    """
    return _moment_derivatives(
        frames,
        right_jacobian_inverse(omega),
        local,
        np.asarray(lengths, dtype=np.float64),
        float(twist_stiffness),
        float(bend_stiffness),
    )


@kernel
def _moment_derivatives(
    frames: FloatArray,
    jr: FloatArray,
    local: FloatArray,
    lengths: FloatArray,
    twist: float,
    bend: float,
) -> tuple[FloatArray, FloatArray]:
    """``∂m_j/∂δ_{j-1} = -R_{j-1} ([M_j]× + K_j J_r⁻ᵀ)`` and ``∂m_j/∂δ_j = R_{j-1} K_j J_r⁻¹``
    (m, 3, 3) each of the cable moments (:func:`cable_moment_jacobians`), from ``jr`` =
    ``J_r⁻¹(ω_j)`` (m, 3, 3), the local moments ``M_j`` (m, 3) and ``K_j = diag(GJ, EI, EI) /
    l_{j-1}``."""
    m = jr.shape[0]
    left = np.empty((m, 3, 3))
    right = np.empty((m, 3, 3))
    a = np.empty((3, 3))
    b = np.empty((3, 3))
    for j in range(m):
        k0, k1, k2 = twist / lengths[j], bend / lengths[j], bend / lengths[j]
        m0, m1, m2 = local[j, 0], local[j, 1], local[j, 2]
        for c in range(3):
            a[0, c] = k0 * jr[j, 0, c]
            a[1, c] = k1 * jr[j, 1, c]
            a[2, c] = k2 * jr[j, 2, c]
            b[0, c] = k0 * jr[j, c, 0]
            b[1, c] = k1 * jr[j, c, 1]
            b[2, c] = k2 * jr[j, c, 2]
        # + [M]×
        b[0, 1] += -m2
        b[0, 2] += m1
        b[1, 0] += m2
        b[1, 2] += -m0
        b[2, 0] += -m1
        b[2, 1] += m0
        for r in range(3):
            f0, f1, f2 = frames[j, r, 0], frames[j, r, 1], frames[j, r, 2]
            for c in range(3):
                right[j, r, c] = f0 * a[0, c] + f1 * a[1, c] + f2 * a[2, c]
                left[j, r, c] = -(f0 * b[0, c] + f1 * b[1, c] + f2 * b[2, c])
    return left, right


@kernel
def _couples_from_frames(
    frames: FloatArray, rest: FloatArray, lengths: FloatArray, twist: float, bend: float
) -> FloatArray:
    """Cable couples ``c`` (n, 3) of frames (n, 3, 3): the joint rotation vectors
    (:func:`ds2f_opt.so3.joint_rotation_vectors`) less ``rest`` ((n-1, 3), or (0, 3) for a
    straight rest shape), the joint moments ``m_j`` (:func:`_joint_moments`), ``+`` on piece
    ``j-1`` and ``-`` on piece ``j`` (:func:`add_joint_couples` in one loop)."""
    omega = _joint_rotvecs(frames)
    if rest.shape[0] > 0:
        for j in range(omega.shape[0]):
            for k in range(3):
                omega[j, k] -= rest[j, k]
    _, world = _joint_moments(frames, omega, lengths, twist, bend)
    c = np.zeros((frames.shape[0], 3))
    for j in range(omega.shape[0]):
        for k in range(3):
            c[j, k] += world[j, k]
            c[j + 1, k] -= world[j, k]
    return c


#: The rest rotation vectors of a straight rest shape, as :func:`_couples_from_frames` takes them.
_STRAIGHT = np.zeros((0, 3))
_STRAIGHT.setflags(write=False)


def _cable_couples(rod: Rod, material: Material, rest: RestShape | None = None) -> FloatArray:
    """MuJoCo cable-plugin couples, DESIGN.md section 3: ``M_j = K_j (ω_j - ω^rest_j)``."""
    return _couples_from_frames(
        readonly(rod.frames),
        _STRAIGHT if rest is None else readonly(rest.rotations),
        rod.lengths,
        float(material.twist_stiffness),
        float(material.bend_stiffness),
    )


# --------------------------------------------------------------------------------------------
# DER model
# --------------------------------------------------------------------------------------------


def _curvature_binormals(edges: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``κb_j`` (n-1, 3) and its denominator ``ℓ_{j-1} ℓ_j + e^{j-1}·e^j`` (n-1,) (a fold-back,
    denominator 0, gives a huge finite ``κb``)."""
    e0, e1 = edges[:-1], edges[1:]
    denom = np.linalg.norm(e0, axis=1) * np.linalg.norm(e1, axis=1) + np.einsum("ij,ij->i", e0, e1)
    denom = np.maximum(denom, 1e-300)
    kb = 2.0 * np.cross(e0, e1) / denom[:, None]
    return kb, denom


def der_energy(edges: FloatArray, bend_stiffness: float) -> float:
    """DER bending energy ``Σ_j EI |κb_j|² / (ℓ_{j-1} + ℓ_j)`` of a polyline, J.

    Parameters
    ----------
    edges : ndarray, shape (n, 3)
        ``e^i = x_{i+1} - x_i`` (m).
    bend_stiffness : float
        ``EI`` (N·m²).

    Returns
    -------
    float
    """
    kb, _ = _curvature_binormals(edges)
    ell = np.linalg.norm(edges, axis=1)
    return float(bend_stiffness * np.sum(np.sum(kb**2, axis=1) / (ell[:-1] + ell[1:])))


def der_bending_energy(rod: Rod, material: Material) -> float:
    """DER bending energy ``Σ_j EI |κb_j|² / (l_{j-1} + l_j)`` of a rod in J (Bergou et al.
    2008); :func:`der_energy` of its edges."""
    return der_energy(rod.edges, material.bend_stiffness)


def _der_bending_couples(
    edges: FloatArray, lengths: FloatArray, bend: float, rest_kb: FloatArray | None = None
) -> FloatArray:
    """``c^i = -e^i × ∇_{e^i} E_b`` (n, 3), N·m.

    With ``rest_kb`` (n-1, 3), the rest curvature binormals carried by the current frames of
    the pieces ``j-1`` (world), the energy is ``Σ_j k_j |κb_j - κb^rest_j|²`` and piece ``j-1``
    also receives the couple ``2 k_j κb^rest_j × κb_j`` of the frame that carries them.
    """
    e, ell = edges, lengths
    kb, denom = _curvature_binormals(e)
    e0, e1 = e[:-1], e[1:]
    k = bend / (ell[:-1] + ell[1:])
    v = kb if rest_kb is None else kb - rest_kb  # ∂E/∂κb = 2 k v
    v_u = np.einsum("ij,ij->i", v, np.cross(e0, e1))  # v · (e0 × e1)
    coef = (2.0 * k)[:, None]
    dd0 = (ell[1:] / ell[:-1])[:, None] * e0 + e1  # ∂D/∂e0
    dd1 = (ell[:-1] / ell[1:])[:, None] * e1 + e0  # ∂D/∂e1
    g0 = coef * (2.0 * np.cross(e1, v) / denom[:, None] - (2.0 * v_u / denom**2)[:, None] * dd0)
    g1 = coef * (2.0 * np.cross(v, e0) / denom[:, None] - (2.0 * v_u / denom**2)[:, None] * dd1)
    grad = np.zeros_like(e)
    grad[:-1] += g0
    grad[1:] += g1
    c = -np.cross(e, grad)
    if rest_kb is not None:
        c[:-1] += coef * np.cross(rest_kb, kb)
    return c


def _der_twist_directions(
    tangents: FloatArray, kb: FloatArray, lengths: FloatArray, twist: float
) -> tuple[FloatArray, FloatArray]:
    """Couples per radian of the DER twist ``m_j`` on pieces ``j-1`` and ``j``, (n-1, 3) each.

    ``∂E_t/∂m_j = k_j m_j`` with ``k_j = 2 GJ / (l_{j-1} + l_j)``.  A rotation ``θ a`` of piece
    ``j`` changes ``m_j`` by ``θ a·(t^j + t^j × κb_j / 2)`` (material rotation plus the change
    of the reference frame, Bergou et al. 2008, ``∂m/∂e = κb / (2|e|)``); of piece ``j-1`` by
    ``θ a·(-t^{j-1} + t^{j-1} × κb_j / 2)``.  So joint ``j`` adds ``m_j`` times
    ``-k_j (-t^{j-1} + t^{j-1} × κb_j / 2)`` to ``c^{j-1}`` and ``-k_j (t^j + t^j × κb_j / 2)``
    to ``c^j``.
    """
    t0, t1 = tangents[:-1], tangents[1:]
    k = 2.0 * twist / (lengths[:-1] + lengths[1:])
    d_prev = -k[:, None] * (-t0 + 0.5 * cross(t0, kb))
    d_next = -k[:, None] * (t1 + 0.5 * cross(t1, kb))
    return d_prev, d_next


def _der_twist_angles(rod: Rod) -> FloatArray:
    """``m_j``: angle (rad, (n-1,)) about ``t^j`` from the parallel transport of frame ``j-1``
    (its column 1) to frame ``j``."""
    t = rod.tangents
    frames = rod.frames
    transport = minimal_rotations(t[:-1], t[1:])
    ref = np.einsum("nij,njk->nik", transport, frames[:-1])
    d1_ref, d1 = ref[:, :, 1], frames[1:, :, 1]
    return np.arctan2(
        np.einsum("ij,ij->i", np.cross(d1_ref, d1), t[1:]), np.einsum("ij,ij->i", d1_ref, d1)
    )


def _der_rest_binormals(rod: Rod, rest: RestShape) -> FloatArray:
    """``κb^rest_j`` (n-1, 3) in the world: the rest curvature binormal in the rest frame of
    piece ``j-1``, carried by the current frame of piece ``j-1``."""
    kb_rest, _ = _curvature_binormals(np.diff(rest.nodes, axis=0))
    local = np.einsum("nki,nk->ni", rest.frames[:-1], kb_rest)
    return np.einsum("nij,nj->ni", rod.frames[:-1], local)


def _der_couples(rod: Rod, material: Material, rest: RestShape | None = None) -> FloatArray:
    """DER couples: bending (relative to the rest curvature), plus twist from given frames
    (relative to the rest twist)."""
    if rest is None:
        c = _der_bending_couples(rod.edges, rod.lengths, material.bend_stiffness)
    else:
        c = _der_bending_couples(
            rod.edges, rod.lengths, material.bend_stiffness, _der_rest_binormals(rod, rest)
        )
    if rod.frames_given:
        kb, _ = _curvature_binormals(rod.edges)
        d_prev, d_next = _der_twist_directions(
            rod.tangents, kb, rod.lengths, material.twist_stiffness
        )
        m = _der_twist_angles(rod)
        if rest is not None and rest.frames_given:
            m = m - _der_twist_angles(Rod(rest.nodes, rest.frames))
        add_joint_couples(c, m[:, None] * d_prev, m[:, None] * d_next)
    return c


def elastic_torques(
    rod: Rod,
    material: Material,
    model: ElasticModel = "cable",
    rest: RestShape | Rod | ArrayLike | None = None,
) -> FloatArray:
    """Elastic couple ``c^i`` acting ON each piece from its two joints, world frame.

    Parameters
    ----------
    rod : Rod
        Nodes and frames (zero twist when the rod was built without frames).
    material : Material
    model : {"cable", "der"}
        ``"cable"``: MuJoCo's (<= 3.x) cable plugin — joint moment
        ``M_j = diag(GJ, EI, EI) (ω_j - ω^rest_j) / l_{j-1}``, ``ω_j = Log(R_{j-1}^T R_j)``, in
        the frame of piece ``j-1``, ``c^b = m_{b+1} - m_b``.  ``"der"``: discrete elastic
        rods (Bergou et al. 2008), bending from the curvature binormal ``κb`` relative to the
        rest one, twist from the frames when they were given.
    rest : Rod or array_like, shape (n+1, 3), optional
        The unloaded wire's nodes (m), any rigid placement (:func:`rest_shape`: without rest
        frames the rest twist is zero and the rest frames are the nodes' zero-twist ones).
        ``None``: straight at rest.

    Returns
    -------
    ndarray, shape (n, 3)
        Couples in N·m.
    """
    if not isinstance(rod, Rod):
        raise ValueError(f"rod must be a ds2f_opt.Rod, got {type(rod).__name__}")
    if not isinstance(material, Material):
        raise ValueError(f"material must be a ds2f_opt.Material, got {type(material).__name__}")
    if model not in _MODELS:
        raise ValueError(f"model must be one of {_MODELS}, got {model!r}")
    return couples_of(rod, material, model, None if rest is None else rest_shape(rest, rod))


def couples_of(
    rod: Rod, material: Material, model: ElasticModel, rest: RestShape | None
) -> FloatArray:
    """:func:`elastic_torques` of inputs checked already (a ``model`` of
    ``("cable", "der")``, a :class:`RestShape` of the rod's pieces or ``None``:
    :func:`ds2f_opt.problem.make_problem` and a stream's frames)."""
    if model == "cable":
        return _cable_couples(rod, material, rest)
    return _der_couples(rod, material, rest)


# --------------------------------------------------------------------------------------------
# Couples as functions of the joint twist angles
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TwistJoints:
    """Per-joint geometry and stiffness of a rod's nodes with unknown twist angles.

    Arrays are indexed by ``j - 1`` for the joints ``j = 1 .. n-1``.  Built by
    :func:`twist_joints`.

    Attributes
    ----------
    model : {"cable", "der"}
    basis : ndarray, shape (n-1, 3, 3)
        Columns ``a = t^{j-1}``, ``b = unit(t^{j-1} × t^j)`` (any normal when straight),
        ``c = b × a``.
    cos_half, sin_half : ndarray, shape (n-1,)
        ``cos(φ_j/2)``, ``sin(φ_j/2)`` of the turning angle.
    stiffness : ndarray, shape (n-1,)
        Twist moment per radian of twist at zero twist, N·m/rad (cable ``GJ / ℓ_{j-1}``, DER
        ``2 GJ / (ℓ_{j-1} + ℓ_j)``).
    der_prev, der_next : ndarray, shape (n-1, 3)
        DER only: ``dP/dψ`` and ``dQ/dψ`` (N·m/rad), constant.
    bend, twist_k : float
        ``EI`` and ``GJ`` (N·m²).
    base : ndarray, shape (n, 3)
        Couples that do not depend on ``ψ`` (zero for the cable model, the DER bending couples).
    edges : ndarray, shape (n, 3)
    lengths : ndarray, shape (n,)
    """

    model: str
    basis: FloatArray
    cos_half: FloatArray
    sin_half: FloatArray
    stiffness: FloatArray
    der_prev: FloatArray
    der_next: FloatArray
    bend: float
    twist_k: float
    base: FloatArray
    edges: FloatArray
    lengths: FloatArray

    @property
    def n(self) -> int:
        return self.edges.shape[0]


def twist_joints(
    edges: FloatArray, material: Material, model: ElasticModel, base: FloatArray | None = None
) -> TwistJoints:
    """The joints of a rod's nodes for couples at given twist angles.

    Parameters
    ----------
    edges : ndarray, shape (n, 3)
        ``e^i`` (m).
    material : Material
    model : {"cable", "der"}
    base : ndarray, shape (n, 3), optional
        DER only: the bending couples (default from ``edges``); the cable model has none.

    Returns
    -------
    TwistJoints
    """
    e = np.asarray(edges, dtype=np.float64)
    ell = np.sqrt(np.einsum("ij,ij->i", e, e))
    t = e / ell[:, None]
    t0, t1 = t[:-1], t[1:]
    bn = cross(t0, t1)
    sn = np.sqrt(np.einsum("ij,ij->i", bn, bn))
    cs = np.einsum("ij,ij->i", t0, t1)
    # Any unit normal for (nearly) straight joints; b only matters through sin(φ/2).
    alt = cross(t0, np.where(np.abs(t0[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]]))
    alt /= np.linalg.norm(alt, axis=1, keepdims=True)
    straight = sn < 1e-14
    b = np.where(straight[:, None], alt, bn / np.where(straight, 1.0, sn)[:, None])
    basis = np.stack([t0, b, cross(b, t0)], axis=2)
    phi = np.arctan2(sn, cs)
    ch, sh = np.cos(0.5 * phi), np.sin(0.5 * phi)
    ei, gj = material.bend_stiffness, material.twist_stiffness
    n = e.shape[0]
    if model == "cable":
        zeros = np.zeros((n - 1, 3))
        return TwistJoints(
            "cable",
            basis,
            ch,
            sh,
            gj * (1.0 / ell[:-1]),
            zeros,
            zeros,
            ei,
            gj,
            np.zeros((n, 3)),
            e,
            ell,
        )
    if model == "der":
        kb, _ = _curvature_binormals(e)
        d_prev, d_next = _der_twist_directions(t, kb, ell, gj)
        k = 2.0 * gj / (ell[:-1] + ell[1:])
        c0 = _der_bending_couples(e, ell, ei) if base is None else np.array(base, dtype=np.float64)
        return TwistJoints("der", basis, ch, sh, k, d_prev, d_next, ei, gj, c0, e, ell)
    raise ValueError(f"model must be one of {_MODELS}, got {model!r}")


def _atan_ratio(s: FloatArray, w: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``k = 2 atan2(s, w) / s`` and ``R = (2 w - k) / s²`` for ``s² + w² = 1``, ``w > 0``."""
    small = s < _SERIES_S
    if not small.any():
        k = 2.0 * np.arctan2(s, w) / s
        return k, (2.0 * w - k) / (s * s)
    s_safe = np.where(small, 1.0, s)
    k_direct = 2.0 * np.arctan2(s, w) / s_safe
    r_direct = (2.0 * w - k_direct) / s_safe**2
    # Series: atan(x)/x = Σ (-1)^m x^{2m} / (2m+1), x = s / w.
    x2 = (s / w) ** 2
    ser = 1.0 - x2 / 3.0 + x2**2 / 5.0 - x2**3 / 7.0 + x2**4 / 9.0
    k_series = 2.0 / w * ser
    # (2w - k)/s² = -2/w + (2/w) Σ_{m>=1} (-1)^{m+1} s^{2m-2} / (w^{2m} (2m+1))
    w2 = w * w
    r_series = -2.0 / w + 2.0 / w * (
        1.0 / (3.0 * w2) - x2 / (5.0 * w2) + x2**2 / (7.0 * w2) - x2**3 / (9.0 * w2)
    )
    return np.where(small, k_series, k_direct), np.where(small, r_series, r_direct)


def joint_terms(
    joints: TwistJoints, index: np.ndarray, psi: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Contributions of joints to the couples of their two pieces, and their ψ-derivatives.

    Parameters
    ----------
    joints : TwistJoints
    index : ndarray of int, shape (...)
        Joint indices in ``1 .. n-1``.
    psi : ndarray, shape (...)
        Twist angles (rad) at those joints.

    Returns
    -------
    P, Q, dP, dQ : ndarray, shape (..., 3)
        Joint ``j`` adds ``P`` to ``c^{j-1}`` and ``Q`` to ``c^j`` (N·m); ``dP = ∂P/∂ψ`` and
        ``dQ = ∂Q/∂ψ`` (N·m/rad).
    """
    idx = np.asarray(index) - 1
    if joints.model == "der":
        dp, dq = joints.der_prev[idx], joints.der_next[idx]
        return psi[..., None] * dp, psi[..., None] * dq, dp, dq
    shape = idx.shape
    idx = idx.ravel()
    half = 0.5 * np.asarray(psi, dtype=np.float64).ravel()
    ch, sh = joints.cos_half[idx], joints.sin_half[idx]
    cp, sp = np.cos(half), np.sin(half)
    w = ch * cp
    va, vb, vc = ch * sp, sh * cp, sh * sp
    s = np.sqrt(va * va + sh * sh)
    k, ratio = _atan_ratio(s, w)
    # Ω = k v and its derivative with respect to ψ.
    dw = -0.5 * ch * sp
    dk = 0.5 * ch * ch * sp * cp * ratio - 2.0 * dw
    omega = np.empty((2 * idx.size, 3))
    omega[: idx.size, 0], omega[: idx.size, 1], omega[: idx.size, 2] = k * va, k * vb, k * vc
    d = omega[idx.size :]
    d[:, 0] = dk * va + k * (0.5 * ch * cp)
    d[:, 1] = dk * vb + k * (-0.5 * sh * sp)
    d[:, 2] = dk * vc + k * (0.5 * sh * cp)
    basis = joints.basis[np.concatenate([idx, idx])]
    lengths = joints.lengths[np.concatenate([idx, idx])]
    _, world = _joint_moments(basis, omega, lengths, joints.twist_k, joints.bend)
    m = world[: idx.size].reshape(*shape, 3)
    dm = world[idx.size :].reshape(*shape, 3)
    return m, -m, dm, -dm


def couples_at_twist(joints: TwistJoints, psi: FloatArray) -> FloatArray:
    """Model couples (n, 3), N·m, with the twist angles ``psi`` (rad, (n-1,)) at the joints."""
    n = joints.n
    p, q, _, _ = joint_terms(joints, np.arange(1, n), psi)
    c = joints.base.copy()
    add_joint_couples(c, p, q)
    return c
