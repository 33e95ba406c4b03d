"""Error metrics of force estimates and detection scores (the paper's metrics plus ours).

Force accuracy (paper, section "Results" of the physical experiments):

- relative L2 force error ``|f_est - f_act| / (|f_act| + ε)`` (dimensionless),
- angle difference between ``f_est`` and ``f_act`` (degrees),
- position difference ``|p_est - p_act|`` (m; tables show mm) and, along the rod, in pieces,
- the force error split along and across the rod's local tangent (the weakly observable
  direction, DESIGN.md section 4).

The paper's table (its "Relative L2 Err. (N)" and "Angle Diff. (°)" columns) was most likely
computed as the absolute error in N and the angle in radians, comparing only the largest
estimated force with the actual one (DESIGN.md section 7); :func:`paper_table_row` reproduces
that computation next to the labelled one.

Detection (our addition): each estimated section is matched one-to-one to true contacts by
the rule of :func:`match_sections` — a section ``first .. last`` may match a true contact on
piece ``p`` when ``first - 1 <= p <= last + 1`` (the contact lies on the section or on a
neighbouring piece).  Among all admissible one-to-one matchings the one with the most pairs is
taken, ties broken by the smallest total piece distance and then the smallest total relative
force error.  Clamp sections are matched to the true clamps and scored separately from the
external contacts.  Sections whose force is below ``min_force`` are not counted as detections.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import linear_sum_assignment

from .results import Contact, Estimate
from .rod import FloatArray

__all__ = [
    "ContactError",
    "DetectionCounts",
    "FrameScore",
    "PaperRow",
    "TrueContact",
    "angle_difference",
    "arc_coordinate",
    "contact_error",
    "force_error",
    "match_sections",
    "paper_table_row",
    "position_difference",
    "position_difference_pieces",
    "relative_force_error",
    "score_estimate",
    "section_distance",
    "tangential_split",
    "time_summary",
    "true_contacts",
]

#: The paper's ε in the relative L2 error (N): only guards a division by zero.
EPS_FORCE = 1e-9


def _vec3(value: ArrayLike, name: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {arr.shape}")
    return arr


# --- force and position errors ---------------------------------------------------------------


def force_error(f_est: ArrayLike, f_act: ArrayLike) -> float:
    """Absolute force error ``|f_est - f_act|`` in N.

    Parameters
    ----------
    f_est, f_act : array_like, shape (3,)
        Estimated and actual force (N).
    """
    return float(np.linalg.norm(_vec3(f_est, "f_est") - _vec3(f_act, "f_act")))


def relative_force_error(f_est: ArrayLike, f_act: ArrayLike, eps: float = EPS_FORCE) -> float:
    """The paper's relative L2 error ``|f_est - f_act| / (|f_act| + ε)`` (dimensionless).

    Parameters
    ----------
    f_est, f_act : array_like, shape (3,)
        Estimated and actual force (N).
    eps : float
        ε of the paper (N), > 0.
    """
    if not eps > 0:
        raise ValueError(f"eps must be > 0, got {eps}")
    fa = _vec3(f_act, "f_act")
    return force_error(f_est, fa) / (float(np.linalg.norm(fa)) + eps)


def angle_difference(a: ArrayLike, b: ArrayLike, *, degrees: bool = True) -> float:
    """Angle between two vectors, in degrees (default) or radians; NaN if either is zero.

    Computed with ``atan2(|a × b|, a · b)``, accurate also for nearly (anti)parallel vectors.
    """
    u, v = _vec3(a, "a"), _vec3(b, "b")
    if not (np.linalg.norm(u) > 0 and np.linalg.norm(v) > 0):
        return math.nan
    ang = math.atan2(float(np.linalg.norm(np.cross(u, v))), float(u @ v))
    return math.degrees(ang) if degrees else ang


def position_difference(p_est: ArrayLike, p_act: ArrayLike) -> float:
    """The paper's position difference ``|p_est - p_act|`` in m."""
    return float(np.linalg.norm(_vec3(p_est, "p_est") - _vec3(p_act, "p_act")))


