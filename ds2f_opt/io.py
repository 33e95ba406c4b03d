"""Measured shapes: point files, units, validation, resampling and smoothing.

The measured-shape pipeline (DESIGN.md sections 2 and 7)::

    pts = load_points("wire.csv", units="mm")       # (M, 3) in m; units converted here only
    nodes = resample(pts, n_pieces=32)              # (33, 3): 32 equal pieces, ends kept
    nodes = smooth(nodes, noise=1e-3, clamps=(0, 31))   # bending-energy fit, discrepancy rule
    est = ds2f_opt.estimate(ds2f_opt.Rod(nodes), material)

For a camera's points (any order, dense, several across the wire's width), one call orders
them along the wire, resamples and checks the units and size::

    nodes = prepare_points(cloud, 32, expected_length=0.5)   # (33, 3); order="auto"
    pts = order_points(cloud)                                 # only the ordering

Everything returned is SI (m).  Unit conversion happens only in :func:`load_points` and
:func:`save_points` (the file boundary).

Smoothers (:func:`smooth`):

``"bending"`` (default)
    Penalised least squares: minimise ``Σ_k |x_k - y_k|² + λ Σ_j |x_{j+1} - 2 x_j + x_{j-1}|²``
    over the free nodes, the nodes of clamped pieces held at their measured positions.  The
    penalty is the small-angle discrete bending energy of a rod of equal pieces
    (``E ≈ EI/(2ℓ³) Σ_j |Δ²x_j|²``, since the turning angle is ``φ_j ≈ |Δ²x_j|/ℓ``), so the fit
    trades data misfit against elastic energy; free ends get zero curvature, like a free rod
    end.  ``λ`` is chosen by the discrepancy rule: the mean squared node displacement equals the
    noise variance ``σ²`` per coordinate.  DESIGN.md section 7 measured this as the most robust
    smoother (a GCV-tuned spline under-smoothed; not fixing clamp nodes bends the shape wrongly
    next to them).

``"energy"``
    The paper's smoothing ("Physical Experiments"): relax the rod towards lower elastic energy
    step by step and stop when ``J = E_decrease - m_p · p_smooth`` stops increasing, with
    ``E_decrease`` the drop of the DER bending energy (J) and ``p_smooth = Σ_k |x_k - y_k|`` the
    total node displacement (m); ``m_p`` is a force (N).  The paper time-stepped MuJoCo's DER
    model; here the relaxation is implicit gradient flow of the bending energy above (clamp
    nodes fixed), which needs no simulator.

``"none"``
    Return the nodes unchanged.
"""

from __future__ import annotations

import csv
import json
import math
import warnings
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from ._jit import kernel
from .elastic import der_energy
from .rod import FloatArray, Material

__all__ = [
    "MAX_COORDINATE",
    "MAX_NODES",
    "ORDERS",
    "PLAUSIBLE_LENGTH",
    "SMOOTHERS",
    "UNITS",
    "PointsWarning",
    "SmoothResult",
    "estimate_noise",
    "load_points",
    "order_points",
    "prepare_points",
    "resample",
    "save_points",
    "smooth",
    "smooth_bending",
    "smooth_energy",
    "validate_points",
]

#: Length units accepted at the file boundary and their size in m.
UNITS: dict[str, float] = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
#: Smoothing methods of :func:`smooth`.
SMOOTHERS: tuple[str, ...] = ("bending", "energy", "none")
#: Coordinates beyond this (m) are rejected as absurd (a wire far from its camera or
#: millimetres read as metres).
MAX_COORDINATE = 100.0
#: A shape smaller than this (m) is rejected as absurd (metres read as kilometres, or one point).
MIN_EXTENT = 1e-5
#: Consecutive points closer than this fraction of the median spacing are duplicates.
_DUPLICATE_RTOL = 1e-9
#: Keys tried, in order, to find the points in an ``.npz`` or JSON object.
_POINT_KEYS = ("points", "nodes", "positions")


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------
def _unit_scale(units: str) -> float:
    if units not in UNITS:
        raise ValueError(f"units must be one of {sorted(UNITS)}, got {units!r}")
    return UNITS[units]


def _read_csv(path: Path) -> np.ndarray:
    text = path.read_text()
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ValueError(f"{path}: no data rows (expected rows of x, y, z)")
    delim = "," if "," in lines[0] else None
    rows = [[c.strip() for c in (next(csv.reader([ln])) if delim else ln.split())] for ln in lines]
    header: list[str] | None = None

    def _is_number(s: str) -> bool:
        try:
            float(s)
        except ValueError:
            return False
        return True

    if not all(_is_number(c) for c in rows[0]):
        header = [c.lower() for c in rows[0]]
        rows = rows[1:]
    if not rows:
        raise ValueError(f"{path}: no data rows after the header")
    widths = {len(r) for r in rows}
    if len(widths) != 1:
        raise ValueError(f"{path}: rows have different numbers of columns {sorted(widths)}")
    try:
        data = np.array([[float(c) for c in r] for r in rows], dtype=np.float64)
    except ValueError as exc:
        raise ValueError(f"{path}: non-numeric value in the data ({exc})") from exc
    ncol = data.shape[1]
    if ncol == 3:
        return data
    if ncol == 4 and header is not None and header[0] in ("frame", "t", "time", "step"):
        frames = data[:, 0]
        order = list(dict.fromkeys(frames.tolist()))
        groups = [data[frames == f, 1:] for f in order]
        sizes = {g.shape[0] for g in groups}
        if len(sizes) != 1:
            raise ValueError(
                f"{path}: every frame must have the same number of points, got {sorted(sizes)}"
            )
        return np.stack(groups)
    raise ValueError(
        f"{path}: expected 3 columns (x, y, z), or 4 with a header 'frame,x,y,z', "
        f"got {ncol} columns"
    )


def _pick(mapping: Any, path: Path, key: str | None) -> Any:
    keys = list(mapping.keys())
    if key is not None:
        if key not in keys:
            raise ValueError(f"{path}: no array {key!r}; it holds {keys}")
        return mapping[key]
    for k in _POINT_KEYS:
        if k in keys:
            return mapping[k]
    if len(keys) == 1:
        return mapping[keys[0]]
    raise ValueError(
        f"{path}: cannot tell which array holds the points; expected one of "
        f"{list(_POINT_KEYS)}, found {keys}"
    )


