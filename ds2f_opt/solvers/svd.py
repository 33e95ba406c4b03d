"""The paper's method (``method="svd"``): consistency conditions on windows, then least squares.

Pipeline (``ds2f_paper.tex``, sections "Identifying Positions of Disturbances" and "Estimating
External Disturbances"; DESIGN.md sections 4-5), vectorised over all windows at once:

1. Right-hand sides ``g^i = -c^i - e^i × (Σ_{j>i} w_j + w_i/2)`` (gravity folded, any
   direction, per-piece weights).
2. Every window of three pieces ``i, i+1, i+2``: condition B, ``G* = A⁺ C`` for
   ``A = [[e^i]_×; [e^{i+1}]_×; [e^{i+2}]_×]``, ``C = [g^i; g^{i+1}; g^{i+2}]``, by closed-form
   3×3 normal equations of the row-normalised system (``[t^i]_× G = g^i / ℓ_i``; the same as the
   paper's for equal pieces), and its residual ``|A G* - C|`` (N·m).  Condition A,
   ``(e^i·g^{i+1} + e^{i+1}·g^i) / ℓ̄`` (N·m), for both pairs of the window.
3. A window passes when its residual is at most ``tol_c3`` and condition A at most
   ``tol_c2`` and it holds no piece of ``problem.clamps`` (a clamped piece is disturbed).
   Chains of consecutive passing windows are the undisturbed runs; the pieces no passing
   window covers are disturbed.  A piece covered by two chains that a failing window
   separates (consistent with both forces: a load along its tangent) is disturbed.
4. The force ``G`` of each run by least squares over all its pieces (``pooling="pooled"``,
   measured better than the paper's average of window solutions, ``pooling="average"``).  A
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
   (authors: 0.9999, 0.81° per joint), is an option: on exact data it drops determined
   tangential forces (measured: a cantilever of the held-out PyElastica scenes turning 0.35°
   per joint, reported unobservable with 14 % error by it, is recovered to 1e-4 without it).
5. Contacts, forces from jumps, positions or couples (``position=``) and diagnostics:
   :func:`ds2f_opt.solvers.common.build_estimate`.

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
  model, measured on undisturbed windows next to a contact (a contact fails 3 consecutive
  windows, so with contacts at least 4 pieces apart each side reaches an undisturbed window).
  Taking the larger side follows a misfit that grows or decays along the rod; at a rod end the
  missing side is ignored.  The median ``P_p(r)`` (``tol_percentile``) and ``1e-3 S`` cap the
  baseline, so that inside a long disturbed block it is not a disturbed residual; with fewer
  than 10 windows only the floor applies;
- ``σ_r`` is the residual expected from node noise when ``problem.noise`` is given:
  ``σ_c ≈ √12 EI σ / ℓ̄²`` per couple, ``σ_r = sqrt(dof) σ_c`` with 6 residual degrees of
  freedom per window (2 when the twist is solved), ``z = 3``.
- The floor is never below the rounding level of the balance (a straight unloaded rod).

Why: an exact-model simulator leaves undisturbed window residuals ~1e-9 of ``S``, while a model
mismatch (couples from another rod model) leaves up to ~1e-2 of ``S`` (DESIGN.md section 7).
An absolute threshold (the authors' 3e-4 N·m) depends on units and misses weak forces on short
pieces; a purely scale-relative ``1e-5 S`` merges nearby contacts under mismatch (every window
fails).  With an exact model the floor applies (a 0.05 N force on a 15.6 mm piece is detected
with a 1000× margin); with a mismatched one the threshold rises above the mismatch.  The
mismatch is uneven: it grows with the curvature (~φ³), so in the dangling scene under DER
couples the nearly straight free ends fit to 1e-9 while the sagging span misfits by 1e-4 N·m.
A global low percentile (first prototype: 30 × the 20th percentile) then lands on the free
ends and every window of the span fails (measured: one disturbed section from clamp to clamp);
the local baseline follows the misfit along the rod.  Measured on 16 MuJoCo scenes (both kinds,
1-5 contacts) with DER couples, frames and positions only: 27 of 32 estimates find exactly
the loads with the two-sided baseline and ``tol_multiple = 20`` (24 with a plain ±3 minimum and
30, 18 with 30 × the global 20th percentile); every exact-model scene, and every PyElastica
held-out scene but the straight cantilever (a zero-force section at its tip), in all three.
It cannot separate what the model error hides: a contact whose signal is below the local
misfit (e.g. a nearly tangential force next to a clamp under DER couples).
Passing ``tol_c3`` (and ``tol_c2``) in N·m gives the paper's absolute rule instead.  Condition A
is implied by condition B (``|A| ≤ √2 |r|`` for the normalised form), so by default it is not
applied separately (``tol_c2=None``).

Options
-------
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
"""

