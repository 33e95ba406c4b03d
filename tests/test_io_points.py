"""Point clouds in: ordering, resampling, units and size (issue 15, deliverable 3).

The wire of these tests is a smooth, non-planar curve of 0.509 m (``_curve``); its "true"
nodes are the equal-chord resampling of 20001 exact points on it into 32 pieces (15.9 mm).

Tolerances, for a camera jitter of σ = 0.5 mm per coordinate (the node error is a 3D
distance, so a jittered point is off by about σ√3 ≈ 0.87 mm rms):

- exact points, in any order: the ordered points come back exactly, so the nodes equal the
  resampling of the ordered points to rounding (1e-12 m);
- a thin list (200 points, one across the wire, 2.5 mm apart on average): the points are not
  averaged (each is its own bin), so the nodes lie on the jittered polyline: rms <= 1 mm
  (about σ√3) and max <= 3 mm (about 3.5 σ√3 over 33 nodes); measured 0.65 / 1.3 mm;
- dense clouds (10,000 points, jitter alone or jitter plus a 1 mm wire radius): the
  centreline is a mean of about 70 points per 3 mm bin (lateral noise about σ/8) and the
  ends are placed within about σ of the cloud's ends, so max <= 1 mm (2σ); measured
  0.15 / 0.34 mm.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ds2f_opt import io

SIGMA = 5e-4  # camera jitter per coordinate, m


def _curve(s: np.ndarray) -> np.ndarray:
    """A smooth 3D wire shape (m) at parameters ``s`` in [0, 1], about 0.51 m long."""
    return np.c_[
        0.35 * s,
        0.08 * np.sin(np.pi * s) + 0.03 * np.sin(3 * np.pi * s),
        -0.12 * np.sin(np.pi * s) ** 2 + 0.02 * s,
    ]


DENSE = _curve(np.linspace(0.0, 1.0, 20001))
_ARC = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(DENSE, axis=0), axis=1))]
TRUE = io.resample(DENSE, 32)


def _sample(m: int, seed: int, jitter: float = 0.0, radius: float = 0.0) -> np.ndarray:
    """``m`` points on the wire, uniformly random along it (both ends included), in order,
    spread uniformly over a disc of ``radius`` across the wire and jittered by ``jitter``
    per coordinate (m)."""
    rng = np.random.default_rng(seed)
    s = np.sort(rng.uniform(0.0, _ARC[-1], m))
    s[0], s[-1] = 0.0, _ARC[-1]
    p = np.stack([np.interp(s, _ARC, DENSE[:, c]) for c in range(3)], axis=1)
    if radius > 0.0:
        t = np.gradient(p, axis=0)
        t /= np.linalg.norm(t, axis=1)[:, None]
        a = np.cross(t, [0.0, 0.0, 1.0])
        a /= np.linalg.norm(a, axis=1)[:, None]
        b = np.cross(t, a)
        r = radius * np.sqrt(rng.uniform(size=m))
        phi = rng.uniform(0.0, 2 * np.pi, m)
        p = p + (r * np.cos(phi))[:, None] * a + (r * np.sin(phi))[:, None] * b
    return p + jitter * rng.normal(size=p.shape)


def _shuffle(p: np.ndarray, seed: int = 1) -> np.ndarray:
    return p[np.random.default_rng(seed).permutation(p.shape[0])]


def _swap_pairs(p: np.ndarray, count: int, seed: int = 2) -> np.ndarray:
    """``p`` with ``count`` disjoint pairs of neighbouring rows swapped (the ends stay)."""
    q = p.copy()
    starts = np.random.default_rng(seed).choice(np.arange(1, p.shape[0] - 2, 3), count, False)
    for i in starts:
        q[[i, i + 1]] = q[[i + 1, i]]
    return q


def _errors(nodes: np.ndarray) -> np.ndarray:
    assert nodes.shape == TRUE.shape
    return np.linalg.norm(nodes - TRUE, axis=1)


def _quiet(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """Call with every warning an error (the good cases must not warn)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return fn(*args, **kwargs)


# --- resample: the previous implementation, kept as the reference -------------------------
def _old_walk(
    points: np.ndarray, cum: np.ndarray, chord: float, n: int
) -> tuple[np.ndarray, float]:
    nodes = np.empty((n + 1, 3))
    nodes[0] = points[0]
    seg, u0 = 0, 0.0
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


