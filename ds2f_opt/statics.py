"""Static equilibrium shape of the discrete rod (the forward model of ``method="fit"``).

The rod is the chain of rigid pieces of MuJoCo's cable (DESIGN.md sections 2-3): piece ``i``
has the frame ``R_i`` (world from piece, column 0 the tangent), its start node ``x_i`` and the
fixed length ``l_i``, so ``x_{i+1} = x_i + l_i R_i e_x``.  Joint ``j`` (between pieces ``j-1``
and ``j``) carries the cable moment
``m_j = R_{j-1} diag(GJ, EI, EI) (Log(R_{j-1}^T R_j) - ω^rest_j) / l_{j-1}`` (``ω^rest = 0``
for a straight rest shape) and the elastic couple on piece ``i`` is ``c^i = m_{i+1} - m_i``
(the elastic model, :func:`ds2f_opt.elastic.cable_joint_moments`).  Clamp pieces have known
poses.  Every other (free) piece satisfies the moment balance of DESIGN.md section 4
(docs/method.md section 2) about its start node::

    e^i × F^i + (p_i - x_i) × f_i + τ_i + (e^i / 2) × w_i + c^i = 0,   F^{i-1} = F^i + f_i + w_i,

with dead loads ``f_i`` at ``p_i = x_i + r_i e^i`` (``r_i`` the fraction along the piece) and
the weights ``w_i = μ l_i g``.

Collocation, not shooting: the unknowns are the rotations of all free pieces and, for each run
of free pieces between two clamps, the force ``F^b`` on its last piece from the clamp beyond;
the residuals are the moment balances of all free pieces and, per run between two clamps, the
closure ``x_{b+1}(chain) - x_{b+1}(clamp) = 0``.  A run before the first clamp or after the last
one ends free (``F = 0`` beyond a free end), so its forces follow from the loads alone.  The
Jacobian is analytic (:func:`ds2f_opt.elastic.cable_moment_jacobians`, SO(3) right Jacobians
of the joint rotation vectors) and banded apart from the run forces and closures (a band
factorisation plus a small Schur complement); Newton's method with a backtracking line search
and chord steps solves the square system, with load continuation as a fallback.  The same
Jacobian gives the sensitivities of the equilibrium nodes to the loads, the clamps' roll and
the piece length that the fit needs (implicit function theorem: ``dz/dθ = -J⁻¹ ∂r/∂θ`` with
:meth:`StaticRod.factor`, :meth:`~StaticRod.load_jacobian`,
:meth:`~StaticRod.fraction_jacobian`, :meth:`~StaticRod.roll_jacobian`,
:meth:`~StaticRod.scale_jacobian`, and ``dx/dz`` from :meth:`~StaticRod.node_jacobian`).
The residual, the Jacobians, the node chain, the state update and the band LU with its solves
(LAPACK's ``dgbtf2``/``dgbtrs`` order) are compiled kernels (:mod:`ds2f_opt._jit`): at these
sizes numpy's and LAPACK's per-call costs exceeded the arithmetic.

With a straight rest shape the uniform roll of every frame about its own tangent is a symmetry
of the model (the bending stiffness is isotropic), so a positions-only fit needs only the
relative roll of the clamps; a curved rest shape breaks it.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._jit import kernel, readonly
from .elastic import (
    RestShape,
    _joint_moments,
    _moment_derivatives,
    cable_joint_moments,
    cable_moment_jacobians,
    rest_shape,
)
from .linalg import solve_small
from .rod import FloatArray, Material, Rod
from .so3 import _joint_rotvecs, _series_rows, cross, exp_so3, log_so3

__all__ = [
    "ClampPose",
    "Equilibrium",
    "LoadArrays",
    "PointLoad",
    "StaticRod",
    "consecutive_runs",
    "equilibrium",
]

_EX = np.array([1.0, 0.0, 0.0])


#: A chord step (old Jacobian) is kept when it reduces the residual at least this much.
_CHORD_RATE = 0.25
#: Steps of a load or homotopy continuation (:func:`_continuation`) before it gives up.
CONTINUATION_STEPS = 200
#: A continuation whose step has shrunk below this (of the whole path) has stalled.
_CONTINUATION_MIN_STEP = 1e-6


def _trusted_clamp(piece: int, origin: FloatArray, frame: FloatArray) -> ClampPose:
    """A ClampPose without validation (for internal variants of validated poses)."""
    c = object.__new__(ClampPose)
    object.__setattr__(c, "piece", piece)
    object.__setattr__(c, "origin", origin)
    object.__setattr__(c, "frame", frame)
    return c


# --------------------------------------------------------------------------------------------
# Compiled kernels of the residual, the Jacobians and the state update (docs/method.md, fit
# history: the forward model's primitives ran ~100 small numpy calls each).  Each loops over
# the free pieces; ``free`` (nf,) are their indices, ``free_index`` (n,) the inverse map (-1
# on clamp pieces).
# --------------------------------------------------------------------------------------------
@kernel
def _force_terms(
    fcoef: FloatArray,
    f: FloatArray,
    w: FloatArray,
    rf: FloatArray,
    run_map: FloatArray,
    run_forces: FloatArray,
) -> FloatArray:
    """The force terms of the pieces' moment balances, (n, 3): ``F^i + w_i / 2 + Σ r f`` with
    ``F^i = Σ_j fcoef[i, j] (f_j + w_j)`` (contact forces ``f`` and weights ``w``, (n, 3))
    plus the run force of piece ``i``'s inner run, and ``rf`` the loads' ``Σ r f``."""
    n = fcoef.shape[0]
    out = np.empty((n, 3))
    q = np.empty((n, 3))
    for j in range(n):
        for d in range(3):
            q[j, d] = f[j, d] + w[j, d]
    for i in range(n):
        a0, a1, a2 = 0.0, 0.0, 0.0
        for j in range(n):
            c = fcoef[i, j]
            if c != 0.0:
                a0 += c * q[j, 0]
                a1 += c * q[j, 1]
                a2 += c * q[j, 2]
        for k in range(run_map.shape[1]):
            c = run_map[i, k]
            if c != 0.0:
                a0 += c * run_forces[k, 0]
                a1 += c * run_forces[k, 1]
                a2 += c * run_forces[k, 2]
        out[i, 0] = (a0 + 0.5 * w[i, 0]) + rf[i, 0]
        out[i, 1] = (a1 + 0.5 * w[i, 1]) + rf[i, 1]
        out[i, 2] = (a2 + 0.5 * w[i, 2]) + rf[i, 2]
    return out


@kernel
def _chain_nodes(
    frames: FloatArray,
    lengths: FloatArray,
    sign: FloatArray,
    anchor: np.ndarray,
    fixed_x: FloatArray,
    fixed: np.ndarray,
) -> FloatArray:
    """Node positions (n+1, 3): ``x_k = x_anchor[k] + Σ_i sign[k, i] e^i`` with ``e^i = l_i
    R_i e_x``, the clamp pieces' nodes (``fixed``) from ``fixed_x``."""
    nn = sign.shape[0]
    n = frames.shape[0]
    x = np.empty((nn, 3))
    for k in range(nn):
        if fixed[k]:
            x[k, 0], x[k, 1], x[k, 2] = fixed_x[k, 0], fixed_x[k, 1], fixed_x[k, 2]
            continue
        a = anchor[k]
        a0, a1, a2 = 0.0, 0.0, 0.0
        for i in range(n):
            sg = sign[k, i]
            if sg != 0.0:
                ell = lengths[i]
                a0 += sg * (ell * frames[i, 0, 0])
                a1 += sg * (ell * frames[i, 1, 0])
                a2 += sg * (ell * frames[i, 2, 0])
        x[k, 0] = fixed_x[a, 0] + a0
        x[k, 1] = fixed_x[a, 1] + a1
        x[k, 2] = fixed_x[a, 2] + a2
    return x


@kernel
def _balance_rows(
    frames: FloatArray,
    lengths: FloatArray,
    v: FloatArray,
    tau: FloatArray,
    m: FloatArray,
    free: np.ndarray,
    inner_first: np.ndarray,
    inner_last: np.ndarray,
    fixed_x: FloatArray,
    moment_scale: float,
    length_scale: float,
) -> FloatArray:
    """The residual (3 (nf + k),): the free pieces' moment balances ``(e^i × v_i + τ_i +
    m_{i+1} - m_i) / moment_scale`` with ``e^i = l_i R_i e_x``, ``v`` (n, 3) the force terms
    and ``m`` (n-1, 3) the world joint moments (``m[j-1] = m_j``), then per inner run
    ``inner_first[k]..inner_last[k]`` the closure ``(x_a + Σ e^i - x_{b+1}) / length_scale``
    between its clamps' nodes ``fixed_x``."""
    n = frames.shape[0]
    nf = free.shape[0]
    ni = inner_first.shape[0]
    out = np.empty(3 * (nf + ni))
    for r in range(nf):
        i = free[r]
        ell = lengths[i]
        e0, e1, e2 = ell * frames[i, 0, 0], ell * frames[i, 1, 0], ell * frames[i, 2, 0]
        c0 = (e1 * v[i, 2] - e2 * v[i, 1]) + tau[i, 0]
        c1 = (e2 * v[i, 0] - e0 * v[i, 2]) + tau[i, 1]
        c2 = (e0 * v[i, 1] - e1 * v[i, 0]) + tau[i, 2]
        if i < n - 1:
            c0, c1, c2 = c0 + m[i, 0], c1 + m[i, 1], c2 + m[i, 2]
        if i > 0:
            c0, c1, c2 = c0 + -m[i - 1, 0], c1 + -m[i - 1, 1], c2 + -m[i - 1, 2]
        out[3 * r] = c0 / moment_scale
        out[3 * r + 1] = c1 / moment_scale
        out[3 * r + 2] = c2 / moment_scale
    for k in range(ni):
        a, b = inner_first[k], inner_last[k]
        x0, x1, x2 = fixed_x[a, 0], fixed_x[a, 1], fixed_x[a, 2]
        for i in range(a, b + 1):
            ell = lengths[i]
            x0 += ell * frames[i, 0, 0]
            x1 += ell * frames[i, 1, 0]
            x2 += ell * frames[i, 2, 0]
        out[3 * (nf + k)] = (x0 - fixed_x[b + 1, 0]) / length_scale
        out[3 * (nf + k) + 1] = (x1 - fixed_x[b + 1, 1]) / length_scale
        out[3 * (nf + k) + 2] = (x2 - fixed_x[b + 1, 2]) / length_scale
    return out


