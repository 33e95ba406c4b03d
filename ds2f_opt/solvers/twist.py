"""Twist of a rod seen from positions only: the unknown twist angle at each joint.

A camera sees the nodes, not the material frames.  With zero-twist frames the elastic couples
miss the twist moment that a 3D load between two clamps puts into the wire (DESIGN.md section
4, "Positions only").  This module solves for it from the balance of the undisturbed pieces.

Model
-----
Frame ``j`` is the parallel transport of frame ``j-1`` turned by the twist angle ``ψ_j``
about the tangent; the couples ``c^i(ψ)`` and their derivatives come from the elastic model
(:func:`ds2f_opt.elastic.joint_terms`, closed form in :mod:`ds2f_opt.elastic`): joint ``j``
adds ``P_j(ψ_j)`` to ``c^{j-1}`` and ``Q_j(ψ_j)`` to ``c^j``, so the Gauss-Newton solves below
need no finite differences.

Solves
------
Undisturbed piece ``i`` of a run with folded force ``G``: ``r_i = (e^i × G - g^i(ψ)) / ℓ_i = 0``
(N) with ``g^i(ψ) = -c^i(ψ) - e^i × (Σ_{j>i} w_j + w_i/2)`` (DESIGN.md section 4).

- :func:`linear_window_fit`, :func:`linear_twist`: the linear model, one twist moment ``τ``
  per window or run, ``ψ_j = τ / k_j`` with ``k_j`` the twist stiffness of the joint, and the
  couples linearised about zero twist (``g^i ← g^i - τ d^i``; for the cable model
  ``d^i ≈ t^i - t^{i-1}`` plus the first-order coupling of twist into bending).
- :func:`exact_window_fit`: unknown ``ψ`` at each of a window's joints and its ``G``, batched
  Levenberg-Marquardt over all windows at once (7 unknowns, 9 residuals for 3 pieces).
- :func:`solve_twist`: all runs at once, one ``ψ`` per joint (shared by adjacent runs) and one
  ``G`` per run; the normal equations are solved by a Schur complement on the tridiagonal
  ``ψ`` block, so a step costs O(n).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.linalg import get_lapack_funcs

from ..elastic import TwistJoints, add_joint_couples, couples_at_twist, joint_terms, twist_joints
from ..mechanics import boundary_forces, folded_rhs
from ..problem import Problem
from ..rod import FloatArray
from ..so3 import cross, skew

__all__ = [
    "JointModel",
    "TwistSolution",
    "WindowFit",
    "exact_window_fit",
    "joint_model",
    "linear_twist",
    "linear_window_fit",
    "solve_twist",
    "twist_couples",
    "window_index",
    "window_residuals",
]


@dataclass(frozen=True, eq=False)
class JointModel(TwistJoints):
    """The joints of a problem's rod for the twist solve: the elastic model's
    :class:`~ds2f_opt.elastic.TwistJoints` and the gravity part of the balance.

    Built once per problem by :func:`joint_model`.

    Attributes
    ----------
    gravity_term : ndarray, shape (n, 3)
        ``e^i × (Σ_{j>i} w_j + w_i / 2)`` (N·m), so ``g^i = -c^i - gravity_term^i``.
    """

    gravity_term: FloatArray


def joint_model(problem: Problem) -> JointModel:
    """Precompute the joint geometry of ``problem.rod`` for its elastic model.

    Parameters
    ----------
    problem : Problem
        Its ``model`` selects the couple model (``"cable"`` or ``"der"``); its ``couples`` are
        used as the DER bending part (they are the zero-twist couples when the problem is
        positions-only).

    Returns
    -------
    JointModel
    """
    if problem.rest is not None:
        raise ValueError(
            "the twist solve assumes a straight rest shape: give frames (or twist='zero') "
            "with rest="
        )
    rod = problem.rod
    base = problem.couples if problem.model == "der" else None
    joints = twist_joints(rod.edges, problem.material, problem.model, base)
    grav = -folded_rhs(rod, np.zeros((rod.n, 3)), problem.weights)  # e^i × (Σ_{j>i} w_j + w_i/2)
    return JointModel(**vars(joints), gravity_term=grav)


def twist_couples(problem: Problem, angles: FloatArray, jm: JointModel | None = None) -> FloatArray:
    """Model couples of ``problem.rod``'s nodes with twist angles ``angles`` at the joints.

    The same as :func:`ds2f_opt.elastic.elastic_torques` of the frames
    :func:`~ds2f_opt.rod.zero_twist_frames` builds with these angles, from the closed form of
    :mod:`ds2f_opt.elastic`, without frames.

    Parameters
    ----------
    problem : Problem
    angles : ndarray, shape (n-1,)
        rad.
    jm : JointModel, optional
        Reuse a precomputed :func:`joint_model`.

    Returns
    -------
    ndarray, shape (n, 3)
        N·m.
    """
    psi = np.asarray(angles, dtype=np.float64)
    if psi.shape != (problem.n - 1,):
        raise ValueError(f"angles must have shape ({problem.n - 1},), got {psi.shape}")
    return couples_at_twist(joint_model(problem) if jm is None else jm, psi)


# --------------------------------------------------------------------------------------------
# Windows: many small independent runs of equal length, batched.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class WindowFit:
    """Fits of all windows of ``size`` consecutive pieces (window ``w`` = pieces ``w .. w+size-1``).

    Attributes
    ----------
    forces : ndarray, shape (W, 3)
        Folded force ``G`` of each window (N).
    residuals : ndarray, shape (W,)
        ``sqrt(Σ_i |e^i × G - g^i|²)`` over the window's pieces (N·m), the paper's
        ``|A G* - C|``.
    angles : ndarray, shape (W, size+1)
        Twist angle of the window's joints ``w .. w+size`` (rad; 0 for the nonexistent joints
        0 and n).
    iterations : int
    converged : bool
    """

    forces: FloatArray
    residuals: FloatArray
    angles: FloatArray
    iterations: int
    converged: bool


def window_index(n: int, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pieces and joints of the windows of ``size`` pieces of an ``n``-piece rod.

    Returns
    -------
    pieces : ndarray of int, shape (W, size)
        Window ``w`` has the pieces ``w .. w+size-1`` (``W = n - size + 1``).
    joints : ndarray of int, shape (W, size+1)
        Its joints ``w .. w+size``, clipped to ``1 .. n-1``.
    valid : ndarray of bool, shape (W, size+1)
        Whether the joint exists (joints 0 and n do not).
    """
    starts = np.arange(n - size + 1)
    pieces = starts[:, None] + np.arange(size)[None]
    joints = starts[:, None] + np.arange(size + 1)[None]
    valid = (joints >= 1) & (joints <= n - 1)
    return pieces, np.clip(joints, 1, n - 1), valid