def _old_resample(points: np.ndarray, n: int) -> np.ndarray | None:
    """``io.resample`` before issue 15 (a Python walk per bisection step); None on failure."""
    pts = io.validate_points(points, min_points=2)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    total = float(cum[-1])
    lo, hi = 0.0, total / n
    nodes_lo = None
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        nodes, over = _old_walk(pts, cum, mid, n)
        if over >= 0.0:
            hi = mid
        else:
            lo, nodes_lo = mid, nodes
        if hi - lo <= 1e-12 * total:
            break
    if nodes_lo is None:
        return None
    nodes = nodes_lo.copy()
    nodes[-1] = pts[-1]
    return nodes


def _polylines(seed: int, count: int) -> Iterator[tuple[np.ndarray, int]]:
    """Random polylines: smooth and noisy curves, Gaussian clouds (folding back and forth
    at random) and random walks, at three scales, with 2 to 80 points."""
    rng = np.random.default_rng(seed)
    for i in range(count):
        m = int(rng.integers(2, 81))
        scale = float(rng.choice([1e-3, 0.5, 20.0]))
        kind = i % 3
        if kind == 0:
            s = np.linspace(0.0, 1.0, m)
            p = np.c_[s, 0.2 * np.sin(5 * s), 0.1 * s**2] + 1e-3 * rng.normal(size=(m, 3))
        elif kind == 1:
            p = rng.normal(size=(m, 3))
        else:
            p = np.cumsum(rng.normal(size=(m, 3)), axis=0)
        yield p * scale / max(float(np.abs(p).max()), 1e-300), int(rng.integers(3, 60))


def test_resample_equals_the_previous_walk_on_random_polylines() -> None:
    compared = 0
    for pts, n in _polylines(seed=15, count=120):
        old = _old_resample(pts, n)
        if old is None:
            with pytest.raises(ValueError, match="folds too tightly"):
                io.resample(pts, n)
            continue
        new = io.resample(pts, n)
        np.testing.assert_allclose(new, old, rtol=0, atol=1e-12 * float(np.abs(pts).max()))
        np.testing.assert_array_equal(new[0], pts[0])
        np.testing.assert_array_equal(new[-1], pts[-1])
        compared += 1
    assert compared > 75


def test_resample_plain_python_walk_equals_the_kernel() -> None:
    """The kernels' plain Python functions (``py_func``: numba's reference) give the same
    nodes as the compiled ones."""
    pts = _sample(300, seed=3, jitter=SIGMA)
    pts = io.validate_points(pts)
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    for chord in (0.004, 0.0159, 0.05):
        out_py, out_nb = np.empty((21, 3)), np.empty((21, 3))
        over_py = io._walk.py_func(pts, cum, chord, 20, out_py)
        over_nb = io._walk(pts, cum, chord, 20, out_nb)
        assert over_py == over_nb
        if math.isfinite(over_py):
            np.testing.assert_array_equal(out_py, out_nb)


def test_resample_dense_polyline_and_memory() -> None:
    """100,000 points: the nodes of the dense polyline agree with the exact curve to its
    sagitta (no (M, n) temporaries: this would need 0.8 GB per float array otherwise)."""
    s = np.linspace(0.0, 1.0, 100_000)
    nodes = io.resample(_curve(s), 32)
    assert np.abs(nodes - TRUE).max() < 1e-7


# --- order_points and prepare_points on good data ----------------------------------------
def test_ordered_exact_points_come_back_unchanged() -> None:
    pts = _sample(200, seed=4)
    np.testing.assert_array_equal(_quiet(io.order_points, pts), pts)
    np.testing.assert_array_equal(_quiet(io.prepare_points, pts, 32), io.resample(pts, 32))


@pytest.mark.parametrize("order", ["auto", "sort"])
def test_shuffled_exact_points_give_the_ordered_nodes(order: str) -> None:
    pts = _sample(200, seed=5)
    shuffled = _shuffle(pts)
    expected = io.resample(pts, 32)
    nodes = _quiet(io.prepare_points, shuffled, 32, order=order, start=pts[0])
    np.testing.assert_allclose(nodes, expected, rtol=0, atol=1e-12)
    # Without start, the end nearest the first input point comes first.
    first = shuffled[0]
    out = _quiet(io.order_points, shuffled)
    assert np.linalg.norm(out[0] - first) <= np.linalg.norm(out[-1] - first)