def _check_nodes(nodes: ArrayLike) -> FloatArray:
    x = np.asarray(nodes, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] < 2:
        raise ValueError(f"nodes must have shape (n+1, 3) with n >= 1, got {x.shape}")
    return x


def arc_coordinate(nodes: ArrayLike, point: ArrayLike) -> float:
    """Arc length (m, from ``x_0``) of the point of the polyline ``nodes`` nearest to ``point``.

    Parameters
    ----------
    nodes : array_like, shape (n+1, 3)
        Rod nodes (m).
    point : array_like, shape (3,)
        A point (m).
    """
    x = _check_nodes(nodes)
    p = _vec3(point, "point")
    d = np.diff(x, axis=0)
    dd = np.einsum("ij,ij->i", d, d)
    s = np.clip(np.einsum("ij,ij->i", p - x[:-1], d) / np.maximum(dd, 1e-300), 0.0, 1.0)
    nearest = x[:-1] + s[:, None] * d
    k = int(np.argmin(np.linalg.norm(nearest - p, axis=1)))
    lengths = np.sqrt(dd)
    return float(lengths[:k].sum() + s[k] * lengths[k])


def position_difference_pieces(nodes: ArrayLike, p_est: ArrayLike, p_act: ArrayLike) -> float:
    """Distance along the rod between two points, in pieces (mean piece length = 1).

    Both points are projected onto the polyline (:func:`arc_coordinate`).
    """
    x = _check_nodes(nodes)
    mean_len = float(np.linalg.norm(np.diff(x, axis=0), axis=1).mean())
    return abs(arc_coordinate(x, p_est) - arc_coordinate(x, p_act)) / mean_len


def tangential_split(f_est: ArrayLike, f_act: ArrayLike, tangent: ArrayLike) -> tuple[float, float]:
    """Force error split along and across a unit tangent.

    Parameters
    ----------
    f_est, f_act : array_like, shape (3,)
        Estimated and actual force (N).
    tangent : array_like, shape (3,)
        The rod's local tangent (normalised here).

    Returns
    -------
    along, across : float
        ``|d · t|`` and ``|d - (d · t) t|`` with ``d = f_est - f_act`` (N).
    """
    t = _vec3(tangent, "tangent")
    tn = float(np.linalg.norm(t))
    if not tn > 0:
        raise ValueError("tangent must be non-zero")
    t = t / tn
    d = _vec3(f_est, "f_est") - _vec3(f_act, "f_act")
    along = float(d @ t)
    return abs(along), float(np.linalg.norm(d - along * t))


# --- matching ---------------------------------------------------------------------------------


def section_distance(first: int, last: int, piece: int) -> int:
    """Pieces between a section ``first .. last`` (inclusive) and a piece (0 if on it)."""
    if piece < first:
        return first - piece
    if piece > last:
        return piece - last
    return 0