from __future__ import annotations

import math
import re
from typing import Any

import numpy as np

from ..estimate import Problem
from ..mechanics import boundary_forces, cross, folded_rhs
from ..results import Estimate, Status
from ..rod import FloatArray
from . import twist as tw
from .common import (
    UNOBSERVABLE_CONDITIONING,
    Run,
    build_estimate,
    check_options,
    position_mode,
    reduce_runs,
    rounding_force,
    run_information,
    run_residual,
)

__all__ = ["OPTIONS", "classify_windows", "solve", "window_fit"]

OPTIONS = (
    "tol_c2",
    "tol_c3",
    "parallel_cos",
    "tol_floor",
    "tol_multiple",
    "tol_neighbours",
    "tol_percentile",
    "pooling",
    "position",
    "pin_ends",
    "twist_method",
    "max_iter",
)
_DEFAULTS: dict[str, Any] = {
    "tol_c2": None,
    "tol_c3": None,
    "parallel_cos": None,
    "tol_floor": 1e-5,
    "tol_multiple": 20.0,
    "tol_neighbours": 3,
    "tol_percentile": 50.0,
    "pooling": "pooled",
    "position": "zero_torque",
    "pin_ends": True,
    "twist_method": "exact",
    "max_iter": 30,
}
#: Window size of condition B (three pieces, the paper).
WINDOW = 3
_DIAG = np.arange(3)
#: z-score of the noise-derived threshold.
NOISE_Z = 3.0
#: Largest local baseline of the adaptive threshold, relative to the torque scale ``S``.
MAX_BASELINE = 1e-3
#: Fewer windows than this: no adaptive baseline (floor and noise rules only).
MIN_ADAPTIVE_WINDOWS = 10


def _positive(name: str, value: Any, *, upper: float | None = None) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a positive number, got {value!r}") from exc
    if not math.isfinite(v) or v <= 0 or (upper is not None and v >= upper):
        bound = f" and < {upper}" if upper is not None else ""
        raise ValueError(f"{name} must be > 0{bound}, got {value!r}")
    return v


def _options(options: dict[str, Any]) -> dict[str, Any]:
    if not options:
        return dict(_VALID_DEFAULTS)
    return _validated(options)


def _validated(options: dict[str, Any]) -> dict[str, Any]:
    check_options("svd", options, OPTIONS)
    o = {**_DEFAULTS, **options}
    for name in ("tol_c2", "tol_c3"):
        if o[name] is not None:
            o[name] = _positive(name, o[name])
    if o["parallel_cos"] is not None:
        o["parallel_cos"] = _positive("parallel_cos", o["parallel_cos"], upper=1.0)
    o["tol_floor"] = _positive("tol_floor", o["tol_floor"])
    o["tol_multiple"] = _positive("tol_multiple", o["tol_multiple"])
    o["tol_percentile"] = _positive("tol_percentile", o["tol_percentile"], upper=100.0)
    nb = o["tol_neighbours"]
    if isinstance(nb, bool) or not isinstance(nb, int | np.integer) or nb < 0:
        raise ValueError(f"tol_neighbours must be a non-negative integer, got {nb!r}")
    if o["pooling"] not in ("pooled", "average"):
        raise ValueError(f"pooling must be 'pooled' or 'average', got {o['pooling']!r}")
    if o["twist_method"] not in ("exact", "linear"):
        raise ValueError(f"twist_method must be 'exact' or 'linear', got {o['twist_method']!r}")
    o["position"] = position_mode(o["position"])
    mi = o["max_iter"]
    if isinstance(mi, bool) or not isinstance(mi, int | np.integer) or mi < 1:
        raise ValueError(f"max_iter must be a positive integer, got {mi!r}")
    o["pin_ends"] = bool(o["pin_ends"])
    return o


#: The defaults, validated once (a call without options copies them).
_VALID_DEFAULTS: dict[str, Any] = _validated({})


