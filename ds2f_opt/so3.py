"""Rotations: skew matrices, ``Exp`` and ``Log`` of rotation vectors, joint rotation vectors.

The one place of the SO(3) algebra the elastic model (:mod:`ds2f_opt.elastic`), the forward
model (:mod:`ds2f_opt.statics`) and the solvers use.  A rotation vector ``v = θ a`` (unit axis
``a``, angle ``θ`` in rad) and its rotation matrix are related by Rodrigues' formula::

    Exp(v) = I + (sin θ / θ) [v]× + ((1 - cos θ) / θ²) [v]×²,   [v]× u = v × u,

and ``Log`` is its inverse with the angle in ``[0, π]``.  The joints of a chain of frames
``R_0 .. R_{n-1}`` (world from piece, DESIGN.md section 2) have the rotation vectors
``ω_j = Log(R_{j-1}ᵀ R_j)`` in the frame of piece ``j-1`` (DESIGN.md section 3: ``ω_x`` is
twist, ``ω_y, ω_z`` bending).  Increments act on the right, ``R <- R Exp(δ)``; to first order
``Log(Exp(w) Exp(δ)) = w + J_r⁻¹(w) δ`` with the inverse right Jacobian
(:func:`right_jacobian_inverse`) and ``Log(Exp(δ) Exp(w)) = w + J_r⁻ᵀ(w) δ``.

``Exp`` and ``Log`` are compiled kernels (:mod:`ds2f_opt._jit`); the rest is numpy.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._jit import kernel, readonly
from .rod import FloatArray

__all__ = [
    "cross",
    "exp_so3",
    "joint_rotation_vectors",
    "log_so3",
    "right_jacobian_inverse",
    "skew",
]

#: Below this angle (rad) ``Exp`` and ``J_r⁻¹`` use their Taylor series.
_SERIES_ANGLE = 1e-4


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
    """``a × b = [a]_× b`` over the last axis (size 3), broadcasting; ``np.cross`` without its
    overhead.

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
def _series_rows(v: FloatArray, jacobian: bool) -> FloatArray:
    """``a [v]× + b v vᵀ + (1 - b θ²) I`` (m, 3, 3) for rotation vectors ``v`` (m, 3).

    ``Exp`` (:func:`exp_so3`): ``a = sin θ / θ``, ``b = (1 - cos θ) / θ²``.  ``J_r⁻¹``
    (``jacobian``, :func:`right_jacobian_inverse`): ``a = 1/2``,
    ``b = 1/θ² - (1 + cos θ)/(2 θ sin θ)``.  Taylor series below 1e-4 rad.
    """
    m = v.shape[0]
    out = np.empty((m, 3, 3))
    for j in range(m):
        x, y, z = v[j, 0], v[j, 1], v[j, 2]
        th2 = x * x + y * y + z * z
        th = math.sqrt(th2)
        small = th < _SERIES_ANGLE
        if jacobian:
            a = 0.5
            if small:
                b = 1.0 / 12.0 + th2 / 720.0
            else:
                b = 1.0 / (th * th) - (1.0 + math.cos(th)) / (2.0 * th * math.sin(th))
        elif small:
            a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
        else:
            a, b = math.sin(th) / th, (1.0 - math.cos(th)) / (th * th)
        for i in range(3):
            for k in range(3):
                out[j, i, k] = b * (v[j, i] * v[j, k])
        d = 1.0 - b * th2
        ax, ay, az = x * a, y * a, z * a
        out[j, 0, 0] += d
        out[j, 1, 1] += d
        out[j, 2, 2] += d
        out[j, 0, 1] -= az
        out[j, 1, 0] += az
        out[j, 0, 2] += ay
        out[j, 2, 0] -= ay
        out[j, 1, 2] -= ax
        out[j, 2, 1] += ax
    return out


def exp_so3(v: ArrayLike) -> FloatArray:
    """Rotation matrices ``Exp(v)`` of rotation vectors (Rodrigues' formula).

    ``Exp(v) = I + a [v]× + b [v]×²`` with ``a = sin θ / θ``, ``b = (1 - cos θ) / θ²`` and
    ``[v]×² = v vᵀ - θ² I`` (Taylor series below 1e-4 rad).

    Parameters
    ----------
    v : array_like, shape (m, 3) or (3,)
        Rotation vectors (rad).

    Returns
    -------
    ndarray, shape (m, 3, 3)
    """
    return _series_rows(np.ascontiguousarray(np.reshape(v, (-1, 3)), dtype=np.float64), False)


@kernel
def _joint_rotvecs(frames: FloatArray) -> FloatArray:
    """Rotation vectors ``Log(R_{j-1}^T R_j)`` (n-1, 3) of frames (n, 3, 3), angle in [0, π].

    For angles up to about π/2 (``1 + tr`` the largest pivot, the rule for the joints of a
    rod): ``R - Rᵀ = 2 sin θ [a]_×`` gives ``v = 2 sin θ a`` and ``θ = atan2(|v|, tr - 1)``, so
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


def log_so3(r: ArrayLike) -> FloatArray:
    """Rotation vectors ``Log(R)`` of rotation matrices, angle in ``[0, π]``.

    Parameters
    ----------
    r : array_like, shape (m, 3, 3) or (3, 3)

    Returns
    -------
    ndarray, shape (m, 3)
        rad.  At an angle of π the sign of the axis is arbitrary.
    """
    rs = np.reshape(np.asarray(r, dtype=np.float64), (-1, 3, 3))
    # The chain I, R_0, I, R_1, ...: its even joints are Log(Iᵀ R_k).
    chain = np.empty((2 * rs.shape[0], 3, 3))
    chain[0::2] = np.eye(3)
    chain[1::2] = rs
    return _joint_rotvecs(readonly(chain))[0::2]


def joint_rotation_vectors(frames: ArrayLike) -> FloatArray:
    """Rotation vectors ``ω_j = Log(R_{j-1}^T R_j)`` of the joints, in the frame of piece ``j-1``.

    Parameters
    ----------
    frames : array_like, shape (n, 3, 3)

    Returns
    -------
    ndarray, shape (n-1, 3)
        Component 0 is twist, components 1 and 2 bending (rad), angle wrapped to ``(-π, π]``.
    """
    return _joint_rotvecs(readonly(frames))


def right_jacobian_inverse(w: ArrayLike) -> FloatArray:
    """Inverse right Jacobians ``J_r⁻¹(w)``: ``Log(Exp(w) Exp(d)) ≈ w + J_r⁻¹(w) d``.

    ``J_r⁻¹ = I + [w]×/2 + a(θ) [w]×²`` with ``a = 1/θ² - (1 + cos θ)/(2 θ sin θ)`` and
    ``[w]×² = w wᵀ - θ² I`` (Taylor series below 1e-4 rad).  Its transpose is the inverse
    left Jacobian: ``Log(Exp(d) Exp(w)) ≈ w + J_r⁻ᵀ(w) d``.

    Parameters
    ----------
    w : array_like, shape (m, 3)
        Rotation vectors (rad), angles below π.

    Returns
    -------
    ndarray, shape (m, 3, 3)
    """
    return _series_rows(np.ascontiguousarray(np.reshape(w, (-1, 3)), dtype=np.float64), True)
