"""The discretised rod: nodes, pieces, material frames and material constants.

Conventions (DESIGN.md section 2): nodes ``x_0 .. x_n`` have shape ``(n+1, 3)``; piece ``i``
(``i = 0 .. n-1``) is the edge ``e^i = x_{i+1} - x_i`` with length ``l_i`` and unit tangent
``t^i``; joint ``j = 1 .. n-1`` sits at node ``x_j`` between pieces ``j-1`` and ``j``.
Frames are world-from-piece rotation matrices of shape ``(n, 3, 3)`` whose column 0 is the
piece tangent (MuJoCo's cable body frame).  All quantities are SI.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "Material",
    "Rod",
    "frames_from_quaternions",
    "minimal_rotations",
    "zero_twist_frames",
]

FloatArray = NDArray[np.float64]

#: Frames whose columns are orthonormal to this tolerance are accepted (and re-orthonormalised).
_ORTHO_TOL = 1e-5
#: A frame whose column 0 is within this angle (rad) of the tangent is corrected by the minimal
#: rotation (a shearable simulator such as a Cosserat rod gives small misalignments); beyond it
#: the frames are rejected.
_MAX_FRAME_MISALIGNMENT = 0.2
#: Node coordinates beyond this (m) are rejected: far outside any physical wire, and where the
#: products of lengths in the couples (up to l^4) would overflow double precision.
MAX_COORDINATE = 1e9
#: Pieces shorter than this (m) are rejected (besides pieces shorter than 1e-9 of the longest):
#: powers of the length (down to l^4) must stay representable.
MIN_PIECE_LENGTH = 1e-12
#: Material constants, gravity and given couples beyond this (SI) are rejected: far beyond any
#: physical wire, and where products in the couples and the least squares would overflow.
MAX_MAGNITUDE = 1e50


def as_float_array(value: ArrayLike, name: str) -> FloatArray:
    try:
        raw = np.asarray(value)
        complex_input = raw.dtype.kind == "c"
        arr = None if complex_input else np.array(raw, dtype=np.float64, copy=True)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name} must be a numeric array, got {type(value).__name__}") from exc
    if arr is None:
        raise ValueError(f"{name} must be real, got complex values")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite (no NaN or inf)")
    return arr


def _check_scalar(value: Any, name: str, *, positive: bool, allow_zero: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    if abs(v) > MAX_MAGNITUDE:
        raise ValueError(f"{name} must be at most {MAX_MAGNITUDE:g} (SI units), got {v:.3g}")
    if positive and (v < 0 or (v == 0 and not allow_zero)):
        expected = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be {expected}, got {v}")
    return v


@dataclass(frozen=True)
class Material:
    """Elastic and inertial constants of a rod with a straight rest shape.

    Parameters
    ----------
    bend_stiffness : float
        Bending stiffness ``EI`` in N·m² (> 0).
    twist_stiffness : float
        Torsional stiffness ``GJ`` in N·m² (> 0).
    mass_per_length : float
        Linear density in kg/m (>= 0); the weight of piece ``i`` is
        ``mass_per_length * l_i * g``.
    """

    bend_stiffness: float
    twist_stiffness: float
    mass_per_length: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(
            self,
            "bend_stiffness",
            _check_scalar(self.bend_stiffness, "bend_stiffness", positive=True),
        )
        object.__setattr__(
            self,
            "twist_stiffness",
            _check_scalar(self.twist_stiffness, "twist_stiffness", positive=True),
        )
        object.__setattr__(
            self,
            "mass_per_length",
            _check_scalar(self.mass_per_length, "mass_per_length", positive=True, allow_zero=True),
        )

    @classmethod
    def round(
        cls, radius: float, youngs_modulus: float, shear_modulus: float, density: float = 0.0
    ) -> Material:
        """Material of a solid round section.

        ``I = π r⁴ / 4`` and ``J = π r⁴ / 2``, so ``EI = E π r⁴ / 4``, ``GJ = G π r⁴ / 2`` and
        ``mass_per_length = ρ π r²`` (MuJoCo's cable plugin: config ``bend`` is ``E`` and
        ``twist`` is ``G``).

        Parameters
        ----------
        radius : float
            Section radius in m (> 0).
        youngs_modulus : float
            ``E`` in Pa (> 0).
        shear_modulus : float
            ``G`` in Pa (> 0).
        density : float
            ``ρ`` in kg/m³ (>= 0).
        """
        r = _check_scalar(radius, "radius", positive=True)
        e_mod = _check_scalar(youngs_modulus, "youngs_modulus", positive=True)
        g_mod = _check_scalar(shear_modulus, "shear_modulus", positive=True)
        rho = _check_scalar(density, "density", positive=True, allow_zero=True)
        second_moment = math.pi * r**4 / 4.0
        return cls(
            bend_stiffness=e_mod * second_moment,
            twist_stiffness=g_mod * 2.0 * second_moment,
            mass_per_length=rho * math.pi * r**2,
        )

    def scaled(self, k: float) -> Material:
        """The same material with both stiffnesses multiplied by ``k`` (mass unchanged)."""
        k = _check_scalar(k, "k", positive=True)
        return Material(self.bend_stiffness * k, self.twist_stiffness * k, self.mass_per_length)


def minimal_rotations(a: FloatArray, b: FloatArray) -> FloatArray:
    """Minimal rotations taking unit vectors ``a`` onto unit vectors ``b``.

    Parameters
    ----------
    a, b : ndarray, shape (m, 3)
        Unit vectors; ``a[k]`` and ``b[k]`` must not be antiparallel.

    Returns
    -------
    ndarray, shape (m, 3, 3)
        ``R[k] @ a[k] == b[k]``, rotation about ``a × b`` (parallel transport).
    """
    v = np.cross(a, b)
    c = np.einsum("ij,ij->i", a, b)
    if np.any(c <= -1.0 + 1e-12):
        k = int(np.argmin(c))
        raise ValueError(f"cannot transport a frame between antiparallel directions (index {k})")
    # Rodrigues' formula with a unit axis and a consistent angle: orthonormal to rounding even
    # near a half turn, where I + [v]_x + [v]_x^2 / (1 + c) loses ~eps / (1 + c).
    s = np.linalg.norm(v, axis=1)
    k = np.divide(v, s[:, None], out=np.zeros_like(v), where=s[:, None] > 0)
    angle = np.arctan2(s, c)
    kx = np.zeros((a.shape[0], 3, 3))
    kx[:, 0, 1], kx[:, 0, 2] = -k[:, 2], k[:, 1]
    kx[:, 1, 0], kx[:, 1, 2] = k[:, 2], -k[:, 0]
    kx[:, 2, 0], kx[:, 2, 1] = -k[:, 1], k[:, 0]
    sin = np.sin(angle)[:, None, None]
    one_minus_cos = (2.0 * np.sin(0.5 * angle) ** 2)[:, None, None]
    return np.eye(3)[None] + sin * kx + one_minus_cos * (kx @ kx)


def _default_first_frame(t0: FloatArray, t1: FloatArray | None = None) -> FloatArray:
    """MuJoCo's first cable-composite frame: column 0 = ``t0``, column 2 = unit(``t0 × t1``).

    This is the frame MuJoCo (3.x ``<composite type="cable">``) gives the first piece of a
    vertex list (checked in ``tests/test_sim.py``), so ``Rod(nodes)`` frames equal MuJoCo's
    initial frames.  For a straight start (``t0 ∥ t1``, or no ``t1``) MuJoCo's choice, also
    matched: the minimal rotation taking world x to ``t0`` when ``t0_x > 0``, else that of
    ``-x`` composed with a half turn about z (``R_z(π) · minrot(x → R_z(π)ᵀ t0)``).
    """
    if t1 is not None:
        b = np.cross(t0, t1)
        nb = float(np.linalg.norm(b))
        if nb > 1e-10:
            # Orthogonalise against t0 first: for a nearly straight joint the rounding of the
            # small cross product would otherwise leave the frame non-orthonormal.
            b = b - np.dot(b, t0) * t0
            b = b / np.linalg.norm(b)
            return np.column_stack([t0, np.cross(b, t0), b])
    x_axis = np.array([[1.0, 0.0, 0.0]])
    if t0[0] > 0.0:
        return minimal_rotations(x_axis, t0[None])[0]
    half_turn = np.diag([-1.0, -1.0, 1.0])
    return half_turn @ minimal_rotations(x_axis, (half_turn @ t0)[None])[0]


def zero_twist_frames(
    nodes: ArrayLike, first_frame: ArrayLike | None = None, twist: ArrayLike | None = None
) -> FloatArray:
    """Frames parallel-transported along the rod from piece 0 (zero twist), optionally twisted.

    Parameters
    ----------
    nodes : array_like, shape (n+1, 3)
        Node positions in m.
    first_frame : array_like, shape (3, 3), optional
        Frame of piece 0 (column 0 must be its tangent).  By default MuJoCo's choice for a
        cable composite: column 2 along ``t^0 × t^1`` (see ``_default_first_frame``).  The
        elastic couples of a zero twist rod do not depend on this choice.
    twist : array_like, shape (n-1,), optional
        Twist angle (rad) at each joint ``j = 1 .. n-1``: frame ``j`` is the parallel transport
        of frame ``j-1`` turned by ``twist[j-1]`` about the tangent ``t^j``.

    Returns
    -------
    ndarray, shape (n, 3, 3)
        World-from-piece rotations with column 0 = ``t^i``.
    """
    x = np.asarray(nodes, dtype=np.float64)
    e = np.diff(x, axis=0)
    t = e / np.linalg.norm(e, axis=1, keepdims=True)
    n = t.shape[0]
    frames = np.empty((n, 3, 3))
    if first_frame is None:
        frames[0] = _default_first_frame(t[0], t[1] if n > 1 else None)
    else:
        frames[0] = np.asarray(first_frame, dtype=np.float64)
    if n > 1:
        transport = minimal_rotations(t[:-1], t[1:])
        if twist is not None:
            psi = np.asarray(twist, dtype=np.float64)
            if psi.shape != (n - 1,):
                raise ValueError(f"twist must have shape ({n - 1},), got {psi.shape}")
            c, s_ = np.cos(psi), np.sin(psi)
            rx = np.zeros((n - 1, 3, 3))
            rx[:, 0, 0] = 1.0
            rx[:, 1, 1], rx[:, 1, 2] = c, -s_
            rx[:, 2, 1], rx[:, 2, 2] = s_, c
        for i in range(1, n):
            frames[i] = transport[i - 1] @ frames[i - 1]
            if twist is not None:
                frames[i] = frames[i] @ rx[i - 1]
    return frames


def frames_from_quaternions(quats: ArrayLike) -> FloatArray:
    """World-from-body rotation matrices from MuJoCo quaternions ``(w, x, y, z)``.

    Parameters
    ----------
    quats : array_like, shape (n, 4)
        Body orientations (``data.xquat`` rows), any non-zero norm.

    Returns
    -------
    ndarray, shape (n, 3, 3)
    """
    q = as_float_array(quats, "quats")
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"quats must have shape (n, 4), got {q.shape}")
    # Scale by the largest component first so that huge or tiny quaternions do not overflow.
    peak = np.abs(q).max(axis=1, keepdims=True)
    if np.any(peak == 0):
        raise ValueError("quats must be non-zero")
    q = q / peak
    norm = np.linalg.norm(q, axis=1)
    w, x, y, z = (q / norm[:, None]).T
    r = np.empty((q.shape[0], 3, 3))
    r[:, 0, 0] = 1 - 2 * (y * y + z * z)
    r[:, 0, 1] = 2 * (x * y - w * z)
    r[:, 0, 2] = 2 * (x * z + w * y)
    r[:, 1, 0] = 2 * (x * y + w * z)
    r[:, 1, 1] = 1 - 2 * (x * x + z * z)
    r[:, 1, 2] = 2 * (y * z - w * x)
    r[:, 2, 0] = 2 * (x * z - w * y)
    r[:, 2, 1] = 2 * (y * z + w * x)
    r[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return r


def _validated_frames(frames: ArrayLike, tangents: FloatArray) -> FloatArray:
    n = tangents.shape[0]
    f = as_float_array(frames, "frames")
    if f.shape != (n, 3, 3):
        raise ValueError(f"frames must have shape ({n}, 3, 3) for {n} pieces, got {f.shape}")
    gram = np.einsum("nki,nkj->nij", f, f)
    err = np.abs(gram - np.eye(3)).max(axis=(1, 2))
    if np.any(err > _ORTHO_TOL):
        k = int(np.argmax(err))
        raise ValueError(
            "frames must be rotation matrices (orthonormal columns); "
            f"frame {k} deviates by {err[k]:.3g}"
        )
    if np.any(np.linalg.det(f) < 0):
        k = int(np.argmin(np.linalg.det(f)))
        raise ValueError(f"frames must be proper rotations (det = +1); frame {k} has det = -1")
    # Re-orthonormalise (polar factor) so downstream logs are exact.
    u, _, vt = np.linalg.svd(f)
    f = u @ vt
    cos = np.clip(np.einsum("ni,ni->n", f[:, :, 0], tangents), -1.0, 1.0)
    angle = np.arccos(cos)
    if np.any(angle > _MAX_FRAME_MISALIGNMENT):
        k = int(np.argmax(angle))
        raise ValueError(
            f"frame column 0 must be the piece tangent; frame {k} is {angle[k]:.3g} rad from it "
            f"(at most {_MAX_FRAME_MISALIGNMENT} rad is corrected)"
        )
    # Correct small misalignments (shearable simulators) by the minimal rotation.
    fix = minimal_rotations(f[:, :, 0], tangents)
    return fix @ f


@dataclass(frozen=True, eq=False)
class Rod:
    """A discretised rod: ``n + 1`` nodes, ``n`` pieces and their material frames.

    Parameters
    ----------
    nodes : array_like, shape (n+1, 3)
        Node positions in m, ``n >= 3``; no zero-length piece.
    frames : array_like, shape (n, 3, 3), optional
        World-from-piece rotations, column 0 along the piece.  ``None`` means zero twist:
        frames parallel-transported from piece 0 (all a camera can assume).  Frames whose first
        column is slightly off the tangent are corrected by the minimal rotation.

    Attributes
    ----------
    nodes : ndarray, shape (n+1, 3)
    frames : ndarray, shape (n, 3, 3)
    frames_given : bool
        Whether the frames came from the caller (twist known) or were built with zero twist.
    """

    nodes: FloatArray
    frames: FloatArray = field(repr=False)
    frames_given: bool = False

    def __init__(self, nodes: ArrayLike, frames: ArrayLike | None = None) -> None:
        x = as_float_array(nodes, "nodes")
        if x.ndim != 2 or x.shape[1] != 3:
            raise ValueError(f"nodes must have shape (n+1, 3), got {x.shape}")
        if x.shape[0] < 4:
            raise ValueError(
                f"a rod needs at least 3 pieces (4 nodes), got {max(x.shape[0] - 1, 0)} pieces"
            )
        extent = float(np.abs(x).max())
        if extent > MAX_COORDINATE:
            raise ValueError(
                f"node coordinates must be within ±{MAX_COORDINATE:g} m (SI units), "
                f"got {extent:.3g} m"
            )
        e = np.diff(x, axis=0)
        lengths = np.linalg.norm(e, axis=1)
        scale = float(lengths.max())
        if scale <= 0 or np.any(lengths <= np.maximum(1e-9 * scale, MIN_PIECE_LENGTH)):
            k = int(np.argmin(lengths))
            raise ValueError(
                f"pieces must have non-zero length (at least {MIN_PIECE_LENGTH:g} m and 1e-9 of "
                f"the longest); piece {k} has length {lengths[k]:.3g} m"
            )
        t = e / lengths[:, None]
        cos = np.einsum("ij,ij->i", t[:-1], t[1:])
        if np.any(cos <= -1.0 + 1e-9):
            k = int(np.argmin(cos))
            raise ValueError(f"the rod folds back on itself at node {k + 1} (turning angle π)")
        if frames is None:
            f = zero_twist_frames(x)
            given = False
        else:
            f = _validated_frames(frames, t)
            given = True
        # Geometry is computed once (the rod is immutable) and shared as read-only arrays.
        for arr in (x, f, e, lengths, t):
            arr.setflags(write=False)
        object.__setattr__(self, "nodes", x)
        object.__setattr__(self, "frames", f)
        object.__setattr__(self, "frames_given", given)
        object.__setattr__(self, "_edges", e)
        object.__setattr__(self, "_lengths", lengths)
        object.__setattr__(self, "_tangents", t)

    # --- geometry -----------------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of pieces."""
        return self.nodes.shape[0] - 1

    @property
    def edges(self) -> FloatArray:
        """Edge vectors ``e^i``, shape (n, 3), m (read-only, computed once)."""
        return self._edges

    @property
    def lengths(self) -> FloatArray:
        """Piece lengths ``l_i``, shape (n,), m (read-only, computed once)."""
        return self._lengths

    @property
    def tangents(self) -> FloatArray:
        """Unit tangents ``t^i``, shape (n, 3) (read-only, computed once)."""
        return self._tangents

    @property
    def centres(self) -> FloatArray:
        """Piece midpoints ``(x_i + x_{i+1}) / 2``, shape (n, 3), m."""
        return 0.5 * (self.nodes[:-1] + self.nodes[1:])

    @property
    def arc_length(self) -> FloatArray:
        """Arc length at each node, shape (n+1,), m (0 at ``x_0``)."""
        return np.concatenate([[0.0], np.cumsum(self.lengths)])

    def turning_angles(self) -> FloatArray:
        """Turning angle at each joint ``j = 1 .. n-1``, shape (n-1,), rad."""
        t = self.tangents
        cos = np.clip(np.einsum("ij,ij->i", t[:-1], t[1:]), -1.0, 1.0)
        return np.arccos(cos)

    # --- derived rods ------------------------------------------------------------------
    def with_frames(self, frames: ArrayLike | None) -> Rod:
        """The same nodes with other frames (``None``: zero twist)."""
        return Rod(self.nodes, frames)

    def reversed(self) -> Rod:
        """The same rod with its node order reversed.

        Piece ``i`` becomes piece ``n-1-i``; given frames are turned by π about their normal
        axis 2 so that column 0 follows the new direction (``[-d0, -d1, d2]``).
        """
        nodes = self.nodes[::-1]
        if not self.frames_given:
            return Rod(nodes)
        f = self.frames[::-1].copy()
        f[:, :, 0] *= -1.0
        f[:, :, 1] *= -1.0
        return Rod(nodes, f)

    def transformed(self, rotation: ArrayLike, translation: ArrayLike = (0.0, 0.0, 0.0)) -> Rod:
        """The rod moved rigidly: ``x -> R x + p`` (frames rotate with it)."""
        r = as_float_array(rotation, "rotation")
        p = as_float_array(translation, "translation")
        if r.shape != (3, 3) or p.shape != (3,):
            raise ValueError(
                f"rotation must be (3, 3) and translation (3,), got {r.shape}, {p.shape}"
            )
        nodes = self.nodes @ r.T + p
        if not self.frames_given:
            return Rod(nodes)
        return Rod(nodes, r[None] @ self.frames)

    def __repr__(self) -> str:
        return (
            f"Rod(n={self.n}, length={float(self.lengths.sum()):.4g} m, "
            f"frames={'given' if self.frames_given else 'zero-twist'})"
        )
