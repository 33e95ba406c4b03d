"""The paper's method (``method="svd"``): consistency conditions on windows, then least squares.

Pipeline (``ds2f_paper.tex``, sections "Identifying Positions of Disturbances" and "Estimating
External Disturbances"; DESIGN.md sections 4-5), vectorised over all windows at once:

1. Right-hand sides ``g^i = -c^i - e^i × (Σ_{j>i} w_j + w_i/2)`` (gravity folded, any
   direction, per-piece weights).
2. Every window of three pieces ``i, i+1, i+2``: condition B, ``G* = A⁺ C`` for
   ``A = [[e^i]_×; [e^{i+1}]_×; [e^{i+2}]_×]``, ``C = [g^i; g^{i+1}; g^{i+2}]``, by the 3×3
   normal equations of the row-normalised system (``[t^i]_× G = g^i / ℓ_i``; the same as the
   paper's for equal pieces; Gaussian elimination with partial pivoting), and its residual
   ``|A G* - C|`` (N·m).  Condition A,
   ``(e^i·g^{i+1} + e^{i+1}·g^i) / ℓ̄`` (N·m), for both pairs of the window.
3. A window passes when its residual is at most ``tol_c3`` and condition A at most
   ``tol_c2`` and it holds no piece of ``problem.clamps`` (a clamped piece is disturbed).
   Chains of consecutive passing windows are the undisturbed runs; the pieces no passing
   window covers are disturbed.  A piece covered by two chains that a failing window
   separates (consistent with both forces: a load along its tangent) is disturbed.
4. The force ``G`` of each run by least squares over all its pieces (``pooling="pooled"``,
   better than the paper's average of window solutions, ``pooling="average"``).  A
   run containing the last piece has ``G = 0`` and one containing the first ``G = -W`` exactly
   (nothing acts on those pieces); ``pin_ends=True`` uses these values, unless the run fits
   its own force ten times better than the pinned one: then a load acts at the end node
   itself, reported there.  A straight run is solved rank-2: its tangential component is
   unobservable.  By default a run is straight when its conditioning (smallest over largest
   singular value of its stacked unit ``[t^i]_×``, ≈ the spread of its tangents in rad) is
   below ``1e-6``, the rounding level of a straight rod (the rule ``build_estimate`` reports
   unobservable runs by); nearly straight runs are solved in full and their contacts'
   tangential components flagged (``Contact.tangential_weak``, ``Contact.conditioning``).
   The paper's parallel test, ``|t^i·t^{i+1}| > parallel_cos`` for all pieces of the run
   (authors: 0.9999, 0.81° per joint), is an option; on exact data it drops determined
   tangential forces (docs/method.md, "Implementation history: svd method").
5. Contacts, forces from jumps, positions or couples (``position=``) and diagnostics:
   :func:`ds2f_opt.sections.build_estimate`.

Positions only (``problem.twist == "solve"``): the twist angle at each joint is solved
(:mod:`ds2f_opt.solvers.twist`): on every window (exact: 4 angles + ``G`` by batched
Levenberg-Marquardt, started from the linear model's one twist moment per window), then on the
runs jointly.  ``twist_method="linear"`` keeps the linear model throughout.  With
``twist="zero"`` the paper's literal zero-twist couples are used.

Detection threshold (the default rule)
--------------------------------------
``tol_c3`` defaults to an adaptive, scale-aware threshold per window ``w``::

    tol_w = max(tol_floor · S,  tol_multiple · b_w,  z · σ_r)
    b_w   = min(max(L_w, R_w),  P_p(r),  1e-3 S),
    L_w   = min(r_{w-h} .. r_w),   R_w = min(r_w .. r_{w+h})

- ``S`` is the torque scale of the data, ``max_i |g^i|`` (N·m): the rule scales exactly with
  units, piece length and stiffness, so detection does not depend on them;
- ``r_v`` are the window residuals ``|A G* - C|``; ``L_w`` and ``R_w`` are the smallest within
  ``h = tol_neighbours`` windows (3) before and after ``w``: the *local* fit quality of the
  model, seen on undisturbed windows next to a contact (a contact fails 3 consecutive
  windows, so with contacts at least 4 pieces apart each side reaches an undisturbed window).
  Taking the larger side follows a misfit that grows or decays along the rod; at a rod end the
  missing side is ignored.  The median ``P_p(r)`` (``tol_percentile``) and ``1e-3 S`` cap the
  baseline, so that inside a long disturbed block it is not a disturbed residual; with fewer
  than 10 windows only the floor applies;
- ``σ_r`` is the residual expected from node noise when ``problem.noise`` is given:
  ``σ_c ≈ √12 EI σ / ℓ̄²`` per couple, ``σ_r = sqrt(dof) σ_c`` with 6 residual degrees of
  freedom per window (2 when the twist is solved), ``z = 3``.
- The floor is never below the rounding level of the balance (a straight unloaded rod).

The rule serves an exact-model simulator (undisturbed residuals ~1e-9 of ``S``) and a model
mismatch (up to ~1e-2 of ``S``, uneven along the rod) with one default; docs/method.md
("Implementation history: svd method") has the measurements behind it.

Passing ``tol_c3`` (and ``tol_c2``) in N·m gives the paper's absolute rule instead.  Condition A
is implied by condition B (``|A| ≤ √2 |r|`` for the normalised form), so by default it is not
applied separately (``tol_c2=None``).

Options (declared in :data:`METHOD`; ``ds.methods()["svd"].describe()`` lists them)
-----------------------------------------------------------------------------------
tol_c3 : float, optional
    Absolute threshold on the window residual ``|A G* - C|`` (N·m); default: the rule above.
tol_c2 : float, optional
    Absolute threshold on condition A (N·m); default: not applied.
parallel_cos : float, optional
    The paper's parallel-pieces test: a run whose consecutive pieces all have ``|cos|`` above
    it is straight (authors: 0.9999); default: the conditioning rule of step 4.
tol_floor, tol_multiple, tol_percentile : float
    The default rule's constants (1e-5, 20, 50).
tol_neighbours : int
    Half-width ``h`` of the default rule's neighbourhood, in windows (3).
pooling : {"pooled", "average"}
    Run forces by least squares over all pieces or the paper's mean of window solutions.
position : {"zero_torque", "midpoint"} or array_like, shape (3,) or (m, 3)
    The paper's three modes for the point / couple of each disturbed section.
pin_ends : bool
    Use ``G = 0`` / ``G = -W`` for runs containing the last / first piece (default True).
twist_method : {"exact", "linear"}
    Positions-only twist solve (default ``"exact"``).
max_iter : int
    Iteration limit of the exact twist solves (30).
smooth : {"auto", "bending", "energy", "none"}
    Smoothing of measured nodes first (:func:`ds2f_opt.problem.smooth_input`); ``"auto"``
    smooths by the bending fit when ``noise=`` is given.  The threshold then leaves out the
    raw ``σ`` (smoothed nodes carry far less noise).
smooth_weight : float, optional
    The smoother's weight (bending ``λ``, energy ``m_p`` in N); default: its own rule.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .._jit import kernel, readonly
from ..mechanics import _folded_rhs, boundary_forces, folded_rhs
from ..problem import SMOOTH, SMOOTH_WEIGHT, TWIST_METHOD, Problem, smooth_input
from ..registry import Capabilities, Method, Options, choice, flag, integer, number
from ..results import Estimate, Status, StatusCode
from ..rod import FloatArray
from ..sections import (
    ASSEMBLED,
    EPS,
    POSITION,
    UNOBSERVABLE_CONDITIONING,
    Run,
    _assemble_sections,
    _pairwise_sum,
    _rounding_terms,
    _run_residual,
    _run_sums,
    assembled_estimate,
    build_estimate,
    rounding_force,
    run_residual,
    run_sums,
)
from . import twist as tw

__all__ = ["METHOD", "classify_windows", "solve", "window_fit"]

#: Window size of condition B (three pieces, the paper).
WINDOW = 3
#: z-score of the noise-derived threshold.
NOISE_Z = 3.0
#: Largest local baseline of the adaptive threshold, relative to the torque scale ``S``.
MAX_BASELINE = 1e-3
#: Fewer windows than this: no adaptive baseline (floor and noise rules only).
MIN_ADAPTIVE_WINDOWS = 10


class _Geometry:
    """Per-call geometry and right-hand sides, computed once and shared by all stages."""

    __slots__ = ("cos", "edges", "lengths", "q", "rhs", "scale", "tangents")

    def __init__(self, problem: Problem, couples: FloatArray) -> None:
        rod = problem.rod
        self.edges, self.lengths, self.tangents = rod.edges, rod.lengths, rod.tangents
        self.rhs = folded_rhs(rod, couples, problem.weights)
        # Row-normalised normal-equation terms per piece: [t]_×^T (g/ℓ) = (g/ℓ) × t;
        # t^i·t^{i+1} of consecutive pieces; the torque scale S = max |g^i| (never zero).
        self.q, self.cos, scale = _piece_terms(self.tangents, self.lengths, self.rhs)
        self.scale = max(scale, 1e-300)


@kernel
def _piece_terms(
    tangents: FloatArray, lengths: FloatArray, rhs: FloatArray
) -> tuple[FloatArray, FloatArray, float]:
    """``(g^i / l_i) × t^i`` (n, 3), ``t^i · t^{i+1}`` (n-1,) and ``max |g^i|``."""
    n = tangents.shape[0]
    q = np.empty((n, 3))
    cos = np.empty(max(n - 1, 0))
    big = 0.0
    for i in range(n):
        big = max(big, rhs[i, 0] * rhs[i, 0] + rhs[i, 1] * rhs[i, 1] + rhs[i, 2] * rhs[i, 2])
        t0, t1, t2 = tangents[i, 0], tangents[i, 1], tangents[i, 2]
        inv = 1.0 / lengths[i]
        g0, g1, g2 = rhs[i, 0] * inv, rhs[i, 1] * inv, rhs[i, 2] * inv
        q[i, 0] = g1 * t2 - g2 * t1
        q[i, 1] = g2 * t0 - g0 * t2
        q[i, 2] = g0 * t1 - g1 * t0
        if i + 1 < n:
            cos[i] = t0 * tangents[i + 1, 0] + t1 * tangents[i + 1, 1] + t2 * tangents[i + 1, 2]
    return q, cos, math.sqrt(big)


def window_fit(
    edges: FloatArray, rhs: FloatArray, size: int = WINDOW
) -> tuple[FloatArray, FloatArray]:
    """Condition B on every window of ``size`` pieces, all at once (3×3 normal equations).

    Parameters
    ----------
    edges : ndarray, shape (n, 3)
        ``e^i`` (m).
    rhs : ndarray, shape (n, 3)
        ``g^i`` (N·m).
    size : int

    Returns
    -------
    forces : ndarray, shape (W, 3)
        ``G*`` of each window (N), ``W = n - size + 1``.
    residuals : ndarray, shape (W, size, 3)
        ``e^i × G* - g^i`` of each window's pieces (N·m).
    """
    edges = np.ascontiguousarray(edges, dtype=np.float64)
    rhs = np.ascontiguousarray(rhs, dtype=np.float64)
    ell = np.sqrt(np.einsum("ij,ij->i", edges, edges))
    q, _, _ = _piece_terms(edges / ell[:, None], ell, rhs)
    forces, rows, _ = _window_fit(edges, ell, rhs, q, size)
    return forces, rows


@kernel
def _window_fit(
    edges: FloatArray, lengths: FloatArray, rhs: FloatArray, q: FloatArray, size: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Window forces ``G*`` (W, 3), residual rows (W, size, 3) and their norms (W,).

    ``G*`` solves the row-normalised normal equations ``Σ (I - t tᵀ) G = Σ (g/ℓ) × t`` of the
    window (``[t]_×^T [t]_× = I - t tᵀ``).  A tiny ridge (1e-13 of the trace scale) keeps
    exactly parallel windows solvable (rank 2; the component along ``t`` does not change the
    residual).
    """
    n = edges.shape[0]
    nw = n - size + 1
    forces = np.empty((nw, 3))
    rows = np.empty((nw, size, 3))
    res = np.empty(nw)
    m = np.empty((3, 3))
    rhs3 = np.empty(3)
    ridge = size * (1.0 + 1e-13)
    for w in range(nw):
        s00 = s11 = s22 = s01 = s12 = s02 = 0.0
        b0 = b1 = b2 = 0.0
        for j in range(w, w + size):
            inv = 1.0 / lengths[j]
            t0, t1, t2 = edges[j, 0] * inv, edges[j, 1] * inv, edges[j, 2] * inv
            s00 += t0 * t0
            s11 += t1 * t1
            s22 += t2 * t2
            s01 += t0 * t1
            s12 += t1 * t2
            s02 += t0 * t2
            b0 += q[j, 0]
            b1 += q[j, 1]
            b2 += q[j, 2]
        m[0, 0], m[1, 1], m[2, 2] = ridge - s00, ridge - s11, ridge - s22
        m[0, 1] = m[1, 0] = -s01
        m[1, 2] = m[2, 1] = -s12
        m[0, 2] = m[2, 0] = -s02
        rhs3[0], rhs3[1], rhs3[2] = b0, b1, b2
        # Gaussian elimination with partial pivoting (LAPACK's gesv for 3×3): backward
        # stable also for a (nearly) parallel window, whose exact matrix is singular; a
        # closed-form inverse loses its residual there (the determinant cancels).
        for col in range(2):
            piv = col
            for r in range(col + 1, 3):
                if abs(m[r, col]) > abs(m[piv, col]):
                    piv = r
            if piv != col:
                for k in range(3):
                    m[col, k], m[piv, k] = m[piv, k], m[col, k]
                rhs3[col], rhs3[piv] = rhs3[piv], rhs3[col]
            for r in range(col + 1, 3):
                fac = m[r, col] / m[col, col]
                for k in range(col, 3):
                    m[r, k] -= fac * m[col, k]
                rhs3[r] -= fac * rhs3[col]
        x2 = rhs3[2] / m[2, 2]
        x1 = (rhs3[1] - m[1, 2] * x2) / m[1, 1]
        x0 = (rhs3[0] - m[0, 1] * x1 - m[0, 2] * x2) / m[0, 0]
        forces[w, 0], forces[w, 1], forces[w, 2] = x0, x1, x2
        total = 0.0
        for k in range(size):
            j = w + k
            e0, e1, e2 = edges[j, 0], edges[j, 1], edges[j, 2]
            r0 = e1 * x2 - e2 * x1 - rhs[j, 0]
            r1 = e2 * x0 - e0 * x2 - rhs[j, 1]
            r2 = e0 * x1 - e1 * x0 - rhs[j, 2]
            rows[w, k, 0], rows[w, k, 1], rows[w, k, 2] = r0, r1, r2
            total += r0 * r0 + r1 * r1 + r2 * r2
        res[w] = math.sqrt(total)
    return forces, rows, res


