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
from ..mechanics import balance_residual, boundary_forces, cross, section_moment
from ..results import Contact, Estimate, Status
from ..rod import FloatArray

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


def _polyline_midpoint(nodes: FloatArray) -> FloatArray:
    if len(nodes) == 2:  # one piece: its centre (the general formula gives r = 0.5 exactly)
        return nodes[0] + 0.5 * (nodes[1] - nodes[0])
    seg = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    half = 0.5 * s[-1]
    k = int(np.clip(np.searchsorted(s, half) - 1, 0, len(seg) - 1))
    r = (half - s[k]) / seg[k]
    return nodes[k] + r * (nodes[k + 1] - nodes[k])


def _nearest_on_polyline_to_line(nodes: FloatArray, a: FloatArray, u: FloatArray) -> FloatArray:
    """Point of the polyline ``nodes`` nearest to the line ``a + t u`` (``u`` unit)."""
    best, best_d = nodes[0], np.inf
    for p, q in pairwise(nodes):
        d = q - p
        # minimise |p + s d - a - t u|, s in [0, 1]
        w0 = p - a
        aa, bb, cc = d @ d, d @ u, 1.0
        dd, ee = d @ w0, u @ w0
        den = aa * cc - bb * bb
        s = (bb * ee - cc * dd) / den if den > 1e-15 * aa else 0.0
        s = min(max(float(s), 0.0), 1.0)  # (np.clip on a scalar costs ~5 µs)
        x = p + s * d
        r = x - a
        v = r - (r @ u) * u
        dist = float(np.sqrt(v @ v))
        if dist < best_d:
            best, best_d = x, dist
    return best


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
    run_cond = [_conditioning_from_eig(run_w[k], run_v[k], None) for k in range(len(runs))]

    # Sections: (first, last, G_before, G_after, bounding run indices)
    sections: list[tuple[int, int, FloatArray, FloatArray, list[int]]] = []
    if runs[0].first > 0:
        sections.append((0, runs[0].first - 1, before, runs[0].force, [0]))
    for k in range(len(runs) - 1):
        a, b = runs[k], runs[k + 1]
        sections.append((a.last + 1, b.first - 1, a.force, b.force, [k, k + 1]))
    if runs[-1].last < n - 1:
        sections.append((runs[-1].last + 1, n - 1, runs[-1].force, beyond, [len(runs) - 1]))
    # Forces beyond disturbed pieces: the following run's force.
    for s, e, _, g_after, _ in sections:
        if e >= s:
            internal[s : e + 1] = g_after

    clamps = set(problem.clamps)
    given_points = None if isinstance(position, str) else np.asarray(position)
    assigned: dict[int, FloatArray] = {}
    real = [
        i
        for i, (s, e, *_rest) in enumerate(sections)
        if e >= s and not clamps & set(range(s, e + 1))
    ]
    if given_points is not None and real:
        for p in given_points:
            dists = []
            for i in real:
                s, e = sections[i][0], sections[i][1]
                seg = rod.nodes[s : e + 2]
                dists.append(float(np.min(np.linalg.norm(seg - p, axis=1))))
            assigned.setdefault(real[int(np.argmin(dists))], p)

    contacts: list[Contact] = []
    for i, (s, e, g_before, g_after, bounds) in enumerate(sections):
        f = np.asarray(g_before - g_after, dtype=np.float64)
        at_node = e < s
        if at_node:
            # Jump at node x_s between two adjacent runs (s = a.last + 1 = b.first).
            k = s
            first, last = k - 1, k
            point = nodes_all[k].copy()
            torque = np.zeros(3)
            tangent = tangents[k - 1] + tangents[k]
        else:
            first, last = s, e
            h = section_moment(rod, c, problem.weights, s, e, g_after)
            nodes = nodes_all[s : e + 2]
            is_clamp = bool(clamps & set(range(s, e + 1)))
            fn2 = float(f @ f)
            if i in assigned:
                point = assigned[i]
            elif is_clamp or position == "midpoint" or fn2 <= (1e-12 * scale / lbar) ** 2:
                point = _polyline_midpoint(nodes)
            else:
                a = cross(f, h) / fn2
                point = _nearest_on_polyline_to_line(nodes, nodes_all[s] + a, f / np.sqrt(fn2))
            torque = h - cross(point - nodes_all[s], f)
            tangent = tangents[s : e + 1].sum(axis=0)
        tn = float(np.sqrt(tangent @ tangent))
        tangent = tangent / tn if tn > 0 else tangents[min(max(first, 0), n - 1)]
        res = max(run_res[b] for b in bounds)
        cond = min(run_cond[b] for b in bounds)
        tang_ratio = min(_conditioning_from_eig(run_w[b], run_v[b], tangent) for b in bounds)
        std = None if force_std is None else force_std.get(first)
        weak = tang_ratio < TANGENTIAL_WEAK_RATIO
        if std is not None:
            weak = weak or float(np.abs(std @ tangent)) > 0.25 * max(
                float(np.linalg.norm(f)), 1e-300
            )
        in_clamps = len(clamps & set(range(first, last + 1))) if not at_node else 0
        free_pieces = 0 if at_node else last - first + 1 - in_clamps
        contacts.append(
            Contact(
                first_piece=first,
                last_piece=last,
                point=point,
                force=f,
                torque=torque,
                at_end=(first <= 0 or last >= n - 1) and not at_node,
                clamp=in_clamps > 0,
                at_node=at_node,
                residual=res,
                conditioning=cond,
                tangential_weak=weak,
                tangent=tangent,
                force_std=std,
                # Wider than one load needs: may hold several contacts (Contact.multiple).
                multiple=free_pieces >= 2 or (in_clamps > 0 and free_pieces >= 1),
            )
        )
    straight = unobservable_runs([(r.first, r.last) for r in runs], run_cond, n)
    if (
        not straight
        and len(runs) > 1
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