@kernel
def _balance_jacobian(
    frames: FloatArray,
    lengths: FloatArray,
    v: FloatArray,
    left: FloatArray,
    right: FloatArray,
    free: np.ndarray,
    free_index: np.ndarray,
    inner_first: np.ndarray,
    inner_last: np.ndarray,
    moment_scale: float,
    force_scale: float,
    length_scale: float,
) -> FloatArray:
    """The forward Jacobian (:meth:`StaticRod.jacobian`), shape (3 (nf + k), 3 (nf + k)) for
    ``k`` inner runs ``inner_first[r]..inner_last[r]``: moment rows against the rotation
    increments (``l_i [v_i]× R_i [e_x]×`` and the joints' ``left``/``right`` (n-1, 3, 3)
    derivatives), against the run forces, and the closure rows."""
    n = frames.shape[0]
    nf = free.shape[0]
    ni = inner_first.shape[0]
    size = 3 * (nf + ni)
    jac = np.zeros((size, size))
    s = np.empty((3, 3))  # R_i [e_x]×: columns 0, R_i[:, 2], -R_i[:, 1]
    for r in range(nf):
        i = free[r]
        ell = lengths[i]
        v0, v1, v2 = v[i, 0], v[i, 1], v[i, 2]
        for a in range(3):
            s[a, 0] = 0.0
            s[a, 1] = frames[i, a, 2]
            s[a, 2] = -frames[i, a, 1]
        for c in range(3):
            # [v]× s[:, c]
            d0 = -v2 * s[1, c] + v1 * s[2, c]
            d1 = v2 * s[0, c] - v0 * s[2, c]
            d2 = -v1 * s[0, c] + v0 * s[1, c]
            col = 3 * r + c
            jac[3 * r, col] = ell * d0
            jac[3 * r + 1, col] = ell * d1
            jac[3 * r + 2, col] = ell * d2
        for a in range(3):
            for c in range(3):
                x = jac[3 * r + a, 3 * r + c]
                if i < n - 1:
                    x += left[i, a, c]
                if i > 0:
                    x -= right[i - 1, a, c]
                jac[3 * r + a, 3 * r + c] = x / moment_scale
        if i < n - 1 and free_index[i + 1] >= 0:
            q = free_index[i + 1]
            for a in range(3):
                for c in range(3):
                    jac[3 * r + a, 3 * q + c] = right[i, a, c] / moment_scale
        if i > 0 and free_index[i - 1] >= 0:
            q = free_index[i - 1]
            for a in range(3):
                for c in range(3):
                    jac[3 * r + a, 3 * q + c] = -left[i - 1, a, c] / moment_scale
    ratio = force_scale / moment_scale
    for k in range(ni):
        col = 3 * (nf + k)
        for i in range(inner_first[k], inner_last[k] + 1):
            r = free_index[i]
            ell = lengths[i]
            e0, e1, e2 = ell * frames[i, 0, 0], ell * frames[i, 1, 0], ell * frames[i, 2, 0]
            # [e]× times force_scale / moment_scale
            jac[3 * r, col + 1] = -e2 * ratio
            jac[3 * r, col + 2] = e1 * ratio
            jac[3 * r + 1, col] = e2 * ratio
            jac[3 * r + 1, col + 2] = -e0 * ratio
            jac[3 * r + 2, col] = -e1 * ratio
            jac[3 * r + 2, col + 1] = e0 * ratio
            for a in range(3):
                # -(l_i R_i [e_x]×) / length_scale
                jac[col + a, 3 * r + 1] = -(ell * frames[i, a, 2]) / length_scale
                jac[col + a, 3 * r + 2] = -(ell * -frames[i, a, 1]) / length_scale
    return jac