def _condition_a(
    edges: FloatArray, lengths: FloatArray, res: FloatArray, start: int = 0
) -> FloatArray:
    """Condition A of the window's consecutive pairs from its residual rows, max |.| (N·m).

    ``e^i·g^{i+1} + e^{i+1}·g^i = -(e^i·r^{i+1} + e^{i+1}·r^i)`` for any ``G``.
    """
    nw, size, _ = res.shape
    idx = start + np.arange(nw)[:, None] + np.arange(size)[None]
    e = edges[idx]
    ell = lengths[idx]
    pair = np.einsum("wkc,wkc->wk", e[:, :-1], res[:, 1:]) + np.einsum(
        "wkc,wkc->wk", e[:, 1:], res[:, :-1]
    )
    mean_len = 0.5 * (ell[:, :-1] + ell[:, 1:])
    return np.abs(pair / mean_len).max(axis=1)


def _threshold(
    residuals: FloatArray,
    scale: float,
    problem: Problem,
    o: Mapping[str, Any],
    dof: int,
    fmin: float,
) -> tuple[FloatArray, str]:
    """Per-window detection thresholds on the window residuals (N·m), and the rule that set
    most of them ("absolute", "floor", "local" or "noise"); see the module docstring.
    ``fmin``: :func:`~ds2f_opt.sections.rounding_force` of the problem (N)."""
    nw = residuals.size
    if o["tol_c3"] is not None:
        return np.full(nw, float(o["tol_c3"])), "absolute"
    h = int(o["tol_neighbours"])
    floor = o["tol_floor"] * scale
    # Never below rounding (a straight, unloaded rod has S itself at rounding level).
    lbar = float(problem.rod.lengths.sum()) / problem.n
    floor = max(floor, fmin * lbar)
    # Too few windows for some to be undisturbed (a 4-piece rod with a contact has none).
    adaptive = nw >= MIN_ADAPTIVE_WINDOWS
    k = min(max(math.floor(o["tol_percentile"] / 100.0 * (nw - 1)), 0), nw - 1)
    # The baseline is a model misfit, never a contact's residual: at most the median and
    # MAX_BASELINE · S (mismatch measured up to ~1e-2 S is still passed: 20 × 1e-3 S).
    cap = min(float(np.partition(residuals, k)[k]), MAX_BASELINE * scale) if adaptive else 0.0
    tol, above = _adaptive_tol(residuals, h, cap, float(o["tol_multiple"]), floor, adaptive)
    source = "local" if 2 * above > nw else "floor"
    if problem.noise:
        sigma_c = math.sqrt(12.0) * problem.material.bend_stiffness * problem.noise / lbar**2
        noise = NOISE_Z * math.sqrt(dof) * sigma_c
        if 2 * int(np.count_nonzero(tol < noise)) > nw:
            source = "noise"
        np.maximum(tol, noise, out=tol)
    return tol, source


