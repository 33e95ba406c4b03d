"""Twist of a rod seen from positions only: the unknown twist angle at each joint.

A camera sees the nodes, not the material frames.  With zero-twist frames the elastic couples
miss the twist moment that a 3D load between two clamps puts into the wire (DESIGN.md section
4, "Positions only").  This module solves for it from the balance of the undisturbed pieces.

Parametrisation
---------------
Frame ``j`` is the parallel transport ``T_j`` of frame ``j-1`` turned by the twist angle
``ψ_j`` about the tangent (:func:`ds2f_opt.rod.zero_twist_frames` with ``twist=ψ``).  In the
cable model (DESIGN.md section 3) the world rotation from piece ``j-1`` to piece ``j`` is then
``T_j Rot(t^{j-1}, ψ_j)``, whose rotation vector ``Ω_j`` has the closed form (unit quaternion
``q = q_T ⊗ q_ψ`` in the basis ``a = t^{j-1}``, ``b = unit(t^{j-1} × t^j)``, ``c = b × a``)::

    w = cos(φ/2) cos(ψ/2),   v = (cos(φ/2) sin(ψ/2), sin(φ/2) cos(ψ/2), sin(φ/2) sin(ψ/2)),
    Ω_j = 2 atan2(|v|, w) v / |v|,

``φ_j`` the turning angle, and the joint moment ``m_j = (GJ Ω_a a + EI (Ω_b b + Ω_c c)) /
ℓ_{j-1}`` depends on ``ψ_j`` alone (the bending stiffness is isotropic, so the cumulative
twist before joint ``j`` drops out).  Each joint contributes ``P_j`` to the couple of piece
``j-1`` and ``Q_j`` to that of piece ``j`` (cable: ``P_j = m_j = -Q_j``); in the DER model
(Bergou et al. 2008) the twist part is linear in ``ψ_j`` and the bending part does not depend
on it.  Derivatives ``dP/dψ``, ``dQ/dψ`` are analytic, so the Gauss-Newton solves below need
no finite differences.

Solves
------
Undisturbed piece ``i`` of a run with folded force ``G``: ``r_i = (e^i × G - g^i(ψ)) / ℓ_i = 0``
(N) with ``g^i(ψ) = -c^i(ψ) - e^i × (Σ_{j>i} w_j + w_i/2)``.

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

from ..mechanics import boundary_forces, cross, folded_rhs
from ..problem import Problem
from ..rod import FloatArray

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
]

#: Below this |v| (sine of half the joint rotation) the series forms of atan2(s, w)/s are used.
_SERIES_S = 1e-2


@dataclass(frozen=True, eq=False)
class JointModel:
    """Per-joint geometry and stiffness of a rod for the twist solve (joints ``1 .. n-1``).

    Arrays are indexed by ``j - 1``.  Built once per problem by :func:`joint_model`.

    Attributes
    ----------
    model : {"cable", "der"}
    a, b, c : ndarray, shape (n-1, 3)
        ``a = t^{j-1}``, ``b = unit(t^{j-1} × t^j)`` (any normal when straight), ``c = b × a``.
    cos_half, sin_half : ndarray, shape (n-1,)
        ``cos(φ_j/2)``, ``sin(φ_j/2)`` of the turning angle.
    inv_len : ndarray, shape (n-1,)
        ``1 / ℓ_{j-1}`` (cable), 1/m.
    stiffness : ndarray, shape (n-1,)
        Twist moment per radian of twist at zero twist, N·m/rad.
    der_prev, der_next : ndarray, shape (n-1, 3)
        DER only: ``dP/dψ`` and ``dQ/dψ`` (N·m/rad), constant.
    bend, twist_k : float
        ``EI`` and ``GJ`` (N·m²).
    base : ndarray, shape (n, 3)
        Couples that do not depend on ``ψ`` (zero for the cable model, the DER bending couples).
    edges : ndarray, shape (n, 3)
    lengths : ndarray, shape (n,)
    gravity_term : ndarray, shape (n, 3)
        ``e^i × (Σ_{j>i} w_j + w_i / 2)`` (N·m), so ``g^i = -c^i - gravity_term^i``.
    """

    model: str
    a: FloatArray
    b: FloatArray
    c: FloatArray
    cos_half: FloatArray
    sin_half: FloatArray
    inv_len: FloatArray
    stiffness: FloatArray
    der_prev: FloatArray
    der_next: FloatArray
    bend: float
    twist_k: float
    base: FloatArray
    edges: FloatArray
    lengths: FloatArray
    gravity_term: FloatArray

    @property
    def n(self) -> int:
        return self.edges.shape[0]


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
    rod = problem.rod
    e = rod.edges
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
    c = cross(b, t0)
    phi = np.arctan2(sn, cs)
    ch, sh = np.cos(0.5 * phi), np.sin(0.5 * phi)
    ei, gj = problem.material.bend_stiffness, problem.material.twist_stiffness
    w = problem.weights
    grav = -folded_rhs(rod, np.zeros((rod.n, 3)), w)  # e^i × (Σ_{j>i} w_j + w_i / 2)
    n = rod.n
    if problem.model == "cable":
        inv_len = 1.0 / ell[:-1]
        stiff = gj * inv_len
        zeros = np.zeros((n - 1, 3))
        return JointModel(
            "cable",
            t0,
            b,
            c,
            ch,
            sh,
            inv_len,
            stiff,
            zeros,
            zeros,
            ei,
            gj,
            np.zeros((n, 3)),
            e,
            ell,
            grav,
        )
    if problem.model == "der":
        kb = (
            2.0
            * cross(e[:-1], e[1:])
            / (ell[:-1] * ell[1:] + np.einsum("ij,ij->i", e[:-1], e[1:]))[:, None]
        )
        k = 2.0 * gj / (ell[:-1] + ell[1:])
        # mechanics._der_twist_couples: dE/dm = k m; piece j gets -dE/dm (t^j + t^j × κb / 2),
        # piece j-1 gets -dE/dm (-t^{j-1} + t^{j-1} × κb / 2).
        d_prev = -k[:, None] * (-t0 + 0.5 * cross(t0, kb))
        d_next = -k[:, None] * (t1 + 0.5 * cross(t1, kb))
        base = np.array(problem.couples, dtype=np.float64)
        return JointModel(
            "der", t0, b, c, ch, sh, 1.0 / ell[:-1], k, d_prev, d_next, ei, gj, base, e, ell, grav
        )
    raise ValueError(f"model must be 'cable' or 'der', got {problem.model!r}")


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
    jm: JointModel, joints: FloatArray | np.ndarray, psi: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Contributions of joints to the couples of their two pieces, and their ψ-derivatives.

    Parameters
    ----------
    jm : JointModel
    joints : ndarray of int, shape (...)
        Joint indices in ``1 .. n-1``.
    psi : ndarray, shape (...)
        Twist angles (rad) at those joints.

    Returns
    -------
    P, Q, dP, dQ : ndarray, shape (..., 3)
        Joint ``j`` adds ``P`` to ``c^{j-1}`` and ``Q`` to ``c^j`` (N·m); ``dP = ∂P/∂ψ`` and
        ``dQ = ∂Q/∂ψ`` (N·m/rad).
    """
    idx = np.asarray(joints) - 1
    if jm.model == "der":
        dp, dq = jm.der_prev[idx], jm.der_next[idx]
        return psi[..., None] * dp, psi[..., None] * dq, dp, dq
    ch, sh = jm.cos_half[idx], jm.sin_half[idx]
    cp, sp = np.cos(0.5 * psi), np.sin(0.5 * psi)
    w = ch * cp
    va, vb, vc = ch * sp, sh * cp, sh * sp
    s = np.sqrt(va * va + sh * sh)
    k, ratio = _atan_ratio(s, w)
    # Derivatives with respect to ψ.
    dva, dvb, dvc = 0.5 * ch * cp, -0.5 * sh * sp, 0.5 * sh * cp
    dw = -0.5 * ch * sp
    dk = 0.5 * ch * ch * sp * cp * ratio - 2.0 * dw
    il = jm.inv_len[idx]
    ga, eb = jm.twist_k * il, jm.bend * il
    a, b, c = jm.a[idx], jm.b[idx], jm.c[idx]
    m = (ga * k * va)[..., None] * a + (eb * k * vb)[..., None] * b + (eb * k * vc)[..., None] * c
    dm = (
        (ga * (dk * va + k * dva))[..., None] * a
        + (eb * (dk * vb + k * dvb))[..., None] * b
        + (eb * (dk * vc + k * dvc))[..., None] * c
    )
    return m, -m, dm, -dm