def _linear_terms(jm: JointModel) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The couples linearised about zero twist: ``c^i ≈ c^i(0) + Σ_j (dP_j, dQ_j)(0) ψ_j``.

    Returns
    -------
    c0 : ndarray, shape (n, 3)
        ``c^i(0)`` (N·m).
    dp0, dq0 : ndarray, shape (n-1, 3)
        ``dP/dψ``, ``dQ/dψ`` at zero twist (N·m/rad).
    d : ndarray, shape (n, 3)
        ``d^i`` of the linear model, ``c^i ≈ c^i(0) + τ d^i`` for a constant twist moment
        ``τ`` (``ψ_j = τ / k_j``; dimensionless).
    """
    n = jm.n
    p0, q0, dp0, dq0 = joint_terms(jm, np.arange(1, n), np.zeros(n - 1))
    c0 = jm.base.copy()
    add_joint_couples(c0, p0, q0)
    d = np.zeros((n, 3))
    add_joint_couples(d, dp0 / jm.stiffness[:, None], dq0 / jm.stiffness[:, None])
    return c0, dp0, dq0, d


def linear_window_fit(problem: Problem, size: int = 3, jm: JointModel | None = None) -> WindowFit:
    """Linear twist model on every window: unknowns ``G`` and one twist moment ``τ``.

    Rows ``(e^i × G + τ d^i - g^i(0)) / ℓ_i``, closed-form 4×4 normal equations per window.
    The angles are ``ψ_j = τ / k_j``.
    """
    jm = joint_model(problem) if jm is None else jm
    n = jm.n
    c0, _, _, d = _linear_terms(jm)
    rows, rhs = _linear_rows(jm, c0, d)
    pieces, joints, valid = window_index(n, size)
    a = rows[pieces].reshape(len(pieces), 3 * size, 4)
    y = rhs[pieces].reshape(len(pieces), 3 * size)
    x, res = _batched_lstsq(a, y, jm.lengths[pieces])
    tau = x[:, 3]
    angles = np.where(valid, tau[:, None] / jm.stiffness[joints - 1], 0.0)
    return WindowFit(x[:, :3], res, angles, 1, True)


def _linear_rows(jm: JointModel, c0: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Row-normalised linear-model rows ``[[e^i]_× / ℓ_i, d^i / ℓ_i]`` (n, 3, 4) and rhs (n, 3)."""
    il = 1.0 / jm.lengths
    rows = np.empty((jm.n, 3, 4))
    rows[:, :, :3] = skew(jm.edges) * il[:, None, None]
    rows[:, :, 3] = d * il[:, None]
    rhs = -(c0 + jm.gravity_term) * il[:, None]  # g^i(0) / ℓ_i
    return rows, rhs


