"""Sections of the rod: undisturbed runs, contacts from force jumps, point/torque modes.

A solver decides which pieces form undisturbed runs and the folded internal force ``G`` of
each run; :func:`build_estimate` turns that into the :class:`~ds2f_opt.results.Estimate`:
the force of every disturbed section from the jump of ``G`` across it (the paper's
``f^j = F_R^k - F_R^l``, with gravity folded so the weight is not counted twice), its point of
application or couple (the paper's three modes) and the diagnostics.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ._jit import kernel
from .mechanics import boundary_forces
from .problem import Problem
from .registry import value
from .results import Contact, Estimate, Status, StatusCode
from .rod import FloatArray, Rod

__all__ = [
    "ASSEMBLED",
    "NEEDS_MERGE",
    "UNOBSERVABLE_CONDITIONING",
    "Run",
    "assembled_estimate",
    "build_estimate",
    "check_options",
    "observability_status",
    "position_mode",
    "rounding_force",
    "run_conditioning",
    "run_residual",
    "run_sums",
    "runs_from_mask",
    "unobservable_runs",
]

#: A run whose tangential singular value ratio is below this has a weakly observable
#: force component along the local tangent (the paper's "parallel pieces" condition).
TANGENTIAL_WEAK_RATIO = 0.1
#: A run whose conditioning (:func:`run_conditioning`) is below this is straight to rounding
#: (rounding of a straight rod alone gives ~1e-8; a run with a tangent spread δ gives ~δ):
#: the force along it is not determined by the shape.
UNOBSERVABLE_CONDITIONING = 1e-6
EPS = float(np.finfo(np.float64).eps)


@dataclass(frozen=True)
class Run:
    """An undisturbed run of pieces ``first .. last`` (inclusive) with folded force ``G``."""

    first: int
    last: int
    force: FloatArray


def check_options(method: str, options: dict[str, Any], allowed: Sequence[str]) -> None:
    """Raise ``ValueError`` for option names a method does not know."""
    unknown = sorted(set(options) - set(allowed))
    if unknown:
        raise ValueError(
            f"unknown option(s) for method={method!r}: {', '.join(unknown)}; "
            f"expected some of: {', '.join(sorted(allowed))}"
        )


def runs_from_mask(undisturbed: ArrayLike) -> list[tuple[int, int]]:
    """Maximal runs of consecutive ``True`` entries as inclusive ``(first, last)`` pairs."""
    u = np.asarray(undisturbed, dtype=bool)
    if u.size == 0:
        return []
    padded = np.concatenate([[False], u, [False]])
    d = np.diff(padded.astype(np.int8))
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return [(int(s), int(e)) for s, e in zip(starts, ends, strict=True)]


def run_conditioning(
    edges: FloatArray, first: int, last: int, direction: FloatArray | None = None
) -> float:
    """Conditioning of ``[e^i]_× G = g^i`` stacked over a run (row-normalised).

    Returns ``σ_min / σ_max`` of the stacked unit skew matrices, or, with ``direction``, the
    ratio for that direction: ``1 / sqrt(u^T (A^T A)^{-1} u) / σ_max`` (0 when ``A`` is
    singular along ``u``).
    """
    t = edges[first : last + 1]
    t = np.ascontiguousarray(t / np.linalg.norm(t, axis=1, keepdims=True))
    _, _, ws, vs = run_sums(t, t, np.array([0]), np.array([t.shape[0]]))
    w, v = ws[0], vs[0]
    if direction is None:
        return float(np.sqrt(max(w[0], 0.0) / max(float(w[-1]), 1e-300)))
    u = np.asarray(direction, dtype=np.float64)
    return float(_tangential_ratio(w, v, tuple((u / np.linalg.norm(u)).tolist())))


def run_sums(
    tangents: FloatArray, values: FloatArray, first: np.ndarray, stop: np.ndarray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``Σ [t^i]_×^T [t^i]_× = Σ (I - t^i t^iᵀ)`` over each run ``first_k .. stop_k - 1``
    (``stop`` exclusive; ``tangents`` (n, 3) unit), its eigen-decomposition, and the sums of
    ``values`` (n, 3) over each run.

    Returns
    -------
    info : ndarray, shape (R, 3, 3)
    sums : ndarray, shape (R, 3)
    eigenvalues : ndarray, shape (R, 3)
        Increasing.
    eigenvectors : ndarray, shape (R, 3, 3)
        Orthonormal columns, ``info = V diag(λ) Vᵀ`` (as ``numpy.linalg.eigh``).
    """
    return _run_sums(
        tangents,
        values,
        np.asarray(first, dtype=np.intp),
        np.asarray(stop, dtype=np.intp),
    )