@kernel
def _forward_jacobian(
    frames: FloatArray,
    omega: FloatArray,
    local: FloatArray,
    lengths: FloatArray,
    twist: float,
    bend: float,
    fcoef: FloatArray,
    f: FloatArray,
    w: FloatArray,
    rf: FloatArray,
    run_map: FloatArray,
    run_forces: FloatArray,
    free: np.ndarray,
    free_index: np.ndarray,
    inner_first: np.ndarray,
    inner_last: np.ndarray,
    moment_scale: float,
    force_scale: float,
    length_scale: float,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """:meth:`StaticRod.jacobian` in one call: the joints' moment derivatives
    (:func:`~ds2f_opt.elastic.cable_moment_jacobians` of ``ω`` and the local moments, both
    (n-1, 3)), the force terms (:func:`_force_terms`) and :func:`_balance_jacobian`.  Returns
    the Jacobian and the derivatives ``left``, ``right`` (n-1, 3, 3)."""
    left, right = _moment_derivatives(
        frames, _series_rows(omega, True), local, lengths, twist, bend
    )
    v = _force_terms(fcoef, f, w, rf, run_map, run_forces)
    jac = _balance_jacobian(
        frames,
        lengths,
        v,
        left,
        right,
        free,
        free_index,
        inner_first,
        inner_last,
        moment_scale,
        force_scale,
        length_scale,
    )
    return jac, left, right


@kernel
def _node_rows(
    frames: FloatArray, lengths: FloatArray, sign: FloatArray, free: np.ndarray, size: int
) -> FloatArray:
    """``∂x/∂z`` (3 (n+1), size) of :meth:`StaticRod.node_jacobian`: node ``k`` moves by
    ``sign[k, i] ∂e^i/∂δ_i`` with ``∂e^i/∂δ_i = -l_i R_i [e_x]×``."""
    nn = sign.shape[0]
    out = np.zeros((3 * nn, size))
    for r in range(free.shape[0]):
        i = free[r]
        ell = lengths[i]
        for k in range(nn):
            sg = sign[k, i]
            if sg == 0.0:
                continue
            for a in range(3):
                out[3 * k + a, 3 * r + 1] = sg * -(ell * frames[i, a, 2])
                out[3 * k + a, 3 * r + 2] = sg * -(ell * -frames[i, a, 1])
    return out


@kernel
def _load_rows(
    frames: FloatArray,
    lengths: FloatArray,
    fcoef: FloatArray,
    pieces: np.ndarray,
    fractions: FloatArray,
    is_clamp: np.ndarray,
    free: np.ndarray,
    size: int,
    scale: float,
) -> FloatArray:
    """``∂ residual / ∂ f_k`` (size, 3 k) of forces on ``pieces`` at ``fractions`` (k,): the
    moment rows of free piece ``i`` move by ``c [e^i]× / scale`` with ``c = fcoef[i, p_k]``
    (how much of the force reaches the pieces before it), plus the fraction on its own piece;
    zero for a force on a clamp piece."""
    nk = pieces.shape[0]
    out = np.zeros((size, 3 * nk))
    for r in range(free.shape[0]):
        i = free[r]
        ell = lengths[i]
        e0, e1, e2 = ell * frames[i, 0, 0], ell * frames[i, 1, 0], ell * frames[i, 2, 0]
        s01, s02, s12 = -e2 / scale, e1 / scale, -e0 / scale
        s10, s20, s21 = e2 / scale, -e1 / scale, e0 / scale
        for k in range(nk):
            p = pieces[k]
            if is_clamp[p]:
                continue
            c = fcoef[i, p]
            if i == p:
                c = c + fractions[k]
            if c == 0.0:
                continue
            out[3 * r, 3 * k + 1] = c * s01
            out[3 * r, 3 * k + 2] = c * s02
            out[3 * r + 1, 3 * k] = c * s10
            out[3 * r + 1, 3 * k + 2] = c * s12
            out[3 * r + 2, 3 * k] = c * s20
            out[3 * r + 2, 3 * k + 1] = c * s21
    return out


@kernel
def _fraction_rows(
    frames: FloatArray,
    lengths: FloatArray,
    pieces: np.ndarray,
    forces: FloatArray,
    free_index: np.ndarray,
    size: int,
    scale: float,
) -> FloatArray:
    """``∂ residual / ∂ r_k`` (size, k): ``e^p × f_k / scale`` on the moment rows of the load's
    free piece ``p = pieces[k]`` (nothing on a clamp piece)."""
    nk = pieces.shape[0]
    out = np.zeros((size, nk))
    for k in range(nk):
        p = pieces[k]
        r = free_index[p]
        if r < 0:
            continue
        ell = lengths[p]
        e0, e1, e2 = ell * frames[p, 0, 0], ell * frames[p, 1, 0], ell * frames[p, 2, 0]
        f0, f1, f2 = forces[k, 0], forces[k, 1], forces[k, 2]
        out[3 * r, k] = (e1 * f2 - e2 * f1) / scale
        out[3 * r + 1, k] = (e2 * f0 - e0 * f2) / scale
        out[3 * r + 2, k] = (e0 * f1 - e1 * f0) / scale
    return out


@kernel
def _rotate_pieces(frames: FloatArray, free: np.ndarray, rot: FloatArray) -> FloatArray:
    """``frames`` with ``R_i <- R_i rot[r]`` for the free pieces ``i = free[r]`` (a copy)."""
    out = frames.copy()
    for r in range(free.shape[0]):
        i = free[r]
        for a in range(3):
            f0, f1, f2 = frames[i, a, 0], frames[i, a, 1], frames[i, a, 2]
            for b in range(3):
                out[i, a, b] = f0 * rot[r, 0, b] + f1 * rot[r, 1, b] + f2 * rot[r, 2, b]
    return out


@kernel
def _trial_state(
    step: FloatArray,
    force_scale: float,
    frames: FloatArray,
    free: np.ndarray,
    lengths: FloatArray,
    twist: float,
    bend: float,
    rest: FloatArray,
    fcoef: FloatArray,
    f: FloatArray,
    w: FloatArray,
    rf: FloatArray,
    run_map: FloatArray,
    run_forces: FloatArray,
    tau: FloatArray,
    inner_first: np.ndarray,
    inner_last: np.ndarray,
    fixed_x: FloatArray,
    moment_scale: float,
    length_scale: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, float]:
    """One Newton trial in one call: the free pieces turned by ``Exp`` of the rotation part of
    ``step`` (3 nf + 3 k,), the run forces ``run_forces + step[3 nf:] force_scale``, then the
    joints and the residual there (:func:`_stepped`, then :func:`_state_rows`, whose
    arguments follow ``step`` and ``force_scale``).  Returns the frames, the run forces,
    ``ω``, the local and world joint moments, the residual and its max-norm (NaN when it has
    a NaN)."""
    out, forces = _stepped(frames, free, step, run_forces, force_scale)
    omega, local, world, r, res = _state_rows(
        out,
        free,
        lengths,
        twist,
        bend,
        rest,
        fcoef,
        f,
        w,
        rf,
        run_map,
        forces,
        tau,
        inner_first,
        inner_last,
        fixed_x,
        moment_scale,
        length_scale,
    )
    return out, forces, omega, local, world, r, res


@kernel
def _stepped(
    frames: FloatArray,
    free: np.ndarray,
    step: FloatArray,
    run_forces: FloatArray,
    force_scale: float,
) -> tuple[FloatArray, FloatArray]:
    """:meth:`StaticRod.apply_step`: the free pieces ``free`` (nf,) turned by ``Exp`` of the
    rotation part of ``step`` (3 nf + 3 k,) and the run forces ``run_forces + step[3 nf:]
    force_scale`` (k, 3)."""
    nf = free.shape[0]
    nk = run_forces.shape[0]
    rot = np.empty((nf, 3))
    for r in range(nf):
        for d in range(3):
            rot[r, d] = step[3 * r + d]
    forces = np.empty((nk, 3))
    for k in range(nk):
        for d in range(3):
            forces[k, d] = run_forces[k, d] + step[3 * (nf + k) + d] * force_scale
    return _rotate_pieces(frames, free, _series_rows(rot, False)), forces


@kernel
def _state_rows(
    frames: FloatArray,
    free: np.ndarray,
    lengths: FloatArray,
    twist: float,
    bend: float,
    rest: FloatArray,
    fcoef: FloatArray,
    f: FloatArray,
    w: FloatArray,
    rf: FloatArray,
    run_map: FloatArray,
    run_forces: FloatArray,
    tau: FloatArray,
    inner_first: np.ndarray,
    inner_last: np.ndarray,
    fixed_x: FloatArray,
    moment_scale: float,
    length_scale: float,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, float]:
    """The joints and the residual of a state in one call (the operations of
    :func:`~ds2f_opt.elastic.cable_joint_moments` with the rest rotations ``rest`` (n-1, 3)
    and :func:`_balance_rows`): ``ω``, the local and world joint moments, the residual and its
    max-norm (NaN when it has a NaN)."""
    omega = _joint_rotvecs(frames)
    local, world = _joint_moments(frames, omega - rest, lengths, twist, bend)
    v = _force_terms(fcoef, f, w, rf, run_map, run_forces)
    r = _balance_rows(
        frames,
        lengths,
        v,
        tau,
        world,
        free,
        inner_first,
        inner_last,
        fixed_x,
        moment_scale,
        length_scale,
    )
    return omega, local, world, r, _max_abs(r, r.shape[0])


@kernel
def _max_abs(x: FloatArray, stop: int) -> float:
    """``max |x[:stop]|`` of a vector (0 for none; NaN when one of them is NaN, as numpy's)."""
    big = 0.0
    for i in range(stop):
        a = abs(x[i])
        if a != a:
            return a
        if a > big:
            big = a
    return big


@kernel
def _band_lu(jac: FloatArray, n: int, bw: int) -> tuple[FloatArray, np.ndarray, int]:
    """LU factors with partial pivoting of the leading (n, n) block of ``jac`` within
    bandwidth ``bw`` (both sides), in LAPACK's band storage (``3 bw + 1`` rows, ``A[i, j]`` at
    ``[2 bw + i - j, j]``) and LAPACK's column order (``dgbtf2``), the row interchanges and
    ``info`` (0, or ``j + 1`` for a zero pivot in column ``j``)."""
    kl = bw
    kv = 2 * bw
    ab = np.zeros((3 * bw + 1, n))
    for j in range(n):
        for i in range(max(0, j - bw), min(n, j + bw + 1)):
            ab[kv + i - j, j] = jac[i, j]
    piv = np.zeros(n, dtype=np.int64)
    info = 0
    ju = 0
    for j in range(n):
        km = min(kl, n - 1 - j)
        jp = 0
        big = abs(ab[kv, j])
        for i in range(1, km + 1):
            x = abs(ab[kv + i, j])
            if x > big:
                big, jp = x, i
        piv[j] = j + jp
        if ab[kv + jp, j] == 0.0:
            if info == 0:
                info = j + 1
            continue
        ju = max(ju, min(j + bw + jp, n - 1))
        if jp != 0:
            for c in range(j, ju + 1):
                a, b = kv + jp + j - c, kv + j - c
                ab[a, c], ab[b, c] = ab[b, c], ab[a, c]
        if km > 0:
            inv = 1.0 / ab[kv, j]
            for i in range(1, km + 1):
                ab[kv + i, j] *= inv
            for c in range(j + 1, ju + 1):
                u = ab[kv + j - c, c]
                if u != 0.0:
                    for i in range(1, km + 1):
                        ab[kv + j + i - c, c] -= ab[kv + i, j] * u
    return ab, piv, info


@kernel
def _band_solve(lu: FloatArray, piv: np.ndarray, bw: int, rhs: FloatArray) -> FloatArray:
    """``A⁻¹ rhs`` (n, k) from :func:`_band_lu`'s factors (LAPACK ``dgbtrs`` order, each
    column by itself; for several columns the loops run along the rows of ``rhs``)."""
    n = lu.shape[1]
    m = rhs.shape[1]
    kv = 2 * bw
    x = rhs.copy()
    if m == 1:  # the same operations, without the loop over columns
        for j in range(n - 1):
            lm = min(bw, n - 1 - j)
            p = piv[j]
            if p != j:
                x[p, 0], x[j, 0] = x[j, 0], x[p, 0]
            b = x[j, 0]
            if b != 0.0:
                for i in range(1, lm + 1):
                    x[j + i, 0] -= lu[kv + i, j] * b
        for j in range(n - 1, -1, -1):
            if x[j, 0] != 0.0:
                x[j, 0] /= lu[kv, j]
                b = x[j, 0]
                for i in range(max(0, j - kv), j):
                    x[i, 0] -= b * lu[kv + i - j, j]
        return x
    for j in range(n - 1):
        lm = min(bw, n - 1 - j)
        p = piv[j]
        if p != j:
            for col in range(m):
                x[p, col], x[j, col] = x[j, col], x[p, col]
        for i in range(1, lm + 1):
            el = lu[kv + i, j]
            for col in range(m):
                b = x[j, col]
                if b != 0.0:
                    x[j + i, col] -= el * b
    for j in range(n - 1, -1, -1):
        d = lu[kv, j]
        for col in range(m):
            if x[j, col] != 0.0:
                x[j, col] /= d
        for i in range(max(0, j - kv), j):
            u = lu[kv + i - j, j]
            for col in range(m):
                b = x[j, col]
                if b != 0.0:
                    x[i, col] -= b * u
    return x


@kernel
def _schur_solve(
    u0: FloatArray,
    bottom: FloatArray,
    c: FloatArray,
    ainv_b: FloatArray,
    schur: FloatArray,
) -> FloatArray:
    """The bordered solve's rest: ``v = S⁻¹ (C u0 - bottom)`` (the small Schur complement
    ``S`` by :func:`~ds2f_opt.linalg.solve_small`; NaN when it is singular) and
    ``[u0 - A⁻¹B v; v]``."""
    n, k = u0.shape
    m = schur.shape[0]
    out = np.empty((n + m, k))
    a = np.empty((m, m))
    y = np.empty(m)
    for col in range(k):
        for i in range(m):
            acc = 0.0
            for j in range(n):
                acc += c[i, j] * u0[j, col]
            y[i] = acc - bottom[i, col]
            for j in range(m):
                a[i, j] = schur[i, j]
        if not solve_small(a, y, m):  # a singular Schur complement: no solution
            y[:] = np.nan
        for j in range(m):
            out[n + j, col] = y[j]
        for i in range(n):
            acc = u0[i, col]
            for q in range(m):
                acc -= ainv_b[i, q] * out[n + q, col]
            out[i, col] = acc
    return out


@kernel
def _band_factor(
    jac: FloatArray, n: int, bw: int
) -> tuple[FloatArray, np.ndarray, bool, FloatArray, FloatArray]:
    """:func:`_band_lu` of the leading (n, n) block of ``jac``, whether ``jac`` is finite and
    that band has no zero pivot, ``A⁻¹ B`` of its border columns ``B = jac[:n, n:]``
    (:func:`_band_solve`; ``B`` itself when there are none or the factors are no good) and a
    copy of its border rows ``jac[n:, :n]``."""
    finite = True
    for i in range(jac.shape[0]):
        for j in range(jac.shape[1]):
            if not np.isfinite(jac[i, j]):
                finite = False
    lu, piv, info = _band_lu(jac, n, bw)
    ok = finite and info == 0
    k = jac.shape[1] - n
    b = np.empty((n, k))
    for i in range(n):
        for j in range(k):
            b[i, j] = jac[i, n + j]
    c = np.empty((jac.shape[0] - n, n))
    for i in range(c.shape[0]):
        for j in range(n):
            c[i, j] = jac[n + i, j]
    if ok and k > 0:
        return lu, piv, ok, _band_solve(lu, piv, bw, b), c
    return lu, piv, ok, b, c


@kernel
def _bordered_solve(
    lu: FloatArray,
    piv: np.ndarray,
    bw: int,
    rhs: FloatArray,
    c: FloatArray,
    ainv_b: FloatArray,
    schur: FloatArray,
    n_check: int,
) -> tuple[FloatArray, bool, float]:
    """``J⁻¹ rhs`` (size, k) by the band factors of ``A`` (:func:`_band_solve`) and, with
    border rows (``schur`` not empty), :func:`_schur_solve`; whether it is finite, and the
    largest ``|J⁻¹ rhs|`` of its first ``n_check`` rows (0 for none)."""
    n = lu.shape[1]
    u0 = _band_solve(lu, piv, bw, rhs[:n])
    out = u0 if schur.shape[0] == 0 else _schur_solve(u0, rhs[n:], c, ainv_b, schur)
    finite = True
    big = 0.0
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            x = out[i, j]
            if not np.isfinite(x):
                finite = False
            elif i < n_check and abs(x) > big:
                big = abs(x)
    return out, finite, big


class _LinearSolver:
    """Solves with the forward Jacobian by its structure, without dense LAPACK solves.

    The Jacobian is ``[[A, B], [C, 0]]``: ``A`` the moment rows against the free pieces'
    rotations (block tridiagonal, scalar bandwidth 5), ``B`` the run-force columns, ``C`` the
    closure rows.  ``A`` is factored once as a band matrix (:func:`_band_lu`, LAPACK's
    ``dgbtf2`` compiled) and the borders are handled by the Schur complement ``C A^{-1} B``
    (3 × inner runs).  Dense multithreaded BLAS solves of such small systems are slow on a
    loaded machine, and LAPACK's calls cost more than these sizes' arithmetic.

    Attributes
    ----------
    moment_jacobians : tuple of ndarray, optional
        The joints' ``∂m_j/∂δ_{j-1}`` and ``∂m_j/∂δ_j`` (n-1, 3, 3) at the state of the
        Jacobian, when :meth:`StaticRod.factor` made it.
    """

    _BW = 5

    def __init__(self, jac: FloatArray, n_rot: int) -> None:
        self.n_rot = n_rot
        self.dense = jac
        jac = np.ascontiguousarray(jac, dtype=np.float64)
        self.lu, self.piv, ok, self.ainv_b, self.c = _band_factor(jac, n_rot, self._BW)
        self.schur = np.zeros((0, 0))  # none without run forces
        if ok and self.ainv_b.shape[1]:
            self.schur = self.c @ self.ainv_b
            ok = _max_abs(self.schur.ravel(), self.schur.size) < math.inf
        self.ok = bool(ok)
        self.moment_jacobians: tuple[FloatArray, FloatArray] | None = None

    def _solve(self, r: FloatArray, n_check: int) -> tuple[FloatArray, float]:
        """``J^{-1} r`` of a C-contiguous (size, k) ``r`` and the largest ``|J^{-1} r|`` of its
        first ``n_check`` rows (NaN when the solution is not finite); dense least squares where
        the factors fail."""
        if self.ok:
            out, finite, big = _bordered_solve(
                self.lu, self.piv, self._BW, r, self.c, self.ainv_b, self.schur, n_check
            )
            if finite:
                return out, big
        try:
            if not np.isfinite(self.dense).all() or not np.isfinite(r).all():
                raise np.linalg.LinAlgError("non-finite system")
            out = np.linalg.lstsq(self.dense, r, rcond=None)[0]
        except (np.linalg.LinAlgError, ValueError):
            out = np.full((self.dense.shape[1], r.shape[1]), np.nan)
        if not np.isfinite(out).all():
            return out, float("nan")
        return out, float(np.abs(out[:n_check]).max(initial=0.0))

    def solve(self, rhs: FloatArray) -> FloatArray:
        """``J^{-1} rhs`` for rhs of shape (size,) or (size, k)."""
        one = rhs.ndim == 1
        r = np.ascontiguousarray(rhs[:, None] if one else rhs, dtype=np.float64)
        out = self._solve(r, 0)[0]
        return out[:, 0] if one else out

    def step(self, residual: FloatArray) -> tuple[FloatArray, float]:
        """The Newton step ``-J^{-1} residual`` (size,) and its largest rotation component
        (absolute, rad; NaN when the step is not finite)."""
        r = np.ascontiguousarray(residual[:, None], dtype=np.float64)
        out, big = self._solve(r, self.n_rot)
        return -out[:, 0], big


# --------------------------------------------------------------------------------------------
# Inputs and outputs
# --------------------------------------------------------------------------------------------
def _finite_fields(what: str, **fields: tuple[ArrayLike, tuple[int, ...]]) -> list[FloatArray]:
    """float64 copies of the named ``(value, shape)`` fields; ValueError unless each has its
    shape and all are finite."""
    arrays = [np.array(value, dtype=np.float64) for value, _ in fields.values()]
    shapes = [shape for _, shape in fields.values()]
    if any(a.shape != shape for a, shape in zip(arrays, shapes, strict=True)):
        need = ", ".join(f"{name} {shape}" for name, (_, shape) in fields.items())
        got = ", ".join(str(a.shape) for a in arrays)
        raise ValueError(f"{what} needs {need}, got {got}")
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise ValueError(f"{what} must be finite")
    return arrays


@dataclass(frozen=True, eq=False)
class ClampPose:
    """Known pose of a clamped piece.

    Attributes
    ----------
    piece : int
    origin : ndarray, shape (3,)
        Start node ``x_piece`` (m).
    frame : ndarray, shape (3, 3)
        World-from-piece rotation, column 0 the piece tangent.
    """

    piece: int
    origin: FloatArray
    frame: FloatArray

    def __post_init__(self) -> None:
        o, f = _finite_fields(
            "a clamp pose", origin=(self.origin, (3,)), frame=(self.frame, (3, 3))
        )
        if np.abs(f.T @ f - np.eye(3)).max() > 1e-6 or np.linalg.det(f) < 0:
            raise ValueError("clamp frame must be a rotation matrix")
        u, _, vt = np.linalg.svd(f)
        object.__setattr__(self, "piece", int(self.piece))
        object.__setattr__(self, "origin", o)
        object.__setattr__(self, "frame", u @ vt)


@dataclass(frozen=True, eq=False)
class PointLoad:
    """A dead load on one piece.

    Attributes
    ----------
    piece : int
    force : ndarray, shape (3,)
        N, world frame.
    fraction : float
        Point of application ``x_i + fraction · e^i`` (0 = start node, 1 = end node).
    torque : ndarray, shape (3,)
        External couple on the piece, N·m.
    """

    piece: int
    force: FloatArray
    fraction: float = 0.5
    torque: FloatArray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        f, t, r = _finite_fields(
            "a load",
            force=(self.force, (3,)),
            torque=(self.torque, (3,)),
            fraction=(self.fraction, ()),
        )
        object.__setattr__(self, "piece", int(self.piece))
        object.__setattr__(self, "force", f)
        object.__setattr__(self, "torque", t)
        object.__setattr__(self, "fraction", float(r))


@dataclass(frozen=True, eq=False)
class Equilibrium:
    """A static equilibrium of the rod.

    Attributes
    ----------
    nodes : ndarray, shape (n+1, 3)
        m.
    frames : ndarray, shape (n, 3, 3)
    forces : ndarray, shape (n, 3)
        Unfolded ``F^i``: force ON piece ``i`` from beyond node ``x_{i+1}`` (N).  On clamp
        pieces the value of the free run that follows (a clamp takes what it must).
    internal_forces : ndarray, shape (n, 3)
        Folded ``G^i = F^i - Σ_{j>i} w_j`` (N), as :attr:`ds2f_opt.Estimate.internal_forces`.
    clamp_forces : ndarray, shape (k, 3)
        Force each clamp run applies to the rod (N), in the order of the clamp runs.
    converged : bool
    iterations : int
    residual : float
        Largest moment-balance residual over ``EI / l`` (dimensionless) or closure over ``l``.
    """

    nodes: FloatArray
    frames: FloatArray
    forces: FloatArray
    internal_forces: FloatArray
    clamp_forces: FloatArray
    converged: bool
    iterations: int
    residual: float

    @property
    def rod(self) -> Rod:
        """The equilibrium shape as a :class:`~ds2f_opt.Rod` with its frames."""
        return Rod(self.nodes, self.frames)


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Segment:
    kind: str  # "start" (free end before the first clamp), "inner" or "end"
    first: int
    last: int


@dataclass
class _Joints:
    omega: FloatArray  # (n-1, 3)
    mloc: FloatArray  # (n-1, 3) local moments
    m: FloatArray  # (n-1, 3) world moments of joints 1..n-1
    left: FloatArray | None  # (n-1, 3, 3) ∂m_j/∂δ_{j-1}
    right: FloatArray | None  # (n-1, 3, 3) ∂m_j/∂δ_j


@dataclass
class LoadArrays:
    """Dead loads per piece (:meth:`StaticRod.load_arrays` of a list of :class:`PointLoad`).

    Attributes
    ----------
    f : ndarray, shape (n, 3)
        Total force on each piece (N).
    rf : ndarray, shape (n, 3)
        ``Σ fraction · force`` on each piece (N): the moment arm along the piece in units of
        its edge, ``(p - x_i) × f = e^i × (r f)``.
    tau : ndarray, shape (n, 3)
        External couple on each piece (N·m).
    """

    f: FloatArray
    rf: FloatArray
    tau: FloatArray

    def toward(self, target: LoadArrays, s: float) -> LoadArrays:
        """The loads ``self + s (target - self)`` (a point of a continuation path)."""
        return LoadArrays(
            self.f + s * (target.f - self.f),
            self.rf + s * (target.rf - self.rf),
            self.tau + s * (target.tau - self.tau),
        )


def _continuation(
    step: Callable[[float, FloatArray, FloatArray], tuple[Any, ...]],
    frames: FloatArray,
    run_forces: FloatArray,
    iterations: int,
    max_halvings: int,
) -> tuple[FloatArray, FloatArray, bool, int, float]:
    """Follow a path of equilibria from ``s = 0`` (``frames``, ``run_forces`` solve it) to
    ``s = 1``: ``step(s, frames, run_forces)`` is Newton at ``s`` from the last solution (the
    :meth:`StaticRod.newton` tuple) from the secant prediction of the last two solutions (from
    the last one after the first step); steps of 1/4, doubled after a success, halved after a
    failure; given up after more than ``max_halvings`` failures in a row (a step of
    ``1/4 · 2^-max_halvings`` failing) or :data:`CONTINUATION_STEPS` steps.  ``iterations``:
    Newton iterations so far."""
    f0, rf0 = frames, run_forces
    s, ds, fails, total_it, res = 0.0, 0.25, 0, iterations, float("inf")
    last: tuple[float, FloatArray, FloatArray] | None = None  # the solution before (s, f0)
    for _ in range(CONTINUATION_STEPS):
        if s >= 1.0:
            return f0, rf0, True, total_it, res
        if ds < _CONTINUATION_MIN_STEP:
            break  # stalled
        s_try = min(1.0, s + ds)
        start, start_rf = f0, rf0
        if last is not None:  # secant predictor along the last two solutions
            ratio = (s_try - s) / (s - last[0])
            turn = log_so3(np.einsum("nji,njk->nik", last[1], f0))
            start = f0 @ exp_so3(ratio * turn)
            start_rf = rf0 + ratio * (rf0 - last[2])
        f1, rf1, ok, it, res = step(s_try, start, start_rf)
        total_it += it
        if ok:
            last = (s, f0, rf0)
            f0, rf0, s, fails = f1, rf1, s_try, 0
            ds = min(2.0 * ds, 1.0)
        else:
            fails += 1
            ds *= 0.5
            if fails > max_halvings:
                break
    return f0, rf0, s >= 1.0, total_it, res


class StaticRod:
    """The discrete cable rod with known clamp poses: residuals, Jacobians, Newton solve.

    Parameters
    ----------
    lengths : array_like, shape (n,)
        Piece lengths ``l_i`` (m); the lengths of clamp pieces fix their end nodes.
    material : Material
    clamps : sequence of ClampPose
        At least one clamped piece.
    gravity : array_like, shape (3,)
        m/s².
    rest : RestShape, Rod or array_like, shape (n+1, 3), optional
        The rest shape (:func:`ds2f_opt.elastic.rest_shape` without an observed rod: the
        given rest frames, else the zero-twist frames of the rest nodes as placed, are the
        material frames at rest).  ``None``: straight at rest.

    Notes
    -----
    State: ``frames`` (n, 3, 3) (clamp frames fixed) and ``run_forces`` (k, 3), the unfolded
    ``F^b`` on the last piece ``b`` of each run between two clamps (N).  The Newton unknowns are
    right-multiplied rotation increments ``R_i <- R_i Exp(δ_i)`` of the free pieces and the run
    forces in units of ``EI / l²``.  Residual rows are moment balances in units of ``EI / l``
    and closures in units of ``l`` (``l`` the mean piece length).
    """

    def __init__(
        self,
        lengths: ArrayLike,
        material: Material,
        clamps: Sequence[ClampPose],
        gravity: ArrayLike = (0.0, 0.0, -9.81),
        rest: RestShape | Rod | ArrayLike | None = None,
    ) -> None:
        ell = np.array(lengths, dtype=np.float64)
        if ell.ndim != 1 or ell.size < 3 or np.any(~np.isfinite(ell)) or np.any(ell <= 0):
            raise ValueError(f"lengths must be positive with shape (n,), n >= 3, got {ell.shape}")
        if not isinstance(material, Material):
            raise ValueError(f"material must be a ds2f_opt.Material, got {type(material).__name__}")
        g = np.array(gravity, dtype=np.float64)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ValueError(f"gravity must be a finite 3-vector, got {g!r}")
        n = ell.size
        clamps = sorted(clamps, key=lambda c: c.piece)
        if not clamps:
            raise ValueError("the forward model needs at least one clamped piece with a known pose")
        pieces = [c.piece for c in clamps]
        if len(set(pieces)) != len(pieces) or pieces[0] < 0 or pieces[-1] >= n:
            raise ValueError(f"clamp pieces must be distinct indices in [0, {n - 1}], got {pieces}")
        self.n = n
        self.material = material
        self.gravity = g
        self.rest = None if rest is None else rest_shape(rest)
        if self.rest is not None and self.rest.n != n:
            raise ValueError(f"rest must have shape ({n + 1}, 3), got ({self.rest.n + 1}, 3)")
        #: Rest joint rotation vectors (n-1, 3), rad, or None (straight).
        self.rest_rotations = None if self.rest is None else self.rest.rotations
        self.clamp_pieces = tuple(pieces)
        self._clamp_index = np.array(pieces)
        is_clamp = np.zeros(n, dtype=bool)
        is_clamp[pieces] = True
        self.is_clamp = is_clamp
        self.free = np.flatnonzero(~is_clamp)
        self.free_index = np.full(n, -1)
        self.free_index[self.free] = np.arange(self.free.size)
        self.n_free = int(self.free.size)
        # Clamp runs (maximal consecutive clamp pieces) and free segments.
        runs = consecutive_runs(pieces)
        self.clamp_runs = runs
        segs: list[_Segment] = []
        if runs[0][0] > 0:
            segs.append(_Segment("start", 0, runs[0][0] - 1))
        for (_, e0), (s1, _) in itertools.pairwise(runs):
            if s1 > e0 + 1:
                segs.append(_Segment("inner", e0 + 1, s1 - 1))
        if runs[-1][1] < n - 1:
            segs.append(_Segment("end", runs[-1][1] + 1, n - 1))
        self.segments = tuple(segs)
        self.inner = tuple(s for s in segs if s.kind == "inner")
        self.n_inner = len(self.inner)
        self.size = 3 * (self.n_free + self.n_inner)
        self.segment_of = np.full(n, -1)
        for k, s in enumerate(segs):
            self.segment_of[s.first : s.last + 1] = k
        fixed = np.zeros(n + 1, dtype=bool)
        fixed[pieces] = True
        fixed[np.array(pieces) + 1] = True
        self.fixed_nodes = fixed
        self._structure()
        self._set_geometry(ell, tuple(clamps))

    def _set_geometry(
        self,
        lengths: FloatArray,
        clamps: tuple[ClampPose, ...] | None = None,
        same_lengths: bool = False,
        clamp_frames: FloatArray | None = None,
    ) -> None:
        """Everything that depends on the piece lengths and the clamp poses (``same_lengths``:
        the lengths are this rod's already; ``clamps``: new poses, else ``clamp_frames``: the
        clamp frames stacked, with this rod's origins, else this rod's poses)."""
        ell = lengths
        if not same_lengths:
            self.lengths = ell
            self._lengths_ro = readonly(ell)  # the kernels' argument (one type for all rods)
            self.length_scale = float(ell.mean())
            self.moment_scale = self.material.bend_stiffness / self.length_scale
            self.force_scale = self.material.bend_stiffness / self.length_scale**2
            self.weights = self.material.mass_per_length * ell[:, None] * self.gravity[None]
        if clamps is not None:
            self.clamp_frames = np.stack([c.frame for c in clamps])
            self.clamp_origins = np.stack([c.origin for c in clamps])
        elif clamp_frames is not None:
            self.clamp_frames = clamp_frames
        self._set_fixed_nodes()

    def _set_fixed_nodes(self) -> None:
        """The clamp pieces' nodes (:attr:`_fixed_x`, (n+1, 3), zero elsewhere) from their
        origins, lengths and frames."""
        pieces = self._clamp_index
        fx = np.zeros((self.n + 1, 3))
        tips = self.clamp_origins + self.lengths[pieces, None] * self.clamp_frames[:, :, 0]
        fx[pieces + 1] = tips
        fx[pieces] = self.clamp_origins
        self._fixed_x = fx

    @property
    def clamps(self) -> tuple[ClampPose, ...]:
        """The clamp poses, in the order of :attr:`clamp_pieces`."""
        poses = zip(self.clamp_pieces, self.clamp_origins, self.clamp_frames, strict=True)
        return tuple(_trusted_clamp(p, o, f) for p, o, f in poses)

    def variant(
        self, lengths: ArrayLike | None = None, clamp_frames: FloatArray | None = None
    ) -> StaticRod:
        """The same rod (pieces, clamps, material) with other lengths or clamp orientations.

        Cheap: the index structure is shared.  ``clamp_frames`` (k, 3, 3) are in the order of
        :attr:`clamp_pieces` and must be rotations with column 0 along each clamp piece.
        """
        out = object.__new__(StaticRod)
        out.__dict__.update(self.__dict__)
        ell = self.lengths if lengths is None else np.asarray(lengths, dtype=np.float64)
        if lengths is not None and (ell.shape != (self.n,) or not (ell > 0).all()):
            raise ValueError(f"lengths must be positive with shape ({self.n},), got {ell.shape}")
        cf = None
        if clamp_frames is not None:
            cf = np.array(clamp_frames, dtype=np.float64)
            k = len(self.clamp_pieces)
            if cf.shape != (k, 3, 3):
                raise ValueError(f"clamp_frames must have shape ({k}, 3, 3), got {cf.shape}")
        out._set_geometry(ell, same_lengths=lengths is None, clamp_frames=cf)
        return out

    def rolled(self, clamp_frames: FloatArray) -> StaticRod:
        """:meth:`variant` with other clamp orientations only, without its checks and copy.

        ``clamp_frames`` (k, 3, 3), in the order of :attr:`clamp_pieces`, are trusted: rotations
        with column 0 along each clamp piece (this rod's clamp frames turned about their
        tangents), kept by the new rod (not copied).
        """
        out = object.__new__(StaticRod)
        out.__dict__.update(self.__dict__)
        out.clamp_frames = clamp_frames
        out._set_fixed_nodes()
        return out

    def with_rest_rotations(self, rotations: ArrayLike | None) -> StaticRod:
        """The same rod with other rest joint rotation vectors ``ω^rest`` (n-1, 3), rad
        (``None``: straight at rest); cheap like :meth:`variant`."""
        out = object.__new__(StaticRod)
        out.__dict__.update(self.__dict__)
        if rotations is None:
            out.rest_rotations = None
        else:
            rot = np.asarray(rotations, dtype=np.float64)
            if rot.shape != (self.n - 1, 3) or not np.all(np.isfinite(rot)):
                raise ValueError(
                    f"rest rotations must be finite with shape ({self.n - 1}, 3), got {rot.shape}"
                )
            out.rest_rotations = rot
        out.rest = None
        return out

    def _structure(self) -> None:
        """Index matrices of the chain (depend on n and the clamp pieces only)."""
        n = self.n
        # Piece forces: F^i = Σ_j fcoef[i, j] (f_j + w_j) + run force of i's inner run.
        fcoef = np.zeros((n, n))
        run_map = np.zeros((n, self.n_inner))
        # Nodes: x_k = x_anchor[k] + Σ_i sign[k, i] e^i for free nodes.
        sign = np.zeros((n + 1, n))
        anchor = np.arange(n + 1)
        closure = np.zeros((self.n_inner, n))
        kk = 0
        for seg in self.segments:
            a, b = seg.first, seg.last
            idx = np.arange(a, b + 1)
            if seg.kind == "start":
                fcoef[a : b + 1, a : b + 1] = -(idx[None, :] <= idx[:, None]).astype(np.float64)
                for k in range(a, b + 1):
                    sign[k, k : b + 1] = -1.0
                    anchor[k] = b + 1
            else:
                fcoef[a : b + 1, a : b + 1] = idx[None, :] > idx[:, None]
                top = b + 1 if seg.kind == "end" else b
                for k in range(a + 1, top + 1):
                    sign[k, a:k] = 1.0
                    anchor[k] = a
                if seg.kind == "inner":
                    run_map[a : b + 1, kk] = 1.0
                    closure[kk, a : b + 1] = 1.0
                    kk += 1
        self._fcoef = fcoef
        self._run_map = run_map
        self._zero_rest = readonly(np.zeros((n - 1, 3)))
        self._sign = sign
        self._anchor = anchor
        self._closure = closure
        self._inner_first = np.array([seg.first for seg in self.inner], dtype=np.int64)
        self._inner_last = np.array([seg.last for seg in self.inner], dtype=np.int64)

    # ---------------------------------------------------------------- construction helpers
    def load_arrays(self, loads: Iterable[PointLoad]) -> LoadArrays:
        """Per-piece load arrays of a load list."""
        f = np.zeros((self.n, 3))
        rf = np.zeros((self.n, 3))
        tau = np.zeros((self.n, 3))
        for ld in loads:
            if not 0 <= ld.piece < self.n:
                raise ValueError(f"load piece must be in [0, {self.n - 1}], got {ld.piece}")
            f[ld.piece] += ld.force
            rf[ld.piece] += ld.fraction * ld.force
            tau[ld.piece] += ld.torque
        return LoadArrays(f, rf, tau)

    def initial_frames(self, nodes: ArrayLike | None = None) -> FloatArray:
        """Frames to start Newton from: clamp frames, free pieces from ``nodes``.

        Free pieces take the tangents of ``nodes`` (default :meth:`guess_nodes`) and a roll
        parallel-transported from the nearest clamp, with the roll mismatch at the far clamp
        of a run spread evenly over its joints.
        """
        from .rod import minimal_rotations

        n = self.n
        if nodes is None:
            nodes = self.guess_nodes()
        x = np.asarray(nodes, dtype=np.float64)
        if x.shape != (n + 1, 3):
            raise ValueError(f"nodes must have shape ({n + 1}, 3), got {x.shape}")
        e = np.diff(x, axis=0)
        t = e / np.linalg.norm(e, axis=1, keepdims=True)
        frames = np.empty((n, 3, 3))
        frames[list(self.clamp_pieces)] = self.clamp_frames
        t[list(self.clamp_pieces)] = self.clamp_frames[:, :, 0]
        for seg in self.segments:
            if seg.kind == "start":
                order = range(seg.last, seg.first - 1, -1)
                prev = seg.last + 1
            else:
                order = range(seg.first, seg.last + 1)
                prev = seg.first - 1
            # Parallel transport: the minimal rotations between consecutive tangents at once,
            # then their running product (the transported frame's first column is the tangent).
            idx = list(order)
            rots = minimal_rotations(t[[prev, *idx[:-1]]], t[idx])
            for i, rot in zip(idx, rots, strict=True):
                frames[i] = rot @ frames[prev]
                prev = i
            if seg.kind == "inner":
                # Roll mismatch to the next clamp, spread over the run's joints.
                b = seg.last
                nxt = frames[b + 1]
                trans = minimal_rotations(frames[b][:, 0][None], nxt[:, 0][None])[0] @ frames[b]
                rel = trans.T @ nxt
                psi = float(np.arctan2(rel[2, 1], rel[1, 1]))
                count = seg.last - seg.first + 2
                rolls = np.zeros((count - 1, 3))
                rolls[:, 0] = psi * np.arange(1, count) / count
                frames[seg.first : seg.last + 1] = frames[seg.first : seg.last + 1] @ exp_so3(rolls)
        return frames

    def guess_nodes(self) -> FloatArray:
        """A plausible unloaded shape (n+1, 3): free ends continue their clamp straight, runs
        between clamps follow a cubic Hermite curve with the clamps' tangents and their length.
        """
        n = self.n
        ell = self.lengths
        x = np.zeros((n + 1, 3))
        for c in self.clamps:
            x[c.piece] = c.origin
            x[c.piece + 1] = c.origin + ell[c.piece] * c.frame[:, 0]
        tan = {c.piece: c.frame[:, 0] for c in self.clamps}
        for seg in self.segments:
            if seg.kind == "start":
                a = seg.last + 1
                back = np.cumsum(ell[seg.first : a][::-1])[::-1]
                x[seg.first : a] = x[a] - back[:, None] * tan[a][None]
            elif seg.kind == "end":
                a = seg.first
                fwd = np.cumsum(ell[a:])
                x[a + 1 :] = x[a] + fwd[:, None] * tan[a - 1][None]
            else:
                x[seg.first : seg.last + 2] = _hermite_run(
                    x[seg.first],
                    tan[seg.first - 1],
                    x[seg.last + 1],
                    tan[seg.last + 1],
                    ell[seg.first : seg.last + 1],
                    self.gravity if np.any(self.gravity) else np.array([0.0, 0.0, -1.0]),
                )
        return x

    # ---------------------------------------------------------------- kinematics
    def nodes(self, frames: FloatArray) -> FloatArray:
        """Node positions of a state, (n+1, 3), m: chained from the clamps, clamp nodes exact."""
        return _chain_nodes(
            np.ascontiguousarray(frames),
            self.lengths,
            self._sign,
            self._anchor,
            self._fixed_x,
            self.fixed_nodes,
        )

    def _joints(self, frames: FloatArray, derivatives: bool = False) -> _Joints:
        mat = self.material
        omega, mloc, m = cable_joint_moments(
            frames, self.lengths, mat.twist_stiffness, mat.bend_stiffness, self.rest_rotations
        )
        jt = _Joints(omega, mloc, m, None, None)
        return self._joint_derivatives(frames, jt) if derivatives else jt

    def _joint_derivatives(self, frames: FloatArray, jt: _Joints) -> _Joints:
        mat = self.material
        left, right = cable_moment_jacobians(
            frames, jt.omega, jt.mloc, self.lengths, mat.twist_stiffness, mat.bend_stiffness
        )
        return _Joints(jt.omega, jt.mloc, jt.m, left, right)

    def piece_forces(self, run_forces: FloatArray, loads: LoadArrays) -> FloatArray:
        """Unfolded ``F^i`` of every piece (n, 3), N (clamp pieces: see below).

        The force from beyond the last piece of a clamp run is that of the next (free) piece
        plus its loads; inside a run it is indeterminate (the same value is reported).
        """
        q = loads.f + self.weights
        forces = self._fcoef @ q
        if self.n_inner:
            forces += self._run_map @ run_forces
        n = self.n
        for s, e in self.clamp_runs:
            forces[s : e + 1] = forces[e + 1] + q[e + 1] if e + 1 < n else 0.0
        return forces

    def _free_forces(self, run_forces: FloatArray, loads: LoadArrays) -> FloatArray:
        q = loads.f + self.weights
        forces = self._fcoef @ q
        if self.n_inner:
            forces += self._run_map @ run_forces
        return forces

    # ---------------------------------------------------------------- residual and Jacobian
    def residual(self, frames: FloatArray, run_forces: FloatArray, loads: LoadArrays) -> FloatArray:
        """Scaled residual vector, shape (size,)."""
        return self._residual(frames, run_forces, loads, self._joints(frames))

    def _residual(
        self, frames: FloatArray, run_forces: FloatArray, loads: LoadArrays, jt: _Joints
    ) -> FloatArray:
        return _balance_rows(
            frames,
            self.lengths,
            self._force_terms(run_forces, loads),
            loads.tau,
            jt.m,
            self.free,
            self._inner_first,
            self._inner_last,
            self._fixed_x,
            self.moment_scale,
            self.length_scale,
        )

    def _force_terms(self, run_forces: FloatArray, loads: LoadArrays) -> FloatArray:
        """``F^i + w_i / 2 + Σ r f`` (n, 3): the force terms of the pieces' moment balances."""
        return _force_terms(self._fcoef, loads.f, self.weights, loads.rf, self._run_map, run_forces)

    def jacobian(
        self,
        frames: FloatArray,
        run_forces: FloatArray,
        loads: LoadArrays,
        jt: _Joints | None = None,
    ) -> FloatArray:
        """Jacobian of :meth:`residual` w.r.t. the scaled unknowns, shape (size, size)."""
        return self._jacobian(frames, run_forces, loads, jt)[0]

    def _jacobian(
        self,
        frames: FloatArray,
        run_forces: FloatArray,
        loads: LoadArrays,
        jt: _Joints | None = None,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`jacobian` and the joints' ``∂m_j/∂δ_{j-1}``, ``∂m_j/∂δ_j`` (n-1, 3, 3) in it
        (one kernel call; ``jt``: the joints of ``frames``, else computed)."""
        if jt is None:
            jt = self._joints(frames)
        mat = self.material
        return _forward_jacobian(
            frames,
            jt.omega,
            jt.mloc,
            self._lengths_ro,
            float(mat.twist_stiffness),
            float(mat.bend_stiffness),
            self._fcoef,
            loads.f,
            self.weights,
            loads.rf,
            self._run_map,
            run_forces,
            self.free,
            self.free_index,
            self._inner_first,
            self._inner_last,
            self.moment_scale,
            self.force_scale,
            self.length_scale,
        )

    # ---------------------------------------------------------------- state updates
    def apply_step(
        self, frames: FloatArray, run_forces: FloatArray, step: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """The state after a step of the scaled unknowns (size,): frames ``R_i <- R_i
        Exp(δ_i)`` of the free pieces and run forces ``+ step · force_scale`` (one kernel call)."""
        return _stepped(
            frames,
            self.free,
            np.ascontiguousarray(step, dtype=np.float64),
            np.asarray(run_forces, dtype=np.float64).reshape(self.n_inner, 3),
            self.force_scale,
        )

    def _trial(
        self, frames: FloatArray, run_forces: FloatArray, step: FloatArray, loads: LoadArrays
    ) -> tuple[FloatArray, FloatArray, _Joints, FloatArray, float]:
        """:meth:`apply_step`, then the joints and the residual there (one kernel call); the
        last item is the residual's max-norm (NaN when it has a NaN)."""
        out, rf, omega, mloc, m, r, res = _trial_state(
            step, self.force_scale, *self._rows_args(frames, run_forces, loads)
        )
        return out, rf, _Joints(omega, mloc, m, None, None), r, res

    def _state(
        self, frames: FloatArray, run_forces: FloatArray, loads: LoadArrays
    ) -> tuple[_Joints, FloatArray, float]:
        """The joints and :meth:`residual` of a state (one kernel call) and the residual's
        max-norm (NaN when it has a NaN)."""
        omega, mloc, m, r, res = _state_rows(*self._rows_args(frames, run_forces, loads))
        return _Joints(omega, mloc, m, None, None), r, res

    def _rows_args(
        self, frames: FloatArray, run_forces: FloatArray, loads: LoadArrays
    ) -> tuple[Any, ...]:
        """The arguments of :func:`_state_rows` for a state of this model."""
        rest = self.rest_rotations
        mat = self.material
        return (
            frames,
            self.free,
            self._lengths_ro,
            float(mat.twist_stiffness),
            float(mat.bend_stiffness),
            self._zero_rest if rest is None else readonly(rest),
            self._fcoef,
            loads.f,
            self.weights,
            loads.rf,
            self._run_map,
            run_forces,
            loads.tau,
            self._inner_first,
            self._inner_last,
            self._fixed_x,
            self.moment_scale,
            self.length_scale,
        )

    def initial_run_forces(self, frames: FloatArray, loads: LoadArrays) -> FloatArray:
        """Run forces minimising the moment residuals of the given frames (linear LSQ)."""
        if not self.inner:
            return np.zeros((0, 3))
        zero = np.zeros((self.n_inner, 3))
        r0 = self.residual(frames, zero, loads)[: 3 * self.n_free]
        jac = self.jacobian(frames, zero, loads)[: 3 * self.n_free, 3 * self.n_free :]
        sol, *_ = np.linalg.lstsq(jac, -r0, rcond=None)
        return sol.reshape(self.n_inner, 3) * self.force_scale

    def newton(
        self,
        loads: LoadArrays,
        frames: FloatArray,
        run_forces: FloatArray | None = None,
        *,
        tol: float = 1e-11,
        max_iter: int = 40,
        solver: _LinearSolver | None = None,
        offset: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray, bool, int, float]:
        """Newton's method with backtracking from a given state.

        A factorised Jacobian is reused (chord steps) while a full step cuts the residual by
        :data:`_CHORD_RATE`; otherwise it is rebuilt and the step is line-searched.  ``solver``
        may hold the factorisation of a nearby state (a warm start).  ``offset`` (the
        residual's shape): solve ``residual = offset`` instead of ``residual = 0`` (the steps
        of :meth:`solve_from`).

        Returns
        -------
        frames, run_forces, converged, iterations, residual (max-norm, scaled)
        """
        frames = np.array(frames, dtype=np.float64)
        frames[self._clamp_index] = self.clamp_frames
        if run_forces is None:
            run_forces = self.initial_run_forces(frames, loads)
        run_forces = np.array(run_forces, dtype=np.float64).reshape(self.n_inner, 3)
        jt, r, res = self._state(frames, run_forces, loads)
        if offset is not None:
            r = r - offset
            res = float(np.abs(r).max())
        phi = float(r @ r)
        history = [res]  # residuals after steps with a fresh Jacobian
        nf3 = 3 * self.n_free
        it = 0
        for it in range(1, max_iter + 1):
            if res < tol:
                return frames, run_forces, True, it - 1, res
            if solver is not None:
                step, big = solver.step(r)
                if big < 0.5:
                    f_new, rf_new, jt_new, r_new, res_new = self._trial(
                        frames, run_forces, step, loads
                    )
                    if offset is not None:
                        r_new = r_new - offset
                        res_new = float(np.abs(r_new).max())
                    if math.isfinite(res_new) and res_new < _CHORD_RATE * res:
                        frames, run_forces, jt, r = f_new, rf_new, jt_new, r_new
                        phi, res = float(r @ r), res_new
                        continue
            # Fail fast when Newton stalls (far from the solution: continuation does better).
            if len(history) > 4 and history[-1] > 0.5 * history[-4]:
                break
            jac = self.jacobian(frames, run_forces, loads, jt)
            solver = _LinearSolver(jac, nf3)
            step, big = solver.step(r)
            if not np.isfinite(big):
                break
            # Limit rotation steps to keep Log maps well inside (-π, π).
            alpha = min(1.0, 0.5 / big) if big > 0 else 1.0
            accepted = False
            for _ in range(12):
                scaled = alpha * step
                f_new, rf_new, jt_new, r_new, res_new = self._trial(
                    frames, run_forces, scaled, loads
                )
                if offset is not None:
                    r_new = r_new - offset
                    res_new = float(np.abs(r_new).max())
                phi_new = float(r_new @ r_new)
                if np.isfinite(phi_new) and phi_new <= (1.0 - 1e-4 * alpha) * phi:
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:
                break
            frames, run_forces, jt, r, phi, res = f_new, rf_new, jt_new, r_new, phi_new, res_new
            history.append(res)
            if alpha < 1.0:
                solver = None  # far from the solution: rebuild before the next step
            if _max_abs(scaled, scaled.shape[0]) < 1e-15:
                break
        return frames, run_forces, res < tol, it, res

    def solve(
        self,
        loads: Iterable[PointLoad] | LoadArrays,
        frames: FloatArray | None = None,
        run_forces: FloatArray | None = None,
        *,
        tol: float = 1e-11,
        max_iter: int = 40,
        from_loads: LoadArrays | None = None,
        max_halvings: int = 8,
        direct: bool = True,
    ) -> tuple[FloatArray, FloatArray, bool, int, float]:
        """Equilibrium for ``loads`` from a start state, with load continuation on failure.

        ``from_loads`` are the loads at which the start state is an equilibrium (default: no
        contact loads, gravity only); continuation moves from them to ``loads`` in steps,
        halving a step that fails, given up after more than ``max_halvings`` failures in a
        row (:func:`_continuation`), and past a fold of that path by arc length
        (:meth:`_arclength`).  ``direct``: Newton at ``loads`` from the start state first
        (a start near the solution); ``False`` (and no ``from_loads``) follows the path of a
        slowly loaded wire instead: the weightless wire's equilibrium from the start state
        (:meth:`initial_frames`' guess is that of a single clamp), gravity by continuation,
        then the loads.  Newton at the full loads from a start that knows nothing of them can
        end on an unstable equilibrium (a free end curled up against a pull down, a floppy
        cantilever standing up).  Where that path fails, the direct one is taken.
        """
        la = loads if isinstance(loads, LoadArrays) else self.load_arrays(loads)
        if frames is None:
            frames = self.initial_frames()
        zero = np.zeros_like(la.f)
        base = from_loads if from_loads is not None else LoadArrays(zero, zero, zero)
        total_it = 0
        if not direct and from_loads is None:
            # The wire without weight first (a counter-load cancels each piece's weight at its
            # middle; the guess of a single clamp is its exact equilibrium), then gravity, then
            # the loads; where that fails (Newton from a guess far from the weightless shape,
            # e.g. a long sagging span), the direct path below.
            weightless = LoadArrays(-self.weights, -0.5 * self.weights, zero)
            f0, rf0, ok, total_it, res = self.newton(
                weightless, frames, run_forces, tol=tol, max_iter=max_iter
            )
            if ok:
                f0, rf0, ok, total_it, res = self._path(
                    weightless, base, f0, rf0, tol, max_iter, max_halvings, total_it
                )
            if ok:
                out = self._path(base, la, f0, rf0, tol, max_iter, max_halvings, total_it)
                if out[2]:
                    return out
                total_it = out[3]
        out = self.newton(la, frames, run_forces, tol=tol, max_iter=max_iter)
        if out[2]:
            return out[0], out[1], True, total_it + out[3], out[4]
        total_it += out[3]
        f0, rf0, ok, it, res = self.newton(base, frames, run_forces, tol=tol, max_iter=max_iter)
        total_it += it
        if not ok:
            return f0, rf0, False, total_it, res
        return self._path(base, la, f0, rf0, tol, max_iter, max_halvings, total_it)

    def _path(
        self,
        base: LoadArrays,
        target: LoadArrays,
        frames: FloatArray,
        run_forces: FloatArray,
        tol: float,
        max_iter: int,
        max_halvings: int,
        iterations: int,
    ) -> tuple[FloatArray, FloatArray, bool, int, float]:
        """From the equilibrium ``frames, run_forces`` at ``base`` to ``target`` along the
        loads ``base + s (target - base)``: natural continuation (:func:`_continuation`), past
        a fold by arc length (:meth:`_arclength`)."""

        def step(s: float, f: FloatArray, rf: FloatArray) -> tuple[Any, ...]:
            return self.newton(base.toward(target, s), f, rf, tol=tol, max_iter=max_iter)

        out = _continuation(step, frames, run_forces, iterations, max_halvings)
        if out[2]:
            return out
        # The path has a fold (the wire snaps through): follow it by arc length.
        arc = self._arclength(
            base, target, frames, run_forces, tol=tol, max_iter=max_iter, iterations=out[3]
        )
        return arc if arc[2] else (*out[:3], arc[3], out[4])

    def _arclength(
        self,
        base: LoadArrays,
        target: LoadArrays,
        frames: FloatArray,
        run_forces: FloatArray,
        *,
        tol: float,
        max_iter: int,
        iterations: int,
    ) -> tuple[FloatArray, FloatArray, bool, int, float]:
        """Equilibrium at ``target`` by pseudo-arclength continuation in the load factor ``s``
        of ``base + s (target - base)`` from the equilibrium ``frames, run_forces`` at
        ``s = 0`` (Keller): each step predicts along the path's unit tangent ``t`` (the null
        vector of ``[J, ∂r/∂s]``, oriented as the last) and corrects by Newton on the
        equilibrium and the hyperplane ``t · (z - z_pred) = 0`` (the bordered system, dense), so
        that the path passes folds where ``s`` turns back (a snap-through); on crossing
        ``s = 1``, Newton at the target.  The residual is affine in the loads, so ``∂r/∂s =
        r(target) - r(base)`` exactly.  Step lengths 0.1 (in the scaled unknowns and ``s``),
        ×1.5 after a success, halved after a failure, at most :data:`CONTINUATION_STEPS`
        steps."""
        size, nf3 = self.size, 3 * self.n_free

        def system(f: FloatArray, rf: FloatArray, s: float) -> tuple[FloatArray, FloatArray]:
            jt = self._joints(f)
            r0 = self._residual(f, rf, base, jt)
            rs = self._residual(f, rf, target, jt) - r0
            bordered = np.zeros((size + 1, size + 1))
            bordered[:size, :size] = self.jacobian(f, rf, base.toward(target, s), jt)
            bordered[:size, size] = rs
            return r0 + s * rs, bordered

        def solve_bordered(a: FloatArray, rhs: FloatArray) -> FloatArray | None:
            try:
                out = np.linalg.solve(a, rhs)
            except np.linalg.LinAlgError:
                return None
            return out if np.all(np.isfinite(out)) else None

        f, rf, s = np.array(frames, dtype=np.float64), np.array(run_forces, dtype=np.float64), 0.0
        tangent = np.zeros(size + 1)
        tangent[size] = 1.0
        e = tangent.copy()  # the tangent's bordered right-hand side
        _, at_point = system(f, rf, s)  # the bordered matrix at the last point on the path
        h, total_it, res = 0.1, iterations, float("inf")
        for _ in range(CONTINUATION_STEPS):
            if h < _CONTINUATION_MIN_STEP:
                break
            a = at_point.copy()
            a[size] = tangent
            t = solve_bordered(a, e)
            if t is None:
                break
            t /= np.linalg.norm(t)
            if t @ tangent < 0:
                t = -t
            fc, rfc = self.apply_step(f, rf, h * t[:size])
            sc, moved, ok = s + h * t[size], np.zeros(size + 1), False
            for _it in range(max_iter):
                total_it += 1
                r, a = system(fc, rfc, sc)
                a[size] = t
                gap = float(t @ moved)
                res = float(np.abs(r).max())
                if res < tol and abs(gap) < tol:
                    ok = True
                    break
                d = solve_bordered(a, -np.append(r, gap))
                if d is None or np.abs(d[:nf3]).max(initial=0.0) > 0.5:
                    break
                fc, rfc = self.apply_step(fc, rfc, d[:size])
                sc += float(d[size])
                moved += d
            if not ok:
                h *= 0.5
                continue
            if sc >= 1.0:  # crossed the target: Newton there from the point past it
                out = self.newton(target, fc, rfc, tol=tol, max_iter=max_iter)
                return out[0], out[1], out[2], total_it + out[3], out[4]
            f, rf, s, tangent, at_point = fc, rfc, sc, t, a
            h = min(1.5 * h, 0.5)
        return f, rf, False, total_it, res

    def solve_from(
        self,
        loads: LoadArrays,
        frames: FloatArray,
        *,
        tol: float = 1e-11,
        max_iter: int = 25,
        max_halvings: int = 8,
    ) -> tuple[FloatArray, FloatArray, bool, int, float]:
        """Equilibrium for ``loads`` on the branch of a shape that is no equilibrium (e.g. a
        measured one): the fixed-point homotopy ``residual(z) = (1 - s) residual(z₀)`` from
        ``s = 0``, where the start state ``z₀`` (``frames``, their guessed run forces) solves
        it, to ``s = 1``, each step Newton from the secant prediction of the last two solutions
        (:func:`_continuation`; steps of 1/4 doubled after a success,
        halved after a failure, at most ``max_halvings`` failures in a row).

        Where Newton from ``z₀`` itself stalls or goes elsewhere (e.g. from a loaded wire's
        shape to its unloaded equilibrium far from it), the path keeps to the equilibrium
        connected to the shape.

        Returns
        -------
        frames, run_forces, converged, iterations, residual (max-norm, scaled)
        """
        f0 = np.array(frames, dtype=np.float64)
        f0[list(self.clamp_pieces)] = self.clamp_frames
        rf0 = self.initial_run_forces(f0, loads)
        r0 = self._residual(f0, rf0, loads, self._joints(f0))
        if not np.all(np.isfinite(r0)):
            return f0, rf0, False, 0, float("inf")

        def step(s: float, f: FloatArray, rf: FloatArray) -> tuple[Any, ...]:
            off = None if s >= 1.0 else (1.0 - s) * r0
            return self.newton(loads, f, rf, tol=tol, max_iter=max_iter, offset=off)

        return _continuation(step, f0, rf0, 0, max_halvings)

    # ---------------------------------------------------------------- outputs
    def equilibrium_result(
        self,
        frames: FloatArray,
        run_forces: FloatArray,
        loads: LoadArrays,
        converged: bool,
        iterations: int,
        residual: float,
    ) -> Equilibrium:
        """Package a state as an :class:`Equilibrium`."""
        forces = self.piece_forces(run_forces, loads)
        w = self.weights
        beyond_w = np.cumsum(w[::-1], axis=0)[::-1] - w
        folded = forces - beyond_w
        return Equilibrium(
            nodes=self.nodes(frames),
            frames=frames.copy(),
            forces=forces,
            internal_forces=folded,
            clamp_forces=self.clamp_forces(run_forces, loads),
            converged=bool(converged),
            iterations=int(iterations),
            residual=float(residual),
        )

    def clamp_forces(self, run_forces: FloatArray, loads: LoadArrays) -> FloatArray:
        """Force each clamp run applies to the rod, (k, 3), N (affine in forces and loads).

        Force balance of the run ``s..e``: ``F^{s-1} = F^e + Σ (f + w) + f_clamp``.
        """
        forces = self._free_forces(run_forces, loads)
        q = loads.f + self.weights
        n = self.n
        out = []
        for s, e in self.clamp_runs:
            f_before = forces[s - 1] if s > 0 else np.zeros(3)
            f_after = forces[e + 1] + q[e + 1] if e + 1 < n else np.zeros(3)
            out.append(f_before - f_after - q[s : e + 1].sum(axis=0))
        return np.array(out)

    # ---------------------------------------------------------------- sensitivities
    def node_jacobian(self, frames: FloatArray) -> FloatArray:
        """``∂x / ∂z`` of the nodes w.r.t. the Newton unknowns, (3(n+1), size).

        Rows of nodes fixed by clamps are zero; run forces do not move nodes.
        """
        return _node_rows(frames, self.lengths, self._sign, self.free, self.size)

    def load_jacobian(
        self, frames: FloatArray, pieces: Sequence[int], fractions: ArrayLike
    ) -> FloatArray:
        """``∂ residual / ∂ f_k`` for a force on each listed piece, (size, 3 · len(pieces)).

        Forces on clamp pieces give zero columns (the clamp takes them).
        """
        pieces = np.asarray(pieces, dtype=np.int64)
        fr = np.asarray(fractions, dtype=np.float64)
        if fr.shape != (pieces.size,) or not fr.flags.c_contiguous:
            fr = np.ascontiguousarray(np.broadcast_to(fr, (pieces.size,)))
        return _load_rows(
            frames,
            self.lengths,
            self._fcoef,
            pieces,
            fr,
            self.is_clamp,
            self.free,
            self.size,
            self.moment_scale,
        )

    def fraction_jacobian(
        self, frames: FloatArray, pieces: Sequence[int], forces: ArrayLike
    ) -> FloatArray:
        """``∂ residual / ∂ r_k`` for the fraction of each listed load, (size, len(pieces))."""
        f = np.ascontiguousarray(np.asarray(forces, dtype=np.float64).reshape(-1, 3))
        pieces = np.asarray(pieces, dtype=np.int64)
        return _fraction_rows(
            frames, self.lengths, pieces, f, self.free_index, self.size, self.moment_scale
        )

    def roll_jacobian(
        self,
        frames: FloatArray,
        run: int,
        moment_jacobians: tuple[FloatArray, FloatArray] | None = None,
    ) -> FloatArray:
        """``∂ residual / ∂ψ`` for a roll ``R_c <- R_c Exp(ψ e_x)`` of every piece of a clamp run.

        ``moment_jacobians``: the joints' ``∂m_j/∂δ_{j-1}``, ``∂m_j/∂δ_j`` (n-1, 3, 3) of
        ``frames`` (:meth:`factor`'s), else computed for the two joints of the run.

        Returns shape (size,).
        """
        s, e = self.clamp_runs[run]
        out = np.zeros(self.size)
        if s > 0 and not self.is_clamp[s - 1]:
            if moment_jacobians is None:
                right = self._joint_jacobians(frames, s)[1]
            else:
                right = moment_jacobians[1][s - 1]
            rr = self.free_index[s - 1]
            out[3 * rr : 3 * rr + 3] += right @ _EX  # +m_s on piece s-1 (right piece s)
        if e + 1 < self.n and not self.is_clamp[e + 1]:
            if moment_jacobians is None:
                left = self._joint_jacobians(frames, e + 1)[0]
            else:
                left = moment_jacobians[0][e]
            rr = self.free_index[e + 1]
            out[3 * rr : 3 * rr + 3] -= left @ _EX  # -m_{e+1} on piece e+1 (left piece e)
        return out / self.moment_scale

    def rest_jacobian(self, frames: FloatArray) -> FloatArray:
        """``∂ residual / ∂ω^rest`` of the rest joint rotation vectors, (size, 3(n-1)).

        Column ``3(j-1) + a`` is component ``a`` of ``ω^rest_j``.  With
        ``m_j = R_{j-1} K_j (ω_j - ω^rest_j)``, ``∂m_j/∂ω^rest_j = -R_{j-1} K_j``; joint ``j``
        adds ``m_j`` to the balance of piece ``j-1`` and ``-m_j`` to that of piece ``j``.
        """
        n = self.n
        mat = self.material
        stiffness = np.array([mat.twist_stiffness, mat.bend_stiffness, mat.bend_stiffness])
        dm = -frames[:-1] * (stiffness[None, None, :] / self.lengths[:-1, None, None])
        out = np.zeros((self.size, 3 * (n - 1)))
        fi = self.free_index
        for j in range(1, n):
            cols = slice(3 * (j - 1), 3 * j)
            if fi[j - 1] >= 0:
                r = fi[j - 1]
                out[3 * r : 3 * r + 3, cols] += dm[j - 1]
            if fi[j] >= 0:
                r = fi[j]
                out[3 * r : 3 * r + 3, cols] -= dm[j - 1]
        return out / self.moment_scale

    def _joint_jacobians(self, frames: FloatArray, j: int) -> tuple[FloatArray, FloatArray]:
        """``∂m_j/∂δ_{j-1}`` and ``∂m_j/∂δ_j`` of joint ``j``, (3, 3) each."""
        mat = self.material
        pair, ell = frames[j - 1 : j + 1], self.lengths[j - 1 : j + 1]
        rest = None if self.rest_rotations is None else self.rest_rotations[j - 1 : j]
        omega, mloc, _ = cable_joint_moments(
            pair, ell, mat.twist_stiffness, mat.bend_stiffness, rest
        )
        left, right = cable_moment_jacobians(
            pair, omega, mloc, ell, mat.twist_stiffness, mat.bend_stiffness
        )
        return left[0], right[0]

    def scale_jacobian(
        self, frames: FloatArray, run_forces: FloatArray, loads: LoadArrays, base: ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """Derivatives w.r.t. a scale ``s`` of the free pieces' lengths ``l_i = s · base_i``.

        Returns
        -------
        dres : ndarray, shape (size,)
            ``∂ residual / ∂s`` at fixed unknowns (run forces held).
        dnodes : ndarray, shape (n+1, 3)
            ``∂ x / ∂s`` of the nodes at fixed frames.
        """
        b = np.where(self.is_clamp, 0.0, np.asarray(base, dtype=np.float64))
        t = frames[:, :, 0]
        jt = self._joints(frames)
        v = self._force_terms(run_forces, loads)
        dw = b[:, None] * (self.material.mass_per_length * self.gravity)[None]  # ∂w_i/∂s
        dforce = self._fcoef @ dw
        e = self.lengths[:, None] * t
        de = b[:, None] * t
        dres = cross(de, v) + cross(e, dforce + 0.5 * dw)
        dm = -jt.m * (b[:-1] / self.lengths[:-1])[:, None]  # ∂m_j/∂s
        dres[:-1] += dm
        dres[1:] -= dm
        out = dres[self.free].ravel() / self.moment_scale
        if self.n_inner:
            out = np.concatenate([out, (self._closure @ de).ravel() / self.length_scale])
        dx = self._sign @ de
        dx[self.fixed_nodes] = 0.0
        return out, dx

    def factor(
        self, frames: FloatArray, run_forces: FloatArray, loads: LoadArrays
    ) -> _LinearSolver:
        """A solver with the Jacobian at a state (``.solve(rhs)``, for the sensitivities; its
        ``moment_jacobians`` are the joints' derivatives there, for :meth:`roll_jacobian`)."""
        jac, left, right = self._jacobian(frames, run_forces, loads)
        solver = _LinearSolver(jac, 3 * self.n_free)
        solver.moment_jacobians = (left, right)
        return solver


def _hermite_run(
    p0: FloatArray,
    t0: FloatArray,
    p1: FloatArray,
    t1: FloatArray,
    lengths: FloatArray,
    down: FloatArray,
) -> FloatArray:
    """Nodes from ``p0`` to ``p1`` along a smooth curve as long as the run.

    A cubic Hermite curve with the clamps' tangents (scaled by the chord) plus a sag
    ``k · 4 s (1 - s)`` along ``down`` (gravity, made perpendicular to the chord); ``k`` is
    found by bisection so that the curve has the run's arc length (if the Hermite curve is
    already too long, its tangents are shortened instead).  Nodes sit at the cumulative piece
    lengths along it, ``p1`` exactly.
    """
    s = np.linspace(0.0, 1.0, 801)[:, None]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    bump = 4.0 * s * (1.0 - s)
    total = float(lengths.sum())
    chord_v = p1 - p0
    chord = float(np.linalg.norm(chord_v))
    u = chord_v / chord if chord > 0 else np.array([1.0, 0.0, 0.0])
    d = np.asarray(down, dtype=np.float64) - (np.asarray(down) @ u) * u
    if np.linalg.norm(d) < 1e-9:
        d = np.cross(u, [0.0, 0.0, 1.0] if abs(u[2]) < 0.9 else [1.0, 0.0, 0.0])
    d = d / np.linalg.norm(d)

    def curve(k_tan: float, k_sag: float) -> FloatArray:
        return h00 * p0 + h10 * k_tan * t0 + h01 * p1 + h11 * k_tan * t1 + k_sag * bump * d

    def arc(pts: FloatArray) -> float:
        return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())

    def root(length: Callable[[float], float], hi: float) -> float:
        """``k`` in [0, hi] with ``length(k) = total`` (increasing): false position with the
        Illinois rule, to a relative bracket of 1e-15 (bisection's answer in ~10 calls)."""
        lo, f_lo, f_hi = 0.0, length(0.0) - total, length(hi) - total
        if f_hi <= 0.0:
            return hi
        side = 0
        for _ in range(100):
            if hi - lo <= 1e-15 * max(hi, 1e-300):
                break
            mid = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
            if not lo < mid < hi:
                mid = 0.5 * (lo + hi)
            f_mid = length(mid) - total
            if f_mid == 0.0:
                return mid
            if f_mid < 0.0:
                lo, f_lo = mid, f_mid
                if side < 0:
                    f_hi *= 0.5
                side = -1
            else:
                hi, f_hi = mid, f_mid
                if side > 0:
                    f_lo *= 0.5
                side = 1
        return 0.5 * (lo + hi)

    scale = max(chord, 1e-9)
    if arc(curve(scale, 0.0)) <= total:
        pts = curve(scale, root(lambda k: arc(curve(scale, k)), total))
    else:
        pts = curve(root(lambda k: arc(curve(k, 0.0)), scale), 0.0)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    targets = np.concatenate([[0.0], np.cumsum(lengths)]) * cum[-1] / total
    out = np.stack([np.interp(targets, cum, pts[:, k]) for k in range(3)], axis=1)
    out[-1] = p1
    return out


def consecutive_runs(pieces: Iterable[int]) -> tuple[tuple[int, int], ...]:
    """Maximal runs ``(first, last)`` (inclusive) of consecutive indices in sorted ``pieces``."""
    runs: list[tuple[int, int]] = []
    for p in pieces:
        if runs and p == runs[-1][1] + 1:
            runs[-1] = (runs[-1][0], p)
        else:
            runs.append((p, p))
    return tuple(runs)


def equilibrium(
    lengths: ArrayLike,
    material: Material,
    clamps: Sequence[ClampPose],
    loads: Iterable[PointLoad] = (),
    gravity: ArrayLike = (0.0, 0.0, -9.81),
    *,
    initial: Rod | FloatArray | None = None,
    tol: float = 1e-11,
    max_iter: int = 40,
    rest: RestShape | Rod | ArrayLike | None = None,
) -> Equilibrium:
    """Static equilibrium shape of the discrete cable rod for given clamps and loads.

    Parameters
    ----------
    lengths : array_like, shape (n,)
        Piece lengths (m).
    material : Material
    clamps : sequence of ClampPose
        Known poses of the clamped pieces (at least one).
    loads : iterable of PointLoad
        Dead loads (N) at a fraction along their piece, with optional couples (N·m).
    gravity : array_like, shape (3,)
        m/s².
    initial : Rod or ndarray, optional
        Start shape: a Rod (its frames, e.g. a previous equilibrium), frames (n, 3, 3) or
        nodes (n+1, 3), from which Newton starts at the full loads.  Default: straight
        continuation of the clamps (:meth:`StaticRod.guess_nodes`), its equilibrium under
        gravity, then continuation in the loads (the path of a slowly loaded wire).
    tol : float
        Max-norm of the scaled residual (moments over ``EI/l``, closures over ``l``).
    max_iter : int
        Newton iterations per solve.
    rest : Rod or array_like, shape (n+1, 3), optional
        The rest shape: a Rod with the material frames at rest (they give the rest twist and
        which way the rest curvature points in the clamps), or nodes (their zero-twist frames
        as placed are the material frames at rest).  ``None``: straight at rest.

    Returns
    -------
    Equilibrium
    """
    model = StaticRod(lengths, material, clamps, gravity, rest=rest)
    la = model.load_arrays(loads)
    direct = initial is not None
    if initial is None:
        frames = model.initial_frames()
    elif isinstance(initial, Rod):
        frames = initial.frames if initial.frames_given else model.initial_frames(initial.nodes)
    else:
        arr = np.asarray(initial, dtype=np.float64)
        if arr.shape == (model.n, 3, 3):
            frames = arr
        elif arr.shape == (model.n + 1, 3):
            frames = model.initial_frames(arr)
        else:
            raise ValueError(
                f"initial must be a Rod, frames ({model.n}, 3, 3) or nodes ({model.n + 1}, 3), "
                f"got {arr.shape}"
            )
    fr, rf, ok, it, res = model.solve(la, frames, tol=tol, max_iter=max_iter, direct=direct)
    return model.equilibrium_result(fr, rf, la, ok, it, res)