def match_sections(
    sections: Sequence[tuple[int, int]],
    true_pieces: Sequence[int],
    *,
    neighbour: int = 1,
    tie_cost: ArrayLike | None = None,
) -> list[tuple[int, int]]:
    """Match estimated sections one-to-one to true contacts.

    A section ``(first, last)`` is admissible for a true contact on piece ``p`` when
    ``section_distance(first, last, p) <= neighbour``.  The matching has the largest number of
    pairs; among those, the smallest total piece distance; then the smallest total
    ``tie_cost`` (e.g. relative force errors).

    Parameters
    ----------
    sections : sequence of (int, int)
        Inclusive piece ranges of the estimated sections.
    true_pieces : sequence of int
        Piece of each true contact.
    neighbour : int
        Admissible distance in pieces (>= 0); 1 = on the section or a neighbouring piece.
    tie_cost : array_like, shape (len(sections), len(true_pieces)), optional
        Non-negative secondary cost; values are clipped to [0, 1].

    Returns
    -------
    list of (section_index, true_index)
        Matched pairs, sorted by section index.
    """
    if neighbour < 0:
        raise ValueError(f"neighbour must be >= 0, got {neighbour}")
    ns, nt = len(sections), len(true_pieces)
    if ns == 0 or nt == 0:
        return []
    dist = np.array(
        [[section_distance(int(a), int(b), int(p)) for p in true_pieces] for a, b in sections],
        dtype=np.float64,
    )
    admissible = dist <= neighbour
    if not admissible.any():
        return []
    tie = np.zeros((ns, nt)) if tie_cost is None else np.asarray(tie_cost, dtype=np.float64)
    if tie.shape != (ns, nt):
        raise ValueError(f"tie_cost must have shape ({ns}, {nt}), got {tie.shape}")
    tie = np.clip(np.nan_to_num(tie, nan=1.0, posinf=1.0), 0.0, 1.0)
    # Lexicographic objective as one linear assignment: a pair is worth `big`, each piece of
    # distance costs `mid`, the tie cost is at most 1.  With at most k pairs, the secondary
    # costs sum to at most k (neighbour mid + 1) < big and the tie costs to k < mid.
    k = min(ns, nt)
    mid = float(k + 1)
    big = (k + 1) * (mid * neighbour + 1) + 1
    cost = np.where(admissible, -big + mid * dist + tie, 0.0)
    rows, cols = linear_sum_assignment(cost)
    pairs = [(int(r), int(c)) for r, c in zip(rows, cols, strict=True) if admissible[r, c]]
    return sorted(pairs)


# --- scores -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class DetectionCounts:
    """True positives, false positives and false negatives of a detection.

    ``precision = tp / (tp + fp)`` (1 when nothing was detected), ``recall = tp / (tp + fn)``
    (1 when there was nothing to detect), ``f1`` their harmonic mean (0 when both are 0).
    Sums of counts give micro-averaged scores over many frames.
    """

    tp: int = 0
    fp: int = 0
    fn: int = 0

    def __add__(self, other: DetectionCounts) -> DetectionCounts:
        return DetectionCounts(self.tp + other.tp, self.fp + other.fp, self.fn + other.fn)

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 1.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 1.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r > 0 else 0.0


@dataclass(frozen=True)
class TrueContact:
    """A ground-truth load on the rod.

    Attributes
    ----------
    piece : int
        Piece the load acts on.
    point : ndarray, shape (3,)
        Point of application (m).
    force : ndarray, shape (3,)
        Force on the rod (N).
    tangent : ndarray, shape (3,)
        Unit tangent of that piece in the true shape.
    """

    piece: int
    point: FloatArray
    force: FloatArray
    tangent: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "piece", int(self.piece))
        for name in ("point", "force", "tangent"):
            object.__setattr__(self, name, _vec3(getattr(self, name), name).copy())


def true_contacts(gt: Any) -> tuple[list[TrueContact], list[TrueContact]]:
    """The applied loads and the clamp reactions of a ground-truth record.

    Parameters
    ----------
    gt : GroundTruth or similar
        Any object with ``nodes`` (n+1, 3) m, ``load_pieces`` (K,), ``load_points`` (K, 3) m,
        ``load_forces`` (K, 3) N, ``clamp_pieces`` (C,) and ``clamp_forces`` (C, 3) N.

    Returns
    -------
    loads, clamps : list of TrueContact
        Clamp reactions act at their piece's centre.
    """
    nodes = np.asarray(gt.nodes, dtype=np.float64)
    e = np.diff(nodes, axis=0)
    t = e / np.linalg.norm(e, axis=1, keepdims=True)
    loads = [
        TrueContact(int(p), pt, f, t[int(p)])
        for p, pt, f in zip(
            np.atleast_1d(gt.load_pieces),
            np.reshape(gt.load_points, (-1, 3)),
            np.reshape(gt.load_forces, (-1, 3)),
            strict=True,
        )
    ]
    clamps = [
        TrueContact(int(c), 0.5 * (nodes[int(c)] + nodes[int(c) + 1]), f, t[int(c)])
        for c, f in zip(
            np.atleast_1d(gt.clamp_pieces), np.reshape(gt.clamp_forces, (-1, 3)), strict=True
        )
    ]
    return loads, clamps