class _Geometry:
    """Per-call geometry and right-hand sides, computed once and shared by all stages."""

    __slots__ = ("bvec", "cos", "edges", "lengths", "outer", "rhs", "tangents")

    def __init__(self, problem: Problem, couples: FloatArray) -> None:
        rod = problem.rod
        e, ell, t = rod.edges, rod.lengths, rod.tangents
        self.edges, self.lengths, self.tangents = e, ell, t
        self.rhs = folded_rhs(rod, couples, problem.weights)
        self.cos = np.einsum("ij,ij->i", t[:-1], t[1:])
        # Row-normalised normal-equation terms per piece: [t]_×^T [t]_× = I - t tᵀ and
        # [t]_×^T (g/ℓ) = (g/ℓ) × t.
        self.outer = t[:, :, None] * t[:, None, :]
        self.bvec = cross(self.rhs / ell[:, None], t)


def _solve_sym3(h: FloatArray, b: FloatArray) -> FloatArray:
    """Solve many symmetric 3×3 systems ``h x = b`` (m, 3, 3), (m, 3).

    LAPACK per matrix for few systems; for many, the closed-form inverse (adjugate over the
    determinant), ~10× faster at m = 1000 and as accurate for these positive definite matrices.
    """
    if h.shape[0] < 200:
        return np.linalg.solve(h, b[..., None])[..., 0]
    a, bb, c = h[:, 0, 0], h[:, 1, 1], h[:, 2, 2]
    d, e, f = h[:, 0, 1], h[:, 1, 2], h[:, 0, 2]
    c00 = bb * c - e * e
    c01 = f * e - d * c
    c02 = d * e - f * bb
    c11 = a * c - f * f
    c12 = d * f - a * e
    c22 = a * bb - d * d
    det = a * c00 + d * c01 + f * c02
    x0, x1, x2 = b[:, 0], b[:, 1], b[:, 2]
    out = np.empty_like(b)
    out[:, 0] = (c00 * x0 + c01 * x1 + c02 * x2) / det
    out[:, 1] = (c01 * x0 + c11 * x1 + c12 * x2) / det
    out[:, 2] = (c02 * x0 + c12 * x1 + c22 * x2) / det
    return out