def _assemble_couples(jm: JointModel, psi: FloatArray) -> FloatArray:
    n = jm.n
    joints = np.arange(1, n)
    p, q, _, _ = joint_terms(jm, joints, psi)
    c = jm.base.copy()
    c[:-1] += p
    c[1:] += q
    return c


def twist_couples(problem: Problem, angles: FloatArray, jm: JointModel | None = None) -> FloatArray:
    """Model couples of ``problem.rod``'s nodes with twist angles ``angles`` at the joints.

    The same as ``problem.couples_with_twist(angles)`` (frames rebuilt by
    :func:`~ds2f_opt.rod.zero_twist_frames`), from the closed form above, without frames.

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
    return _assemble_couples(joint_model(problem) if jm is None else jm, psi)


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


def _window_index(n: int, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    starts = np.arange(n - size + 1)
    pieces = starts[:, None] + np.arange(size)[None]
    joints = starts[:, None] + np.arange(size + 1)[None]
    valid = (joints >= 1) & (joints <= n - 1)
    return pieces, np.clip(joints, 1, n - 1), valid


def _twist_directions(jm: JointModel) -> FloatArray:
    """``d^i`` of the linear model: ``c^i ≈ c^i(0) + τ d^i`` for a constant twist moment τ."""
    n = jm.n
    joints = np.arange(1, n)
    _, _, dp, dq = joint_terms(jm, joints, np.zeros(n - 1))
    d = np.zeros((n, 3))
    d[:-1] += dp / jm.stiffness[:, None]
    d[1:] += dq / jm.stiffness[:, None]
    return d


def linear_window_fit(problem: Problem, size: int = 3, jm: JointModel | None = None) -> WindowFit:
    """Linear twist model on every window: unknowns ``G`` and one twist moment ``τ``.

    Rows ``(e^i × G + τ d^i - g^i(0)) / ℓ_i``, closed-form 4×4 normal equations per window.
    The angles are ``ψ_j = τ / k_j``.
    """
    jm = joint_model(problem) if jm is None else jm
    n = jm.n
    c0 = _assemble_couples(jm, np.zeros(n - 1))
    d = _twist_directions(jm)
    rows, rhs = _linear_rows(jm, c0, d)
    pieces, joints, valid = _window_index(n, size)
    a = rows[pieces].reshape(len(pieces), 3 * size, 4)
    y = rhs[pieces].reshape(len(pieces), 3 * size)
    x, res = _batched_lstsq(a, y, jm.lengths[pieces])
    tau = x[:, 3]
    angles = np.where(valid, tau[:, None] / jm.stiffness[joints - 1], 0.0)
    return WindowFit(x[:, :3], res, angles, 1, True)


def _linear_rows(jm: JointModel, c0: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Row-normalised linear-model rows ``[[e^i]_× / ℓ_i, d^i / ℓ_i]`` (n, 3, 4) and rhs (n, 3)."""
    from ..mechanics import skew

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