def _batched_lstsq(
    a: FloatArray, y: FloatArray, lengths: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Least squares of many small systems by normal equations; residual back in N·m."""
    h = np.einsum("wri,wrj->wij", a, a)
    g = np.einsum("wri,wr->wi", a, y)
    k = h.shape[-1]
    ridge = 1e-13 * np.trace(h, axis1=1, axis2=2)[:, None, None] * np.eye(k)[None]
    x = np.linalg.solve(h + ridge, g[..., None])[..., 0]
    r = (np.einsum("wri,wi->wr", a, x) - y).reshape(len(a), -1, 3) * lengths[..., None]
    return x, np.sqrt(np.einsum("wkc,wkc->w", r, r))


def window_residuals(
    jm: JointModel,
    pieces: np.ndarray,
    joints: np.ndarray,
    valid: np.ndarray,
    g: FloatArray,
    psi: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Row-normalised residuals of windows with forces ``g`` and angles ``psi``.

    Parameters
    ----------
    jm : JointModel
    pieces, joints, valid : ndarray
        From :func:`window_index` (or a subset of its windows).
    g : ndarray, shape (W, 3)
        Folded force of each window (N).
    psi : ndarray, shape (W, L+1)
        Twist angles of the windows' joints (rad).

    Returns
    -------
    r : ndarray, shape (W, L, 3)
        ``(e^i × G - g^i(ψ)) / ℓ_i`` (N).
    da, db : ndarray, shape (W, L, 3)
        Their derivatives with respect to the angle of the piece's first and second joint,
        ``dQ/ℓ`` and ``dP/ℓ`` (N/rad).
    """
    p, q, dp, dq = joint_terms(jm, joints, psi)
    vm = valid[..., None]
    p, q, dp, dq = p * vm, q * vm, dp * vm, dq * vm
    e = jm.edges[pieces]
    il = (1.0 / jm.lengths[pieces])[..., None]
    c = jm.base[pieces] + p[:, 1:] + q[:, :-1]
    r = (cross(e, g[:, None, :]) + c + jm.gravity_term[pieces]) * il
    return r, dq[:, :-1] * il, dp[:, 1:] * il


def exact_window_fit(
    problem: Problem,
    size: int = 3,
    *,
    start: WindowFit | None = None,
    max_iter: int = 30,
    atol: float = 0.0,
    jm: JointModel | None = None,
) -> WindowFit:
    """Exact twist on every window: ``ψ`` at each of its joints and ``G``, batched LM.

    Parameters
    ----------
    problem : Problem
    size : int
        Pieces per window (3: the paper's condition B).
    start : WindowFit, optional
        Initial ``G`` and angles; default :func:`linear_window_fit`.
    max_iter : int
    atol : float
        A window whose residual ``|A G - C|`` falls below this (N·m) stops iterating: its
        exact value no longer matters (a detection threshold far above it).
    jm : JointModel, optional

    Returns
    -------
    WindowFit
    """
    jm = joint_model(problem) if jm is None else jm
    n = jm.n
    pieces, joints, valid = window_index(n, size)
    nw, nj = pieces.shape[0], size + 1
    fit0 = linear_window_fit(problem, size, jm) if start is None else start
    g = fit0.forces.copy()
    psi = np.where(valid, fit0.angles, 0.0)
    sk = skew(jm.edges[pieces]) * (1.0 / jm.lengths[pieces])[..., None, None]  # (W, L, 3, 3)
    lam = np.full(nw, 1e-6)
    r, da, db = window_residuals(jm, pieces, joints, valid, g, psi)
    cost = np.einsum("wlc,wlc->w", r, r)
    nu = 3 + nj
    diag_idx = np.arange(nu)
    converged = False
    it = 0
    scale_psi = np.where(valid, 1.0, 0.0)
    tiny = (1e-15 * max(float(np.abs(jm.gravity_term).max()), float(np.abs(r).max()), 1e-300)) ** 2
    tiny = np.maximum(tiny, (atol / jm.lengths[pieces].max(axis=1)) ** 2)
    li = np.arange(size)
    # Only windows still improving are iterated (the active set shrinks to the disturbed
    # windows after two or three steps).
    act = np.flatnonzero(cost > tiny)
    for it in range(1, max_iter + 1):  # noqa: B007
        if act.size == 0:
            converged = True
            break
        m = act.size
        jac = np.zeros((m, size, 3, nu))
        jac[..., :3] = sk[act]
        jac[:, li, :, 3 + li] = da[act].transpose(1, 0, 2)
        jac[:, li, :, 4 + li] = db[act].transpose(1, 0, 2)
        jac = jac.reshape(m, 3 * size, nu)
        jac[:, :, 3:] *= scale_psi[act][:, None, :]
        jt = jac.transpose(0, 2, 1)
        h = jt @ jac
        grad = (jt @ r[act].reshape(m, -1, 1))[..., 0]
        dg = h[:, diag_idx, diag_idx]
        # Invalid joints have zero columns: pin them with a unit diagonal.
        h[:, diag_idx, diag_idx] += np.where(dg > 0, lam[act][:, None] * dg, 1.0)
        step = -np.linalg.solve(h, grad[..., None])[..., 0]
        g_try = g[act] + step[:, :3]
        psi_try = psi[act] + step[:, 3:] * scale_psi[act]
        r_try, da_try, db_try = window_residuals(
            jm, pieces[act], joints[act], valid[act], g_try, psi_try
        )
        cost_try = np.einsum("wlc,wlc->w", r_try, r_try)
        c_old = cost[act]
        ok = cost_try <= c_old
        # Converged: the accepted step improved the cost by a negligible fraction (Gauss-Newton
        # converges quadratically, so the next one would not change the residual), or the
        # residual is at rounding level (or below atol).
        gain = c_old - cost_try
        fine = ok & ((gain <= 1e-4 * cost_try) | (cost_try <= tiny[act]))
        acc = act[ok]
        g[acc], psi[acc] = g_try[ok], psi_try[ok]
        r[acc], da[acc], db[acc] = r_try[ok], da_try[ok], db_try[ok]
        cost[acc] = cost_try[ok]
        lam[act] = np.where(ok, np.maximum(lam[act] * 0.1, 1e-12), lam[act] * 10.0)
        # A window is done when its accepted step is negligible or LM cannot improve it.
        small = np.abs(step[:, 3:]).max(axis=1) < 1e-11
        done = fine | (ok & small) | (lam[act] > 1e3)
        act = act[~done]
    else:
        converged = act.size == 0
    rr = r * jm.lengths[pieces][..., None]
    res = np.sqrt(np.einsum("wlc,wlc->w", rr, rr))
    return WindowFit(g, res, psi, it, converged)


# --------------------------------------------------------------------------------------------
# Runs: one ψ per joint (shared by adjacent runs), one G per run.
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class TwistSolution:
    """Twist and run forces solved from the undisturbed runs.

    Attributes
    ----------
    angles : ndarray, shape (n-1,)
        Twist angle at each joint (rad).  Joints touched by no undisturbed piece get the
        angle of the interpolated twist moment of their neighbours (``ψ = τ / k``).
    couples : ndarray, shape (n, 3)
        Elastic couples with these angles (N·m).
    forces : ndarray, shape (R, 3)
        Folded force ``G`` of each run (N).
    twist_moments : ndarray, shape (n-1,)
        Twist moment ``k_j ψ_j`` of each joint to first order (N·m).
    residual : float
        Largest piece residual ``|e^i × G - g^i|`` over the runs (N·m).
    iterations : int
    converged : bool
    method : str
        ``"linear"`` or ``"exact"``.
    """

    angles: FloatArray
    couples: FloatArray
    forces: FloatArray
    twist_moments: FloatArray
    residual: float
    iterations: int
    converged: bool
    method: str


def _run_arrays(runs: Sequence[tuple[int, int]], n: int) -> tuple[np.ndarray, np.ndarray]:
    runs = [(int(a), int(b)) for a, b in runs]
    for a, b in runs:
        if not 0 <= a <= b < n:
            raise ValueError(f"runs must be inclusive piece ranges in [0, {n - 1}], got ({a}, {b})")
    pieces = np.concatenate([np.arange(a, b + 1) for a, b in runs]) if runs else np.zeros(0, int)
    rid = (
        np.concatenate([np.full(b - a + 1, k) for k, (a, b) in enumerate(runs)]) if runs else pieces
    )
    if len(np.unique(pieces)) != len(pieces):
        raise ValueError(f"runs must not overlap, got {runs}")
    return pieces, rid


PinEnds = bool | tuple[bool, bool]


def _pins(
    problem: Problem, runs: Sequence[tuple[int, int]], pin_ends: PinEnds
) -> tuple[np.ndarray, FloatArray]:
    """Runs whose G is known: containing the last piece (G = 0) or the first (G = -W).

    ``pin_ends``: one flag for both ends, or ``(first end, last end)``.
    """
    pin_first, pin_last = (pin_ends, pin_ends) if isinstance(pin_ends, bool) else pin_ends
    nr = len(runs)
    pinned = np.zeros(nr, dtype=bool)
    values = np.zeros((nr, 3))
    n = problem.n
    for k, (a, b) in enumerate(runs):
        if a == 0 and b == n - 1:
            continue
        if b == n - 1 and pin_last:
            pinned[k] = True
        elif a == 0 and pin_first:
            pinned[k] = True
            values[k] = boundary_forces(problem.weights)[0]
    return pinned, values


def _fill_angles(jm: JointModel, psi: FloatArray, known: np.ndarray) -> FloatArray:
    """Angles of joints no undisturbed piece touches, from the interpolated twist moment."""
    if known.all() or not known.any():
        return np.where(known, psi, 0.0)
    tau = jm.stiffness * psi
    j = np.arange(len(psi))
    tau_f = np.interp(j, j[known], tau[known])
    return np.where(known, psi, tau_f / jm.stiffness)


def linear_twist(
    problem: Problem,
    runs: Sequence[tuple[int, int]],
    *,
    pin_ends: PinEnds = True,
    jm: JointModel | None = None,
) -> TwistSolution:
    """Linear twist model per run: ``G`` and one twist moment ``τ`` per undisturbed run.

    Parameters
    ----------
    problem : Problem
    runs : sequence of (first, last)
        Undisturbed runs (inclusive piece ranges), non-overlapping.
    pin_ends : bool or (bool, bool)
        A run containing the last piece has ``G = 0`` and one containing the first piece
        ``G = -W`` (nothing acts on those end pieces); use those values instead of fitting
        (at both ends, or per end: ``(first, last)``).
    jm : JointModel, optional

    Returns
    -------
    TwistSolution
        Its couples are the linearised ones, ``c^i(0) + Σ_j (dP_j, dQ_j)(0) ψ_j``.
    """
    jm = joint_model(problem) if jm is None else jm
    n = jm.n
    pieces, rid = _run_arrays(runs, n)
    nr = len(runs)
    c0, dp0, dq0, d = _linear_terms(jm)
    rows, rhs = _linear_rows(jm, c0, d)
    pinned, values = _pins(problem, runs, pin_ends)
    forces = np.zeros((nr, 3))
    tau = np.zeros(nr)
    for k, (a, b) in enumerate(runs):
        ar = rows[a : b + 1].reshape(-1, 4)
        yr = rhs[a : b + 1].reshape(-1)
        if pinned[k]:
            yr = yr - ar[:, :3] @ values[k]
            col = ar[:, 3]
            tau[k] = float(col @ yr / max(col @ col, 1e-300))
            forces[k] = values[k]
        else:
            h = ar.T @ ar
            x = np.linalg.solve(h + 1e-13 * np.trace(h) * np.eye(4), ar.T @ yr)
            forces[k], tau[k] = x[:3], x[3]
    tau_j = np.zeros(n - 1)
    count = np.zeros(n - 1)
    for k, (a, b) in enumerate(runs):
        lo, hi = max(a, 1), min(b + 1, n - 1)
        tau_j[lo - 1 : hi] += tau[k]
        count[lo - 1 : hi] += 1
    known = count > 0
    psi = np.where(known, tau_j / np.maximum(count, 1) / jm.stiffness, 0.0)
    psi = _fill_angles(jm, psi, known)
    couples = c0.copy()
    add_joint_couples(couples, dp0 * psi[:, None], dq0 * psi[:, None])
    rr = cross(jm.edges[pieces], forces[rid]) + couples[pieces] + jm.gravity_term[pieces]
    resid = float(np.sqrt(np.einsum("ij,ij->i", rr, rr)).max()) if len(pieces) else 0.0
    return TwistSolution(psi, couples, forces, jm.stiffness * psi, resid, 1, True, "linear")


def solve_twist(
    problem: Problem,
    runs: Sequence[tuple[int, int]],
    *,
    start_angles: FloatArray | None = None,
    start_forces: FloatArray | None = None,
    pin_ends: PinEnds = True,
    max_iter: int = 30,
    jm: JointModel | None = None,
) -> TwistSolution:
    """Exact twist from the undisturbed runs: ``ψ_j`` per joint and ``G`` per run (LM).

    Minimises ``Σ_{i in runs} |e^i × G_run(i) - g^i(ψ)|² / ℓ_i²`` over all runs jointly
    (adjacent runs share the joint between them).  The normal equations are solved by a Schur
    complement on the tridiagonal ψ block (O(n) per step).

    Parameters
    ----------
    problem : Problem
    runs : sequence of (first, last)
        Undisturbed runs (inclusive piece ranges), non-overlapping, each at least 2 pieces.
    start_angles : ndarray, shape (n-1,), optional
        Initial angles (rad); default from :func:`linear_twist`.
    start_forces : ndarray, shape (R, 3), optional
        Initial run forces (N); default from :func:`linear_twist`.
    pin_ends : bool or (bool, bool)
        See :func:`linear_twist`.
    max_iter : int
    jm : JointModel, optional

    Returns
    -------
    TwistSolution
    """
    jm = joint_model(problem) if jm is None else jm
    n = jm.n
    runs = [(int(a), int(b)) for a, b in runs]
    pieces, rid = _run_arrays(runs, n)
    nr = len(runs)
    pinned, values = _pins(problem, runs, pin_ends)
    if start_angles is None or start_forces is None:
        lin = linear_twist(problem, runs, pin_ends=pin_ends, jm=jm)
        psi = lin.angles.copy() if start_angles is None else np.array(start_angles, dtype=float)
        g = lin.forces.copy() if start_forces is None else np.array(start_forces, dtype=float)
    else:
        psi = np.array(start_angles, dtype=np.float64)
        g = np.array(start_forces, dtype=np.float64)
    if psi.shape != (n - 1,) or g.shape != (nr, 3):
        raise ValueError(
            f"start shapes must be ({n - 1},) and ({nr}, 3), got {psi.shape}, {g.shape}"
        )
    g[pinned] = values[pinned]
    if nr == 0:
        couples = couples_at_twist(jm, psi)
        return TwistSolution(psi, couples, g, jm.stiffness * psi, 0.0, 0, True, "exact")

    e = jm.edges[pieces]
    il = 1.0 / jm.lengths[pieces]
    sk = skew(e) * il[:, None, None]  # (m, 3, 3)
    has_a = pieces >= 1  # ψ_i exists
    has_b = pieces <= n - 2  # ψ_{i+1} exists
    ja = np.clip(pieces, 1, n - 1) - 1  # row of ψ_i in the joint arrays
    jb = np.clip(pieces + 1, 1, n - 1) - 1
    known = np.zeros(n - 1, dtype=bool)
    known[ja[has_a]] = True
    known[jb[has_b]] = True
    joints = np.arange(1, n)
    free_g = ~pinned
    ng = 3 * nr

    def residuals(psi_: FloatArray, g_: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        p, q, dp, dq = joint_terms(jm, joints, psi_)
        c = jm.base.copy()
        add_joint_couples(c, p, q)
        r = (cross(e, g_[rid]) + c[pieces] + jm.gravity_term[pieces]) * il[:, None]
        da = np.where(has_a[:, None], dq[ja], 0.0) * il[:, None]
        db = np.where(has_b[:, None], dp[jb], 0.0) * il[:, None]
        return r, da, db

    r, da, db = residuals(psi, g)
    cost = float(np.einsum("ij,ij->", r, r))
    # Rounding level of the cost: residual components ~1e-15 of the largest term.
    tiny = len(pieces) * (1e-15 * max(float(np.abs(jm.gravity_term[pieces]).max()), 1e-300)) ** 2
    tiny += len(pieces) * (1e-15 * float(np.abs(r).max())) ** 2
    lam = 1e-8
    converged = False
    it = 0
    nj = n - 1
    gfree_mask = np.repeat(free_g, 3)
    # Constant parts of the normal equations: the G blocks Σ Eᵀ E and the index maps.
    ete = np.einsum("ick,icl->ikl", sk, sk)
    cfull0 = np.zeros((ng, ng))
    for k in range(nr):
        blk = ete[rid == k].sum(axis=0) if free_g[k] else np.eye(3)
        cfull0[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] = blk
    idx_a = (ja * nr + rid) * 3
    idx_b = (jb * nr + rid) * 3
    up_known = known[1:] & known[:-1]
    dpbsv = get_lapack_funcs("pbsv", dtype=np.float64)
    for it in range(1, max_iter + 1):  # noqa: B007
        # Tridiagonal ψ block (LAPACK upper band storage), ψ-G coupling B, G blocks C.
        # Rows of a missing joint (piece 0's ψ_0, piece n-1's ψ_n) have zero derivatives.
        diag = np.bincount(ja, np.einsum("ij,ij->i", da, da), nj)
        diag += np.bincount(jb, np.einsum("ij,ij->i", db, db), nj)
        off = np.bincount(ja + 1, np.einsum("ij,ij->i", da, db), nj + 1)[:nj]
        gpsi = np.bincount(ja, np.einsum("ij,ij->i", da, r), nj)
        gpsi += np.bincount(jb, np.einsum("ij,ij->i", db, r), nj)
        ca = np.einsum("ic,icj->ij", da, sk)  # aᵀ E  (m, 3)
        cb = np.einsum("ic,icj->ij", db, sk)
        bflat = np.zeros(nj * ng)
        for c_ in range(3):
            bflat += np.bincount(idx_a + c_, ca[:, c_], nj * ng)
            bflat += np.bincount(idx_b + c_, cb[:, c_], nj * ng)
        bmat = bflat.reshape(nj, ng)
        gg = np.einsum("ick,ic->ik", sk, r)
        gg = np.stack([np.bincount(rid, gg[:, c_], nr) for c_ in range(3)], axis=1).reshape(ng)
        bmat[:, ~gfree_mask] = 0.0
        gg[~gfree_mask] = 0.0
        cfull = cfull0.copy()
        dmax = max(float(diag.max(initial=0.0)), float(np.trace(cfull)) / max(ng, 1), 1e-300)
        tdiag = np.where(known, diag * (1.0 + lam) + 1e-14 * dmax, 1.0)
        cfull[np.diag_indices(ng)] *= 1.0 + lam
        # Ridge like the ψ block's: a straight run leaves G along its tangent undetermined.
        cfull[np.diag_indices(ng)] += 1e-14 * dmax
        ab = np.zeros((2, nj))
        ab[1] = tdiag
        ab[0, 1:] = np.where(up_known, off[1:], 0.0)
        rhs = np.concatenate([gpsi[:, None], bmat], axis=1)
        _, x, info = dpbsv(ab, rhs, lower=0)
        if info != 0:
            break
        xg, xb = x[:, 0], x[:, 1:]
        schur = cfull - bmat.T @ xb
        dgv = np.linalg.solve(schur, -gg + bmat.T @ xg)
        dpsi = -(xg + xb @ dgv)
        dgv = np.where(gfree_mask, dgv, 0.0)
        psi_try = psi + np.where(known, dpsi, 0.0)
        g_try = g + dgv.reshape(nr, 3)
        r_try, da_try, db_try = residuals(psi_try, g_try)
        cost_try = float(np.einsum("ij,ij->", r_try, r_try))
        step = float(np.abs(dpsi[known]).max(initial=0.0))
        if cost_try <= cost:
            psi, g, r, da, db = psi_try, g_try, r_try, da_try, db_try
            improvement = cost - cost_try
            cost = cost_try
            lam = max(lam * 0.1, 1e-12)
            # Gauss-Newton converges quadratically near the solution: a negligible gain or
            # step, or a cost at rounding level, means the next step changes nothing.
            if step < 1e-11 or improvement <= 1e-8 * cost or cost <= tiny:
                converged = True
                break
        else:
            lam *= 10.0
            # No descent even for tiny steps: at the minimum to rounding.
            if step < 1e-9 or cost <= tiny or lam > 1e8:
                converged = step < 1e-9 or cost <= tiny
                break
    psi = _fill_angles(jm, psi, known)
    couples = couples_at_twist(jm, psi)
    rr = r / il[:, None]
    resid = float(np.sqrt(np.einsum("ij,ij->i", rr, rr)).max()) if len(pieces) else 0.0
    return TwistSolution(psi, couples, g, jm.stiffness * psi, resid, it, converged, "exact")