def window_fit(
    edges: FloatArray, rhs: FloatArray, size: int = WINDOW
) -> tuple[FloatArray, FloatArray]:
    """Condition B on every window of ``size`` pieces, all at once (closed form).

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
    ell = np.sqrt(np.einsum("ij,ij->i", edges, edges))
    t = edges / ell[:, None]
    outer = t[:, :, None] * t[:, None, :]
    bvec = cross(rhs / ell[:, None], t)
    return _window_fit(edges, rhs, outer, bvec, size)


def _window_fit(
    edges: FloatArray, rhs: FloatArray, outer: FloatArray, bvec: FloatArray, size: int
) -> tuple[FloatArray, FloatArray]:
    n = edges.shape[0]
    nw = n - size + 1
    # Σ [t]_×^T [t]_× = Σ (I - t tᵀ) and Σ [t]_×^T q = Σ q × t over each window.
    s_outer = outer[:nw] + outer[1 : nw + 1]
    s_b = bvec[:nw] + bvec[1 : nw + 1]
    for k in range(2, size):
        s_outer += outer[k : k + nw]
        s_b += bvec[k : k + nw]
    h = -s_outer
    # Tiny ridge: exactly parallel windows are rank 2 (minimum-norm solution along t).
    h[:, _DIAG, _DIAG] += size * (1.0 + 1e-13)
    forces = _solve_sym3(h, s_b)
    # Residual rows of every window: pieces w .. w+size-1 against G* of window w.
    idx = np.arange(nw)[:, None] + np.arange(size)[None]
    res = cross(edges[idx], forces[:, None, :]) - rhs[idx]
    return forces, res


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
    o: dict[str, Any],
    dof: int,
    fmin: float,
) -> tuple[FloatArray, str]:
    """Per-window detection thresholds on the window residuals (N·m), and the rule that set
    most of them ("absolute", "floor", "local" or "noise"); see the module docstring.
    ``fmin``: :func:`~ds2f_opt.solvers.common.rounding_force` of the problem (N)."""
    nw = residuals.size
    if o["tol_c3"] is not None:
        return np.full(nw, float(o["tol_c3"])), "absolute"
    h = int(o["tol_neighbours"])
    floor = o["tol_floor"] * scale
    # Never below rounding (a straight, unloaded rod has S itself at rounding level).
    lbar = float(problem.rod.lengths.sum()) / problem.n
    floor = max(floor, fmin * lbar)
    if nw < MIN_ADAPTIVE_WINDOWS:
        # Too few windows for some to be undisturbed (a 4-piece rod with a contact has none).
        local = np.zeros(nw)
    else:
        # One-sided minima over w-h..w and w..w+h; the larger of the two follows a misfit that
        # grows or decays along the rod, and each side still reaches past a contact's three
        # failing windows to an undisturbed one.  A side cut off by the rod end is ignored.
        left, right = residuals.copy(), residuals.copy()
        for k in range(1, h + 1):
            np.minimum(left[k:], residuals[:-k], out=left[k:])
            np.minimum(right[:-k], residuals[k:], out=right[:-k])
        local = np.maximum(left, right)
        if h > 0:
            local[:h] = right[:h]
            local[nw - h :] = left[nw - h :]
            if nw <= 2 * h:  # both sides cut off
                mid = slice(nw - h, h)
                local[mid] = np.minimum(left[mid], right[mid])
        k = min(max(math.floor(o["tol_percentile"] / 100.0 * (nw - 1)), 0), nw - 1)
        cap = float(np.partition(residuals, k)[k])
        # The baseline is a model misfit, never a contact's residual: at most MAX_BASELINE · S
        # (mismatch measured up to ~1e-2 S is still passed: 20 × 1e-3 S).
        np.minimum(local, min(cap, MAX_BASELINE * scale), out=local)
        local *= o["tol_multiple"]
    tol = np.maximum(local, floor)
    source = "local" if 2 * int(np.count_nonzero(local > floor)) > nw else "floor"
    if problem.noise:
        sigma_c = math.sqrt(12.0) * problem.material.bend_stiffness * problem.noise / lbar**2
        noise = NOISE_Z * math.sqrt(dof) * sigma_c
        if 2 * int(np.count_nonzero(tol < noise)) > nw:
            source = "noise"
        np.maximum(tol, noise, out=tol)
    return tol, source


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
    # Chains of passing windows: runs of 1-bytes in the mask's bytes.
    chains = re.finditer(b"\x01+", np.ascontiguousarray(passing, dtype=np.bool_).tobytes())
    runs = [[m.start(), m.end() - 1 + size - 1] for m in chains]
    for k in range(len(runs) - 1):
        left, right = runs[k], runs[k + 1]
        if right[0] <= left[1]:
            overlap_first, overlap_last = right[0], left[1]
            left[1] = overlap_first - 1
            right[0] = overlap_last + 1
    return [(a, b) for a, b in runs if b >= a]


def _run_normal_equations(
    geo: _Geometry, runs: list[tuple[int, int]]
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Row-normalised normal equations ``Σ [t]_×ᵀ [t]_× G = Σ (g/ℓ) × t`` of each run.

    Returns ``h`` (R, 3, 3), ``b`` (R, 3) and the piece counts (R,).
    """
    first = np.array([a for a, _ in runs], dtype=np.intp)
    stop = np.array([b + 1 for _, b in runs], dtype=np.intp)
    counts = (stop - first).astype(np.float64)
    h = run_information(geo.outer, first, stop)
    return h, reduce_runs(np.add, geo.bvec, first, stop), counts


def _parallel_runs(
    geo: _Geometry, runs: list[tuple[int, int]], pc: float | None, h: FloatArray
) -> tuple[np.ndarray, float, tuple[FloatArray, FloatArray] | None]:
    """Straight runs (their force along the tangent undetermined), the relative eigenvalue of
    ``Σ [t]_×ᵀ [t]_×`` below which their rank-deficient solve drops a direction, and the
    eigen-decomposition of ``h`` when it was computed (for ``build_estimate``).

    ``pc``: the paper's parallel test on consecutive pieces; ``None``: conditioning below
    :data:`~ds2f_opt.solvers.common.UNOBSERVABLE_CONDITIONING`, from the runs' normal
    matrices ``h`` (:func:`_run_normal_equations`).
    """
    if pc is not None:
        par = np.abs(geo.cos) > pc
        out = np.zeros(len(runs), dtype=bool)
        for k, (a, b) in enumerate(runs):
            out[k] = bool(par[a:b].all()) if b > a else True
        return out, 1.0 - pc**2, None
    w, v = np.linalg.eigh(h)
    cut = UNOBSERVABLE_CONDITIONING**2
    return w[:, 0] < cut * np.maximum(w[:, -1], 1e-300), cut, (w, v)