@dataclass(frozen=True)
class ContactError:
    """Errors of one matched (estimated, true) contact pair.

    Attributes
    ----------
    relative : float
        Relative L2 force error (dimensionless).
    absolute : float
        ``|f_est - f_act|`` (N).
    angle_deg : float
        Angle between estimated and actual force (degrees).
    position_m : float
        ``|p_est - p_act|`` (m).
    position_pieces : float
        Distance along the rod between estimated and actual point (pieces).
    along, across : float
        Force error along / across the true local tangent (N).
    piece_offset : int
        Pieces between the estimated section and the true piece (0 = on it).
    """

    relative: float
    absolute: float
    angle_deg: float
    position_m: float
    position_pieces: float
    along: float
    across: float
    piece_offset: int


def contact_error(est: Contact, true: TrueContact, nodes: ArrayLike) -> ContactError:
    """Errors of an estimated contact against a true one on a rod with ``nodes`` (n+1, 3)."""
    along, across = tangential_split(est.force, true.force, true.tangent)
    return ContactError(
        relative=relative_force_error(est.force, true.force),
        absolute=force_error(est.force, true.force),
        angle_deg=angle_difference(est.force, true.force),
        position_m=position_difference(est.point, true.point),
        position_pieces=position_difference_pieces(nodes, est.point, true.point),
        along=along,
        across=across,
        piece_offset=section_distance(est.first_piece, est.last_piece, true.piece),
    )


@dataclass(frozen=True)
class FrameScore:
    """Scores of one estimate against the ground truth of one frame.

    Attributes
    ----------
    contacts : DetectionCounts
        External (non-clamp) contacts.
    clamps : DetectionCounts
        Clamp sections against the true clamps.
    errors : tuple of (ContactError or None)
        Per true contact, in the given order; None when missed.
    clamp_errors : tuple of (ContactError or None)
        Per true clamp.
    matches : tuple of (int, int)
        ``(estimated contact index in est.contacts, true contact index)``.
    """

    contacts: DetectionCounts
    clamps: DetectionCounts
    errors: tuple[ContactError | None, ...]
    clamp_errors: tuple[ContactError | None, ...] = field(default=())
    matches: tuple[tuple[int, int], ...] = field(default=())


def _match_group(
    est: Sequence[tuple[int, Contact]],
    truth: Sequence[TrueContact],
    nodes: FloatArray,
    neighbour: int,
) -> tuple[DetectionCounts, list[ContactError | None], list[tuple[int, int]]]:
    sections = [(c.first_piece, c.last_piece) for _, c in est]
    tie = np.array(
        [[relative_force_error(c.force, t.force) for t in truth] for _, c in est]
    ).reshape(len(est), len(truth))
    pairs = match_sections(sections, [t.piece for t in truth], neighbour=neighbour, tie_cost=tie)
    errors: list[ContactError | None] = [None] * len(truth)
    matches = []
    for si, ti in pairs:
        idx, c = est[si]
        errors[ti] = contact_error(c, truth[ti], nodes)
        matches.append((idx, ti))
    counts = DetectionCounts(tp=len(pairs), fp=len(est) - len(pairs), fn=len(truth) - len(pairs))
    return counts, errors, matches