def load_points(
    path: str | Path, *, units: str = "m", key: str | None = None, ordered: bool = True
) -> FloatArray:
    """Read an ordered list of 3D points (or a sequence of them) from a file.

    Parameters
    ----------
    path : str or Path
        ``.npy`` (array ``(M, 3)`` or ``(T, M, 3)``), ``.npz`` (array ``points``, ``nodes`` or
        ``positions``, or its only array), ``.csv``/``.txt`` (columns ``x, y, z``, optional
        header, ``#`` comments; or ``frame, x, y, z`` with that header for a sequence) or
        ``.json`` (a list of ``[x, y, z]``, a list of such lists, or an object with key
        ``points``/``nodes``/``positions``).
    units : {"m", "cm", "mm"}
        Length unit of the file; the result is converted to m.
    key : str, optional
        Array name in an ``.npz`` or key in a JSON object.
    ordered : bool
        ``True``: an ordered point list (repeated consecutive rows are an error).  ``False``:
        a point cloud in any order for :func:`prepare_points` / :func:`order_points`
        (repeated rows allowed; they merge them).

    Returns
    -------
    ndarray, shape (M, 3) or (T, M, 3)
        Points in m, validated by :func:`validate_points` (without the repeated-row check
        when ``ordered`` is false).

    Raises
    ------
    FileNotFoundError
        If the file does not exist.
    ValueError
        On an unknown suffix or unit, unreadable content or invalid points.
    """
    scale = _unit_scale(units)
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such file: {p}")
    if p.is_dir():
        raise ValueError(f"{p} is a directory, expected a point file")
    suffix = p.suffix.lower()
    try:
        if suffix == ".npy":
            raw = np.load(p, allow_pickle=False)
        elif suffix == ".npz":
            with np.load(p, allow_pickle=False) as z:
                raw = np.asarray(_pick(z, p, key))
        elif suffix in (".csv", ".txt"):
            raw = _read_csv(p)
        elif suffix == ".json":
            obj = json.loads(p.read_text())
            if isinstance(obj, dict):
                obj = _pick(obj, p, key)
            raw = obj
        else:
            raise ValueError(
                f"{p}: unknown file type {suffix!r}; expected .npy, .npz, .csv, .txt or .json"
            )
    except (OSError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(f"{p}: cannot read as {suffix} ({exc})") from exc
    except ValueError as exc:  # includes JSONDecodeError and UnicodeDecodeError
        if str(exc).startswith(str(p)):
            raise
        raise ValueError(f"{p}: cannot read as {suffix} ({exc})") from exc
    try:
        arr = np.array(raw, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{p}: points must be numbers in rows of x, y, z ({exc})") from exc
    try:
        if ordered or arr.ndim not in (2, 3):
            return validate_points(arr * scale, name=str(p))
        out = arr * scale
        for t, frame in enumerate(out if out.ndim == 3 else out[None]):
            _check_frame(frame, f"{p} frame {t}" if out.ndim == 3 else str(p), 4, consecutive=False)
        if out.ndim == 3 and out.shape[0] == 0:
            raise ValueError(f"{p}: empty sequence, expected shape (T, M, 3) with T >= 1")
        return out
    except ValueError as exc:
        hint = ""
        if units == "m" and "absurd" in str(exc):
            hint = " (is the file in mm? pass units='mm' / --units mm)"
        raise ValueError(f"{exc}{hint}") from exc


def save_points(path: str | Path, points: ArrayLike, *, units: str = "m") -> Path:
    """Write points (m) to a file in the given unit; the format follows the suffix.

    Parameters
    ----------
    path : str or Path
        ``.npy``, ``.npz`` (array ``points``), ``.csv`` (header ``x,y,z``, or ``frame,x,y,z`` for
        a sequence) or ``.json`` (``{"units": ..., "points": [...]}``).
    points : array_like, shape (M, 3) or (T, M, 3)
        Points in m.
    units : {"m", "cm", "mm"}

    Returns
    -------
    Path
    """
    scale = _unit_scale(units)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim not in (2, 3) or pts.shape[-1] != 3:
        raise ValueError(f"points must have shape (M, 3) or (T, M, 3), got {pts.shape}")
    out = pts / scale
    p = Path(path)
    suffix = p.suffix.lower()
    if p.parent and not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".npy":
        np.save(p, out)
    elif suffix == ".npz":
        np.savez(p, points=out)
    elif suffix in (".csv", ".txt"):
        with p.open("w") as fh:
            if out.ndim == 2:
                fh.write("x,y,z\n")
                for row in out:
                    fh.write(",".join(repr(float(v)) for v in row) + "\n")
            else:
                fh.write("frame,x,y,z\n")
                for t, frame in enumerate(out):
                    for row in frame:
                        fh.write(f"{t}," + ",".join(repr(float(v)) for v in row) + "\n")
    elif suffix == ".json":
        p.write_text(json.dumps({"units": units, "points": out.tolist()}))
    else:
        raise ValueError(f"{p}: unknown file type {suffix!r}; expected .npy, .npz, .csv or .json")
    return p


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------
def _row_norms(d: FloatArray) -> FloatArray:
    """Euclidean norms of the rows of ``d`` (K, 3); equal to ``np.linalg.norm(d, axis=1)``.

    Column by column: numpy's reductions over a short last axis cost ~20× more.
    """
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return np.sqrt(x * x + y * y + z * z)


def _extent(arr: FloatArray) -> float:
    """Diagonal of the axis-aligned bounding box of points (M, 3), m."""
    span = [float(arr[:, k].max() - arr[:, k].min()) for k in range(3)]
    return math.sqrt(span[0] ** 2 + span[1] ** 2 + span[2] ** 2)


def _rows(idx: np.ndarray, limit: int = 5) -> str:
    items = [str(int(i)) for i in idx[:limit]]
    more = f" and {len(idx) - limit} more" if len(idx) > limit else ""
    return ", ".join(items) + more


def validate_points(points: ArrayLike, *, name: str = "points", min_points: int = 4) -> FloatArray:
    """Check an ordered point list (m) and return it as a float array.

    Parameters
    ----------
    points : array_like, shape (M, 3) or (T, M, 3)
        Points in m; a sequence is checked frame by frame.
    name : str
        Used in error messages (e.g. the file name).
    min_points : int
        Fewest points accepted (4 = the 3 pieces a rod needs).

    Returns
    -------
    ndarray, shape (M, 3) or (T, M, 3)

    Raises
    ------
    ValueError
        Wrong shape or number of columns, NaN/inf rows, fewer than ``min_points`` points,
        duplicated consecutive points, or absurd values (a coordinate beyond
        :data:`MAX_COORDINATE` m, or a shape smaller than :data:`MIN_EXTENT` m).
    """
    try:
        arr = np.array(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: points must be numeric rows of x, y, z ({exc})") from exc
    if arr.ndim == 3:
        if arr.shape[0] == 0:
            raise ValueError(f"{name}: empty sequence, expected shape (T, M, 3) with T >= 1")
        for t in range(arr.shape[0]):
            validate_points(arr[t], name=f"{name} frame {t}", min_points=min_points)
        return arr
    return _check_frame(arr, name, min_points, consecutive=True)


def _check_frame(arr: FloatArray, name: str, min_points: int, *, consecutive: bool) -> FloatArray:
    """:func:`validate_points` on one frame (M, 3); ``consecutive``: reject repeated rows."""
    if arr.ndim != 2 or arr.shape[-1] != 3:
        cols = arr.shape[-1] if arr.ndim >= 1 else 0
        raise ValueError(
            f"{name}: expected points of shape (M, 3) (columns x, y, z) or (T, M, 3), "
            f"got shape {arr.shape} ({cols} columns)"
        )
    if not np.isfinite(arr).all():
        bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
        raise ValueError(f"{name}: NaN or inf in row(s) {_rows(bad)} of {arr.shape[0]}")
    if arr.shape[0] < min_points:
        raise ValueError(
            f"{name}: too few points: need at least {min_points} (a rod has >= 3 pieces), "
            f"got {arr.shape[0]}"
        )
    big = float(np.abs(arr).max())
    if big > MAX_COORDINATE:
        raise ValueError(f"{name}: absurd coordinate {big:.4g} m (limit {MAX_COORDINATE:g} m)")
    extent = _extent(arr)
    if extent < MIN_EXTENT:
        raise ValueError(
            f"{name}: absurd shape size {extent:.3g} m (at least {MIN_EXTENT:g} m expected)"
        )
    if not consecutive:
        return arr
    steps = _row_norms(arr[1:] - arr[:-1])
    dup = np.flatnonzero(steps <= _DUPLICATE_RTOL * extent)
    if dup.size:
        raise ValueError(
            f"{name}: duplicated consecutive points at row(s) {_rows(dup + 1)} "
            "(remove repeated rows)"
        )
    return arr


# --------------------------------------------------------------------------------------------
# Resampling
# --------------------------------------------------------------------------------------------
#: The walk skips the segments that end before this fraction of a chord along the arc from the
#: current node (no point of them is a chord away: a chord is never longer than its arc); the
#: margin below 1 absorbs the rounding of the cumulative arc lengths.
_SKIP_FRACTION = 1.0 - 1e-6


@kernel
def _walk(points: FloatArray, cum: FloatArray, chord: float, n: int, out: FloatArray) -> float:
    """Step ``n`` times along the polyline with chord ``chord``; nodes into ``out``.

    Each step goes to the first point further along the polyline at distance ``chord`` from
    the current node: the first root of ``|a + u d - p| = chord`` beyond the current position,
    segment by segment.  Segments that end less than a chord along the arc from the node are
    skipped by a binary search over ``cum`` (the arc from ``p`` to any of their points is
    shorter than a chord, so none of them is a chord away), which makes one walk
    ``O(n log M)`` on any smooth polyline instead of ``O(M)``.

    Parameters
    ----------
    points : ndarray, shape (M, 3)
        Ordered points, m.
    cum : ndarray, shape (M,)
        Cumulative arc length at the points, m (``cum[0] = 0``).
    chord : float
        Chord length, m.
    n : int
        Number of steps.
    out : ndarray, shape (n + 1, 3)
        Receives the nodes (``out[0] = points[0]``); rows after a failed step are undefined.

    Returns
    -------
    float
        The arc position after ``n`` steps minus the total arc length, m (``+inf`` if the
        polyline ends first).
    """
    m = points.shape[0] - 1
    for c in range(3):
        out[0, c] = points[0, c]
    seg = 0
    u0 = 0.0  # current position: segment index and parameter in it
    s_p = 0.0  # its arc position
    c2 = chord * chord
    for k in range(1, n + 1):
        # First segment that ends at least a chord (less the margin) along the arc.
        target = s_p + _SKIP_FRACTION * chord
        lo, hi = seg + 1, m
        if cum[m] < target:
            lo = m
        while lo < hi:
            mid = (lo + hi) // 2
            if cum[mid] >= target:
                hi = mid
            else:
                lo = mid + 1
        if lo - 1 > seg:
            seg = lo - 1
            u0 = 0.0
        px, py, pz = out[k - 1, 0], out[k - 1, 1], out[k - 1, 2]
        found = False
        while seg < m:
            ax, ay, az = points[seg, 0], points[seg, 1], points[seg, 2]
            dx = points[seg + 1, 0] - ax
            dy = points[seg + 1, 1] - ay
            dz = points[seg + 1, 2] - az
            wx, wy, wz = ax - px, ay - py, az - pz
            aa = dx * dx + dy * dy + dz * dz
            bb = 2.0 * (dx * wx + dy * wy + dz * wz)
            cc = (wx * wx + wy * wy + wz * wz) - c2
            disc = bb * bb - 4.0 * aa * cc
            if disc >= 0.0:
                sq = math.sqrt(disc)
                for r in range(2):
                    u = (-bb - sq) / (2.0 * aa) if r == 0 else (-bb + sq) / (2.0 * aa)
                    # A node exactly on a vertex must not fall between the end of this
                    # segment (u = 1 + rounding) and the start of the next (u = 0 - rounding).
                    if u > u0 + 1e-15 and u <= 1.0 + 1e-12:
                        u = min(u, 1.0)
                        out[k, 0] = ax + u * dx
                        out[k, 1] = ay + u * dy
                        out[k, 2] = az + u * dz
                        u0 = u
                        found = True
                        break
            if found:
                break
            seg += 1
            u0 = 0.0
        if not found:
            return math.inf
        s_p = cum[seg] + u0 * (cum[seg + 1] - cum[seg])
    return s_p - cum[m]


@kernel
def _equal_chords(points: FloatArray, cum: FloatArray, n: int, out: FloatArray) -> bool:
    """Bisection on the chord so that ``n`` steps of :func:`_walk` end on the last point.

    Fills ``out`` (n + 1, 3) with the nodes of the longest chord tried that does not overshoot
    (the last node then set to the last point); returns ``False`` if no chord tried fits.
    """
    total = cum[cum.shape[0] - 1]
    lo = 0.0
    hi = total / n  # n chords of length arc/n cover at least the whole arc
    found = False
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if _walk(points, cum, mid, n, out) >= 0.0:
            hi = mid
        else:
            lo = mid
            found = True
        if hi - lo <= 1e-12 * total:
            break
    if found:
        _walk(points, cum, lo, n, out)
        m = points.shape[0] - 1
        for c in range(3):
            out[n, c] = points[m, c]
    return found


def _check_pieces(n_pieces: Any) -> int:
    try:
        is_int = not isinstance(n_pieces, bool) and int(n_pieces) == n_pieces
    except (TypeError, ValueError, OverflowError):
        is_int = False
    if not is_int:
        raise ValueError(f"n_pieces must be an integer >= 3, got {n_pieces!r}")
    n = int(n_pieces)
    if n < 3:
        raise ValueError(f"n_pieces must be an integer >= 3, got {n}")
    return n


def resample(points: ArrayLike, n_pieces: int) -> FloatArray:
    """Nodes of ``n_pieces`` equal pieces along an ordered polyline, its end points kept.

    The chord length ``L`` is found by bisection so that walking from the first point, each
    node the first point further along the polyline at distance ``L`` from the previous one,
    lands the last node on the last point.  Every piece then has length ``L`` (equal chords,
    not equal arcs), the convention of the rod model.

    Each walk is compiled (numba, :mod:`ds2f_opt._jit`) and skips the segments closer than a
    chord along the arc by a binary search, so a walk costs ``O(n log M)`` and the whole
    resampling ``O(M)`` (the arc lengths and the checks) plus ``O(n log M)`` per bisection
    step (about 40); memory is ``O(M + n)``.  Measured (``benchmarks/bench_points.py``):
    see docs/api.md.

    Parameters
    ----------
    points : array_like, shape (M, 3)
        Ordered points in m, ``M >= 2``, no duplicated consecutive points (an unordered or
        dense cloud: :func:`order_points` or :func:`prepare_points` first).
    n_pieces : int
        Number of pieces ``n >= 3``.

    Returns
    -------
    ndarray, shape (n_pieces + 1, 3)
        Nodes in m; ``nodes[0] = points[0]`` and ``nodes[-1] = points[-1]`` exactly.
    """
    n = _check_pieces(n_pieces)
    pts = validate_points(points, name="points", min_points=2)
    if pts.ndim != 2:
        raise ValueError(f"resample takes one shape (M, 3), got {pts.shape}")
    pts = np.ascontiguousarray(pts)
    cum = np.empty(pts.shape[0])
    cum[0] = 0.0
    np.cumsum(_row_norms(pts[1:] - pts[:-1]), out=cum[1:])
    nodes = np.empty((n + 1, 3))
    if not _equal_chords(pts, cum, n, nodes):
        raise ValueError("resample failed: the polyline folds too tightly for equal chords")
    return nodes


# --------------------------------------------------------------------------------------------
# Point clouds: ordering along the wire, plausibility, the camera pipeline
# --------------------------------------------------------------------------------------------
#: Orderings of :func:`prepare_points`.
ORDERS: tuple[str, ...] = ("auto", "given", "sort")
#: Without an expected length, a wire measuring outside this range (m) draws a
#: :class:`PointsWarning` (a file in m read as mm is 1000 times too small).
PLAUSIBLE_LENGTH: tuple[float, float] = (0.01, 10.0)
#: Most nodes :func:`prepare_points` returns without resampling (``n_pieces=None``).
MAX_NODES = 1001
#: Neighbours per point in the graph of :func:`order_points`.
_NEIGHBOURS = 8
#: Default largest gap: this many times the typical spacing (the 90th percentile of the
#: distance to the second nearest neighbour).
_GAP_SPACINGS = 10.0
#: Default branch tolerance: this many times the median distance to the longest path ...
_BRANCH_WIDTHS = 8.0
#: ... and at least this many typical spacings.
_BRANCH_SPACINGS = 5.0
#: Averaging bins are this many times the median distance of the points to the centreline
#: (the first ones this many times their median distance to the longest path).
_BIN_WIDTHS = 4.0
_FIRST_BIN_WIDTHS = 8.0
#: Projections onto the centreline and averaging, each on the previous centreline.
_PASSES = 2
#: Bins at each end of the centreline replaced by a straight line fit.
_END_BINS = 2
#: A loop: neighbours (closer than the gap) this many branch tolerances apart along the wire.
_LOOP_BRANCHES = 4.0
#: Order defects: a step passing another point closer than this fraction of its half length
#: to its midpoint ...
_JUMP_FRACTION = 0.7
#: ... or two consecutive steps turning by more than 120 degrees.
_BACKTRACK_COS = -0.5


class PointsWarning(UserWarning):
    """Points accepted but doubtful: outliers dropped, an implausible length, or
    ``order="given"`` points that look out of order."""


def _xyz(p: FloatArray) -> str:
    return "(" + ", ".join(f"{float(v):.4g}" for v in p) + ") m"


def _unique_rows(arr: FloatArray) -> FloatArray:
    """The distinct rows of ``arr`` (M, 3), first occurrences, in input order."""
    by = np.lexsort((arr[:, 2], arr[:, 1], arr[:, 0]))  # stable: first occurrences first
    q = arr[by]
    same = (q[1:, 0] == q[:-1, 0]) & (q[1:, 1] == q[:-1, 1]) & (q[1:, 2] == q[:-1, 2])
    if not same.any():
        return arr
    keep = np.ones(arr.shape[0], dtype=bool)
    keep[by[1:][same]] = False
    return arr[keep]


def _neighbours(pts: FloatArray, k: int) -> tuple[FloatArray, np.ndarray]:
    """Distances (M, k) and indices (M, k) of each point's ``k`` nearest other points.

    The points are queried in the tree's own (spatially sorted) order, which is ~1.5 x faster
    on a shuffled cloud than the input order.
    """
    tree = cKDTree(pts)
    order = tree.indices
    d, j = tree.query(pts[order], k=k + 1)
    dist = np.empty((pts.shape[0], k))
    nbr = np.empty((pts.shape[0], k), dtype=np.int64)
    # Column 0 is the point itself (the rows are distinct).
    dist[order], nbr[order] = d[:, 1:], j[:, 1:]
    return dist, nbr


def _positive(value: Any, what: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a positive number (m), got {value!r}") from exc
    if not (math.isfinite(v) and v > 0):
        raise ValueError(f"{what} must be a positive number (m), got {value!r}")
    return v


def _connect(
    pts: FloatArray, graph: sp.csr_matrix, gap: float, spacing: float, min_cluster: int, name: str
) -> tuple[sp.csr_matrix, np.ndarray]:
    """Join the neighbour graph's components closer than ``gap``; keep the largest.

    Returns the graph (with the joining edges) and a mask of the points kept.  Components
    farther than ``gap`` from the largest one are outliers when smaller than ``min_cluster``
    (dropped with a :class:`PointsWarning`) and a gap in the wire otherwise (ValueError).
    """
    m = pts.shape[0]
    ncomp, labels = csgraph.connected_components(graph, directed=False)
    while ncomp > 1:
        giant = int(np.argmax(np.bincount(labels)))
        inside = np.flatnonzero(labels == giant)
        outside = np.flatnonzero(labels != giant)
        d, j = cKDTree(pts[inside]).query(pts[outside], k=1, distance_upper_bound=gap)
        close = np.isfinite(d)
        if not close.any():
            break
        # The closest point of each component within reach joins it to the largest.
        lab, dc, oc, jc = labels[outside][close], d[close], outside[close], j[close]
        by = np.lexsort((dc, lab))
        first = by[np.r_[True, lab[by][1:] != lab[by][:-1]]]
        extra = sp.csr_matrix((dc[first], (oc[first], inside[jc[first]])), shape=(m, m))
        graph = (graph + extra).tocsr()
        ncomp, labels = csgraph.connected_components(graph, directed=False)
    sizes = np.bincount(labels)
    giant = int(np.argmax(sizes))
    keep = labels == giant
    if ncomp == 1:
        return graph, keep
    big = [c for c in range(ncomp) if c != giant and sizes[c] >= min_cluster]
    if big:
        c = max(big, key=lambda c: sizes[c])
        part = np.flatnonzero(labels == c)
        d, j = cKDTree(pts[keep]).query(pts[part], k=1)
        i = int(np.argmin(d))
        raise ValueError(
            f"{name}: the points leave a gap of {float(d[i]):.3g} m between "
            f"{_xyz(pts[keep][j[i]])} and {_xyz(pts[part[i]])} ({int(sizes[c])} points beyond "
            f"it; at most {gap:.3g} m allowed, {_GAP_SPACINGS:g} x the typical spacing "
            f"{spacing:.3g} m): the wire is not seen whole (pass max_gap= to bridge it)"
        )
    dropped = np.flatnonzero(~keep)
    warnings.warn(
        f"{name}: dropped {dropped.size} outlier point(s) in {ncomp - 1} cluster(s) of fewer "
        f"than {min_cluster} points farther than {gap:.3g} m from the wire (first at "
        f"{_xyz(pts[dropped[0]])})",
        PointsWarning,
        stacklevel=3,
    )
    return graph, keep


def _longest_path(tree: sp.csr_matrix) -> np.ndarray:
    """Node indices of the longest path (by length) of a tree (its diameter), end to end."""
    d0 = csgraph.dijkstra(tree, directed=False, indices=0)
    a = int(np.argmax(d0))
    da, pred = csgraph.dijkstra(tree, directed=False, indices=a, return_predecessors=True)
    b = int(np.argmax(da))
    path = [b]
    while path[-1] != a:
        path.append(int(pred[path[-1]]))
    return np.asarray(path[::-1], dtype=np.int64)


def _arc(line: FloatArray) -> FloatArray:
    """Cumulative arc length (K,) at the vertices of a polyline (K, 3), m."""
    cum = np.empty(line.shape[0])
    cum[0] = 0.0
    np.cumsum(_row_norms(line[1:] - line[:-1]), out=cum[1:])
    return cum


def _project(pts: FloatArray, line: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Arc position (M,) and distance (M,) of points (M, 3) projected onto a polyline (K, 3).

    Each point goes to the nearer of the two segments at its nearest vertex; beyond the
    polyline's ends it projects onto the extended end segments (arc positions below 0 or past
    the total length).
    """
    k = line.shape[0]
    cum = _arc(line)
    e = line[1:] - line[:-1]
    ell = _row_norms(e)
    _, v = cKDTree(line).query(pts, k=1)
    best_s = np.empty(pts.shape[0])
    best_r = np.full(pts.shape[0], np.inf)
    for seg in (np.clip(v - 1, 0, k - 2), np.clip(v, 0, k - 2)):
        w = pts - line[seg]
        t = np.einsum("ij,ij->i", w, e[seg]) / (ell[seg] * ell[seg])
        t = np.clip(t, np.where(seg == 0, -np.inf, 0.0), np.where(seg == k - 2, np.inf, 1.0))
        r = _row_norms(w - t[:, None] * e[seg])
        better = r < best_r
        best_r = np.where(better, r, best_r)
        best_s = np.where(better, cum[seg] + t * ell[seg], best_s)
    return best_s, best_r


@dataclass(frozen=True, eq=False)
class _Bins:
    """Points averaged in bins along the wire."""

    #: (K, 3) mean of each non-empty bin, in order along the wire, m.
    means: FloatArray
    #: (M,) index into ``means`` of each point's bin.
    of_point: np.ndarray


def _bin(pts: FloatArray, s: FloatArray, width: float) -> _Bins:
    """Average the points in equal bins of about ``width`` (m) of arc position ``s``.

    The bins split ``[min s, max s]`` into a whole number of equal bins, so that the end bins
    are full length (a short end bin of a few stray points would tilt the end).
    """
    s0 = float(s.min())
    span = float(s.max()) - s0
    count_bins = max(1, round(span / width))
    scale = count_bins / span if span > 0 else 0.0
    key = np.minimum(np.floor((s - s0) * scale), count_bins - 1).astype(np.int64)
    if count_bins <= 4 * s.size:
        count = np.bincount(key, minlength=count_bins)
        inv = (np.cumsum(count > 0) - 1)[key]
        count = count[count > 0]
    else:  # tiny bins (a thin, noise-free list): sort instead of counting
        _, inv, count = np.unique(key, return_inverse=True, return_counts=True)
        inv = inv.ravel()
    means = np.empty((count.size, 3))
    for c in range(3):
        means[:, c] = np.bincount(inv, weights=pts[:, c], minlength=count.size) / count
    return _Bins(means, inv)


def _centreline(pts: FloatArray, bins: _Bins) -> FloatArray:
    """The bin means with each end's first :data:`_END_BINS` bins replaced by a line fit.

    A bin mean at an end sits about half a bin inside the wire, and a few stray points can
    tilt the last segment.  The points of the end bins get a straight line (their mean and
    principal axis); the end lies on it at ``√3`` standard deviations of the points' positions
    along it from their mean (the end of a uniform spread), but never beyond the outermost
    point.  With fewer than 3 points in the end bins (a thin list) the means stay.

    Returns
    -------
    ndarray, shape (K', 3)
        The centreline, end to end, m.
    """
    means = bins.means
    k = means.shape[0]
    if k <= 2 * _END_BINS + 1:
        return means
    head: list[FloatArray] = []
    tail: list[FloatArray] = []
    lo, hi = 0, k
    for end in (0, 1):
        inner = means[_END_BINS] if end == 0 else means[k - 1 - _END_BINS]
        sel = bins.of_point < _END_BINS if end == 0 else bins.of_point >= k - _END_BINS
        x = pts[sel]
        if x.shape[0] < 3:
            continue
        c = x.mean(axis=0)
        y = x - c
        u = np.linalg.eigh(y.T @ y)[1][:, -1]
        if float(u @ (c - inner)) < 0.0:
            u = -u  # outwards
        tau = y @ u
        reach = min(float(tau.max()), math.sqrt(3.0) * float(tau.std()))
        pair = [c + reach * u, c]
        if end == 0:
            head, lo = pair, _END_BINS
        else:
            tail, hi = pair[::-1], k - _END_BINS
    return np.concatenate([np.reshape(head, (-1, 3)), means[lo:hi], np.reshape(tail, (-1, 3))])


def _check_loops(
    pts: FloatArray,
    s: FloatArray,
    rows: np.ndarray,
    cols: np.ndarray,
    w: FloatArray,
    tol: float,
    length: float,
    name: str,
) -> None:
    """ValueError if neighbours ``rows[e]``, ``cols[e]`` (distance ``w[e]``) are far apart
    along the wire (arc positions ``s``): a closed loop or a self-crossing."""
    apart = np.abs(s[rows] - s[cols]) - w
    if not apart.size or float(apart.max()) <= tol:
        return
    e = int(np.argmax(apart))
    i, j = int(rows[e]), int(cols[e])
    lo, hi = sorted((max(float(s[i]), 0.0), max(float(s[j]), 0.0)))
    raise ValueError(
        f"{name}: the points loop back: the wire comes within {float(w[e]):.3g} m of itself at "
        f"{_xyz(pts[i])}, {lo:.3f} m and {hi:.3f} m along its {length:.3f} m (more than "
        f"{tol:.3g} m apart along it): a closed loop or a self-crossing cannot be ordered from "
        f"the points alone (rows already in order: order='given')"
    )


def order_points(
    points: ArrayLike,
    *,
    start: ArrayLike | None = None,
    max_gap: float | None = None,
    branch_tolerance: float | None = None,
    bin_width: float | None = None,
    min_cluster: int | None = None,
    name: str = "points",
) -> FloatArray:
    """Order an unordered or dense point set along the wire, from one end to the other.

    For a depth camera's points on a wire (any order, jitter, several points across the
    wire's width) or an ordered list with swapped or shuffled rows.  The result is an
    ordered polyline for :func:`resample`.

    Algorithm:

    1. Graph: each distinct point joined to its 8 nearest neighbours (``cKDTree``) closer
       than ``max_gap``; components closer than ``max_gap`` are joined by their nearest pair.
       What stays farther is a gap (ValueError), or outliers when smaller than
       ``min_cluster`` (dropped, :class:`PointsWarning`).
    2. Order: the graph's minimum spanning tree (``scipy.sparse.csgraph``) and its longest
       path (two Dijkstra passes), the wire's first guess from end to end.
    3. Branches: a point farther than ``branch_tolerance`` from that path (a Y, a second
       wire, clutter) is a ValueError.
    4. Averaging: the points are averaged in bins of their distance in the graph from the
       path's first end (bins of 8 median distances to the path, at least 4 bins; not the
       path's own arc, which folds back where the path zigzags across a thick cloud), then
       twice projected onto the centreline so found and averaged in bins of ``bin_width``
       along it (a cloud across the wire's width becomes its centreline; on a thin,
       noise-free list every bin holds one point: returned unchanged).  The two end bins at
       each end become a straight line fit reaching the cloud's end (:func:`_centreline`).
    5. Loops: two neighbouring points (closer than ``max_gap``) far apart along the wire
       (more than 4 branch tolerances) mean a closed loop or a self-crossing: ValueError.

    The end nearest ``start`` comes first (default: the first input point; for a shuffled
    cloud that is any point, so pass ``start``, e.g. the clamp's position, or the previous
    frame's first node, for a fixed direction).

    The centreline is that of the points seen: a camera that sees one side of a wire of
    radius ``r`` (a half-shell of points) puts it about ``2r/π`` towards the camera
    (1.9 mm for ``r`` = 3 mm).  Measured on a 0.51 m wire with 32 pieces and jitter
    σ = 0.5 mm (``tests/test_io_points.py``): 10,000 points within a 1 mm radius, shuffled,
    give nodes within 0.15–0.35 mm of the exact ones; 200 points one across the wire (not
    averaged) rms 0.65 mm.

    Parameters
    ----------
    points : array_like, shape (M, 3)
        Points in m, any order, ``M >= 4``; repeated rows are merged.
    start : array_like, shape (3,), optional
        A point (m) near the end that should come first.
    max_gap : float, optional
        Largest gap (m) between neighbouring points of the wire.  Default ``10 s``, ``s`` the
        typical spacing: the 90th percentile of the distance of a point to its second nearest
        neighbour.
    branch_tolerance : float, optional
        Largest distance (m) of a point from the longest path.  Default the larger of ``8 w``
        (``w``: the median distance of the points to that path, a measure of the cloud's
        width) and ``5 s``.
    bin_width : float, optional
        Length (m) of the averaging bins along the wire.  Default ``4 r``, ``r`` the median
        distance of the points to the centreline (about half the cloud's radius), at most a
        16th of the wire's length.
    min_cluster : int, optional
        Clusters beyond ``max_gap`` with fewer points are outliers (dropped with a warning);
        larger ones are a gap.  Default the larger of 3 and 1% of the points.
    name : str
        Used in messages.

    Returns
    -------
    ndarray, shape (K, 3)
        Ordered points along the wire, m (``K <= M``; ``K = M`` for a thin noise-free list).

    Raises
    ------
    ValueError
        Invalid points (as :func:`validate_points`), fewer than 4 distinct points, a gap, a
        branch or a loop (one line naming what, where and the tolerance).

    Warns
    -----
    PointsWarning
        When outliers are dropped.
    """
    arr = _check_frame(_one_frame(points, name, "order_points"), name, 4, consecutive=False)
    first = arr[0] if start is None else _as_point(start, "start")
    gap_given = None if max_gap is None else _positive(max_gap, "max_gap")
    btol_given = (
        None if branch_tolerance is None else _positive(branch_tolerance, "branch_tolerance")
    )
    bin_given = None if bin_width is None else _positive(bin_width, "bin_width")
    if min_cluster is not None and (
        isinstance(min_cluster, bool)
        or not isinstance(min_cluster, int | np.integer)
        or min_cluster < 1
    ):
        raise ValueError(f"min_cluster must be an integer >= 1, got {min_cluster!r}")
    pts = _unique_rows(arr)
    if pts.shape[0] < 4:
        raise ValueError(f"{name}: too few distinct points: need at least 4, got {pts.shape[0]}")
    k = min(_NEIGHBOURS, pts.shape[0] - 1)
    dist, nbr = _neighbours(pts, k)
    # Points closer than validate_points' duplicate tolerance are one point (the first); their
    # distances may even round to 0, which the graph would take for no edge.
    tiny = _DUPLICATE_RTOL * _extent(pts)
    if float(dist[:, 0].min()) <= tiny:
        m = pts.shape[0]
        close = dist <= tiny
        pairs = sp.csr_matrix(
            (np.ones(int(close.sum())), (np.repeat(np.arange(m), k)[close.ravel()], nbr[close])),
            shape=(m, m),
        )
        _, label = csgraph.connected_components(pairs, directed=False)
        _, first_of = np.unique(label, return_index=True)
        pts = pts[np.sort(first_of)]
        if pts.shape[0] < 4:
            raise ValueError(
                f"{name}: too few distinct points: need at least 4, got {pts.shape[0]}"
            )
        k = min(_NEIGHBOURS, pts.shape[0] - 1)
        dist, nbr = _neighbours(pts, k)
    m = pts.shape[0]
    spacing = float(np.quantile(dist[:, 1], 0.9))
    gap = _GAP_SPACINGS * spacing if gap_given is None else gap_given
    if min_cluster is None:
        min_cluster = max(3, math.ceil(0.01 * m))
    rows = np.repeat(np.arange(m), k)
    cols, w = nbr.ravel(), dist.ravel()
    near = w <= gap
    rows, cols, w = rows[near], cols[near], w[near]
    graph = sp.csr_matrix((w, (rows, cols)), shape=(m, m))
    graph, keep = _connect(pts, graph, gap, spacing, int(min_cluster), name)
    if not keep.all():
        new = np.cumsum(keep) - 1
        both = keep[rows] & keep[cols]
        rows, cols, w = new[rows[both]], new[cols[both]], w[both]
        idx = np.flatnonzero(keep)
        graph = graph[idx][:, idx]
        pts = pts[keep]
        m = pts.shape[0]
        if m < 4:
            raise ValueError(f"{name}: too few points left after dropping outliers: {m}")

    # Longest path of the minimum spanning tree; branches off it.
    path = _longest_path(csgraph.minimum_spanning_tree(graph))
    path_arc = _arc(pts[path])
    d_path, vertex = cKDTree(pts[path]).query(pts, k=1)
    width = float(np.median(d_path))
    btol = max(_BRANCH_WIDTHS * width, _BRANCH_SPACINGS * spacing)
    if btol_given is not None:
        btol = btol_given
    far = d_path > btol
    if far.any():
        i = int(np.argmax(d_path))
        at = int(vertex[i])
        raise ValueError(
            f"{name}: the points branch: {int(far.sum())} point(s) lie up to "
            f"{float(d_path[i]):.3g} m from the wire's longest path (at most {btol:.3g} m "
            f"allowed), off it at {_xyz(pts[path[at]])}, {float(path_arc[at]):.3f} m from an "
            f"end: a Y, a second wire, clutter or a self-crossing (segment the wire first, or "
            f"pass branch_tolerance=)"
        )

    # Centreline: bins by the distance in the graph from one end of the path (unlike the
    # path's own arc, it does not fold back where the path zigzags across a thick cloud),
    # then by the arc along their own polyline, _PASSES times.
    s = csgraph.dijkstra(graph, directed=False, indices=int(path[0]))
    b1 = min(max(_FIRST_BIN_WIDTHS * width, 2.0 * spacing), float(s.max()) / 4.0)
    bins = _bin(pts, s, b1)
    if bins.means.shape[0] < 2:
        raise ValueError(f"{name}: the points do not extend along a line (a blob?)")
    for it in range(_PASSES):
        line = _centreline(pts, bins)
        s, r = _project(pts, line)
        if it == 0:
            _check_loops(pts, s, rows, cols, w, _LOOP_BRANCHES * btol, float(_arc(line)[-1]), name)
        total = float(s.max() - s.min())
        b2 = max(min(_BIN_WIDTHS * float(np.median(r)), total / 16.0), 1e-9 * total)
        if bin_given is not None:
            b2 = bin_given
        bins = _bin(pts, s, b2)
    out = _centreline(pts, bins)
    if out.shape[0] < 4:
        raise ValueError(
            f"{name}: only {out.shape[0]} points along the wire after averaging in bins of "
            f"{b2:.3g} m (pass a smaller bin_width=)"
        )
    if np.linalg.norm(out[-1] - first) < np.linalg.norm(out[0] - first):
        out = out[::-1].copy()
    return out


def _one_frame(points: ArrayLike, name: str, caller: str) -> FloatArray:
    try:
        arr = np.array(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: points must be numeric rows of x, y, z ({exc})") from exc
    if arr.ndim != 2:
        raise ValueError(
            f"{name}: {caller} takes one frame of shape (M, 3), got shape {arr.shape} "
            "(call it per frame)"
        )
    return arr


def _as_point(value: ArrayLike, what: str) -> FloatArray:
    try:
        p = np.asarray(value, dtype=np.float64).reshape(3)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be a point (x, y, z) in m, got {value!r}") from exc
    if not np.all(np.isfinite(p)):
        raise ValueError(f"{what} must be a finite point (x, y, z) in m, got {value!r}")
    return p


def _order_defects(pts: FloatArray) -> tuple[np.ndarray, np.ndarray]:
    """Rows where an ordered list (M, 3) does not follow the wire.

    Returns the rows where the list turns back (consecutive steps turning by more than 120°:
    a swapped pair, a shuffle, or noise larger than the spacing) and, only when there are
    none (the test costs a tree query per step, slow for the long steps of a shuffle; else
    empty), the rows reached by a jump: a repeated point, or a step that passes another
    point (one closer to the step's midpoint than :data:`_JUMP_FRACTION` of its half length:
    the list skipped it).  An ordered list of a smooth wire has neither.
    """
    m = pts.shape[0]
    e = pts[1:] - pts[:-1]
    steps = _row_norms(e)
    dot = np.einsum("ij,ij->i", e[:-1], e[1:])
    back = np.flatnonzero(dot < _BACKTRACK_COS * (steps[:-1] * steps[1:])) + 1
    if back.size:
        return back, np.zeros(0, dtype=np.int64)
    d, j = cKDTree(pts).query(0.5 * (pts[1:] + pts[:-1]), k=min(3, m))
    mine = (j == np.arange(m - 1)[:, None]) | (j == np.arange(1, m)[:, None])
    other = np.where(mine, np.inf, d).min(axis=1)
    jumps = np.flatnonzero((other < _JUMP_FRACTION * 0.5 * steps) | (steps <= 0.0)) + 1
    return back, jumps


_UNIT_HINTS = {
    -3: "a file in m read as mm",
    -2: "a file in m read as cm",
    -1: "a file in cm read as mm",
    1: "a file in mm read as cm",
    2: "a file in cm read as m",
    3: "a file in mm read as m",
}


def _check_length(nodes: FloatArray, expected: float | None, tolerance: float, name: str) -> float:
    """The wire's length along ``nodes`` (m), checked against ``expected`` or plausibility."""
    length = float(_row_norms(nodes[1:] - nodes[:-1]).sum())
    if expected is None:
        lo, hi = PLAUSIBLE_LENGTH
        if not lo <= length <= hi:
            warnings.warn(
                f"{name}: the wire measures {length:.3g} m, outside the plausible {lo:g} to "
                f"{hi:g} m: check the units (a file in m read as mm is 1000 x too small), or "
                f"pass expected_length= (m) to check it",
                PointsWarning,
                stacklevel=3,
            )
        return length
    ratio = length / expected
    if 1.0 / tolerance <= ratio <= tolerance:
        return length
    power = round(math.log10(ratio))
    if power in _UNIT_HINTS and abs(math.log10(ratio) - power) <= math.log10(tolerance):
        size = "small" if power < 0 else "large"
        hint = f"{10.0 ** abs(power):g} x too {size}: {_UNIT_HINTS[power]}?"
    else:
        hint = "a hidden part of the wire, another wire, or not a wire?"
    raise ValueError(
        f"{name}: the wire measures {length:.4g} m along its points but expected_length is "
        f"{expected:.4g} m (ratio {ratio:.3g}, allowed 1/{tolerance:g} to {tolerance:g}): "
        f"{hint} (check the units)"
    )


def _check_steps(pts: FloatArray, max_gap: float | None, name: str) -> None:
    """ValueError if a step of an ordered list (M, 3) is longer than ``max_gap`` (m; default
    :data:`_GAP_SPACINGS` times the 90th percentile of the steps)."""
    steps = _row_norms(pts[1:] - pts[:-1])
    typical = float(np.quantile(steps, 0.9))
    gap = _GAP_SPACINGS * typical if max_gap is None else _positive(max_gap, "max_gap")
    i = int(np.argmax(steps))
    if steps[i] > gap:
        raise ValueError(
            f"{name}: the points leave a gap of {float(steps[i]):.3g} m between rows {i} and "
            f"{i + 1}, {_xyz(pts[i])} and {_xyz(pts[i + 1])} (at most {gap:.3g} m allowed, "
            f"{_GAP_SPACINGS:g} x the typical step {typical:.3g} m): the wire is not seen "
            f"whole (pass max_gap= to bridge it)"
        )


def prepare_points(
    points: ArrayLike,
    n_pieces: int | None = None,
    *,
    order: str = "auto",
    expected_length: float | None = None,
    length_tolerance: float = 1.5,
    start: ArrayLike | None = None,
    max_gap: float | None = None,
    branch_tolerance: float | None = None,
    bin_width: float | None = None,
    min_cluster: int | None = None,
    name: str = "points",
) -> FloatArray:
    """Camera points of one wire to rod nodes: order, resample, check units and size.

    Parameters
    ----------
    points : array_like, shape (M, 3)
        Points in m (one frame).
    n_pieces : int, optional
        Resample to this many equal pieces (:func:`resample`, ends kept).  ``None``: the
        (ordered) points are the nodes, at most :data:`MAX_NODES` of them.
    order : {"auto", "given", "sort"}
        ``"sort"``: always :func:`order_points`.  ``"given"``: trust the row order (rows are
        validated by :func:`validate_points`; a list that looks out of order draws a
        :class:`PointsWarning`).  ``"auto"`` (default): keep the row order only if it follows
        the wire (no step passing another point, no repeated point, no turn of more than 120°
        between consecutive steps), else :func:`order_points`.  Shuffled or swapped rows are
        therefore never used as they are without a warning.  An ordered list must not leave
        a gap longer than ``max_gap`` (default 10 times its 90th-percentile step) either.
    expected_length : float, optional
        The wire's length (m).  The length along the nodes must lie within a factor
        ``length_tolerance`` of it, else ValueError naming both and the likely unit mix-up.
        Without it, a length outside :data:`PLAUSIBLE_LENGTH` draws a :class:`PointsWarning`
        (coordinates beyond :data:`MAX_COORDINATE` or a shape below :data:`MIN_EXTENT` are
        errors either way).
    length_tolerance : float
        Factor (> 1) allowed between the measured and the expected length.
    start : array_like, shape (3,), optional
        The end nearest this point (m) comes first.  Default: the first row's end.
    max_gap, branch_tolerance, bin_width, min_cluster
        Passed to :func:`order_points`.
    name : str
        Used in messages (e.g. the file name).

    Returns
    -------
    ndarray, shape (n_pieces + 1, 3) or (K, 3)
        Nodes in m.

    Raises
    ------
    ValueError
        Invalid points, an unknown ``order``, a gap, branch or loop (:func:`order_points`),
        too many nodes without ``n_pieces``, or a length that does not match
        ``expected_length``.
    """
    if order not in ORDERS:
        raise ValueError(f"order must be one of {list(ORDERS)}, got {order!r}")
    if expected_length is not None:
        expected_length = _positive(expected_length, "expected_length")
    try:
        tol = float(length_tolerance)
    except (TypeError, ValueError):
        tol = math.nan
    if not (math.isfinite(tol) and tol > 1.0):
        raise ValueError(f"length_tolerance must be a number > 1, got {length_tolerance!r}")
    arr = _one_frame(points, name, "prepare_points")
    if n_pieces is not None:
        n_pieces = _check_pieces(n_pieces)
    try:
        arr = _check_frame(arr, name, 4, consecutive=False)
    except ValueError as exc:
        if "absurd coordinate" not in str(exc):
            raise
        raise ValueError(f"{exc} (points in mm or cm? prepare_points takes m)") from exc
    options: dict[str, Any] = {
        "start": start,
        "max_gap": max_gap,
        "branch_tolerance": branch_tolerance,
        "bin_width": bin_width,
        "min_cluster": min_cluster,
        "name": name,
    }
    if order == "sort":
        pts = order_points(arr, **options)
    else:
        if order == "given":
            arr = _check_frame(arr, name, 4, consecutive=True)
        back, jumps = _order_defects(arr)
        defects = back.size > 0 or jumps.size > 0
        if order == "auto" and defects:
            pts = order_points(arr, **options)
        else:
            if defects:
                what = (
                    f"{back.size} turn(s) back by more than 120 degrees, at row(s) {_rows(back)}"
                    if back.size
                    else f"{jumps.size} jump(s) past other points, at row(s) {_rows(jumps)}"
                )
                warnings.warn(
                    f"{name}: the points look out of order ({what}), used as given: "
                    f"order='auto' or 'sort' reorders them along the wire",
                    PointsWarning,
                    stacklevel=2,
                )
            pts = arr
            _check_steps(pts, max_gap, name)
            if start is not None:
                p = _as_point(start, "start")
                if np.linalg.norm(pts[-1] - p) < np.linalg.norm(pts[0] - p):
                    pts = pts[::-1]
    if n_pieces is None:
        if pts.shape[0] > MAX_NODES:
            raise ValueError(
                f"{name}: {pts.shape[0]} points are too many nodes for an estimate (at most "
                f"{MAX_NODES} without resampling): pass n_pieces (--pieces N), e.g. 32"
            )
        nodes = np.array(pts, dtype=np.float64)
    else:
        nodes = resample(pts, n_pieces)
    _check_length(nodes, expected_length, tol, name)
    return nodes


# --------------------------------------------------------------------------------------------
# Smoothing
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class SmoothResult:
    """Smoothed nodes and how they were obtained.

    Attributes
    ----------
    nodes : ndarray, shape (n+1, 3)
        Smoothed nodes, m.
    method : str
    weight : float
        ``λ`` (bending) or ``m_p`` in N (energy).
    noise : float or None
        Node noise σ used (m), given or estimated.
    rms_displacement : float
        Root mean square node displacement per coordinate over the free nodes, m.
    iterations : int
        Bisection steps (bending) or relaxation steps (energy).
    fixed : tuple of int
        Nodes held at their measured positions.
    """

    nodes: FloatArray
    method: str
    weight: float
    noise: float | None
    rms_displacement: float
    iterations: int
    fixed: tuple[int, ...]


def _fixed_nodes(
    n_nodes: int, clamps: Iterable[int] | None, fixed: Iterable[int] | None
) -> tuple[int, ...]:
    n = n_nodes - 1
    out: set[int] = set()
    for c in np.atleast_1d(np.asarray(() if clamps is None else list(clamps), dtype=np.int64)):
        if not 0 <= c < n:
            raise ValueError(f"clamps must be piece indices in [0, {n - 1}], got {int(c)}")
        out.update((int(c), int(c) + 1))
    for k in np.atleast_1d(np.asarray(() if fixed is None else list(fixed), dtype=np.int64)):
        if not 0 <= k <= n:
            raise ValueError(f"fixed must be node indices in [0, {n}], got {int(k)}")
        out.add(int(k))
    return tuple(sorted(out))


def _second_difference(n_nodes: int) -> sp.csr_matrix:
    """``D`` with ``(D x)_j = x_{j+1} - 2 x_j + x_{j-1}``, shape (n_nodes - 2, n_nodes)."""
    m = n_nodes - 2
    rows = np.repeat(np.arange(m), 3)
    cols = (np.arange(m)[:, None] + np.arange(3)[None]).ravel()
    vals = np.tile([1.0, -2.0, 1.0], m)
    return sp.csr_matrix((vals, (rows, cols)), shape=(m, n_nodes))


def estimate_noise(nodes: ArrayLike) -> float:
    """Node noise σ (m) estimated from third differences of roughly equally spaced nodes.

    For independent noise of std σ per coordinate, ``Δ³x`` has variance ``20 σ²``; the smooth
    shape contributes little to third differences.  A median makes the estimate robust to a
    few kinks (contacts): ``σ̂² = median((Δ³x)²) / (20 · 0.4549)`` (0.4549 = median of χ²₁).

    Parameters
    ----------
    nodes : array_like, shape (n+1, 3)

    Returns
    -------
    float
    """
    x = np.asarray(nodes, dtype=np.float64)
    if x.shape[0] < 5:
        raise ValueError(f"estimate_noise needs at least 5 nodes, got {x.shape[0]}")
    d3 = np.diff(x, n=3, axis=0).ravel()
    return float(np.sqrt(np.median(d3 * d3) / (20.0 * 0.454936)))


class _BendingSystem:
    """Solves ``min ‖x - y‖² + λ ‖D x‖²`` over the free nodes with the fixed nodes held."""

    def __init__(self, y: FloatArray, fixed: Sequence[int]) -> None:
        n_nodes = y.shape[0]
        self.y = y
        mask = np.ones(n_nodes, dtype=bool)
        mask[list(fixed)] = False
        self.free = np.flatnonzero(mask)
        self.fixed = np.flatnonzero(~mask)
        d = _second_difference(n_nodes).tocsc()
        self.df = d[:, self.free]
        self.dc = d[:, self.fixed]
        self.dtd = (self.df.T @ self.df).tocsc()
        # DᵀD over the free nodes is pentadiagonal (free nodes keep their order), also held
        # in the upper banded form of scipy.linalg.solveh_banded for one-off solves.
        m = self.free.size
        self.dtd_banded = np.zeros((3, m))
        for k in range(min(3, m)):
            self.dtd_banded[2 - k, k:] = self.dtd.diagonal(k)
        self.rhs_c = self.df.T @ (self.dc @ y[self.fixed]) if self.fixed.size else 0.0
        self.eye = sp.identity(m, format="csc")

    def solve(self, lam: float) -> FloatArray:
        x = self.y.copy()
        if self.free.size == 0:
            return x
        ab = lam * self.dtd_banded
        ab[2] += 1.0
        b = self.y[self.free] - lam * self.rhs_c
        x[self.free] = sla.solveh_banded(ab, b, check_finite=False)
        return x

    def misfit(self, x: FloatArray) -> float:
        """Mean squared displacement per free coordinate (m²)."""
        r = x[self.free] - self.y[self.free]
        return float(np.mean(r * r)) if r.size else 0.0


def smooth_bending(
    nodes: ArrayLike,
    *,
    noise: float | None = None,
    clamps: Iterable[int] | None = None,
    fixed: Iterable[int] | None = None,
    weight: float | None = None,
    discrepancy: float = 1.0,
) -> SmoothResult:
    """Bending-energy-regularised fit with the discrepancy rule (the default smoother).

    Minimises ``Σ_k |x_k - y_k|² + λ Σ_j |x_{j+1} - 2 x_j + x_{j-1}|²`` over the free nodes;
    the two nodes of every clamped piece (and ``fixed`` nodes) keep their measured positions.
    For a rod of equal pieces ``ℓ`` the penalty is ``2ℓ³/EI`` times its small-angle bending
    energy, so ``λ`` trades misfit (m²) against energy.  Unless ``weight`` is given, ``λ`` is
    found by bisection on ``log λ`` so that the mean squared displacement per free coordinate
    equals ``discrepancy · σ²`` (Morozov's discrepancy principle; the misfit grows
    monotonically with ``λ``).  If even a straight fit stays within the noise, the largest
    ``λ`` tried (``1e12``) is used.

    Parameters
    ----------
    nodes : array_like, shape (n+1, 3)
        Measured nodes, m, roughly equally spaced (use :func:`resample` first).
    noise : float, optional
        Node noise σ per coordinate (m).  ``None``: estimated by :func:`estimate_noise`.
        ``0``: no smoothing.
    clamps : iterable of int, optional
        Clamped pieces (their nodes are held).
    fixed : iterable of int, optional
        Further node indices to hold.
    weight : float, optional
        ``λ`` (dimensionless); skips the discrepancy rule.
    discrepancy : float
        Target mean squared displacement in units of ``σ²`` (1 = Morozov).

    Returns
    -------
    SmoothResult
    """
    y = validate_points(nodes, name="nodes")
    if y.ndim != 2:
        raise ValueError(f"smooth takes one shape (n+1, 3), got {y.shape}")
    held = _fixed_nodes(y.shape[0], clamps, fixed)
    system = _BendingSystem(y, held)
    if weight is not None:
        lam = float(weight)
        if not math.isfinite(lam) or lam < 0:
            raise ValueError(f"weight must be a finite number >= 0, got {weight!r}")
        x = system.solve(lam)
        return SmoothResult(x, "bending", lam, noise, math.sqrt(system.misfit(x)), 0, held)
    if not math.isfinite(discrepancy) or discrepancy <= 0:
        raise ValueError(f"discrepancy must be > 0, got {discrepancy!r}")
    sigma = estimate_noise(y) if noise is None else _check_noise(noise)
    if sigma == 0.0:
        return SmoothResult(y.copy(), "bending", 0.0, 0.0, 0.0, 0, held)
    target = discrepancy * sigma * sigma
    lo, hi = -8.0, 12.0  # log10 λ
    x_hi = system.solve(10.0**hi)
    if system.misfit(x_hi) <= target:
        return SmoothResult(
            x_hi, "bending", 10.0**hi, sigma, math.sqrt(system.misfit(x_hi)), 0, held
        )
    it = 0
    for it in range(1, 61):  # noqa: B007
        mid = 0.5 * (lo + hi)
        if system.misfit(system.solve(10.0**mid)) > target:
            hi = mid
        else:
            lo = mid
        if hi - lo < 1e-3:
            break
    lam = 10.0 ** (0.5 * (lo + hi))
    x = system.solve(lam)
    return SmoothResult(x, "bending", lam, sigma, math.sqrt(system.misfit(x)), it, held)


def _check_noise(noise: Any) -> float:
    try:
        s = float(noise)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"noise must be a non-negative number (m), got {noise!r}") from exc
    if not math.isfinite(s) or s < 0:
        raise ValueError(f"noise must be a finite number >= 0 (m), got {noise!r}")
    return s


def _der_energy(x: FloatArray, bend_stiffness: float) -> float:
    """DER bending energy (J) of the nodes ``x`` (:func:`ds2f_opt.elastic.der_energy`)."""
    return der_energy(np.diff(x, axis=0), bend_stiffness)


def smooth_energy(
    nodes: ArrayLike,
    *,
    noise: float | None = None,
    clamps: Iterable[int] | None = None,
    fixed: Iterable[int] | None = None,
    material: Material | None = None,
    weight: float | None = None,
    step: float = 0.05,
    max_steps: int = 20000,
) -> SmoothResult:
    """The paper's energy-based smoothing: relax while ``J = E_decrease - m_p p_smooth`` grows.

    Relaxation steps are implicit gradient-flow steps of the small-angle bending energy
    ``E_q = EI/(2ℓ³) Σ_j |Δ²x_j|²`` with the clamp and ``fixed`` nodes held::

        (I + h K) x_{k+1} = x_k   on the free nodes,   K = (EI/ℓ³) DᵀD,   h EI/ℓ³ = step.

    After each step, ``J_k = (E(y) - E(x_k)) - m_p Σ_i |x_k,i - y_i|`` with ``E`` the DER
    bending energy (J) of the nodes and ``y`` the measured nodes.  Relaxation stops at the first
    step where ``J`` does not increase and returns the previous nodes (the paper: continue as
    long as ``J_i > J_{i-1}``).  In words: keep smoothing while each metre of node displacement
    releases more than ``m_p`` joules of elastic energy.

    Parameters
    ----------
    nodes : array_like, shape (n+1, 3)
        Measured nodes, m, roughly equally spaced.
    noise : float, optional
        Node noise σ (m), only used for the default ``weight``; ``None``: estimated by
        :func:`estimate_noise`.
    clamps, fixed : iterable of int, optional
        Clamped pieces / node indices held at their measured positions.
    material : Material, optional
        Only ``bend_stiffness`` is used (energies in J); default ``EI = 1 N·m²``.
    weight : float, optional
        ``m_p`` in N.  Default ``EI σ / ℓ³`` (ℓ the mean piece length): the noise-free
        restoring force of a node displaced by σ.  Noise of std σ starts the flow with a
        gradient about ``√70 EI σ/ℓ³`` per coordinate (the fourth difference of the noise), so
        relaxation stops once it has removed most of the noise.  The paper gives no value;
        this default was the best of ``0.1 … 10 × EI σ/ℓ³`` on synthetic shapes (σ = 0.1–1 mm,
        12 mm pieces).
    step : float
        Relaxation step ``h EI / ℓ³`` (dimensionless); smaller is finer and slower.
    max_steps : int
        Safety bound on the number of steps.

    Returns
    -------
    SmoothResult
    """
    y = validate_points(nodes, name="nodes")
    if y.ndim != 2:
        raise ValueError(f"smooth takes one shape (n+1, 3), got {y.shape}")
    if not (math.isfinite(step) and step > 0):
        raise ValueError(f"step must be > 0, got {step!r}")
    if int(max_steps) < 1:
        raise ValueError(f"max_steps must be >= 1, got {max_steps!r}")
    held = _fixed_nodes(y.shape[0], clamps, fixed)
    ei = 1.0 if material is None else float(material.bend_stiffness)
    ell = float(np.linalg.norm(np.diff(y, axis=0), axis=1).mean())
    sigma: float | None = None
    if weight is None:
        sigma = estimate_noise(y) if noise is None else _check_noise(noise)
        if sigma <= 1e-9 * ell:
            # Noise-free input (a rounding-level estimate): relaxing it would only flatten
            # the true shape (20000 steps and 3 mm rms on a clean 0.5 m curve before).
            return SmoothResult(y.copy(), "energy", 0.0, sigma, 0.0, 0, held)
        mp = ei * sigma / ell**3
    else:
        mp = float(weight)
    if not math.isfinite(mp) or mp < 0:
        raise ValueError(f"weight (m_p, N) must be a finite number >= 0, got {weight!r}")
    system = _BendingSystem(y, held)
    if system.free.size == 0:
        return SmoothResult(y.copy(), "energy", mp, sigma, 0.0, 0, held)
    a = (system.eye + step * system.dtd).tocsc()
    lu = spla.splu(a)
    coupling = step * system.rhs_c
    e0 = _der_energy(y, ei)
    x = y.copy()
    j_prev = 0.0
    k = 0
    for k in range(1, int(max_steps) + 1):  # noqa: B007
        x_new = x.copy()
        x_new[system.free] = lu.solve(np.ascontiguousarray(x[system.free] - coupling))
        disp = float(np.linalg.norm(x_new - y, axis=1).sum())
        j = (e0 - _der_energy(x_new, ei)) - mp * disp
        if j <= j_prev:
            break
        x, j_prev = x_new, j
    return SmoothResult(x, "energy", mp, sigma, math.sqrt(system.misfit(x)), k - 1, held)


def smooth(
    nodes: ArrayLike,
    method: str = "bending",
    *,
    noise: float | None = None,
    clamps: Iterable[int] | None = None,
    **options: Any,
) -> FloatArray:
    """Smooth measured nodes before estimation (see the module docstring).

    Parameters
    ----------
    nodes : array_like, shape (n+1, 3)
        Measured nodes in m, roughly equally spaced (:func:`resample` gives that).
    method : {"bending", "energy", "none"}
        ``"bending"``: the bending-energy fit with the discrepancy rule
        (:func:`smooth_bending`, options ``weight``, ``discrepancy``, ``fixed``);
        ``"energy"``: the paper's energy-based smoothing (:func:`smooth_energy`, options
        ``material``, ``weight``, ``step``, ``max_steps``, ``fixed``); ``"none"``.
    noise : float, optional
        Node noise σ (m) per coordinate; ``None`` estimates it from the nodes.  The energy
        method uses it only for its default ``m_p``.
    clamps : iterable of int, optional
        Pieces held by clamps or grippers: their nodes are kept exactly.

    Returns
    -------
    ndarray, shape (n+1, 3)
        Smoothed nodes, m.
    """
    allowed = {
        "bending": ("weight", "discrepancy", "fixed"),
        "energy": ("material", "weight", "step", "max_steps", "fixed"),
        "none": (),
    }
    if method in allowed:
        unknown = sorted(set(options) - set(allowed[method]))
        if unknown:
            raise ValueError(
                f"unknown smoothing option(s) for method={method!r}: {', '.join(unknown)}; "
                f"expected some of: {', '.join(allowed[method]) or 'none'}"
            )
    if method == "bending":
        return smooth_bending(nodes, noise=noise, clamps=clamps, **options).nodes
    if method == "energy":
        return smooth_energy(nodes, noise=noise, clamps=clamps, **options).nodes
    if method == "none":
        y = validate_points(nodes, name="nodes")
        _fixed_nodes(y.shape[0], clamps, None)
        return y.copy()
    raise ValueError(f"smoothing method must be one of {list(SMOOTHERS)}, got {method!r}")