def _pooled_forces(
    normal: tuple[FloatArray, FloatArray, FloatArray],
    parallel: np.ndarray,
    cut: float,
) -> FloatArray:
    """Least squares ``G`` over all pieces of each run from its normal equations
    (:func:`_run_normal_equations`); straight runs rank-deficient, dropping eigenvalues below
    ``cut`` times the largest."""
    h, s_b, counts = normal
    if not parallel.any():
        h = h.copy()
        h[:, _DIAG, _DIAG] += 1e-13 * counts[:, None]
        return np.linalg.solve(h, s_b[..., None])[..., 0]
    forces = np.empty((len(counts), 3))
    ok = ~parallel
    if ok.any():
        hh = h[ok].copy()
        hh[:, _DIAG, _DIAG] += 1e-13 * counts[ok, None]
        forces[ok] = np.linalg.solve(hh, s_b[ok][..., None])[..., 0]
    for k in np.flatnonzero(parallel):
        # Rank-2: drop directions whose curvature spread is below the parallel test.
        w, v = np.linalg.eigh(h[k])
        keep = w > cut * max(float(w[-1]), 1e-300)
        forces[k] = v[:, keep] @ ((v[:, keep].T @ s_b[k]) / w[keep])
    return forces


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


def solve(problem: Problem, **options: Any) -> Estimate:
    """The paper's pipeline; see the module docstring for the steps, options and threshold.

    Parameters
    ----------
    problem : Problem
        From :func:`ds2f_opt.estimate.make_problem`.
    **options
        ``tol_c2``, ``tol_c3``, ``parallel_cos``, ``tol_floor``, ``tol_multiple``,
        ``tol_neighbours``, ``tol_percentile``, ``pooling``, ``position``, ``pin_ends``,
        ``twist_method``, ``max_iter``.

    Returns
    -------
    Estimate
    """
    o = _options(options)
    n = problem.n
    solve_twist = problem.twist == "solve"
    geo = _Geometry(problem, problem.couples)
    scale = max(float(np.sqrt(np.einsum("ij,ij->i", geo.rhs, geo.rhs)).max()), 1e-300)
    diag: dict[str, Any] = {}

    jm = None
    if solve_twist:
        jm = tw.joint_model(problem)
        lin = tw.linear_window_fit(problem, WINDOW, jm)
        if o["twist_method"] == "exact":
            # Residuals far below any threshold the rule can give need not converge further.
            atol = 1e-3 * (o["tol_floor"] * scale if o["tol_c3"] is None else o["tol_c3"])
            fit = tw.exact_window_fit(
                problem, WINDOW, start=lin, max_iter=o["max_iter"], atol=atol, jm=jm
            )
        else:
            fit = lin
        wforces, wres = fit.forces, fit.residuals
        rows = _window_rows_twist(problem, jm, fit) if o["tol_c2"] is not None else None
        dof = 3 * WINDOW - (3 + WINDOW + 1) if o["twist_method"] == "exact" else 3 * WINDOW - 4
        diag["window_iterations"] = fit.iterations
    else:
        wforces, rows = _window_fit(geo.edges, geo.rhs, geo.outer, geo.bvec, WINDOW)
        wres = np.sqrt(np.einsum("wkc,wkc->w", rows, rows))
        dof = 3 * WINDOW - 3

    fmin = rounding_force(problem)
    tol, source = _threshold(wres, scale, problem, o, dof, fmin)
    passing = wres <= tol
    if o["tol_c2"] is not None:
        assert rows is not None
        passing &= _condition_a(geo.edges, geo.lengths, rows) <= o["tol_c2"]
    if problem.clamps:
        # A clamped piece is held: disturbed by definition, whatever its window shows.
        for c in problem.clamps:
            passing[max(c - WINDOW + 1, 0) : c + 1] = False
    pc = o["parallel_cos"]
    # Windows of three parallel pieces (diagnostic; by default turns below 1e-6 rad).
    par_pairs = np.abs(geo.cos) > (math.cos(UNOBSERVABLE_CONDITIONING) if pc is None else pc)
    par_windows = par_pairs[:-1] & par_pairs[1:]
    runs = classify_windows(passing, n, WINDOW)

    diag.update(
        threshold=float(np.partition(tol, tol.size // 2)[tol.size // 2]),
        threshold_range=(float(tol.min()), float(tol.max())),
        threshold_rule=source,
        windows=int(wres.size),
        windows_passing=int(passing.sum()),
        parallel_windows=int(par_windows.sum()),
        max_passing_residual=float(wres[passing].max()) if passing.any() else float("nan"),
        min_failing_residual=float(wres[~passing].min()) if (~passing).any() else float("nan"),
    )
    if not runs:
        return build_estimate(
            problem,
            [],
            method="svd",
            position=o["position"],
            diagnostics=diag,
            status=Status(False, "no_undisturbed_section", "no window of three pieces passed"),
        )

    couples = None
    angles = None
    status = Status(True, "ok", "")
    normal = _run_normal_equations(geo, runs)
    parallel, rank_cut, run_eigen = _parallel_runs(geo, runs, pc, normal[0])
    # Ends whose run is pinned (G = -W, G = 0), and ends with a load at the end node.
    end_loads = (False, False)
    if solve_twist:
        assert jm is not None
        start_psi = start_g = None
        if o["twist_method"] == "exact":
            start_psi = _joint_average(fit.angles, passing, n)
            start_g = _average_forces(wforces, runs)
            if start_g is None:
                start_g = _pooled_forces(normal, parallel, rank_cut)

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
        if o["pin_ends"]:
            rhs_twist = problem.rhs_for(sol.couples)
            loaded = [False, False]
            for end, k, worst in _end_load_candidates(
                problem, runs, sol.forces, rhs_twist, tol, parallel
            ):
                # Re-solve with this end free: a load at the end node fits far better.
                trial = loaded.copy()
                trial[end] = True
                alt = twist_solution((not trial[0], not trial[1]))
                a, b = runs[k]
                own = run_residual(problem.rod, a, b, alt.forces[k], problem.rhs_for(alt.couples))
                if worst > END_LOAD_RATIO * own:
                    loaded, sol = trial, alt
            end_loads = (loaded[0], loaded[1])
        if o["twist_method"] == "exact":
            if not sol.converged:
                status = Status(False, "not_converged", "the exact twist solve did not converge")
        couples, angles, forces = sol.couples, sol.angles, sol.forces
        if o["pooling"] == "average":
            avg = _average_forces(wforces, runs)
            forces = forces if avg is None else avg
        diag.update(
            twist_method=o["twist_method"],
            twist_iterations=sol.iterations,
            twist_converged=sol.converged,
            twist_residual=sol.residual,
        )
    else:
        forces = None
        if o["pooling"] == "average":
            forces = _average_forces(wforces, runs)
        if forces is None:
            forces = _pooled_forces(normal, parallel, rank_cut)
        if o["pin_ends"]:
            loaded = [False, False]
            pinned = _pin(problem, runs, forces)
            for end, k, worst in _end_load_candidates(
                problem, runs, pinned, geo.rhs, tol, parallel
            ):
                a, b = runs[k]
                if worst > END_LOAD_RATIO * run_residual(problem.rod, a, b, forces[k], geo.rhs):
                    loaded[end] = True
            end_loads = (loaded[0], loaded[1])
    pins = (o["pin_ends"] and not end_loads[0], o["pin_ends"] and not end_loads[1])
    forces = _pin(problem, runs, forces, pins)
    # A parallel run was solved rank-2: its force along the tangent is not determined unless
    # a free end pins it, and the forces of the sections beside it are then not either.
    unpinned = [
        (a, b)
        for k, (a, b) in enumerate(runs)
        if parallel[k] and not ((a == 0 and pins[0]) != (b == n - 1 and pins[1]))
    ]
    if parallel.all() or unpinned:
        where = ", ".join(f"{a}-{b}" for a, b in unpinned) or "all"
        status = Status(
            False,
            "unobservable",
            f"undisturbed run(s) {where} straight (parallel pieces): the force along them is "
            "not determined",
        )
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
        run_eigen=run_eigen,
        position=o["position"],
        status=status,
        twist_angles=angles,
        diagnostics=diag,
    )


def _window_rows_twist(problem: Problem, jm: tw.JointModel, fit: tw.WindowFit) -> FloatArray:
    """Residual rows ``e^i × G - g^i(ψ)`` (W, 3, 3) of the twist window fits (N·m)."""
    n = problem.n
    pieces, joints, valid = tw._window_index(n, WINDOW)
    r, _, _ = tw._window_residuals(jm, pieces, joints, valid, fit.forces, fit.angles)
    return r * jm.lengths[pieces][..., None]