def score_estimate(
    estimate: Estimate,
    truth: Sequence[TrueContact],
    nodes: ArrayLike,
    *,
    clamps: Sequence[TrueContact] = (),
    min_force: float = 0.0,
    neighbour: int = 1,
) -> FrameScore:
    """Score an estimate against the true contacts and clamps of one frame.

    Parameters
    ----------
    estimate : Estimate
        The estimate; a failed one (``success`` False) detects nothing.
    truth : sequence of TrueContact
        External loads.
    nodes : array_like, shape (n+1, 3)
        True node positions (m), for positions along the rod.
    clamps : sequence of TrueContact
        True clamps (piece, a point on it, reaction force).
    min_force : float
        Non-clamp sections with ``|force|`` below this (N) are not detections.
    neighbour : int
        Matching tolerance in pieces (see :func:`match_sections`).
    """
    x = _check_nodes(nodes)
    if min_force < 0:
        raise ValueError(f"min_force must be >= 0, got {min_force}")
    contacts = estimate.contacts if estimate.success else ()
    ext = [(i, c) for i, c in enumerate(contacts) if not c.clamp and c.magnitude >= min_force]
    clp = [(i, c) for i, c in enumerate(contacts) if c.clamp]
    counts, errors, m1 = _match_group(ext, truth, x, neighbour)
    ccounts, cerrors, m2 = _match_group(clp, clamps, x, neighbour)
    return FrameScore(
        contacts=counts,
        clamps=ccounts,
        errors=tuple(errors),
        clamp_errors=tuple(cerrors),
        matches=tuple(sorted(m1 + m2)),
    )


# --- the paper's table ------------------------------------------------------------------------


@dataclass(frozen=True)
class PaperRow:
    """One row of the paper's table for one frame, as labelled and as really computed.

    Attributes
    ----------
    relative : float
        Relative L2 error (dimensionless), as the column is labelled.
    absolute_n : float
        ``|f_est - f_act|`` (N): what the column "Relative L2 Err. (N)" most likely holds.
    angle_deg, angle_rad : float
        Angle difference in degrees (as labelled) and radians (as most likely computed).
    position_mm : float
        Position difference (mm).
    detected : bool
        Whether any non-clamp force was estimated (otherwise the errors are NaN).
    """

    relative: float
    absolute_n: float
    angle_deg: float
    angle_rad: float
    position_mm: float
    detected: bool


def paper_table_row(
    estimate: Estimate | Iterable[Contact], f_act: ArrayLike, p_act: ArrayLike
) -> PaperRow:
    """The paper's comparison: the largest-magnitude estimated force against the actual force.

    The paper's discussion: "we only compared the largest magnitude force with the actual force
    sensed"; clamp sections are excluded (they are not the sensed interaction).
    """
    fa, pa = _vec3(f_act, "f_act"), _vec3(p_act, "p_act")
    if isinstance(estimate, Estimate):
        cands = list(estimate.contacts) if estimate.success else []
    else:
        cands = list(estimate)
    cands = [c for c in cands if not c.clamp]
    if not cands:
        nan = math.nan
        return PaperRow(nan, nan, nan, nan, nan, False)
    best = max(cands, key=lambda c: c.magnitude)
    return PaperRow(
        relative=relative_force_error(best.force, fa),
        absolute_n=force_error(best.force, fa),
        angle_deg=angle_difference(best.force, fa),
        angle_rad=angle_difference(best.force, fa, degrees=False),
        position_mm=1e3 * position_difference(best.point, pa),
        detected=True,
    )


def time_summary(times_s: ArrayLike) -> dict[str, float]:
    """Time per frame: mean, median, 95th percentile and max (s) of per-frame times (s)."""
    t = np.asarray(times_s, dtype=np.float64).ravel()
    t = t[np.isfinite(t)]
    if t.size == 0:
        return {"mean": math.nan, "median": math.nan, "p95": math.nan, "max": math.nan, "count": 0}
    return {
        "mean": float(t.mean()),
        "median": float(np.median(t)),
        "p95": float(np.percentile(t, 95)),
        "max": float(t.max()),
        "count": int(t.size),
    }