@kernel
def _run_sums(
    tangents: FloatArray, values: FloatArray, first: np.ndarray, stop: np.ndarray
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    nr = first.size
    info = np.zeros((nr, 3, 3))
    sums = np.zeros((nr, 3))
    eigval = np.empty((nr, 3))
    eigvec = np.empty((nr, 3, 3))
    a = np.empty((3, 3))
    v = np.empty((3, 3))
    for r in range(nr):
        for i in range(first[r], stop[r]):
            for p in range(3):
                sums[r, p] += values[i, p]
                for q in range(3):
                    info[r, p, q] -= tangents[i, p] * tangents[i, q]
        for p in range(3):
            info[r, p, p] += stop[r] - first[r]
        # Cyclic Jacobi rotations: accurate eigenvectors also for the (nearly) equal
        # eigenvalues of a straight run, λ = (≈0, m, m).
        for p in range(3):
            for q in range(3):
                a[p, q] = info[r, p, q]
                v[p, q] = 1.0 if p == q else 0.0
        for _ in range(60):
            off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
            diag = a[0, 0] * a[0, 0] + a[1, 1] * a[1, 1] + a[2, 2] * a[2, 2]
            if off <= 1e-36 * diag or off == 0.0:
                break
            for p, q in ((0, 1), (0, 2), (1, 2)):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                if abs(theta) > 1e150:
                    t = 0.5 / theta
                else:
                    t = 1.0 / (abs(theta) + math.sqrt(theta * theta + 1.0))
                    if theta < 0:
                        t = -t
                c = 1.0 / math.sqrt(t * t + 1.0)
                s = t * c
                for k in range(3):
                    akp, akq = a[k, p], a[k, q]
                    a[k, p], a[k, q] = c * akp - s * akq, s * akp + c * akq
                for k in range(3):
                    apk, aqk = a[p, k], a[q, k]
                    a[p, k], a[q, k] = c * apk - s * aqk, s * apk + c * aqk
                for k in range(3):
                    vkp, vkq = v[k, p], v[k, q]
                    v[k, p], v[k, q] = c * vkp - s * vkq, s * vkp + c * vkq
        # Increasing order (three comparisons).
        i0, i1, i2 = 0, 1, 2
        if a[i1, i1] < a[i0, i0]:
            i0, i1 = i1, i0
        if a[i2, i2] < a[i1, i1]:
            i1, i2 = i2, i1
        if a[i1, i1] < a[i0, i0]:
            i0, i1 = i1, i0
        for j, src in enumerate((i0, i1, i2)):
            eigval[r, j] = a[src, src]
            for k in range(3):
                eigvec[r, k, j] = v[k, src]
    return info, sums, eigval, eigvec


def run_residual(rod: Rod, first: int, last: int, force: FloatArray, rhs: FloatArray) -> float:
    """Largest piece residual ``|e^i × G - g^i|`` (N·m) of pieces ``first .. last`` for ``G``."""
    return _run_residual(rod.edges, rhs, first, last, np.asarray(force, dtype=np.float64))


@kernel
def _run_residual(
    edges: FloatArray, rhs: FloatArray, first: int, last: int, force: FloatArray
) -> float:
    g0, g1, g2 = force[0], force[1], force[2]
    worst = 0.0
    for i in range(first, last + 1):
        e0, e1, e2 = edges[i, 0], edges[i, 1], edges[i, 2]
        r0 = e1 * g2 - e2 * g1 - rhs[i, 0]
        r1 = e2 * g0 - e0 * g2 - rhs[i, 1]
        r2 = e0 * g1 - e1 * g0 - rhs[i, 2]
        worst = max(worst, r0 * r0 + r1 * r1 + r2 * r2)
    return math.sqrt(worst)


def unobservable_runs(
    runs: Sequence[tuple[int, int]], conditioning: Sequence[float], n: int
) -> list[tuple[int, int]]:
    """Undisturbed runs whose force along the rod the shape does not determine.

    ``e × G`` hides the component of ``G`` along ``e``, so a straight run (conditioning below
    :data:`UNOBSERVABLE_CONDITIONING`) between two disturbed sections hides the force along it:
    the tension of a taut wire (the paper's "parallel pieces" condition; DESIGN.md section 4).
    A straight run at a free end is pinned by the end (``G = 0`` beyond the last node, ``-W``
    before the first), unless it is the whole rod: a rod straight everywhere shows no force at
    all, and only the free-end assumption would say that its tension is zero.

    Parameters
    ----------
    runs : sequence of (first, last)
        Inclusive piece ranges of the undisturbed runs.
    conditioning : sequence of float
        :func:`run_conditioning` of each run.
    n : int
        Number of pieces.

    Returns
    -------
    list of (first, last)
    """
    out = []
    for (a, b), cond in zip(runs, conditioning, strict=True):
        if cond < UNOBSERVABLE_CONDITIONING and ((a > 0 and b < n - 1) or (a == 0 and b == n - 1)):
            out.append((int(a), int(b)))
    return out


def observability_status(status: Status, unobservable: Sequence[tuple[int, int]]) -> Status:
    """``status``, or ``"unobservable"`` (not a success) when some run is unobservable."""
    if not unobservable or not status.success:
        return status
    ranges = ", ".join(f"{a}-{b}" for a, b in unobservable)
    return Status(
        StatusCode.UNOBSERVABLE,
        f"straight undisturbed run(s) {ranges}: the shape does not determine the force along "
        "them (the tension of a taut wire)",
    )


def rounding_force(problem: Problem) -> float:
    """Force (N) below which a jump of ``G`` is rounding, not a load.

    Couples carry a relative rounding error of ``~eps · |x| / l_min`` (edges from node
    differences) on their scale ``max(EI, GJ) / l̄``, and ``G`` is a couple over a length;
    the weights add ``eps · |W|``.  A thousandfold margin: ~1e-11 N for a 3 mm cable of
    15.6 mm pieces, far below any detectable contact.
    """
    rod = problem.rod
    mat = problem.material
    lbar, lmin, extent, weight = _rounding_terms(rod.nodes, rod.lengths, problem.weights)
    ext = 1.0 + extent / lmin
    f0 = max(mat.bend_stiffness, mat.twist_stiffness) / (lbar * lmin) + weight
    return 1e3 * EPS * ext * f0


@kernel
def _rounding_terms(
    nodes: FloatArray, lengths: FloatArray, weights: FloatArray
) -> tuple[float, float, float, float]:
    """Mean and shortest piece length, largest ``|x|`` coordinate and ``Σ |w|`` components."""
    extent = 0.0
    for i in range(nodes.shape[0]):
        for k in range(3):
            extent = max(extent, abs(nodes[i, k]))
    weight = 0.0
    total = 0.0
    shortest = math.inf
    for i in range(weights.shape[0]):
        total += lengths[i]
        shortest = min(shortest, lengths[i])
        for k in range(3):
            weight += abs(weights[i, k])
    return total / lengths.size, shortest, extent, weight


def _merge_rounding_gaps(
    problem: Problem, runs: list[Run], rhs: FloatArray, fmin: float, table: FloatArray
) -> list[Run]:
    """Merge runs (and extend end runs) across gaps whose load is rounding.

    A gap between two runs (or between a run and a rod end) that holds no clamp piece, across
    which ``G`` jumps by less than ``fmin`` and on whose pieces the balance holds to
    ``fmin · l̄`` with the run's force, carries no load: reporting it would invent a contact
    out of rounding (e.g. a solver splitting a straight, unloaded rod).  ``table``: the runs'
    forces, then ``-W`` and 0 (:func:`_section_vectors`).
    """
    rod = problem.rod
    n = rod.n
    if not runs:
        return runs
    # Jumps across every gap at once: when all exceed fmin, which is the rule, nothing merges.
    if _all_gaps_loaded(table, fmin * fmin, runs[0].first == 0, runs[-1].last == n - 1):
        return runs
    before, beyond = table[-2], table[-1]
    clamps = set(problem.clamps)
    tol = fmin * float(rod.lengths.sum()) / n

    def quiet(first: int, last: int, g_before: FloatArray, g_after: FloatArray) -> bool:
        if clamps & set(range(first, last + 1)):
            return False
        if float(np.linalg.norm(g_before - g_after)) > fmin:
            return False
        if last < first:
            return True
        return run_residual(rod, first, last, g_after, rhs) <= tol

    out: list[Run] = []
    for r in runs:
        if out and quiet(out[-1].last + 1, r.first - 1, out[-1].force, r.force):
            prev = out.pop()
            force = prev.force if prev.first == 0 else r.force
            r = Run(prev.first, r.last, force)
        out.append(r)
    if out and out[0].first > 0 and quiet(0, out[0].first - 1, before, out[0].force):
        out[0] = Run(0, out[0].last, out[0].force)
    if out and out[-1].last < n - 1 and quiet(out[-1].last + 1, n - 1, out[-1].force, beyond):
        out[-1] = Run(out[-1].first, n - 1, out[-1].force)
    return out


@kernel
def _all_gaps_loaded(table: FloatArray, f2: float, no_first_gap: bool, no_last_gap: bool) -> bool:
    """Whether ``G`` jumps by more than ``sqrt(f2)`` across every gap: before the first run
    (``table[R]`` to ``table[0]``, unless the first run starts at piece 0), between runs and
    after the last (``table[R-1]`` to ``table[R+1]``, unless it ends at the last piece)."""
    nr = table.shape[0] - 2
    if not no_first_gap:
        d = _sub(_row(table, nr), _row(table, 0))
        if _dot(d, d) <= f2:
            return False
    for k in range(nr - 1):
        d = _sub(_row(table, k), _row(table, k + 1))
        if _dot(d, d) <= f2:
            return False
    if not no_last_gap:
        d = _sub(_row(table, nr - 1), _row(table, nr + 1))
        if _dot(d, d) <= f2:
            return False
    return True


def position_mode(position: Any) -> str | FloatArray:
    """Validate the ``position=`` option: ``"zero_torque"``, ``"midpoint"`` or points (m, 3)."""
    if isinstance(position, str):
        if position not in ("zero_torque", "midpoint"):
            raise ValueError(
                f"position must be 'zero_torque', 'midpoint' or points of shape (3,) or (m, 3), "
                f"got {position!r}"
            )
        return position
    pts = np.array(position, dtype=np.float64)
    if pts.ndim == 1:
        pts = pts[None]
    if pts.ndim != 2 or pts.shape[1] != 3 or not np.all(np.isfinite(pts)):
        raise ValueError(
            f"position points must be finite with shape (3,) or (m, 3), got {pts.shape}"
        )
    return pts


#: The ``position=`` option of the methods whose sections' points follow the paper's modes.
POSITION = value(
    "position",
    "zero_torque",
    "the paper's modes for each section's point/couple: 'zero_torque', 'midpoint' or points (m, 3)",
    kinds=("str", "array"),
    convert=position_mode,
)

Vec3 = tuple[float, float, float]


@kernel
def _tangential_ratio(w: FloatArray, v: FloatArray, u: Vec3) -> float:
    """Conditioning of a run along the unit direction ``u`` (:func:`run_conditioning`), from
    the eigenvalues ``w`` (3,), increasing, and eigenvectors (columns of ``v``, (3, 3)) of its
    ``Σ [t]_×^T [t]_×``: ``1 / sqrt(u^T (A^T A)^{-1} u) / σ_max``, 0 when singular along
    ``u``."""
    wmax = max(w[2], 1e-300)
    inv = 0.0
    for k in range(3):
        dot = v[0, k] * u[0] + v[1, k] * u[1] + v[2, k] * u[2]
        proj = dot * dot
        if k == 0 and w[0] <= 1e-14 * wmax and proj > 1e-12:
            return 0.0
        inv += proj / max(w[k], 1e-300)
    return 1.0 / math.sqrt(inv * wmax)


# 3-vectors inside the kernels are tuples: scalar code, no small arrays (which cost an
# allocation each at run time and shape checks at compile time).


@kernel
def _row(a: FloatArray, i: int) -> Vec3:
    return (a[i, 0], a[i, 1], a[i, 2])


@kernel
def _sub(a: Vec3, b: Vec3) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


@kernel
def _dot(a: Vec3, b: Vec3) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@kernel
def _cross(a: Vec3, b: Vec3) -> Vec3:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


@kernel
def _scale(s: float, x: Vec3) -> Vec3:
    return (s * x[0], s * x[1], s * x[2])


@kernel
def _axpy(s: float, x: Vec3, y: Vec3) -> Vec3:
    """``y + s x``."""
    return (y[0] + s * x[0], y[1] + s * x[1], y[2] + s * x[2])


@kernel
def _polyline_midpoint(nodes: FloatArray, lengths: FloatArray, s: int, e: int) -> Vec3:
    """Arc-length midpoint of pieces ``s .. e`` (nodes ``x_s .. x_{e+1}``)."""
    if e == s:  # one piece: its centre (the general formula gives r = 0.5 exactly)
        p = _row(nodes, s)
        return _axpy(0.5, _sub(_row(nodes, s + 1), p), p)
    half = 0.0
    for k in range(s, e + 1):
        half += lengths[k]
    half *= 0.5
    k = s  # the piece k with cum_k < half <= cum_{k+1}
    cum = 0.0
    while k < e and cum + lengths[k] < half:
        cum += lengths[k]
        k += 1
    p = _row(nodes, k)
    return _axpy((half - cum) / lengths[k], _sub(_row(nodes, k + 1), p), p)


@kernel
def _nearest_on_polyline_to_line(nodes: FloatArray, s: int, e: int, a: Vec3, u: Vec3) -> Vec3:
    """Point of pieces ``s .. e`` nearest to the line ``a + t u`` (``u`` unit).

    Per piece ``x_i + σ e^i``, ``σ`` in [0, 1] minimising the distance to the line (a piece
    parallel to the line: ``σ = 0``); the nearest of the pieces' points (the first on a tie).
    """
    best = _row(nodes, s)
    best_d = math.inf
    for i in range(s, e + 1):
        p = _row(nodes, i)
        d = _sub(_row(nodes, i + 1), p)
        w0 = _sub(p, a)
        aa, bb = _dot(d, d), _dot(d, u)
        den = aa - bb * bb
        sig = (bb * _dot(u, w0) - _dot(d, w0)) / den if den > 1e-15 * aa else 0.0
        x = _axpy(min(max(sig, 0.0), 1.0), d, p)
        r = _sub(x, a)
        v = _axpy(-_dot(r, u), u, r)
        dist = _dot(v, v)
        if dist < best_d:
            best, best_d = x, dist
    return best


@kernel
def _run_fields(
    edges: FloatArray,
    rhs: FloatArray,
    run_first: np.ndarray,
    run_last: np.ndarray,
    table: FloatArray,
    spans: np.ndarray,
) -> tuple[FloatArray, np.ndarray, FloatArray, float]:
    """Internal forces ``G`` (n, 3) of every piece (a run's force on its pieces, the force
    after a disturbed section on its pieces), the disturbed mask (n,), each run's largest
    piece residual ``|e^i × G - g^i|`` (R,) and the torque scale ``max |g^i|``, N·m;
    ``table`` and ``spans`` as in :func:`_section_vectors`."""
    n = edges.shape[0]
    internal = np.empty((n, 3))
    disturbed = np.ones(n, dtype=np.bool_)
    worst = np.empty(run_first.size)
    scale = 0.0
    for i in range(n):
        scale = max(scale, _dot(_row(rhs, i), _row(rhs, i)))
    for r in range(run_first.size):
        g = _row(table, r)
        for i in range(run_first[r], run_last[r] + 1):
            internal[i, 0], internal[i, 1], internal[i, 2] = g
            disturbed[i] = False
        worst[r] = _run_residual(edges, rhs, run_first[r], run_last[r], table[r])
    for k in range(spans.shape[0]):
        g = _row(table, spans[k, 3])
        for i in range(spans[k, 0], spans[k, 1] + 1):
            internal[i, 0], internal[i, 1], internal[i, 2] = g
    return internal, disturbed, worst, math.sqrt(scale)


#: Point modes of :func:`_section_vectors`.
_ZERO_TORQUE, _MIDPOINT, _GIVEN = 0, 1, 2


@kernel
def _spans(
    run_first: np.ndarray, run_last: np.ndarray, n: int, end_first: bool, end_last: bool
) -> np.ndarray:
    """Disturbed sections between and beyond the runs (R >= 1), shape (S, 4).

    Rows ``(first, last, row of G before, row of G after)`` into the table of the runs'
    forces followed by ``-W`` (row R) and 0 (row R + 1); ``last = first - 1`` for a jump at
    node ``x_first`` (adjacent runs, or a load at an end node: ``end_first`` / ``end_last``).
    """
    nr = run_first.size
    head = run_first[0] > 0 or end_first
    tail = run_last[nr - 1] < n - 1 or end_last
    out = np.empty((nr - 1 + int(head) + int(tail), 4), dtype=np.intp)
    i = 0
    if head:  # (0, -1, ...): a load at node x_0
        out[0, 0], out[0, 1], out[0, 2], out[0, 3] = 0, run_first[0] - 1, nr, 0
        i = 1
    for k in range(nr - 1):
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = run_last[k] + 1, run_first[k + 1] - 1, k, k + 1
        i += 1
    if tail:  # (n, n - 1, ...): a load at node x_n
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = run_last[nr - 1] + 1, n - 1, nr - 1, nr + 1
    return out


@kernel
def _section_table(
    spans: np.ndarray, run_res: FloatArray, run_w: FloatArray, clamps: np.ndarray, mid_mode: bool
) -> tuple[np.ndarray, FloatArray, FloatArray, np.ndarray, np.ndarray, FloatArray]:
    """Per section: the bounding runs (S, 2; the same one twice at a rod end), the larger of
    their residuals ``run_res`` (R,) and the smaller of their conditionings, the number of
    clamped pieces and the point mode (midpoint for clamp sections and ``mid_mode``, else zero
    torque); and the runs' conditioning ``sqrt(λ_min / λ_max)`` of ``run_w``."""
    nr = run_w.shape[0]
    run_cond = np.empty(nr)
    for r in range(nr):
        run_cond[r] = math.sqrt(max(run_w[r, 0], 0.0) / max(run_w[r, 2], 1e-300))
    ns = spans.shape[0]
    bounding = np.empty((ns, 2), dtype=np.intp)
    sec_res = np.empty(ns)
    sec_cond = np.empty(ns)
    in_clamps = np.zeros(ns, dtype=np.intp)
    modes = np.empty(ns, dtype=np.intp)
    for i in range(ns):
        a, b = spans[i, 2], spans[i, 3]
        ra, rb = (a if a < nr else b), (b if b < nr else a)
        bounding[i, 0], bounding[i, 1] = ra, rb
        sec_res[i] = max(run_res[ra], run_res[rb])
        sec_cond[i] = min(run_cond[ra], run_cond[rb])
        for c in clamps:
            if spans[i, 0] <= c <= spans[i, 1]:
                in_clamps[i] += 1
        modes[i] = _MIDPOINT if (mid_mode or in_clamps[i] > 0) else _ZERO_TORQUE
    return bounding, sec_res, sec_cond, in_clamps, modes, run_cond


@kernel
def _section_vectors(
    nodes: FloatArray,
    lengths: FloatArray,
    tangents: FloatArray,
    couples: FloatArray,
    weights: FloatArray,
    spans: np.ndarray,
    table: FloatArray,
    modes: np.ndarray,
    points: FloatArray,
    run_w: FloatArray,
    run_v: FloatArray,
    bounding: np.ndarray,
    tiny2: float,
) -> tuple[FloatArray, FloatArray]:
    """Point, force, couple and tangent of every disturbed section, and its tangential ratio.

    Parameters
    ----------
    nodes, lengths, tangents : ndarray, shape (n+1, 3), (n,), (n, 3)
    couples, weights : ndarray, shape (n, 3)
        ``c^i`` (N·m), ``w_i`` (N).
    spans : ndarray of int, shape (S, 4)
        ``(first, last, row of G before, row of G after)``; ``last = first - 1`` for a jump
        at node ``x_first``.
    table : ndarray, shape (R + 2, 3)
        Internal forces (N): the runs', then ``-W`` before the first node and 0 beyond the
        last.
    modes : ndarray of int, shape (S,)
        ``_ZERO_TORQUE``, ``_MIDPOINT`` or ``_GIVEN`` (the point ``points[i]``).
    points : ndarray, shape (S, 3)
        m.
    run_w, run_v : ndarray, shape (R, 3), (R, 3, 3)
        Eigen-decompositions of the runs' ``Σ [t]_×^T [t]_×``.
    bounding : ndarray of int, shape (S, 2)
        The runs bounding each section (the same one twice at a rod end).
    tiny2 : float
        ``|f|²`` below which a force has no line of action (midpoint instead), N².

    Returns
    -------
    vectors : ndarray, shape (S, 4, 3)
        Point (m), force ``f = G_before - G_after`` (N), couple (N·m) and unit tangent.
    ratio : ndarray, shape (S,)
        Smallest :func:`_tangential_ratio` of the bounding runs along the tangent.

    Notes
    -----
    The moment the section's loads supply about ``x_s``
    (:func:`ds2f_opt.mechanics.section_moment`, the paper's equation for ``τ_{D_j}``)::

        h = -(x_{e+1} - x_s) × (G^e + Σ_{j>e} w_j) - Σ_{i=s..e} ((x̄_i - x_s) × w_i + c^i)

    Zero torque: the point of the section nearest to the line of action
    ``x_s + f × h / |f|² + t f``; then the couple ``τ = h - (p - x_s) × f``.
    """
    n = tangents.shape[0]
    ns = spans.shape[0]
    out = np.zeros((ns, 4, 3))
    ratio = np.empty(ns)
    for i in range(ns):
        s, e, before, after = spans[i, 0], spans[i, 1], spans[i, 2], spans[i, 3]
        f = _sub(_row(table, before), _row(table, after))
        xs = _row(nodes, s)
        tsum = (0.0, 0.0, 0.0)
        torque = (0.0, 0.0, 0.0)
        if e < s:  # a jump at node x_s: acts there, the tangent of the pieces beside it
            point = xs
            for k in range(max(s - 1, 0), min(s, n - 1) + 1):
                tsum = _axpy(1.0, _row(tangents, k), tsum)
        else:
            beyond = _row(table, after)
            for k in range(e + 1, n):
                beyond = _axpy(1.0, _row(weights, k), beyond)
            h = _cross(beyond, _sub(_row(nodes, e + 1), xs))
            for k in range(s, e + 1):
                centre = _axpy(0.5, _sub(_row(nodes, k + 1), _row(nodes, k)), _row(nodes, k))
                h = _axpy(1.0, _cross(_row(weights, k), _sub(centre, xs)), h)
                h = _sub(h, _row(couples, k))
                tsum = _axpy(1.0, _row(tangents, k), tsum)
            f2 = _dot(f, f)
            if modes[i] == _GIVEN:
                point = _row(points, i)
            elif modes[i] == _MIDPOINT or f2 <= tiny2:
                point = _polyline_midpoint(nodes, lengths, s, e)
            else:
                line_a = _axpy(1.0 / f2, _cross(f, h), xs)
                unit = _scale(1.0 / math.sqrt(f2), f)
                point = _nearest_on_polyline_to_line(nodes, s, e, line_a, unit)
            torque = _sub(h, _cross(_sub(point, xs), f))
        tn = math.sqrt(_dot(tsum, tsum))
        if tn > 0:
            tangent = _scale(1.0 / tn, tsum)
        else:  # tangents cancel: the first piece's
            tangent = _row(tangents, min(max(s - 1 if e < s else s, 0), n - 1))
        for j in range(3):
            out[i, 0, j], out[i, 1, j], out[i, 2, j], out[i, 3, j] = (
                point[j],
                f[j],
                torque[j],
                tangent[j],
            )
        ra, rb = bounding[i, 0], bounding[i, 1]
        ratio[i] = _tangential_ratio(run_w[ra], run_v[ra], tangent)
        if rb != ra:
            ratio[i] = min(ratio[i], _tangential_ratio(run_w[rb], run_v[rb], tangent))
    return out, ratio


def _assign_points(
    rod: Rod,
    points: FloatArray | None,
    first: np.ndarray,
    last: np.ndarray,
    clamp: np.ndarray,
) -> np.ndarray:
    """Index into ``points`` assigned to each section (-1: none).

    Each given point goes to the non-clamp section with the nearest node (the nodes
    ``x_first .. x_{last+1}``); when several points choose one section, the first one wins.
    """
    out = np.full(first.size, -1, dtype=np.intp)
    real = np.flatnonzero(~clamp)
    if points is None or real.size == 0:
        return out
    for k, p in enumerate(points):
        dists = [
            float(np.min(np.linalg.norm(rod.nodes[first[j] : last[j] + 2] - p, axis=1)))
            for j in real
        ]
        j = real[int(np.argmin(dists))]
        if out[j] < 0:
            out[j] = k
    return out


def _ordered_runs(
    problem: Problem, runs: Sequence[Run], rhs: FloatArray, fmin: float
) -> tuple[list[Run], FloatArray, bool]:
    """The runs in order (overlaps are a bug of the caller), gaps whose jump is rounding
    merged, the force table (the runs' forces, then ``G^{-1} = -W`` and ``0``) and whether a
    run was merged or extended."""
    ordered = sorted(runs, key=lambda r: r.first)
    for a, b in pairwise(ordered):
        if b.first <= a.last:
            raise RuntimeError(
                f"overlapping undisturbed runs {a.first}-{a.last} and {b.first}-{b.last}"
            )
    bounds = boundary_forces(problem.weights)
    table = np.array([*(r.force for r in ordered), *bounds])
    merged = _merge_rounding_gaps(problem, ordered, rhs, fmin, table)
    if merged is ordered:  # the same list when every gap is loaded (the rule)
        return ordered, table, False
    return merged, np.array([*(r.force for r in merged), *bounds]), True


def _given_points(
    rod: Rod,
    position: str | FloatArray,
    span_arr: np.ndarray,
    in_clamps: np.ndarray,
    modes: np.ndarray,
) -> FloatArray:
    """Points (s, 3) of the sections that take a given point (``position`` as points: each to
    the nearest non-clamp section, whose mode becomes "given"); zeros elsewhere."""
    points = np.zeros((span_arr.shape[0], 3))
    if isinstance(position, str):
        return points
    given = np.asarray(position, dtype=np.float64)
    first, last = span_arr[:, 0], span_arr[:, 1]
    kw = np.flatnonzero(last >= first)
    is_clamp = in_clamps[kw] > 0
    for i, k in zip(kw, _assign_points(rod, given, first[kw], last[kw], is_clamp), strict=True):
        if k >= 0:
            modes[i], points[i] = _GIVEN, given[k]
    return points


def _contacts(
    block: FloatArray,
    span_arr: np.ndarray,
    weak_ratio: np.ndarray,
    sec_res: FloatArray,
    sec_cond: FloatArray,
    in_clamps: np.ndarray,
    n: int,
    force_std: dict[int, FloatArray] | None,
) -> list[Contact]:
    """One :class:`Contact` per section from the rows of the read-only ``block`` (s, 4, 3)."""
    weak_all = weak_ratio.tolist()
    res, cond, clamps = sec_res.tolist(), sec_cond.tolist(), in_clamps.tolist()
    contacts: list[Contact] = []
    for i, (s, e, _, _) in enumerate(span_arr.tolist()):
        node = e < s
        lo_i, hi_i = (min(max(s - 1, 0), n - 1), min(s, n - 1)) if node else (s, e)
        std = None if force_std is None else force_std.get(lo_i)
        weak = weak_all[i]
        if std is not None:
            weak = weak or float(np.abs(std @ block[i, 3])) > 0.25 * max(
                float(np.linalg.norm(block[i, 1])), 1e-300
            )
        nc = clamps[i]
        free_pieces = 0 if node else hi_i - lo_i + 1 - nc
        point, force, torque, tangent = block[i]
        contacts.append(
            Contact.from_rows(
                point,
                force,
                torque,
                tangent,
                first_piece=lo_i,
                last_piece=hi_i,
                at_end=(lo_i <= 0 or hi_i >= n - 1) and (not node or lo_i == hi_i),
                clamp=nc > 0,
                at_node=node,
                residual=res[i],
                conditioning=cond[i],
                tangential_weak=weak,
                # Wider than one load needs: may hold several contacts (Contact.multiple).
                multiple=free_pieces >= 2 or (nc > 0 and free_pieces >= 1),
                force_std=std,
            )
        )
    return contacts


def _straight_runs(
    rod: Rod, runs: Sequence[Run], run_cond: list[float], run_w: FloatArray
) -> list[tuple[int, int]]:
    """The unobservable (straight) runs, or the whole rod when it is straight everywhere."""
    n = rod.n
    straight = unobservable_runs([(r.first, r.last) for r in runs], run_cond, n)
    # The whole rod's Σ [t]_×^T [t]_× is at least each run's and at most n I, so its
    # conditioning is at least sqrt(max_k λ_min,k / n): only a rod whose runs are all nearly
    # straight needs the full check (with a tenfold margin for rounding).
    surely_bent = float(run_w[:, 0].max()) / n >= (10.0 * UNOBSERVABLE_CONDITIONING) ** 2
    if (
        not straight
        and len(runs) > 1
        and not surely_bent
        and run_conditioning(rod.edges, 0, n - 1) < (UNOBSERVABLE_CONDITIONING)
    ):
        straight = [(0, n - 1)]  # a rod straight everywhere, however the solver split it
    return straight


@kernel
def _block_sum(a: FloatArray, lo: int, n: int) -> float:
    """numpy's sum of ``a[lo : lo + n]`` for ``n <= 128``: in order below 8, else in eight
    interleaved partial sums combined pairwise, then the remainder in order."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    stop = n - n % 8
    while i < stop:
        j = lo + i
        r0 += a[j]
        r1 += a[j + 1]
        r2 += a[j + 2]
        r3 += a[j + 3]
        r4 += a[j + 4]
        r5 += a[j + 5]
        r6 += a[j + 6]
        r7 += a[j + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@kernel
def _pairwise_sum(a: FloatArray) -> float:
    """``a.sum()`` as numpy computes it for a contiguous float64 vector, to the last bit: its
    pairwise summation (blocks of at most 128, :func:`_block_sum`; a longer range splits at
    half its length rounded down to a multiple of 8, and the halves' sums are added).  The
    recursion runs on an explicit stack (numba's disk cache does not keep recursive
    kernels)."""
    n = a.size
    if n <= 128:
        # np.intp(0), not the literal 0: numba would compile _block_sum once more for it.
        return _block_sum(a, np.intp(0), n)
    depth = 2 * (int(math.log2(n)) + 2)
    lo = np.empty(depth, dtype=np.intp)
    size = np.empty(depth, dtype=np.intp)
    stage = np.zeros(depth, dtype=np.intp)
    vals = np.empty(depth)
    lo[0], size[0] = 0, n
    top, nv = 0, 0
    while top >= 0:
        m = size[top]
        if m <= 128:
            vals[nv] = _block_sum(a, lo[top], m)
            nv += 1
            top -= 1
            continue
        half = m // 2
        half -= half % 8
        if stage[top] == 0:  # the first half
            stage[top] = 1
            lo[top + 1], size[top + 1], stage[top + 1] = lo[top], half, 0
            top += 1
        elif stage[top] == 1:  # the second half
            stage[top] = 2
            lo[top + 1], size[top + 1], stage[top + 1] = lo[top] + half, m - half, 0
            top += 1
        else:  # both done: their sum
            vals[nv - 2] = vals[nv - 2] + vals[nv - 1]
            nv -= 1
            top -= 1
    return vals[0]


#: Outcomes of :func:`_assemble_sections`.
ASSEMBLED, NEEDS_MERGE = 0, 1
#: Entries of each section in :func:`_assemble_sections`' integer vector (its
#: :class:`~ds2f_opt.results.Contact` fields).
_C_FIRST, _C_LAST, _C_AT_END, _C_CLAMP, _C_AT_NODE, _C_WEAK, _C_MULTIPLE = range(7)
_C_SIZE = 7
#: Leading scalars of :func:`_assemble_sections`' float vector: the torque scale, the largest
#: run residual, the smallest run conditioning and the largest smallest eigenvalue of a run.
_HEAD = 4


@kernel
def _assemble_sections(
    nodes: FloatArray,
    edges: FloatArray,
    lengths: FloatArray,
    tangents: FloatArray,
    couples: FloatArray,
    weights: FloatArray,
    rhs: FloatArray,
    clamps: np.ndarray,
    run_first: np.ndarray,
    run_last: np.ndarray,
    table: FloatArray,
    run_w: FloatArray,
    run_v: FloatArray,
    end_first: bool,
    end_last: bool,
    fmin: float,
    lbar: float,
    mid_mode: bool,
    int_head: int,
    float_head: int,
) -> tuple[int, np.ndarray, FloatArray, np.ndarray]:
    """:func:`build_estimate`'s arrays in one compiled pass (a solver's fast path), for runs
    in order whose gaps all carry a load (no rounding gap to merge) and a string
    ``position`` (no given points); the same arithmetic as :func:`build_estimate`.

    Parameters
    ----------
    nodes, edges, lengths, tangents : ndarray, shape (n+1, 3), (n, 3), (n,), (n, 3)
        The rod (m).
    couples, weights, rhs : ndarray, shape (n, 3)
        ``c^i`` (N·m), ``w_i`` (N), ``g^i`` (N·m).
    clamps : ndarray of int, shape (c,)
    run_first, run_last : ndarray of int, shape (R,)
        Inclusive piece ranges of the runs, increasing, non-overlapping, ``R >= 1``.
    table : ndarray, shape (R + 2, 3)
        The runs' forces, then ``-W`` and 0 (N).
    run_w, run_v : ndarray, shape (R, 3), (R, 3, 3)
        The runs' eigen-decompositions (:func:`run_sums`).
    end_first, end_last : bool
        Loads at the end nodes (``build_estimate``'s ``end_nodes``).
    fmin : float
        :func:`rounding_force` (N).
    lbar : float
        Mean piece length (m), ``lengths.sum() / n``.
    mid_mode : bool
        ``position="midpoint"``.
    int_head, float_head : int
        Leading entries of the two vectors left to the caller (its own results: one
        vector each to return from a compiled call); not written here.

    Returns
    -------
    outcome : int
        :data:`ASSEMBLED`, or :data:`NEEDS_MERGE` when some gap's jump is rounding (the
        arrays are then empty: :func:`build_estimate` merges it).
    ints : ndarray of int, shape (int_head + 7 S,)
        After the caller's entries, each section's first and last piece, at_end, clamp,
        at_node, tangential_weak and multiple (the :class:`~ds2f_opt.results.Contact`
        fields, :data:`_C_FIRST` ...).
    floats : ndarray, shape (float_head + 4 + 2 S + 2 R + 3 n + 12 S,)
        After the caller's entries: the :data:`_HEAD` scalars, the sections' residuals and
        conditionings (S each), the runs' relative residuals and conditionings (R each),
        the internal forces (n, 3) N and the sections' point, force, couple and tangent
        (S, 4, 3; :func:`_section_vectors`); :func:`assembled_estimate` reads them.
    disturbed : ndarray of bool, shape (n,)
    """
    n = edges.shape[0]
    nr = run_first.size
    if not _all_gaps_loaded(table, fmin * fmin, run_first[0] == 0, run_last[nr - 1] == n - 1):
        return NEEDS_MERGE, np.empty(0, dtype=np.intp), np.empty(0), np.empty(0, np.bool_)
    spans = _spans(run_first, run_last, n, end_first, end_last)
    internal, disturbed, run_max, scale = _run_fields(edges, rhs, run_first, run_last, table, spans)
    scale = max(scale, 1e-300)
    run_res = run_max / scale
    bounding, sec_res, sec_cond, in_clamps, modes, run_cond = _section_table(
        spans, run_res, run_w, clamps, mid_mode
    )
    ns = spans.shape[0]
    tiny = 1e-12 * scale / lbar
    tiny2 = tiny * tiny
    block, ratio = _section_vectors(
        nodes,
        lengths,
        tangents,
        couples,
        weights,
        spans,
        table,
        modes,
        np.zeros((ns, 3)),
        run_w,
        run_v,
        bounding,
        tiny2,
    )
    ints = np.zeros(int_head + _C_SIZE * ns, dtype=np.intp)
    for i in range(ns):
        s, e = spans[i, 0], spans[i, 1]
        node = e < s
        if node:
            lo, hi = min(max(s - 1, 0), n - 1), min(s, n - 1)
        else:
            lo, hi = s, e
        nc = in_clamps[i]
        free_pieces = 0 if node else hi - lo + 1 - nc
        k = int_head + _C_SIZE * i
        ints[k + _C_FIRST], ints[k + _C_LAST] = lo, hi
        ints[k + _C_AT_END] = (lo <= 0 or hi >= n - 1) and (not node or lo == hi)
        ints[k + _C_CLAMP] = nc > 0
        ints[k + _C_AT_NODE] = node
        ints[k + _C_WEAK] = ratio[i] < TANGENTIAL_WEAK_RATIO
        ints[k + _C_MULTIPLE] = free_pieces >= 2 or (nc > 0 and free_pieces >= 1)
    floats = np.empty(float_head + _HEAD + 14 * ns + 2 * nr + 3 * n)
    # Python's max / min over the runs (the first of equal values; all finite).
    top, low, w0 = run_res[0], run_cond[0], run_w[0, 0]
    for r in range(1, nr):
        top = run_res[r] if run_res[r] > top else top
        low = run_cond[r] if run_cond[r] < low else low
        w0 = run_w[r, 0] if run_w[r, 0] > w0 else w0
    k = float_head
    floats[k], floats[k + 1], floats[k + 2], floats[k + 3] = scale, top, low, w0
    # Element by element, not slice assignments: an array assigned to a slice makes numba
    # compile its shape-mismatch error (string formatting), seconds on a cold cache.
    k += _HEAD
    for i in range(ns):
        floats[k + i] = sec_res[i]
        floats[k + ns + i] = sec_cond[i]
    k += 2 * ns
    for r in range(nr):
        floats[k + r] = run_res[r]
        floats[k + nr + r] = run_cond[r]
    k += 2 * nr
    for i in range(n):
        for j in range(3):
            floats[k + 3 * i + j] = internal[i, j]
    k += 3 * n
    for i in range(ns):
        for p in range(4):
            for j in range(3):
                floats[k + 12 * i + 3 * p + j] = block[i, p, j]
    return ASSEMBLED, ints, floats, disturbed


def assembled_estimate(
    problem: Problem,
    sections: list[int],
    floats: FloatArray,
    disturbed: np.ndarray,
    runs: list[int],
    run_w: FloatArray,
    *,
    method: str,
    status: Status,
    diagnostics: dict[str, Any],
) -> Estimate:
    """The :class:`Estimate` of :func:`_assemble_sections`' output (outcome
    :data:`ASSEMBLED`): what :func:`build_estimate` returns for the same runs, to the last
    bit, without its checks and copies.

    Parameters
    ----------
    problem : Problem
    sections : list of int
        Its integer vector after the caller's entries, as Python ints (7 per section).
    floats : ndarray
        Its float vector after the caller's entries: read-only (the estimate keeps views
        of it).
    disturbed : ndarray of bool, shape (n,)
        Its disturbed pieces (made read-only here).
    runs : list of int
        The runs given to it, as their first and last pieces one after the other (2 R).
    run_w : ndarray, shape (3 R,)
        Their eigenvalues (:func:`run_sums`), one run after the other.
    method : str
    status : Status
        The solver's status (the observability check is applied here).
    diagnostics : dict
        The solver's diagnostics; :func:`build_estimate`'s run statistics are added in place.
    """
    n, ns, nr = problem.n, len(sections) // _C_SIZE, len(runs) // 2
    disturbed.setflags(write=False)
    # Views of read-only arrays (their base an array, not numba's memory): kept as they are.
    disturbed = disturbed.view()
    k = _HEAD + 2 * ns
    scale, top, low, w0, *sec = floats[:k].tolist()
    k += 2 * nr
    # Read-only views of the one read-only vector: the estimate keeps them without copies.
    internal = floats[k : k + 3 * n].reshape(n, 3)
    # Each section's point, force, couple and tangent, one after the other.
    vectors = list(floats[k + 3 * n : k + 3 * n + 12 * ns].reshape(4 * ns, 3))
    from_rows = Contact.from_rows
    contacts = []
    for i in range(ns):
        lo, hi, at_end, clamp, node, weak, multiple = sections[_C_SIZE * i : _C_SIZE * (i + 1)]
        contacts.append(
            from_rows(
                *vectors[4 * i : 4 * i + 4],
                lo,
                hi,
                at_end == 1,
                clamp == 1,
                node == 1,
                sec[i],
                sec[ns + i],
                weak == 1,
                multiple == 1,
            )
        )
    if low >= UNOBSERVABLE_CONDITIONING and (
        nr == 1 or w0 / n >= (10.0 * UNOBSERVABLE_CONDITIONING) ** 2
    ):
        straight: list[tuple[int, int]] = []  # no straight run, and the rod surely bent
    else:
        run_cond = floats[_HEAD + 2 * ns + nr : k].tolist()
        bounds = [Run(a, b, _NO_FORCE) for a, b in zip(runs[::2], runs[1::2], strict=True)]
        straight = _straight_runs(problem.rod, bounds, run_cond, run_w.reshape(nr, 3))
    diagnostics.setdefault("max_run_residual", top)
    diagnostics.setdefault("min_run_conditioning", low)
    diagnostics.setdefault("unobservable_runs", straight)
    diagnostics.setdefault("torque_scale", scale)
    # The parts are final (a tuple, read-only views of read-only arrays, the solver's new
    # dict): Estimate.from_parts keeps them as Estimate() would.
    return Estimate.from_parts(
        tuple(contacts),
        disturbed,
        internal,
        observability_status(status, straight),
        method,
        problem.twist,
        diagnostics,
    )


#: A placeholder force of the runs :func:`_straight_runs` reads (it reads only their pieces).
_NO_FORCE = np.zeros(3)
_NO_FORCE.setflags(write=False)


def build_estimate(
    problem: Problem,
    runs: Sequence[Run],
    *,
    method: str,
    couples: FloatArray | None = None,
    rhs: FloatArray | None = None,
    end_nodes: tuple[bool, bool] = (False, False),
    rounding: float | None = None,
    run_eigen: tuple[FloatArray, FloatArray] | None = None,
    position: str | FloatArray = "zero_torque",
    status: Status | None = None,
    twist_angles: FloatArray | None = None,
    diagnostics: dict[str, Any] | None = None,
    force_std: dict[int, FloatArray] | None = None,
) -> Estimate:
    """Assemble an :class:`Estimate` from undisturbed runs and their forces.

    Every gap between consecutive runs, and the rod's ends outside the first and last runs,
    is a disturbed section whose force is the jump ``G_before - G_after`` (``G^{-1} = -W``
    before the first node, ``0`` beyond the last).  Two adjacent runs with no gap between them
    give a force at their common node.  Clamp sections (containing a piece of
    ``problem.clamps``) get the midpoint mode; the others follow ``position``.

    Parameters
    ----------
    problem : Problem
    runs : sequence of Run
        Undisturbed runs in increasing order, non-overlapping.
    method : str
    couples : ndarray, shape (n, 3), optional
        Couples used by the solver (after a twist solve); default ``problem.couples``.
    rhs : ndarray, shape (n, 3), optional
        The folded right-hand sides ``g^i`` of ``couples`` (N·m) when the solver has them;
        computed otherwise.
    end_nodes : (bool, bool)
        A load acts at the end node ``x_0`` / ``x_n``: the jump between the run containing the
        end piece and the boundary value (``-W`` before ``x_0``, ``0`` beyond ``x_n``) is
        reported as a force at that node (``at_node`` and ``at_end``, first and last piece the
        end piece).  Without it such a run is taken to hold the boundary value.
    rounding : float, optional
        :func:`rounding_force` of the problem when the solver has it (N).
    run_eigen : (ndarray (R, 3), ndarray (R, 3, 3)), optional
        Eigenvalues and eigenvectors of each run's ``Σ [t]_×^T [t]_×`` (:func:`run_sums`) when
        the solver has them (used only when no run is merged or extended).
    position : {"zero_torque", "midpoint"} or ndarray, shape (m, 3)
        The paper's three modes: zero torque (solve the point on the section's line of
        action), midpoint (force at the arc-length midpoint, solve the couple) or given points
        (each assigned to the nearest non-clamp section, solve the couple).
    status : Status, optional
        Default: success unless there is no run.
    twist_angles, diagnostics
        Passed through to the estimate.
    force_std : dict, optional
        Per-section standard errors keyed by the section's first piece.
    """
    rod = problem.rod
    n = rod.n
    c = problem.couples if couples is None else couples
    if rhs is None:
        rhs = problem.rhs_for(c)
    diag = dict(diagnostics or {})
    fmin = rounding_force(problem) if rounding is None else rounding
    weights = problem.weights
    runs, table, changed = _ordered_runs(problem, runs, rhs, fmin)

    if not runs:
        return Estimate(
            contacts=(),
            disturbed=np.ones(n, dtype=bool),
            internal_forces=np.full((n, 3), np.nan),
            status=status
            or Status(StatusCode.NO_UNDISTURBED_SECTION, "no undisturbed run of pieces was found"),
            method=method,
            twist=problem.twist,
            twist_angles=twist_angles,
            diagnostics=diag,
        )

    tangents = rod.tangents
    # Internal forces, the disturbed mask and per-run residuals in one pass; the runs'
    # conditioning from their Σ [t]_×^T [t]_× (the solver's eigen-decomposition if it has it).
    run_first = np.array([r.first for r in runs], dtype=np.intp)
    run_last = np.array([r.last for r in runs], dtype=np.intp)
    span_arr = _spans(run_first, run_last, n, bool(end_nodes[0]), bool(end_nodes[1]))
    internal, disturbed, run_max, scale = _run_fields(
        rod.edges, rhs, run_first, run_last, table, span_arr
    )
    scale = max(scale, 1e-300)
    if run_eigen is not None and not changed:
        run_w, run_v = run_eigen
    else:
        _, _, run_w, run_v = run_sums(tangents, tangents, run_first, run_last + 1)
    mid_mode = isinstance(position, str) and position == "midpoint"
    clamp_arr = np.array(problem.clamps, dtype=np.intp)
    run_res = run_max / scale
    bounding, sec_res, sec_cond, in_clamps, modes, run_cond = _section_table(
        span_arr, run_res, run_w, clamp_arr, mid_mode
    )

    # Points, couples and tangents of the sections: a jump at node x_k acts at x_k; the others
    # follow the paper's three modes (clamp sections: the midpoint).
    points = _given_points(rod, position, span_arr, in_clamps, modes)
    lbar = float(rod.lengths.sum()) / n
    tiny2 = (1e-12 * scale / lbar) ** 2  # |f|² below this: no line of action
    # The couples read-only whether given or solved: one compiled specialisation, not two
    # (numba types read-only and writeable arrays apart; a cold first call compiles each).
    couples_ro = np.asarray(c, dtype=np.float64).view()
    couples_ro.setflags(write=False)
    block, ratio = _section_vectors(
        rod.nodes,
        rod.lengths,
        tangents,
        couples_ro,
        weights,
        span_arr,
        table,
        modes,
        points,
        run_w,
        run_v,
        bounding,
        tiny2,
    )
    # One read-only block holds every contact's vectors (Contact keeps read-only views).
    block.setflags(write=False)
    contacts = _contacts(
        block, span_arr, ratio < TANGENTIAL_WEAK_RATIO, sec_res, sec_cond, in_clamps, n, force_std
    )
    run_res, run_cond = run_res.tolist(), run_cond.tolist()
    straight = _straight_runs(rod, runs, run_cond, run_w)
    diag.setdefault("max_run_residual", max(run_res))
    diag.setdefault("min_run_conditioning", min(run_cond))
    diag.setdefault("unobservable_runs", straight)
    diag.setdefault("torque_scale", scale)
    disturbed.setflags(write=False)
    internal.setflags(write=False)
    return Estimate(
        contacts=tuple(contacts),
        disturbed=disturbed,
        internal_forces=internal,
        status=observability_status(status or Status(), straight),
        method=method,
        twist=problem.twist,
        twist_angles=twist_angles,
        diagnostics=diag,
    )