def test_swapped_neighbours_are_reordered() -> None:
    pts = _sample(200, seed=6)
    swapped = _swap_pairs(pts, 40)
    nodes = _quiet(io.prepare_points, swapped, 32)
    np.testing.assert_allclose(nodes, io.resample(pts, 32), rtol=0, atol=1e-12)
    # Trusting the order is allowed, but never silently.
    with pytest.warns(io.PointsWarning, match="out of order.*turn"):
        io.prepare_points(swapped, 32, order="given")


def test_thin_jittered_list_in_any_order() -> None:
    pts = _sample(200, seed=7, jitter=SIGMA)
    for cloud in (pts, _shuffle(pts), _swap_pairs(pts, 40)):
        nodes = _quiet(io.prepare_points, cloud, 32, start=pts[0], expected_length=0.5)
        err = _errors(nodes)
        assert np.sqrt(np.mean(err**2)) < 1e-3 and err.max() < 3e-3


@pytest.mark.parametrize("radius", [0.0, 1e-3])
def test_dense_thick_cloud_gives_its_centreline(radius: float) -> None:
    cloud = _shuffle(_sample(10_000, seed=8, jitter=SIGMA, radius=radius))
    out = _quiet(io.order_points, cloud, start=DENSE[0])
    # An ordered centreline: far fewer points, no step back, ends near the wire's ends.
    assert 50 < out.shape[0] < 1000
    e = np.diff(out, axis=0)
    assert np.all(np.einsum("ij,ij->i", e[:-1], e[1:]) > 0.0)
    assert np.linalg.norm(out[0] - DENSE[0]) < 2e-3
    assert np.linalg.norm(out[-1] - DENSE[-1]) < 2e-3
    err = _errors(_quiet(io.prepare_points, cloud, 32, start=DENSE[0]))
    assert err.max() < 2 * SIGMA