@kernel
def _adaptive_tol(
    residuals: FloatArray,
    h: int,
    cap: float,
    multiple: float,
    floor: float,
    adaptive: bool,
) -> tuple[FloatArray, int]:
    """The default rule's ``max(floor, multiple · b_w)`` per window (module docstring), and
    the number of windows where the local term exceeds the floor.

    ``b_w``: the larger of the one-sided minima over ``w-h .. w`` and ``w .. w+h`` (a side cut
    off by the rod end ignored, both cut off: the smaller), at most ``cap``.
    ``adaptive=False``: the floor alone.
    """
    nw = residuals.size
    tol = np.full(nw, floor)
    if not adaptive:
        return tol, 0
    above = 0
    for w in range(nw):
        left = residuals[w]
        for j in range(max(w - h, 0), w):
            left = min(left, residuals[j])
        right = residuals[w]
        for j in range(w + 1, min(w + h, nw - 1) + 1):
            right = min(right, residuals[j])
        cut_left, cut_right = w < h, w >= nw - h
        if cut_left and cut_right:
            local = min(left, right)
        elif cut_left:
            local = right
        elif cut_right:
            local = left
        else:
            local = max(left, right)
        local = min(local, cap) * multiple
        if local > floor:
            above += 1
            tol[w] = local
    return tol, above


@kernel
def _window_summary(
    residuals: FloatArray, tol: FloatArray, passing: np.ndarray, cos: FloatArray, cos_cut: float
) -> tuple[float, float, int, int, float, float]:
    """Diagnostics of the windows: smallest and largest threshold, passing windows,
    windows of three parallel pieces (``|cos| > cos_cut`` at both joints), largest passing
    and smallest failing residual (NaN when there is none)."""
    nw = residuals.size
    n_pass = 0
    n_par = 0
    max_pass = -1.0
    min_fail = math.inf
    lo, hi = math.inf, -math.inf
    for w in range(nw):
        if passing[w]:
            n_pass += 1
            max_pass = max(max_pass, residuals[w])
        else:
            min_fail = min(min_fail, residuals[w])
        if abs(cos[w]) > cos_cut and abs(cos[w + 1]) > cos_cut:
            n_par += 1
        lo, hi = min(lo, tol[w]), max(hi, tol[w])
    return (
        lo,
        hi,
        n_pass,
        n_par,
        max_pass if n_pass > 0 else math.nan,
        min_fail if n_pass < nw else math.nan,
    )


def classify_windows(passing: np.ndarray, n: int, size: int = WINDOW) -> list[tuple[int, int]]:
    """Undisturbed runs from the windows that pass.

    Chains of consecutive passing windows ``a .. b`` cover pieces ``a .. b + size - 1``.  A
    piece covered by two chains (a failing window between them) is consistent with both
    forces — a load along its tangent — and is left out of both runs.

    Parameters
    ----------
    passing : ndarray of bool, shape (n - size + 1,)
    n : int
        Number of pieces.
    size : int

    Returns
    -------
    list of (first, last)
        Inclusive, increasing, non-overlapping piece ranges.
    """
    return [(a, b) for a, b in _classify(np.asarray(passing, dtype=np.bool_), size).tolist()]


