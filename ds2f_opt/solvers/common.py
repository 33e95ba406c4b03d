"""What every estimator shares: undisturbed runs, contacts from force jumps, point/torque modes.

A solver decides which pieces form undisturbed runs and the folded internal force ``G`` of
each run; :func:`build_estimate` turns that into the :class:`~ds2f_opt.results.Estimate`:
the force of every disturbed section from the jump of ``G`` across it (the paper's
``f^j = F_R^k - F_R^l``, with gravity folded so the weight is not counted twice), its point of
application or couple (the paper's three modes) and the diagnostics.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from itertools import pairwise
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..estimate import Problem
from ..mechanics import balance_residual, boundary_forces, cross
from ..results import Contact, Estimate, Status
from ..rod import FloatArray, Rod

__all__ = [
    "UNOBSERVABLE_CONDITIONING",
    "Run",
    "build_estimate",
    "check_options",
    "observability_status",
    "position_mode",
    "rounding_force",
    "run_conditioning",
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
    t = t / np.linalg.norm(t, axis=1, keepdims=True)
    info = t.shape[0] * np.eye(3) - t.T @ t  # Σ [t]_×^T [t]_×
    w, v = np.linalg.eigh(info)
    return _conditioning_from_eig(w, v, direction)


def _conditioning_from_eig(w: FloatArray, v: FloatArray, direction: FloatArray | None) -> float:
    """:func:`run_conditioning` from the eigen-decomposition of a run's ``Σ [t]_×^T [t]_×``."""
    wmax = max(float(w[-1]), 1e-300)
    if direction is None:
        return float(np.sqrt(max(w[0], 0.0) / wmax))
    u = np.asarray(direction, dtype=np.float64)
    u = u / np.linalg.norm(u)
    proj = (v.T @ u) ** 2
    if w[0] <= 1e-14 * wmax and proj[0] > 1e-12:
        return 0.0
    inv = float(np.sum(proj / np.maximum(w, 1e-300)))
    return float(1.0 / np.sqrt(inv * wmax))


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
        False,
        "unobservable",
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
    ell = rod.lengths
    lbar, lmin = float(ell.mean()), float(ell.min())
    ext = 1.0 + float(np.abs(rod.nodes).max()) / lmin
    f0 = max(mat.bend_stiffness, mat.twist_stiffness) / (lbar * lmin)
    f0 += float(np.abs(problem.weights).sum())
    return 1e3 * float(np.finfo(np.float64).eps) * ext * f0


def _merge_rounding_gaps(
    problem: Problem, runs: list[Run], rhs: FloatArray, fmin: float
) -> list[Run]:
    """Merge runs (and extend end runs) across gaps whose load is rounding.

    A gap between two runs (or between a run and a rod end) that holds no clamp piece, across
    which ``G`` jumps by less than ``fmin`` and on whose pieces the balance holds to
    ``fmin · l̄`` with the run's force, carries no load: reporting it would invent a contact
    out of rounding (e.g. a solver splitting a straight, unloaded rod).
    """
    rod = problem.rod
    n = rod.n
    clamps = set(problem.clamps)
    tol = fmin * float(rod.lengths.mean())
    before, beyond = boundary_forces(problem.weights)

    def quiet(first: int, last: int, g_before: FloatArray, g_after: FloatArray) -> bool:
        if clamps & set(range(first, last + 1)):
            return False
        if float(np.linalg.norm(g_before - g_after)) > fmin:
            return False
        if last < first:
            return True
        res = cross(rod.edges[first : last + 1], g_after) - rhs[first : last + 1]
        return float(np.linalg.norm(res, axis=1).max()) <= tol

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


def _polyline_midpoint(nodes: FloatArray, seg: FloatArray | None = None) -> FloatArray:
    """Arc-length midpoint of the polyline ``nodes`` (m, 3); ``seg``: its segment lengths."""
    if len(nodes) == 2:  # one piece: its centre (the general formula gives r = 0.5 exactly)
        return nodes[0] + 0.5 * (nodes[1] - nodes[0])
    if seg is None:
        seg = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    half = 0.5 * s[-1]
    k = int(np.clip(np.searchsorted(s, half) - 1, 0, len(seg) - 1))
    r = (half - s[k]) / seg[k]
    return nodes[k] + r * (nodes[k + 1] - nodes[k])