def test_visible_half_of_a_thick_wire() -> None:
    """A camera sees one side of a 3 mm radius wire: 20,000 points on a half-shell.  The
    centreline of the points seen lies 2r/π = 1.9 mm towards the camera (+z here)."""
    rng = np.random.default_rng(14)
    pts = _sample(20_000, seed=14)
    t = np.gradient(pts, axis=0)
    t /= np.linalg.norm(t, axis=1)[:, None]
    side = np.cross(t, [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side, axis=1)[:, None]
    up = np.cross(side, t)
    phi = rng.uniform(0.0, np.pi, pts.shape[0])
    shell = pts + 3e-3 * (np.cos(phi)[:, None] * side + np.sin(phi)[:, None] * up)
    shell += SIGMA * rng.normal(size=shell.shape)
    nodes = _quiet(io.prepare_points, _shuffle(shell), 32, start=DENSE[0])
    err = _errors(nodes)
    assert err.max() < 2 * 3e-3 / np.pi + 2 * SIGMA
    assert np.median(err) > 0.5 * 2 * 3e-3 / np.pi  # the offset is real, not hidden


def test_dense_ordered_jittered_points_are_not_trusted() -> None:
    """10,000 points in order along the wire but with jitter larger than their spacing turn
    back all the time: as given they would make a zigzag polyline; auto orders them."""
    pts = _sample(10_000, seed=9, jitter=SIGMA)
    assert _errors(_quiet(io.prepare_points, pts, 32)).max() < 2 * SIGMA
    with pytest.warns(io.PointsWarning, match="out of order"):
        io.prepare_points(pts, 32, order="given")


def test_start_fixes_the_direction() -> None:
    pts = _sample(300, seed=10)
    for start in (DENSE[0], DENSE[-1]):
        out = _quiet(io.order_points, _shuffle(pts), start=start + 0.01)
        assert np.linalg.norm(out[0] - start) < 1e-9
        nodes = _quiet(io.prepare_points, pts, 16, start=start)
        assert np.linalg.norm(nodes[0] - start) < 1e-9


def test_outliers_are_dropped_with_a_warning() -> None:
    pts = _sample(2000, seed=11, jitter=SIGMA)
    cloud = _shuffle(np.r_[pts, [[0.2, 0.2, 0.2], [0.2, 0.2, 0.2003], [-0.1, 0.1, 0.0]]])
    with pytest.warns(io.PointsWarning, match="dropped 3 outlier"):
        nodes = io.prepare_points(cloud, 32, start=DENSE[0])
    assert _errors(nodes).max() < 3 * SIGMA


def test_repeated_points_are_merged() -> None:
    pts = _sample(200, seed=12)
    doubled = np.r_[pts, pts[::3]]
    np.testing.assert_array_equal(_quiet(io.order_points, doubled), pts)


def test_without_n_pieces_the_ordered_points_are_the_nodes() -> None:
    pts = _sample(200, seed=13)
    np.testing.assert_array_equal(_quiet(io.prepare_points, _shuffle(pts), start=pts[0]), pts)
    with pytest.raises(ValueError, match=r"too many nodes.*n_pieces"):
        io.prepare_points(_sample(io.MAX_NODES + 1, seed=13))


# --- what cannot be a wire -----------------------------------------------------------------
def _branch(m: int, seed: int, jitter: float) -> np.ndarray:
    """A Y: the wire and a 0.12 m branch from its middle."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, m)[:, None]
    arm = DENSE[10000] + t * np.array([0.0, 0.0, 0.12]) + jitter * rng.normal(size=(m, 3))
    return _shuffle(np.r_[_sample(4 * m, seed, jitter), arm])


def _ring(m: int, seed: int, jitter: float) -> np.ndarray:
    rng = np.random.default_rng(seed)
    th = rng.uniform(0.0, 2 * np.pi, m)
    ring = np.c_[0.08 * np.cos(th), 0.08 * np.sin(th), 0.01 * np.sin(2 * th)]
    return ring + jitter * rng.normal(size=(m, 3))


def _figure_eight(m: int, seed: int, jitter: float) -> np.ndarray:
    """An open curve crossing itself once, in one plane (0.7 m)."""
    rng = np.random.default_rng(seed)
    t = -0.6 + (np.pi + 1.2) * np.sort(rng.uniform(size=m))
    p = np.c_[0.15 * np.sin(t), 0.15 * np.sin(t) * np.cos(t), 0.0 * t]
    return _shuffle(p + jitter * rng.normal(size=(m, 3)))


def _with_gap(m: int, seed: int, jitter: float) -> np.ndarray:
    """The wire with 8 cm missing in the middle (an occlusion)."""
    pts = _sample(m, seed, jitter)
    return pts[(pts[:, 0] < 0.14) | (pts[:, 0] > 0.22)]


@pytest.mark.parametrize(("m", "jitter"), [(200, 0.0), (400, SIGMA), (10_000, SIGMA)])
def test_branch_loop_crossing_and_gap_are_errors(m: int, jitter: float) -> None:
    with pytest.raises(ValueError, match=r"branch: \d+ point\(s\) lie up to 0.1\d* m") as exc:
        io.order_points(_branch(m // 4, 20, jitter))
    assert "\n" not in str(exc.value)
    with pytest.raises(ValueError, match=r"loop back: the wire comes within .* of itself at"):
        io.order_points(_ring(m, 21, jitter))
    with pytest.raises(ValueError, match=r"branch|loop back"):
        io.order_points(_figure_eight(m, 22, jitter))
    gap = _with_gap(m, 23, jitter)
    with pytest.raises(
        ValueError, match=r"gap of 0.0[78]\d* m between \(0.(1[34]|2[12]).* and \(0.(1[34]|2[12])"
    ):
        io.order_points(_shuffle(gap))
    # A gap is an error in an ordered list too; max_gap= bridges it.
    with pytest.raises(ValueError, match="gap of"):
        io.prepare_points(gap if jitter == 0.0 else _shuffle(gap), 32)
    nodes = _quiet(io.prepare_points, _shuffle(gap), 32, max_gap=0.1, start=DENSE[0])
    assert nodes.shape == (33, 3)


def test_ordered_loop_is_accepted_as_given() -> None:
    """An ordered list of a closed loop is unambiguous: kept (the error names order='given')."""
    th = np.linspace(0.0, 2 * np.pi, 200, endpoint=False)
    ring = np.c_[0.08 * np.cos(th), 0.08 * np.sin(th), 0.0 * th]
    assert _quiet(io.prepare_points, ring, 32).shape == (33, 3)
    with pytest.raises(ValueError, match="order='given'"):
        io.prepare_points(_shuffle(ring), 32)


def test_metres_read_as_millimetres() -> None:
    pts = _sample(500, seed=30, jitter=SIGMA) * 1e-3  # a 0.5 m wire, file in m read as mm
    with pytest.raises(ValueError, match=r"0.0005\d* m along .* expected_length is 0.5 m") as e:
        io.prepare_points(pts, 32, expected_length=0.5)
    assert "1000 x too small: a file in m read as mm" in str(e.value)
    # Without the expected length: a warning, the result still returned.
    with pytest.warns(io.PointsWarning, match="plausible 0.01 to 10 m.*read as mm"):
        io.prepare_points(pts, 32)
    # The other way round (mm read as m): the coordinates are absurd.
    with pytest.raises(ValueError, match=r"absurd coordinate.*mm or cm"):
        io.prepare_points(pts * 1e6, 32, expected_length=0.5)
    with pytest.raises(ValueError, match="1000 x too large: a file in mm read as m"):
        io.prepare_points(pts * 1e6 / 2e2, 32, expected_length=2.5e-3)
    with pytest.raises(ValueError, match=r"ratio 2.0\d*, allowed 1/1.5 to 1.5\): a hidden"):
        io.prepare_points(pts * 1e3, 32, expected_length=0.25)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"order": "random"}, "order must be one of"),
        ({"n_pieces": 2}, "n_pieces must be an integer >= 3"),
        ({"expected_length": -1.0}, "expected_length must be a positive number"),
        ({"length_tolerance": 1.0}, "length_tolerance must be a number > 1"),
        ({"max_gap": 0.0, "order": "sort"}, "max_gap must be a positive number"),
        ({"start": (1.0, 2.0), "order": "sort"}, r"start must be a point"),
        ({"min_cluster": 0, "order": "sort"}, "min_cluster must be an integer >= 1"),
        ({"bin_width": float("nan"), "order": "sort"}, "bin_width must be a positive number"),
        ({"branch_tolerance": "x", "order": "sort"}, "branch_tolerance must be a positive"),
    ],
)
def test_prepare_points_rejects_bad_arguments(kwargs: dict[str, Any], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        io.prepare_points(_sample(50, seed=31), **kwargs)


def test_order_points_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="one frame of shape"):
        io.order_points(np.zeros((2, 10, 3)))
    with pytest.raises(ValueError, match="NaN"):
        io.order_points(np.r_[_sample(10, seed=32), [[np.nan, 0, 0]]])
    with pytest.raises(ValueError, match="too few distinct points"):
        io.order_points(np.repeat(_sample(3, seed=33), 4, axis=0))


@given(
    pts=hnp.arrays(
        np.float64,
        st.tuples(st.integers(1, 40), st.just(3)),
        elements=st.floats(-1.0, 1.0, allow_nan=False),
    ),
    shuffle=st.booleans(),
)
def test_order_points_on_arbitrary_points(pts: np.ndarray, shuffle: bool) -> None:
    """ValueError (one line) or an ordered polyline that :func:`io.validate_points` takes."""
    if shuffle:
        pts = _shuffle(pts)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", io.PointsWarning)
        try:
            out = io.order_points(pts)
        except ValueError as exc:
            assert str(exc) and "\n" not in str(exc)
            return
    assert out.ndim == 2 and out.shape[1] == 3 and out.shape[0] >= 4
    io.validate_points(out)  # finite, no repeated consecutive points: resample takes it


def test_load_points_of_a_cloud_allows_repeated_rows(tmp_path: Path) -> None:
    pts = _sample(100, seed=34)
    cloud = np.r_[pts[:50], pts[49:50], pts[50:]]  # a repeated row, as quantised depth gives
    path = io.save_points(tmp_path / "cloud.csv", cloud, units="mm")
    with pytest.raises(ValueError, match="duplicated consecutive points"):
        io.load_points(path, units="mm")
    back = io.load_points(path, units="mm", ordered=False)
    np.testing.assert_allclose(back, cloud, rtol=1e-15, atol=1e-17)
    nodes = _quiet(io.prepare_points, back, 16, name=str(path))
    np.testing.assert_allclose(nodes, io.resample(pts, 16), rtol=0, atol=1e-12)