def _window_residuals(
    jm: JointModel,
    pieces: np.ndarray,
    joints: np.ndarray,
    valid: np.ndarray,
    g: FloatArray,
    psi: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Row-normalised residuals (W, L, 3) and their ψ-derivatives dQ/ℓ, dP/ℓ (W, L, 3)."""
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
    from ..mechanics import skew

    jm = joint_model(problem) if jm is None else jm
    n = jm.n
    pieces, joints, valid = _window_index(n, size)
    nw, nj = pieces.shape[0], size + 1
    fit0 = linear_window_fit(problem, size, jm) if start is None else start
    g = fit0.forces.copy()
    psi = np.where(valid, fit0.angles, 0.0)
    sk = skew(jm.edges[pieces]) * (1.0 / jm.lengths[pieces])[..., None, None]  # (W, L, 3, 3)
    lam = np.full(nw, 1e-6)
    r, da, db = _window_residuals(jm, pieces, joints, valid, g, psi)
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
        r_try, da_try, db_try = _window_residuals(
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
    joints = np.arange(1, n)
    c0 = _assemble_couples(jm, np.zeros(n - 1))
    _, _, dp0, dq0 = joint_terms(jm, joints, np.zeros(n - 1))
    d = np.zeros((n, 3))
    d[:-1] += dp0 / jm.stiffness[:, None]
    d[1:] += dq0 / jm.stiffness[:, None]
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
    couples[:-1] += dp0 * psi[:, None]
    couples[1:] += dq0 * psi[:, None]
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
    from ..mechanics import skew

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
        couples = _assemble_couples(jm, psi)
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
        c[:-1] += p
        c[1:] += q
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
    couples = _assemble_couples(jm, psi)
    rr = r / il[:, None]
    resid = float(np.sqrt(np.einsum("ij,ij->i", rr, rr)).max()) if len(pieces) else 0.0
    return TwistSolution(psi, couples, g, jm.stiffness * psi, resid, it, converged, "exact")
