"""Measured shapes: point files, units, validation, resampling and smoothing.

The measured-shape pipeline (DESIGN.md sections 2 and 7)::

    pts = load_points("wire.csv", units="mm")       # (M, 3) in m; units converted here only
    nodes = resample(pts, n_pieces=32)              # (33, 3): 32 equal pieces, ends kept
    nodes = smooth(nodes, noise=1e-3, clamps=(0, 31))   # bending-energy fit, discrepancy rule
    est = ds2f_opt.estimate(ds2f_opt.Rod(nodes), material)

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
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike

from .elastic import der_energy
from .rod import FloatArray, Material

__all__ = [
    "MAX_COORDINATE",
    "SMOOTHERS",
    "UNITS",
    "SmoothResult",
    "estimate_noise",
    "load_points",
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


def load_points(path: str | Path, *, units: str = "m", key: str | None = None) -> FloatArray:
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

    Returns
    -------
    ndarray, shape (M, 3) or (T, M, 3)
        Points in m, validated by :func:`validate_points`.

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
        return validate_points(arr * scale, name=str(p))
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
    if arr.ndim != 2 or arr.shape[-1] != 3:
        cols = arr.shape[-1] if arr.ndim >= 1 else 0
        raise ValueError(
            f"{name}: expected points of shape (M, 3) (columns x, y, z) or (T, M, 3), "
            f"got shape {arr.shape} ({cols} columns)"
        )
    bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
    if bad.size:
        raise ValueError(f"{name}: NaN or inf in row(s) {_rows(bad)} of {arr.shape[0]}")
    if arr.shape[0] < min_points:
        raise ValueError(
            f"{name}: too few points: need at least {min_points} (a rod has >= 3 pieces), "
            f"got {arr.shape[0]}"
        )
    big = float(np.abs(arr).max())
    if big > MAX_COORDINATE:
        raise ValueError(f"{name}: absurd coordinate {big:.4g} m (limit {MAX_COORDINATE:g} m)")
    extent = float(np.linalg.norm(arr.max(axis=0) - arr.min(axis=0)))
    if extent < MIN_EXTENT:
        raise ValueError(
            f"{name}: absurd shape size {extent:.3g} m (at least {MIN_EXTENT:g} m expected)"
        )
    steps = np.linalg.norm(np.diff(arr, axis=0), axis=1)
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
def _walk(points: FloatArray, cum: FloatArray, chord: float, n: int) -> tuple[FloatArray, float]:
    """Step ``n`` times along the polyline with chord ``chord``; return nodes and overshoot.

    Each step goes to the first point further along the polyline at distance ``chord`` from the
    current node.  The overshoot is the arc position after ``n`` steps minus the total arc
    length (``+inf`` if the polyline ends first).
    """
    nodes = np.empty((n + 1, 3))
    nodes[0] = points[0]
    seg, u0 = 0, 0.0  # current position: segment index and parameter in it
    m = points.shape[0] - 1
    c2 = chord * chord
    for k in range(1, n + 1):
        p = nodes[k - 1]
        found = False
        while seg < m:
            a, b = points[seg], points[seg + 1]
            d = b - a
            w = a - p
            aa = float(d @ d)
            bb = 2.0 * float(d @ w)
            cc = float(w @ w) - c2
            disc = bb * bb - 4.0 * aa * cc
            if disc >= 0.0:
                sq = math.sqrt(disc)
                for u in sorted(((-bb - sq) / (2 * aa), (-bb + sq) / (2 * aa))):
                    # A node exactly on a vertex must not fall between the end of this
                    # segment (u = 1 + rounding) and the start of the next (u = 0 - rounding).
                    if u > u0 + 1e-15 and u <= 1.0 + 1e-12:
                        u = min(u, 1.0)
                        nodes[k] = a + u * d
                        u0 = u
                        found = True
                        break
            if found:
                break
            seg += 1
            u0 = 0.0
        if not found:
            return nodes, math.inf
    s_end = cum[seg] + u0 * (cum[seg + 1] - cum[seg])
    return nodes, s_end - cum[-1]


def resample(points: ArrayLike, n_pieces: int) -> FloatArray:
    """Nodes of ``n_pieces`` equal pieces along an ordered polyline, its end points kept.

    The chord length ``L`` is found by bisection so that walking from the first point, each
    node the first point further along the polyline at distance ``L`` from the previous one,
    lands the last node on the last point.  Every piece then has length ``L`` (equal chords,
    not equal arcs), the convention of the rod model.

    Parameters
    ----------
    points : array_like, shape (M, 3)
        Ordered points in m, ``M >= 2``, no duplicated consecutive points.
    n_pieces : int
        Number of pieces ``n >= 3``.

    Returns
    -------
    ndarray, shape (n_pieces + 1, 3)
        Nodes in m; ``nodes[0] = points[0]`` and ``nodes[-1] = points[-1]`` exactly.
    """
    try:
        is_int = not isinstance(n_pieces, bool) and int(n_pieces) == n_pieces
    except (TypeError, ValueError, OverflowError):
        is_int = False
    if not is_int:
        raise ValueError(f"n_pieces must be an integer >= 3, got {n_pieces!r}")
    n = int(n_pieces)
    if n < 3:
        raise ValueError(f"n_pieces must be an integer >= 3, got {n}")
    pts = validate_points(points, name="points", min_points=2)
    if pts.ndim != 2:
        raise ValueError(f"resample takes one shape (M, 3), got {pts.shape}")
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    total = float(cum[-1])
    lo, hi = 0.0, total / n  # n chords of length arc/n cover at least the whole arc
    nodes_lo: FloatArray | None = None
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        nodes, over = _walk(pts, cum, mid, n)
        if over >= 0.0:
            hi = mid
        else:
            lo, nodes_lo = mid, nodes
        if hi - lo <= 1e-12 * total:
            break
    if nodes_lo is None:
        raise ValueError("resample failed: the polyline folds too tightly for equal chords")
    nodes = nodes_lo
    nodes = nodes.copy()
    nodes[-1] = pts[-1]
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
        self.rhs_c = self.df.T @ (self.dc @ y[self.fixed]) if self.fixed.size else 0.0
        self.eye = sp.identity(self.free.size, format="csc")

    def solve(self, lam: float) -> FloatArray:
        x = self.y.copy()
        if self.free.size == 0:
            return x
        a = (self.eye + lam * self.dtd).tocsc()
        b = self.y[self.free] - lam * self.rhs_c
        x[self.free] = spla.splu(a).solve(np.ascontiguousarray(b))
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

    Notes
    -----
    Alternatives measured and not adopted (December 2026): ``method="convex"`` on the smoothed
    nodes with ``noise=σ`` and ``clamps=``, clamped 32-piece MuJoCo scenes of
    ``experiments/convex_noise.py`` with K contacts, 24 scenes × 3 draws per cell; F1 on the
    seed-offset 5000 / 7000 sets, and the median relative force error at K = 1, σ = 0.25 mm:

    ==========================================  =========  =========  =========  =========  =======
    smoother (λ rule)                           K=1 .25mm  K=1 1mm    K=2 .25mm  K=2 1mm    error
    ==========================================  =========  =========  =========  =========  =======
    this one: second differences (discrepancy)  0.89/0.98  0.82/0.93  0.85/0.92  0.65/0.77  14/13 %
    third differences (discrepancy)             0.91/0.94  0.73/0.89  0.86/0.90  0.64/0.75  23/26 %
    fourth differences (discrepancy)            0.88/0.90  0.69/0.87  0.92/0.89  0.64/0.73  22/22 %
    second differences, λ minimising SURE of    0.86/0.96  0.72/0.81  0.80/0.86  0.55/0.66  15/16 %
    the second-difference (couple) error
    ==========================================  =========  =========  =========  =========  =======

    A penalty of order 3 or 4 (whose null space holds the linear-curvature or cubic shapes of
    an unloaded stretch) wins two cells of eight but loses the others, at σ = 1 mm by up to
    0.12, and raises the force error by 60–100 %; the SURE rule finds fewer contacts.
    The systematic miss of the offset-5000 set (seed 6005: a 0.93 N force within 4–9° of the
    tangents of the five pieces between it and the clamp) is missed by every smoother above
    and even on the exact nodes with ``noise=σ``: the convex program's noise floor places the
    jump 4–5 pieces off, while a best single split of the same smoothed nodes (two runs of
    constant ``G``, zero twist) finds the contact piece ±1 in 6 of 6 draws.  Recall at K = 1,
    σ = 0.25 mm with this smoother, 24 scenes × 5 draws: 0.94 (offset 5000), 0.99 (7000).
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