@kernel
def _classify(passing: np.ndarray, size: int) -> np.ndarray:
    """:func:`classify_windows` as an array of inclusive ``(first, last)`` rows (R, 2)."""
    nw = passing.size
    out = np.empty((nw // 2 + 1, 2), dtype=np.intp)
    nr = 0
    w = 0
    while w < nw:
        if not passing[w]:
            w += 1
            continue
        start = w
        while w < nw and passing[w]:
            w += 1
        first, last = start, w - 1 + size - 1
        if nr > 0 and first <= out[nr - 1, 1]:
            # A piece covered by both chains: consistent with both forces, in neither run.
            overlap_last = out[nr - 1, 1]
            out[nr - 1, 1] = first - 1
            first = overlap_last + 1
        out[nr, 0], out[nr, 1] = first, last
        nr += 1
    keep = 0
    for r in range(nr):
        if out[r, 1] >= out[r, 0]:
            out[keep, 0], out[keep, 1] = out[r, 0], out[r, 1]
            keep += 1
    return out[:keep].copy()


def _run_normal_equations(
    geo: _Geometry, runs: np.ndarray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Row-normalised normal equations ``Σ [t]_×ᵀ [t]_× G = Σ (g/ℓ) × t`` of each run
    (``runs``: inclusive ``(first, last)`` rows, (R, 2)).

    Returns the right-hand sides ``b`` (R, 3), the piece counts (R,) and the eigenvalues
    (R, 3, increasing) and eigenvectors (R, 3, 3, columns) of ``Σ [t]_×ᵀ [t]_×``.
    """
    first = runs[:, 0].copy()
    stop = runs[:, 1] + 1
    _, s_b, w, v = run_sums(geo.tangents, geo.q, first, stop)
    return s_b, (stop - first).astype(np.float64), w, v


def _parallel_runs(
    geo: _Geometry, runs: list[tuple[int, int]], pc: float | None, w: FloatArray
) -> tuple[np.ndarray, float]:
    """Straight runs (their force along the tangent undetermined) and the relative eigenvalue
    of ``Σ [t]_×ᵀ [t]_×`` below which their rank-deficient solve drops a direction.

    ``pc``: the paper's parallel test on consecutive pieces; ``None``: conditioning below
    :data:`~ds2f_opt.sections.UNOBSERVABLE_CONDITIONING`, from the eigenvalues ``w``
    (R, 3) of the runs' normal matrices (:func:`_run_normal_equations`).
    """
    if pc is not None:
        par = np.abs(geo.cos) > pc
        out = np.zeros(len(runs), dtype=bool)
        for k, (a, b) in enumerate(runs):
            out[k] = bool(par[a:b].all()) if b > a else True
        return out, 1.0 - pc**2
    cut = UNOBSERVABLE_CONDITIONING**2
    return w[:, 0] < cut * np.maximum(w[:, -1], 1e-300), cut


@kernel
def _pooled_forces(
    b: FloatArray,
    counts: FloatArray,
    w: FloatArray,
    v: FloatArray,
    parallel: np.ndarray,
    cut: float,
) -> FloatArray:
    """Least squares ``G`` over all pieces of each run from its normal equations
    (:func:`_run_normal_equations`: ``b``, piece counts, ``h = V diag(λ) Vᵀ``):
    ``G = Σ_j v_j (v_j · b) / λ_j`` with a tiny ridge (1e-13 per piece) on a full-rank run,
    only ``λ_j > cut · λ_max`` on a straight one."""
    nr = w.shape[0]
    out = np.zeros((nr, 3))
    for r in range(nr):
        wmax = max(w[r, 2], 1e-300)
        for j in range(3):
            if parallel[r]:
                if not w[r, j] > cut * wmax:
                    continue
                d = w[r, j]
            else:
                d = w[r, j] + 1e-13 * counts[r]
            c = (v[r, 0, j] * b[r, 0] + v[r, 1, j] * b[r, 1] + v[r, 2, j] * b[r, 2]) / d
            out[r, 0] += c * v[r, 0, j]
            out[r, 1] += c * v[r, 1, j]
            out[r, 2] += c * v[r, 2, j]
    return out


def _pin(
    problem: Problem,
    runs: list[tuple[int, int]],
    forces: FloatArray,
    ends: tuple[bool, bool] = (True, True),
) -> FloatArray:
    """Forces with ``G = -W`` for a run containing the first piece and ``G = 0`` for one
    containing the last (per end: ``ends = (first, last)``); the whole rod is not pinned."""
    n = problem.n
    out = forces.copy()
    for k, (a, b) in enumerate(runs):
        if a == 0 and b == n - 1:
            continue
        if b == n - 1 and ends[1]:
            out[k] = 0.0
        elif a == 0 and ends[0]:
            out[k] = boundary_forces(problem.weights)[0]
    return out


#: A pinned end run carries a load at its end node when the pinned value misfits it this many
#: times worse than its own fitted force (and above the detection threshold).
END_LOAD_RATIO = 10.0


def _end_load_candidates(
    problem: Problem,
    runs: list[tuple[int, int]],
    pinned: FloatArray,
    rhs: FloatArray,
    tol: FloatArray,
    parallel: np.ndarray,
) -> list[tuple[int, int, float]]:
    """Pinned end runs that misfit their pinned value: ``(end, run, worst residual)``.

    A run containing an end piece has ``G = -W`` (first, ``end = 0``) or ``G = 0`` (last,
    ``end = 1``) unless a load acts at the end node itself: the node's force then enters ``G``
    beyond it, every piece of the run still balances and its windows pass, but not with the
    pinned value.  Candidates misfit it above the largest detection threshold ``tol`` of the
    run's windows.  A straight (parallel) run keeps its pin: its own force is not determined
    along it.  The caller accepts a candidate when its own fitted force fits
    :data:`END_LOAD_RATIO` times better (a model mismatch misfits both alike).
    """
    n = problem.n
    nw = tol.size
    out = []
    for k, (a, b) in enumerate(runs):
        if (a == 0) == (b == n - 1) or parallel[k]:  # not an end run, the whole rod, straight
            continue
        worst = run_residual(problem.rod, a, b, pinned[k], rhs)
        lo = min(a, nw - 1)
        hi = min(max(b - WINDOW + 1, lo), nw - 1)
        if worst > float(tol[lo : hi + 1].max()):
            out.append((0 if a == 0 else 1, k, worst))
    return out


def _average_forces(window_forces: FloatArray, runs: list[tuple[int, int]]) -> FloatArray | None:
    out = np.empty((len(runs), 3))
    for k, (a, b) in enumerate(runs):
        if b - a + 1 < WINDOW:
            return None
        out[k] = window_forces[a : b - WINDOW + 2].mean(axis=0)
    return out


def _joint_average(angles: FloatArray, passing: np.ndarray, n: int) -> FloatArray:
    """Mean over passing windows of each joint's angle (windows hold joints w .. w+3)."""
    nw, nj = angles.shape
    joints = np.arange(nw)[:, None] + np.arange(nj)[None]
    valid = (joints >= 1) & (joints <= n - 1) & passing[:, None]
    total = np.bincount(joints[valid] - 1, weights=angles[valid], minlength=n - 1)
    count = np.bincount(joints[valid] - 1, minlength=n - 1)
    return np.where(count > 0, total / np.maximum(count, 1), 0.0)


#: ``threshold_rule`` of :func:`_given_pipeline`'s rule codes.
_RULES = ("absolute", "floor", "local", "noise")
#: Leading entries of :func:`_given_pipeline`'s integer vector (then the runs and their
#: straight flags) and of its float vector (then the runs' eigenvalues).
_I_OUTCOME, _I_RULE, _I_WINDOWS, _I_PASSING, _I_PARALLEL_WINDOWS = range(5)
_I_END_FIRST, _I_END_LAST, _I_PARALLEL_RUNS, _I_RUNS = range(5, 9)
_I_HEAD = 9
_F_THRESHOLD, _F_LOW, _F_HIGH, _F_MAX_PASS, _F_MIN_FAIL = range(5)
_F_HEAD = 5
#: :func:`_given_pipeline` found no undisturbed run (the general path reports it).
_NO_RUN = -1


@kernel
def _pmin(a: float, b: float) -> float:
    """Python's ``min(a, b)`` (``a`` unless ``b < a``)."""
    return b if b < a else a


@kernel
def _pmax(a: float, b: float) -> float:
    """Python's ``max(a, b)`` (``a`` unless ``b > a``)."""
    return b if b > a else a


@kernel
def _lt(a: float, b: float) -> bool:
    """``a`` before ``b`` in numpy's sort order (NaN last)."""
    return a < b or (b != b and a == a)


@kernel
def _kth_smallest(a: FloatArray, k: int) -> float:
    """``np.sort(a)[k]`` by selection (Wirth's quickselect on a copy, numpy's order: NaN
    last): the same value, without compiling numba's sort (~2 s on a cold cache)."""
    b = a.copy()
    lo, hi = 0, b.size - 1
    while lo < hi:
        x = b[k]
        i, j = lo, hi
        while True:
            while _lt(b[i], x):
                i += 1
            while _lt(x, b[j]):
                j -= 1
            if i <= j:
                b[i], b[j] = b[j], b[i]
                i += 1
                j -= 1
            if i > j:
                break
        if j < k:
            lo = i
        if k < i:
            hi = j
    return b[k]


@kernel
def _pin_rows(
    forces: FloatArray,
    runs: np.ndarray,
    n: int,
    first: bool,
    last: bool,
    before: tuple[float, float, float],
) -> None:
    """:func:`_pin` in place on the run forces (R, 3): ``-W`` (``before``) for a run
    containing the first piece, 0 for one containing the last, the whole rod not pinned."""
    for k in range(runs.shape[0]):
        a, b = runs[k, 0], runs[k, 1]
        if a == 0 and b == n - 1:
            continue
        if b == n - 1 and last:
            forces[k, 0] = forces[k, 1] = forces[k, 2] = 0.0
        elif a == 0 and first:
            forces[k, 0], forces[k, 1], forces[k, 2] = before


@kernel
def _given_pipeline(
    nodes: FloatArray,
    edges: FloatArray,
    lengths: FloatArray,
    tangents: FloatArray,
    couples: FloatArray,
    weights: FloatArray,
    clamps: np.ndarray,
    bend: float,
    twist_k: float,
    tol_c3: float,
    tol_floor: float,
    tol_multiple: float,
    tol_percentile: float,
    h: int,
    noise: float,
    parallel_cos: float,
    pin_ends: bool,
    mid_mode: bool,
) -> tuple[np.ndarray, FloatArray, tuple[int, np.ndarray, FloatArray, np.ndarray]]:
    """The whole method for known couples (``twist != "solve"``) in one compiled call.

    The same arithmetic, step for step, as :func:`solve`'s general path (module docstring,
    steps 1-5) with ``tol_c2=None``, ``pooling="pooled"`` and a string ``position``: the
    geometry and right-hand sides, the window fits, the threshold, the runs, their forces,
    the end loads and the pins, then :func:`ds2f_opt.sections._assemble_sections`.  NaN
    ``tol_c3`` / ``parallel_cos`` stand for ``None``, ``noise = 0`` for none.

    Returns
    -------
    ints : ndarray of int, shape (9 + 3 R + 7 S,)
        Outcome (:data:`~ds2f_opt.sections.ASSEMBLED`, ``NEEDS_MERGE`` or :data:`_NO_RUN`),
        threshold rule (index into :data:`_RULES`), windows, passing windows, parallel
        windows, end loads (first, last), straight runs and the number of runs ``R``; then
        the runs' ``(first, last)`` (R, 2) and their straight flags (R,); then (assembled)
        :func:`~ds2f_opt.sections._assemble_sections`' integers of the ``S`` sections.
    floats : ndarray, shape (5 + 3 R + ...,)
        Median, smallest and largest threshold, largest passing and smallest failing
        residual (N·m); then the runs' eigenvalues (R, 3); then (assembled)
        :func:`~ds2f_opt.sections._assemble_sections`' floats.
    disturbed : ndarray of bool, shape (n,)
        The disturbed pieces (assembled; else empty).
    """
    n = edges.shape[0]
    # 1. Right-hand sides, piece terms, the torque scale S.
    rhs = _folded_rhs(edges, couples, weights)
    q, cos, scale = _piece_terms(tangents, lengths, rhs)
    scale = _pmax(scale, 1e-300)
    # 2. Condition B on every window.
    _, _, wres = _window_fit(edges, lengths, rhs, q, WINDOW)
    nw = wres.size
    # The rounding force (sections.rounding_force) and the mean piece length (numpy's sum).
    lbar_r, lmin, extent, weight = _rounding_terms(nodes, lengths, weights)
    ext = 1.0 + extent / lmin
    f0 = _pmax(bend, twist_k) / (lbar_r * lmin) + weight
    fmin = 1e3 * EPS * ext * f0
    lbar = _pairwise_sum(lengths) / n
    # 3. Thresholds (_threshold) and the runs they pass (_detect).
    dof = 3 * WINDOW - 3
    if not math.isnan(tol_c3):
        tol = np.full(nw, tol_c3)
        rule = 0
    else:
        floor = _pmax(tol_floor * scale, fmin * lbar)
        adaptive = nw >= MIN_ADAPTIVE_WINDOWS
        k = min(max(math.floor(tol_percentile / 100.0 * (nw - 1)), 0), nw - 1)
        cap = _pmin(_kth_smallest(wres, k), MAX_BASELINE * scale) if adaptive else 0.0
        tol, above = _adaptive_tol(wres, h, cap, tol_multiple, floor, adaptive)
        rule = 2 if 2 * above > nw else 1
        if noise != 0.0:
            sigma_c = math.sqrt(12.0) * bend * noise / (lbar * lbar)
            level = NOISE_Z * math.sqrt(dof) * sigma_c
            below = 0
            for w in range(nw):
                if tol[w] < level:
                    below += 1
            if 2 * below > nw:
                rule = 3
            for w in range(nw):
                if tol[w] < level:
                    tol[w] = level
    passing = wres <= tol
    for c in clamps:
        # A clamped piece is held: disturbed by definition, whatever its window shows.
        for w in range(max(c - WINDOW + 1, 0), min(c + 1, nw)):
            passing[w] = False
    run_rows = _classify(passing, WINDOW)
    nr = run_rows.shape[0]
    cos_cut = math.cos(UNOBSERVABLE_CONDITIONING) if math.isnan(parallel_cos) else parallel_cos
    lo, hi, n_pass, n_par, max_pass, min_fail = _window_summary(wres, tol, passing, cos, cos_cut)
    ih, fh = _I_HEAD + 3 * nr, _F_HEAD + 3 * nr
    ints = np.zeros(ih, dtype=np.intp)
    floats = np.empty(fh)
    floats[_F_THRESHOLD] = _kth_smallest(tol, nw // 2)
    floats[_F_LOW], floats[_F_HIGH] = lo, hi
    floats[_F_MAX_PASS], floats[_F_MIN_FAIL] = max_pass, min_fail
    ints[_I_RULE], ints[_I_WINDOWS], ints[_I_PASSING] = rule, nw, n_pass
    ints[_I_PARALLEL_WINDOWS], ints[_I_RUNS] = n_par, nr
    if nr == 0:
        ints[_I_OUTCOME] = _NO_RUN
        return ints, floats, np.empty(0, np.bool_)
    # 4. The runs' normal equations, straight runs, pooled forces.
    first = run_rows[:, 0].copy()
    last = run_rows[:, 1].copy()
    stop = last + 1
    _, run_b, run_w, run_v = _run_sums(tangents, q, first, stop)
    counts = (stop - first).astype(np.float64)
    parallel = np.zeros(nr, dtype=np.bool_)
    if math.isnan(parallel_cos):
        cut = UNOBSERVABLE_CONDITIONING * UNOBSERVABLE_CONDITIONING
        for r in range(nr):
            parallel[r] = run_w[r, 0] < cut * max(run_w[r, 2], 1e-300)
    else:
        cut = 1.0 - parallel_cos * parallel_cos
        for r in range(nr):
            straight = True
            for j in range(first[r], last[r]):
                straight = straight and abs(cos[j]) > parallel_cos
            parallel[r] = straight
    forces = _pooled_forces(run_b, counts, run_w, run_v, parallel, cut)
    # G = -W before the first node (numpy's sum over the pieces: in order).
    w0, w1, w2 = weights[0, 0], weights[0, 1], weights[0, 2]
    for i in range(1, n):
        w0 += weights[i, 0]
        w1 += weights[i, 1]
        w2 += weights[i, 2]
    before = (-w0, -w1, -w2)
    # End runs whose pinned value misfits them far more than their own force: end loads.
    # Bool variables, never literal True/False: numba compiles a kernel once per literal
    # argument (and meets the literal while it infers end_first's type).
    end_first, end_last, pin_both = nr < 0, nr < 0, nr > 0
    if pin_ends:
        pinned = forces.copy()
        _pin_rows(pinned, run_rows, n, pin_both, pin_both, before)
        for r in range(nr):
            a, b = first[r], last[r]
            if (a == 0) == (b == n - 1) or parallel[r]:
                continue
            worst = _run_residual(edges, rhs, a, b, pinned[r])
            lo_w = min(a, nw - 1)
            hi_w = min(max(b - WINDOW + 1, lo_w), nw - 1)
            top = tol[lo_w]
            for w in range(lo_w + 1, hi_w + 1):
                top = max(top, tol[w])
            if worst > top and worst > END_LOAD_RATIO * _run_residual(edges, rhs, a, b, forces[r]):
                if a == 0:
                    end_first = True
                else:
                    end_last = True
    n_straight = 0
    for r in range(nr):
        n_straight += parallel[r]
        ints[_I_HEAD + 2 * r], ints[_I_HEAD + 2 * r + 1] = first[r], last[r]
        ints[_I_HEAD + 2 * nr + r] = parallel[r]
        for j in range(3):
            floats[_F_HEAD + 3 * r + j] = run_w[r, j]
    ints[_I_END_FIRST], ints[_I_END_LAST], ints[_I_PARALLEL_RUNS] = end_first, end_last, n_straight
    table = np.empty((nr + 2, 3))
    for r in range(nr):  # not table[:nr] = forces (see sections._assemble_sections)
        table[r, 0], table[r, 1], table[r, 2] = forces[r, 0], forces[r, 1], forces[r, 2]
    _pin_rows(table, run_rows, n, pin_ends and not end_first, pin_ends and not end_last, before)
    table[nr, 0], table[nr, 1], table[nr, 2] = before
    table[nr + 1, 0] = table[nr + 1, 1] = table[nr + 1, 2] = 0.0
    # 5. Sections, their forces, points and couples, after this function's entries.
    outcome, all_ints, all_floats, disturbed = _assemble_sections(
        nodes,
        edges,
        lengths,
        tangents,
        couples,
        weights,
        rhs,
        clamps,
        first,
        last,
        table,
        run_w,
        run_v,
        end_first,
        end_last,
        fmin,
        lbar,
        mid_mode,
        ih,
        fh,
    )
    ints[_I_OUTCOME] = outcome
    if outcome != ASSEMBLED:
        return ints, floats, disturbed
    for k in range(ih):
        all_ints[k] = ints[k]
    for k in range(fh):
        all_floats[k] = floats[k]
    return all_ints, all_floats, disturbed


_FastOptions = tuple[tuple[float, float, float, float, int], tuple[float, bool, bool]]


def _fast_options(o: Mapping[str, Any]) -> _FastOptions | None:
    """The scalar options of :func:`_given_pipeline` (after the arrays and the material), or
    ``None`` when an option needs the general path (``tol_c2``, ``pooling="average"``, given
    points)."""
    if o["tol_c2"] is not None or o["pooling"] != "pooled" or not isinstance(o["position"], str):
        return None
    return (
        math.nan if o["tol_c3"] is None else float(o["tol_c3"]),
        float(o["tol_floor"]),
        float(o["tol_multiple"]),
        float(o["tol_percentile"]),
        int(o["tol_neighbours"]),
    ), (
        math.nan if o["parallel_cos"] is None else float(o["parallel_cos"]),
        bool(o["pin_ends"]),
        o["position"] == "midpoint",
    )


def _solve_given(
    problem: Problem,
    scalars: _FastOptions,
    clamps: np.ndarray,
    diag: dict[str, Any],
) -> Estimate | None:
    """:func:`_given_pipeline` on a problem with known couples and its estimate, or ``None``
    when the general path must decide (no run; a rounding gap to merge).

    ``scalars``: :func:`_fast_options`' pair; ``clamps``: ``problem.clamps`` as an int array;
    ``diag``: the diagnostics so far (filled in place)."""
    rod = problem.rod
    mat = problem.material
    head, tail = scalars
    ints, floats, disturbed = _given_pipeline(
        rod.nodes,
        rod.edges,
        rod.lengths,
        rod.tangents,
        readonly(problem.couples),
        readonly(problem.weights),
        clamps,
        mat.bend_stiffness,
        mat.twist_stiffness,
        *head,
        0.0 if problem.noise is None else problem.noise,
        *tail,
    )
    summary = ints.tolist()
    if summary[_I_OUTCOME] != ASSEMBLED:
        return None
    _, rule, nw, n_pass, n_par, end_first, end_last, n_straight, nr = summary[:_I_HEAD]
    floats.setflags(write=False)  # before its views: the estimate keeps some
    threshold, lo, hi, max_pass, min_fail = floats[:_F_HEAD].tolist()
    diag.update(
        threshold=threshold,
        threshold_range=(lo, hi),
        threshold_rule=_RULES[rule],
        windows=nw,
        windows_passing=n_pass,
        parallel_windows=n_par,
        max_passing_residual=max_pass,
        min_failing_residual=min_fail,
        parallel_runs=n_straight,
    )
    ih, fh = _I_HEAD + 3 * nr, _F_HEAD + 3 * nr
    bounds = summary[_I_HEAD : _I_HEAD + 2 * nr]
    status = _OK
    if n_straight:
        runs = list(zip(bounds[::2], bounds[1::2], strict=True))
        parallel = np.array(summary[_I_HEAD + 2 * nr : ih], dtype=bool)
        pin_ends = tail[1]
        pins = (pin_ends and not end_first, pin_ends and not end_last)
        status = _straight_runs_status(runs, parallel, pins, problem.n) or status
    return assembled_estimate(
        problem,
        summary[ih:],
        floats[fh:],
        disturbed,
        bounds,
        floats[_F_HEAD:fh],
        method="svd",
        status=status,
        diagnostics=diag,
    )


#: The status of a successful estimate (immutable, shared).
_OK = Status()


class SvdStream:
    """The svd method's stream: every frame solved alone (svd keeps no warm start), with the
    per-wire structure kept: the options' compiled-path scalars (read once) and the clamp
    pieces as an array.  Its estimates are :func:`solve`'s, to the last bit.

    Parameters
    ----------
    options : Options
        The method's validated options.
    """

    __slots__ = ("_clamps", "_clamps_key", "_options", "_scalars")

    def __init__(self, options: Options) -> None:
        self._options = options
        self._scalars = _fast_options(options)
        self._clamps_key: tuple[int, ...] | None = None
        self._clamps = np.empty(0, dtype=np.intp)

    def update(self, problem: Problem) -> Estimate:
        """The estimate of one frame's problem (its options are the stream's)."""
        if problem.clamps != self._clamps_key:
            self._clamps_key = problem.clamps
            self._clamps = _clamp_array(problem.clamps)
        return _solve(problem, self._scalars, self._clamps)


def _stream(options: Options) -> SvdStream:
    """The method's stream (:class:`SvdStream`)."""
    return SvdStream(options)


def solve(problem: Problem) -> Estimate:
    """The paper's pipeline; see the module docstring for the steps, options and threshold.

    Parameters
    ----------
    problem : Problem
        From :func:`ds2f_opt.problem.make_problem`, with this method's options.

    Returns
    -------
    Estimate
    """
    o = problem.options
    memo = _LAST_OPTIONS
    if memo[0] is not o:  # another options object than the last call's (defaults: the same)
        memo[:] = [o, _fast_options(o)]
    cl = _clamp_array(problem.clamps)
    return _solve(problem, memo[1], cl)


#: The last options :func:`solve` saw and their :func:`_fast_options` (a one-entry memo that
#: holds the options object, so its identity is not reused; the defaults are one object).
_LAST_OPTIONS: list[Any] = [None, None]
#: Clamp pieces as int arrays, by their tuple (a few distinct tuples per process).
_CLAMP_ARRAYS: dict[tuple[int, ...], np.ndarray] = {}


def _clamp_array(clamps: tuple[int, ...]) -> np.ndarray:
    """``clamps`` as a read-only int array (memoised: at most 64 distinct tuples kept)."""
    arr = _CLAMP_ARRAYS.get(clamps)
    if arr is None:
        arr = np.array(clamps, dtype=np.intp)
        arr.setflags(write=False)
        if len(_CLAMP_ARRAYS) >= 64:
            _CLAMP_ARRAYS.clear()
        _CLAMP_ARRAYS[clamps] = arr
    return arr


def _solve(problem: Problem, scalars: _FastOptions | None, clamps: np.ndarray) -> Estimate:
    """:func:`solve` with the options' scalars (:func:`_fast_options`) and the clamps as an
    int array given: known couples take the one-call path (:func:`_given_pipeline`), the
    rest (a twist solve, condition A, averaged windows, given points, a rounding gap to
    merge, no undisturbed run) the general one."""
    o = problem.options
    problem, smoother, smooth_s = smooth_input(problem, o["smooth"], o["smooth_weight"])
    if smoother != "none":
        # The threshold's noise rule is for raw nodes: smoothed ones carry far less noise.
        problem = dataclasses.replace(problem, noise=None)
    diag: dict[str, Any] = {}
    if smoother != "none":
        diag.update(smooth=smoother, smooth_time_s=smooth_s)
    if scalars is not None and problem.twist != "solve":
        est = _solve_given(problem, scalars, clamps, diag)
        if est is not None:
            return est
        diag = {k: diag[k] for k in ("smooth", "smooth_time_s") if k in diag}
    return _solve_general(problem, o, diag)


def _solve_general(problem: Problem, o: Mapping[str, Any], diag: dict[str, Any]) -> Estimate:
    """The pipeline step by step (every input and option); ``problem`` already smoothed."""
    geo = _Geometry(problem, problem.couples)
    win = _window_stage(problem, geo, o, diag)
    fmin = rounding_force(problem)
    tol, passing, run_rows = _detect(problem, geo, o, win, fmin, diag)
    runs = [(a, b) for a, b in run_rows.tolist()]  # as classify_windows
    if not runs:
        return build_estimate(
            problem,
            [],
            method="svd",
            position=o["position"],
            diagnostics=diag,
            status=Status(StatusCode.NO_UNDISTURBED_SECTION, "no window of three pieces passed"),
        )
    run_b, run_counts, run_w, run_v = _run_normal_equations(geo, run_rows)
    parallel, rank_cut = _parallel_runs(geo, runs, o["parallel_cos"], run_w)

    def pooled() -> FloatArray:
        return _pooled_forces(run_b, run_counts, run_w, run_v, parallel, rank_cut)

    couples = angles = None
    status = Status()
    if problem.twist == "solve":
        sol, end_loads = _twist_runs(problem, o, win, passing, runs, tol, parallel, pooled)
        couples, angles, forces = sol.couples, sol.angles, sol.forces
        if o["twist_method"] == "exact" and not sol.converged:
            status = Status(StatusCode.NOT_CONVERGED, "the exact twist solve did not converge")
        if o["pooling"] == "average":
            avg = _average_forces(win.forces, runs)
            forces = forces if avg is None else avg
        diag.update(
            twist_method=o["twist_method"],
            twist_iterations=sol.iterations,
            twist_converged=sol.converged,
            twist_residual=sol.residual,
        )
    else:
        forces, end_loads = _frames_runs(problem, geo, o, win, runs, tol, parallel, pooled)
    pins = (o["pin_ends"] and not end_loads[0], o["pin_ends"] and not end_loads[1])
    forces = _pin(problem, runs, forces, pins)
    status = _straight_runs_status(runs, parallel, pins, problem.n) or status
    diag["parallel_runs"] = int(parallel.sum())
    run_objs = [Run(a, b, forces[k]) for k, (a, b) in enumerate(runs)]
    return build_estimate(
        problem,
        run_objs,
        method="svd",
        couples=couples,
        rhs=geo.rhs if couples is None else None,
        end_nodes=end_loads,
        rounding=fmin,
        run_eigen=(run_w, run_v),
        position=o["position"],
        status=status,
        twist_angles=angles,
        diagnostics=diag,
    )


@dataclass(frozen=True, eq=False)
class _Windows:
    """The window fits: forces ``G*`` (W, 3) N, residuals (W,) N·m, condition-A rows (or
    None), the residual's degrees of freedom, and with a twist solve its fit and joints."""

    forces: FloatArray
    residuals: FloatArray
    rows: FloatArray | None
    dof: int
    fit: tw.WindowFit | None = None
    jm: tw.JointModel | None = None


def _window_stage(
    problem: Problem, geo: _Geometry, o: Mapping[str, Any], diag: dict[str, Any]
) -> _Windows:
    """Condition B on every window of three pieces (with the twist solved per window for
    positions-only input)."""
    if problem.twist != "solve":
        wforces, rows, wres = _window_fit(geo.edges, geo.lengths, geo.rhs, geo.q, WINDOW)
        return _Windows(wforces, wres, rows, 3 * WINDOW - 3)
    jm = tw.joint_model(problem)
    fit = tw.linear_window_fit(problem, WINDOW, jm)
    exact = o["twist_method"] == "exact"
    if exact:
        # Residuals far below any threshold the rule can give need not converge further.
        atol = 1e-3 * (o["tol_floor"] * geo.scale if o["tol_c3"] is None else o["tol_c3"])
        fit = tw.exact_window_fit(
            problem, WINDOW, start=fit, max_iter=o["max_iter"], atol=atol, jm=jm
        )
    rows = _window_rows_twist(problem, jm, fit) if o["tol_c2"] is not None else None
    dof = 3 * WINDOW - (3 + WINDOW + 1) if exact else 3 * WINDOW - 4
    diag["window_iterations"] = fit.iterations
    return _Windows(fit.forces, fit.residuals, rows, dof, fit, jm)


def _detect(
    problem: Problem,
    geo: _Geometry,
    o: Mapping[str, Any],
    win: _Windows,
    fmin: float,
    diag: dict[str, Any],
) -> tuple[FloatArray, np.ndarray, np.ndarray]:
    """Thresholds (W,), passing windows (W,) and the undisturbed runs (k, 2) they chain."""
    wres = win.residuals
    tol, source = _threshold(wres, geo.scale, problem, o, win.dof, fmin)
    passing = wres <= tol
    if o["tol_c2"] is not None:
        assert win.rows is not None
        passing &= _condition_a(geo.edges, geo.lengths, win.rows) <= o["tol_c2"]
    for c in problem.clamps:
        # A clamped piece is held: disturbed by definition, whatever its window shows.
        passing[max(c - WINDOW + 1, 0) : c + 1] = False
    run_rows = _classify(passing, WINDOW)
    # Windows of three parallel pieces (diagnostic; by default turns below 1e-6 rad).
    pc = o["parallel_cos"]
    cos_cut = math.cos(UNOBSERVABLE_CONDITIONING) if pc is None else pc
    lo, hi, n_pass, n_par, max_pass, min_fail = _window_summary(
        wres, tol, passing, geo.cos, cos_cut
    )
    diag.update(
        threshold=float(np.partition(tol, tol.size // 2)[tol.size // 2]),
        threshold_range=(lo, hi),
        threshold_rule=source,
        windows=int(wres.size),
        windows_passing=n_pass,
        parallel_windows=n_par,
        max_passing_residual=max_pass,
        min_failing_residual=min_fail,
    )
    return tol, passing, run_rows


def _twist_runs(
    problem: Problem,
    o: Mapping[str, Any],
    win: _Windows,
    passing: np.ndarray,
    runs: list[tuple[int, int]],
    tol: FloatArray,
    parallel: np.ndarray,
    pooled: Callable[[], FloatArray],
) -> tuple[tw.TwistSolution, tuple[bool, bool]]:
    """Positions only: the twist solved on the runs jointly, started from the window fits;
    an end run is freed when a load at its end node fits far better."""
    assert win.jm is not None
    jm = win.jm
    start_psi = start_g = None
    if o["twist_method"] == "exact":
        assert win.fit is not None
        start_psi = _joint_average(win.fit.angles, passing, problem.n)
        start_g = _average_forces(win.forces, runs)
        if start_g is None:
            start_g = pooled()

    def twist_solution(pins: tw.PinEnds) -> tw.TwistSolution:
        if o["twist_method"] == "linear":
            return tw.linear_twist(problem, runs, pin_ends=pins, jm=jm)
        return tw.solve_twist(
            problem,
            runs,
            start_angles=start_psi,
            start_forces=start_g,
            pin_ends=pins,
            max_iter=o["max_iter"],
            jm=jm,
        )

    sol = twist_solution(o["pin_ends"])
    if not o["pin_ends"]:
        return sol, (False, False)
    rhs_twist = problem.rhs_for(sol.couples)
    loaded = [False, False]
    for end, k, worst in _end_load_candidates(problem, runs, sol.forces, rhs_twist, tol, parallel):
        # Re-solve with this end free: a load at the end node fits far better.
        trial = loaded.copy()
        trial[end] = True
        alt = twist_solution((not trial[0], not trial[1]))
        a, b = runs[k]
        own = run_residual(problem.rod, a, b, alt.forces[k], problem.rhs_for(alt.couples))
        if worst > END_LOAD_RATIO * own:
            loaded, sol = trial, alt
    return sol, (loaded[0], loaded[1])


def _frames_runs(
    problem: Problem,
    geo: _Geometry,
    o: Mapping[str, Any],
    win: _Windows,
    runs: list[tuple[int, int]],
    tol: FloatArray,
    parallel: np.ndarray,
    pooled: Callable[[], FloatArray],
) -> tuple[FloatArray, tuple[bool, bool]]:
    """Known couples: each run's force by least squares; an end run is freed when a load at
    its end node fits far better than the pinned value."""
    forces = _average_forces(win.forces, runs) if o["pooling"] == "average" else None
    if forces is None:
        forces = pooled()
    if not o["pin_ends"]:
        return forces, (False, False)
    loaded = [False, False]
    pinned = _pin(problem, runs, forces)
    for end, k, worst in _end_load_candidates(problem, runs, pinned, geo.rhs, tol, parallel):
        a, b = runs[k]
        if worst > END_LOAD_RATIO * run_residual(problem.rod, a, b, forces[k], geo.rhs):
            loaded[end] = True
    return forces, (loaded[0], loaded[1])


def _straight_runs_status(
    runs: list[tuple[int, int]], parallel: np.ndarray, pins: tuple[bool, bool], n: int
) -> Status | None:
    """``unobservable`` when a straight run (solved rank-2) leaves a force along it undetermined:
    unless a free end pins it, the forces of the sections beside it are not determined either."""
    unpinned = [
        (a, b)
        for k, (a, b) in enumerate(runs)
        if parallel[k] and not ((a == 0 and pins[0]) != (b == n - 1 and pins[1]))
    ]
    if not (parallel.all() or unpinned):
        return None
    where = ", ".join(f"{a}-{b}" for a, b in unpinned) or "all"
    return Status(
        StatusCode.UNOBSERVABLE,
        f"undisturbed run(s) {where} straight (parallel pieces): the force along them is "
        "not determined",
    )


def _window_rows_twist(problem: Problem, jm: tw.JointModel, fit: tw.WindowFit) -> FloatArray:
    """Residual rows ``e^i × G - g^i(ψ)`` (W, 3, 3) of the twist window fits (N·m)."""
    n = problem.n
    pieces, joints, valid = tw.window_index(n, WINDOW)
    r, _, _ = tw.window_residuals(jm, pieces, joints, valid, fit.forces, fit.angles)
    return r * jm.lengths[pieces][..., None]


_POSITIVE = {"low": 0.0, "low_open": True}

METHOD = Method(
    name="svd",
    summary="the paper's consistency conditions on windows of three pieces and least squares",
    options=(
        number(
            "tol_c3",
            None,
            "absolute threshold on the window residual (N·m); default: the adaptive rule",
            **_POSITIVE,
        ),
        number(
            "tol_c2",
            None,
            "absolute threshold on condition A (N·m); default: not applied",
            **_POSITIVE,
        ),
        number(
            "parallel_cos",
            None,
            "the paper's parallel-pieces test on |cos| (authors: 0.9999); default: conditioning",
            low=0.0,
            high=1.0,
            low_open=True,
            high_open=True,
        ),
        number(
            "tol_floor",
            1e-5,
            "adaptive threshold's floor, relative to the torque scale",
            **_POSITIVE,
        ),
        number("tol_multiple", 20.0, "multiple of the local residual baseline", **_POSITIVE),
        integer("tol_neighbours", 3, "half-width of the baseline neighbourhood (windows)", low=0),
        number(
            "tol_percentile",
            50.0,
            "percentile of the window residuals capping the baseline",
            low=0.0,
            high=100.0,
            low_open=True,
            high_open=True,
        ),
        choice(
            "pooling",
            "pooled",
            ("pooled", "average"),
            "run forces by least squares over all its pieces, or the paper's mean of windows",
        ),
        POSITION,
        flag("pin_ends", True, "G = 0 / G = -W for runs containing the last / first piece"),
        TWIST_METHOD,
        integer("max_iter", 30, "iteration limit of the exact twist solves", low=1),
        SMOOTH,
        SMOOTH_WEIGHT,
    ),
    stream=_stream,
    capabilities=Capabilities(
        torques=True,
        frames=True,
        needs_clamps=False,
        models=("cable", "der"),
        noisy_input="smooths",
        multiple_contacts=False,
        uncertainty=False,
        # The twist solve's couples assume a straight rest shape (a curved one couples the
        # joints through the cumulative material roll).
        rest=("given", "zero"),
    ),
    solve=solve,
)