def _rowdot(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise dot products of (m, 3) arrays."""
    return (a * b).sum(axis=1)


def _nearest_on_pieces_to_lines(
    rod: Rod, pieces: FloatArray, a: FloatArray, u: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Point of each piece nearest to a line ``a + t u`` (``u`` unit), and its distance.

    Parameters
    ----------
    rod : Rod
    pieces : ndarray of int, shape (m,)
    a, u : ndarray, shape (m, 3)
        A point (m) and the unit direction of the line each piece is compared with.

    Returns
    -------
    points : ndarray, shape (m, 3)
        ``x_i + s e^i`` with ``s`` in [0, 1] minimising ``|x_i + s e^i - a - t u|``.
    distances : ndarray, shape (m,)
    """
    p = rod.nodes[pieces]
    d = rod.edges[pieces]
    w0 = p - a
    aa, bb = _rowdot(d, d), _rowdot(d, u)
    dd, ee = _rowdot(d, w0), _rowdot(u, w0)
    den = aa - bb * bb
    ok = den > 1e-15 * aa  # else parallel to the line: any point, take x_i
    s = np.zeros_like(aa)
    s[ok] = (bb[ok] * ee[ok] - dd[ok]) / den[ok]
    np.clip(s, 0.0, 1.0, out=s)
    x = p + s[:, None] * d
    r = x - a
    v = r - _rowdot(r, u)[:, None] * u
    return x, np.sqrt(_rowdot(v, v))


def _section_moments(
    rod: Rod,
    couples: FloatArray,
    weights: FloatArray,
    first: np.ndarray,
    last: np.ndarray,
    force_beyond: FloatArray,
) -> FloatArray:
    """:func:`ds2f_opt.mechanics.section_moment` of many sections at once, shape (m, 3), N·m.

    ``h = -(x_{last+1} - x_s) × (G^{last} + Σ_{j>last} w_j) - Σ_i (x̄_i - x_s) × w_i - Σ_i c^i``
    over each section's pieces ``i = first .. last`` (inclusive, non-empty), summed per section
    in piece order (``np.add.reduceat``, the order of ``section_moment``'s sums).
    """
    n = rod.n
    counts = last - first + 1
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])
    # Every section's pieces in a row, and the first piece of the section each belongs to.
    start = np.repeat(first, counts)
    pieces = np.arange(int(counts.sum())) - np.repeat(offsets, counts) + start
    xs = rod.nodes[first]
    centres = 0.5 * (rod.nodes[pieces] + rod.nodes[pieces + 1])
    arms = cross(centres - rod.nodes[start], weights[pieces])
    # Weights beyond each section: reduceat over [last + 1, n) of weights with a zero row
    # appended (a section ending at the last piece reads that zero row alone).
    padded = np.concatenate([weights, np.zeros((1, 3))])
    beyond = np.stack([last + 1, np.full_like(last, n)], axis=1).ravel()
    w_after = np.add.reduceat(padded, beyond, axis=0)[::2]
    h = -cross(rod.nodes[last + 1] - xs, force_beyond + w_after)
    h -= np.add.reduceat(arms, offsets, axis=0)
    h -= np.add.reduceat(couples[pieces], offsets, axis=0)
    return h


def _directional_conditioning(w: FloatArray, v: FloatArray, u: FloatArray) -> FloatArray:
    """:func:`_conditioning_from_eig` with a direction for many runs: (m, 3), (m, 3, 3), (m, 3)."""
    wmax = np.maximum(w[:, -1], 1e-300)
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    proj = np.einsum("kji,kj->ki", v, u) ** 2  # (vᵀ u)² per run
    inv = (proj / np.maximum(w, 1e-300)).sum(axis=1)
    out = 1.0 / np.sqrt(inv * wmax)
    out[(w[:, 0] <= 1e-14 * wmax) & (proj[:, 0] > 1e-12)] = 0.0
    return out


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


