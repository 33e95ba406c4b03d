"""Property-based tests of the file boundary and shape preparation (:mod:`ds2f_opt.io`).

- Any file content under any supported suffix (random bytes, broken CSV/JSON text, odd
  arrays): ``load_points`` raises ``ValueError`` (or ``FileNotFoundError`` for a missing
  file) or returns finite float64 points of shape ``(M, 3)`` / ``(T, M, 3)`` in m.
- ``save_points`` then ``load_points`` round-trips in every format and unit.
- ``validate_points``, ``resample`` and ``smooth`` on arbitrary arrays: ``ValueError`` or a
  finite, well-formed result; deterministic; inputs untouched.
"""

from __future__ import annotations

import json
import tempfile
import warnings
from pathlib import Path

import numpy as np
from conftest import examples
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from ds2f_opt import io

SUFFIXES = (".npy", ".npz", ".csv", ".txt", ".json")


def _strict(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            return fn(*args, **kwargs)
        except ValueError as exc:
            assert str(exc)
            return exc


def _assert_points(pts: np.ndarray) -> None:
    assert pts.dtype == np.float64 and pts.ndim in (2, 3) and pts.shape[-1] == 3
    assert np.all(np.isfinite(pts))
    assert np.abs(pts).max() <= io.MAX_COORDINATE


@st.composite
def curves(draw: st.DrawFn, min_points: int = 4, max_points: int = 40) -> np.ndarray:
    """Measured-looking wire points (m): a smooth curve plus a little noise."""
    m = draw(st.integers(min_points, max_points))
    length = draw(st.sampled_from([0.05, 0.5, 2.0]))
    s = np.linspace(0.0, 1.0, m)
    a = draw(hnp.arrays(np.float64, 3, elements=st.floats(-0.3, 0.3)))
    x = np.stack([s, a[0] * np.sin(3 * s + a[1]), a[2] * s**2], axis=1) * length
    noise = draw(st.sampled_from([0.0, 1e-5, 1e-3]))
    rng = np.random.default_rng(draw(st.integers(0, 1000)))
    return x + noise * length * rng.normal(size=x.shape)


text_content = st.one_of(
    st.text(max_size=200),
    st.lists(
        st.lists(
            st.one_of(
                st.floats(allow_nan=True, allow_infinity=True).map(repr),
                st.sampled_from(["x", "y", "z", "frame", "", "1e999", "#"]),
            ),
            min_size=1,
            max_size=5,
        ),
        max_size=8,
    ).map(lambda rows: "\n".join(",".join(r) for r in rows)),
)
json_content = st.recursive(
    st.one_of(st.none(), st.booleans(), st.floats(allow_nan=False), st.integers(), st.text()),
    lambda inner: st.one_of(
        st.lists(inner, max_size=5), st.dictionaries(st.sampled_from(["points", "a"]), inner)
    ),
    max_leaves=20,
).map(json.dumps)


@given(
    suffix=st.sampled_from(SUFFIXES),
    content=st.one_of(st.binary(max_size=300), text_content.map(str.encode)),
)
def test_load_points_on_arbitrary_files(suffix: str, content: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"shape{suffix}"
        path.write_bytes(content)
        out = _strict(io.load_points, path, units="mm")
    if isinstance(out, ValueError):
        return
    _assert_points(out)


@given(content=json_content)
def test_load_points_on_arbitrary_json(content: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "shape.json"
        path.write_text(content)
        out = _strict(io.load_points, path)
    if not isinstance(out, ValueError):
        _assert_points(out)


@given(
    arr=hnp.arrays(
        st.sampled_from([np.float64, np.float32, np.int64]),
        hnp.array_shapes(min_dims=1, max_dims=3, max_side=6),
    ),
    suffix=st.sampled_from([".npy", ".npz"]),
)
def test_load_points_on_arbitrary_arrays(arr: np.ndarray, suffix: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"shape{suffix}"
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            (np.save if suffix == ".npy" else lambda p, a: np.savez(p, points=a))(path, arr)
        out = _strict(io.load_points, path)
    if not isinstance(out, ValueError):
        _assert_points(out)
        np.testing.assert_array_equal(out, arr.astype(np.float64))


@given(pts=curves(), suffix=st.sampled_from(SUFFIXES), units=st.sampled_from(sorted(io.UNITS)))
def test_save_load_round_trip(pts: np.ndarray, suffix: str, units: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = io.save_points(Path(d) / f"shape{suffix}", pts, units=units)
        back = io.load_points(path, units=units)
    # Text formats print 17 significant digits; unit conversion costs a rounding each way.
    np.testing.assert_allclose(back, pts, rtol=1e-15, atol=4e-16 * float(np.abs(pts).max()))


@given(arr=hnp.arrays(np.float64, hnp.array_shapes(min_dims=0, max_dims=3, max_side=8)))
def test_validate_points_on_arbitrary_arrays(arr: np.ndarray) -> None:
    out = _strict(io.validate_points, arr)
    if not isinstance(out, ValueError):
        _assert_points(out)


@given(pts=curves(), n_pieces=st.one_of(st.integers(-2, 60), st.sampled_from([2.5, "8", None])))
def test_resample_is_well_formed(pts: np.ndarray, n_pieces) -> None:
    before = pts.copy()
    out = _strict(io.resample, pts, n_pieces)
    np.testing.assert_array_equal(pts, before)
    if isinstance(out, ValueError):
        return
    assert out.shape == (int(n_pieces) + 1, 3) and np.all(np.isfinite(out))
    np.testing.assert_array_equal(out[0], pts[0])
    chords = np.linalg.norm(np.diff(out, axis=0), axis=1)
    np.testing.assert_allclose(chords, chords.mean(), rtol=1e-6)  # equal chords
    assert np.array_equal(out, io.resample(pts, n_pieces))  # deterministic


@given(
    pts=curves(min_points=5, max_points=16),
    method=st.sampled_from([*io.SMOOTHERS, "gauss"]),
    noise=st.one_of(st.none(), st.sampled_from([0.0, 1e-5, 1e-3, -1.0, float("nan")])),
    clamps=st.one_of(st.none(), st.just((0,)), st.lists(st.integers(-1, 50), max_size=2)),
)
# The energy smoother relaxes up to its max_steps (20000) when the given noise over-states the
# data's (~0.5 s at 16 nodes, 6 s at 40): bounded here, fewer examples, small shapes.
@settings(max_examples=examples())
def test_smooth_is_well_formed(pts: np.ndarray, method: str, noise, clamps) -> None:
    before = pts.copy()
    opts = {"max_steps": 300} if method == "energy" else {}
    out = _strict(io.smooth, pts, method, noise=noise, clamps=clamps, **opts)
    np.testing.assert_array_equal(pts, before)
    if isinstance(out, ValueError):
        return
    assert out.shape == pts.shape and out.dtype == np.float64 and np.all(np.isfinite(out))
    for c in clamps or ():
        np.testing.assert_array_equal(out[c : c + 2], pts[c : c + 2])  # clamp nodes kept
    assert np.array_equal(out, io.smooth(pts, method, noise=noise, clamps=clamps, **opts))