def build_estimate(
    problem: Problem,
    runs: Sequence[Run],
    *,
    method: str,
    couples: FloatArray | None = None,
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
    rhs = problem.rhs_for(c)
    scale = max(float(np.linalg.norm(rhs, axis=1).max()), 1e-300)
    tangents = rod.tangents
    nodes_all = rod.nodes
    lbar = float(rod.lengths.mean())
    diag = dict(diagnostics or {})
    runs = sorted(runs, key=lambda r: r.first)
    for a, b in pairwise(runs):
        if b.first <= a.last:
            raise RuntimeError(
                f"overlapping undisturbed runs {a.first}-{a.last} and {b.first}-{b.last}"
            )
    runs = _merge_rounding_gaps(problem, runs, rhs, rounding_force(problem))

    if not runs:
        return Estimate(
            contacts=(),
            disturbed=np.ones(n, dtype=bool),
            internal_forces=np.full((n, 3), np.nan),
            status=status
            or Status(False, "no_undisturbed_section", "no undisturbed run of pieces was found"),
            method=method,
            twist=problem.twist,
            twist_angles=twist_angles,
            diagnostics=diag,
        )

    before, beyond = boundary_forces(problem.weights)
    disturbed = np.ones(n, dtype=bool)
    internal = np.zeros((n, 3))
    for r in runs:
        disturbed[r.first : r.last + 1] = False
        internal[r.first : r.last + 1] = r.force
    # Per-run residuals and conditioning for all runs at once (one residual evaluation, one
    # batched eigen-decomposition of the runs' Σ [t]_×^T [t]_×).
    res_norm = np.append(np.linalg.norm(balance_residual(rod, internal, rhs), axis=1), 0.0)
    bounds = np.array([[r.first, r.last + 1] for r in runs]).ravel()  # reduceat: < len
    run_res = (np.maximum.reduceat(res_norm, bounds)[::2] / scale).tolist()
    outer = np.concatenate([tangents[:, :, None] * tangents[:, None, :], np.zeros((1, 3, 3))])
    counts = np.array([r.last - r.first + 1 for r in runs], dtype=np.float64)
    info = counts[:, None, None] * np.eye(3) - np.add.reduceat(outer, bounds, axis=0)[::2]
    run_w, run_v = np.linalg.eigh(info)
    wmax = np.maximum(run_w[:, -1], 1e-300)
    run_cond = np.sqrt(np.maximum(run_w[:, 0], 0.0) / wmax).tolist()

    # Sections: (first, last, row of G before, row of G after) with rows of `table` (the runs'
    # forces, then G^{-1} = -W before the first node and G = 0 beyond the last); last = first - 1
    # for a jump at a node between adjacent runs.
    nr = len(runs)
    table = np.array([r.force for r in runs] + [before, beyond])
    spans = [(r.last + 1, q.first - 1, k, k + 1) for k, (r, q) in enumerate(pairwise(runs))]
    if runs[0].first > 0:
        spans.insert(0, (0, runs[0].first - 1, nr, 0))
    if runs[-1].last < n - 1:
        spans.append((runs[-1].last + 1, n - 1, nr - 1, nr + 1))
    # The undisturbed runs bounding each section (the same one twice at a rod end).
    bounding = [(a if a < nr else b, b if b < nr else a) for _, _, a, b in spans]
    sec_res = [max(run_res[a], run_res[b]) for a, b in bounding]
    sec_cond = [min(run_cond[a], run_cond[b]) for a, b in bounding]
    in_clamps = [sum(s <= k <= e for k in problem.clamps) for s, e, _, _ in spans]
    first, last, before_row, after_row = np.array(spans, dtype=np.intp).reshape(-1, 4).T
    g_after = table[after_row]
    forces = table[before_row] - g_after
    # Forces beyond disturbed pieces: the following run's force.
    for s, e, _, after in spans:
        if e >= s:
            internal[s : e + 1] = table[after]

    # Points, couples and tangents of the sections: a jump at node x_k acts at x_k; the others
    # follow the paper's three modes, from each section's moment h.
    k_wide = [i for i, (s, e, _, _) in enumerate(spans) if e >= s]
    points = np.empty((len(spans), 3))
    torques = np.zeros((len(spans), 3))
    tangent_sums = np.empty((len(spans), 3))
    for i, (k, e, _, _) in enumerate(spans):
        if e < k:
            points[i] = nodes_all[k]
            tangent_sums[i] = tangents[k - 1] + tangents[k]
    if k_wide:
        fw, lw = first[k_wide], last[k_wide]
        h = _section_moments(rod, c, problem.weights, fw, lw, g_after[k_wide])
        padded = np.concatenate([tangents, np.zeros((1, 3))])
        tangent_sums[k_wide] = np.add.reduceat(padded, np.ravel([fw, lw + 1], "F"), axis=0)[::2]
        f = forces[k_wide]
        fn2 = _rowdot(f, f)
        given_points = None if isinstance(position, str) else np.asarray(position)
        is_clamp = np.array([in_clamps[i] > 0 for i in k_wide])
        assigned = _assign_points(rod, given_points, fw, lw, is_clamp)
        tiny = fn2 <= (1e-12 * scale / lbar) ** 2  # no line of action
        mid_mode = isinstance(position, str) and position == "midpoint"
        midpoint = (is_clamp | tiny | mid_mode) & (assigned < 0)
        zero_torque = ~midpoint & (assigned < 0)
        pts = np.empty((len(k_wide), 3))
        if given_points is not None:
            pts[assigned >= 0] = given_points[assigned[assigned >= 0]]
        for j in np.flatnonzero(midpoint):
            sl = slice(int(fw[j]), int(lw[j]) + 1)
            pts[j] = _polyline_midpoint(nodes_all[sl.start : sl.stop + 1], rod.lengths[sl])
        if zero_torque.any():
            # The point of the section nearest to its line of action a + t f/|f|, with
            # a = f × h / |f|² relative to x_s; all pieces of all such sections at once.
            js = np.flatnonzero(zero_torque)
            fs, fn2s = f[js], fn2[js]
            line_a = nodes_all[fw[js]] + cross(fs, h[js]) / fn2s[:, None]
            line_u = fs / np.sqrt(fn2s)[:, None]
            counts = lw[js] - fw[js] + 1
            offsets = np.cumsum(counts) - counts
            owner = np.repeat(np.arange(js.size), counts)
            pieces = np.arange(int(counts.sum())) - offsets[owner] + fw[js][owner]
            near, dist = _nearest_on_pieces_to_lines(rod, pieces, line_a[owner], line_u[owner])
            for m, j in enumerate(js):
                o = offsets[m]
                pts[j] = near[o + int(np.argmin(dist[o : o + counts[m]]))]
        points[k_wide] = pts
        torques[k_wide] = h - cross(pts - nodes_all[fw], f)

    tn = np.linalg.norm(tangent_sums, axis=1)
    unit_tangents = tangent_sums / np.where(tn > 0, tn, 1.0)[:, None]
    for i in np.flatnonzero(tn == 0):  # tangents cancel: the first piece's
        k = first[i] - 1 if last[i] < first[i] else first[i]
        unit_tangents[i] = tangents[min(max(k, 0), n - 1)]
    # Tangential observability from both bounding runs at once.
    both = np.array(bounding, dtype=np.intp).T.ravel()
    ratio = _directional_conditioning(run_w[both], run_v[both], np.tile(unit_tangents, (2, 1)))
    weak_all = ratio.reshape(2, -1).min(axis=0) < TANGENTIAL_WEAK_RATIO

    contacts: list[Contact] = []
    for i, (s, e, _, _) in enumerate(spans):
        node = e < s
        lo, hi = (s - 1, s) if node else (s, e)
        f = forces[i]
        tangent = unit_tangents[i]
        std = None if force_std is None else force_std.get(lo)
        weak = bool(weak_all[i])
        if std is not None:
            weak = weak or float(np.abs(std @ tangent)) > 0.25 * max(
                float(np.linalg.norm(f)), 1e-300
            )
        nc = in_clamps[i]
        free_pieces = 0 if node else hi - lo + 1 - nc
        contacts.append(
            Contact(
                first_piece=lo,
                last_piece=hi,
                point=points[i],
                force=f,
                torque=torques[i],
                at_end=(lo <= 0 or hi >= n - 1) and not node,
                clamp=nc > 0,
                at_node=node,
                residual=sec_res[i],
                conditioning=sec_cond[i],
                tangential_weak=weak,
                tangent=tangent,
                force_std=std,
                # Wider than one load needs: may hold several contacts (Contact.multiple).
                multiple=free_pieces >= 2 or (nc > 0 and free_pieces >= 1),
            )
        )
    straight = unobservable_runs([(r.first, r.last) for r in runs], run_cond, n)
    # The whole rod's Σ [t]_×^T [t]_× is at least each run's and at most n I, so its
    # conditioning is at least sqrt(max_k λ_min,k / n): only a rod whose runs are all nearly
    # straight needs the full check (with a tenfold margin for rounding).
    surely_bent = float(np.max(run_w[:, 0])) / n >= (10.0 * UNOBSERVABLE_CONDITIONING) ** 2
    if (
        not straight
        and len(runs) > 1
        and not surely_bent
        and run_conditioning(rod.edges, 0, n - 1) < (UNOBSERVABLE_CONDITIONING)
    ):
        straight = [(0, n - 1)]  # a rod straight everywhere, however the solver split it
    diag.setdefault("max_run_residual", max(run_res))
    diag.setdefault("min_run_conditioning", min(run_cond))
    diag.setdefault("unobservable_runs", straight)
    diag.setdefault("torque_scale", scale)
    return Estimate(
        contacts=tuple(contacts),
        disturbed=disturbed,
        internal_forces=internal,
        status=observability_status(status or Status(True, "ok", ""), straight),
        method=method,
        twist=problem.twist,
        twist_angles=twist_angles,
        diagnostics=diag,
    )
