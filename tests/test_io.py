"""Point files, validation, resampling and smoothing (ds2f_opt.io)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ds2f_opt import Material, Rod, io


def _arc(n_points: int = 200, radius: float = 0.2, angle: float = 2.0) -> np.ndarray:
    """Points on a circular arc in the x-z plane (m)."""
    t = np.linspace(0.0, angle, n_points)
    return np.c_[radius * np.sin(t), np.zeros_like(t), radius * (1 - np.cos(t))]


def _wire(n: int = 32) -> np.ndarray:
    """A smooth, non-planar wire shape of n equal pieces (m), ~0.4 m long."""
    s = np.linspace(0.0, 1.0, 400)
    dense = np.c_[
        0.3 * s,
        0.05 * np.sin(np.pi * s) + 0.02 * np.maximum(0.0, s - 0.5),
        -0.1 * np.sin(np.pi * s) ** 2,
    ]
    return io.resample(dense, n)


# --- files ---------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".npy", ".npz", ".csv", ".json"])
def test_save_load_roundtrip_converts_units(tmp_path: Path, suffix: str) -> None:
    pts = _arc(20, radius=0.02)
    path = io.save_points(tmp_path / f"p{suffix}", pts, units="mm")
    back = io.load_points(path, units="mm")
    np.testing.assert_allclose(back, pts, rtol=0, atol=1e-15)
    # The same file read as metres is 1000 times larger (conversion only at the boundary).
    raw = io.load_points(path, units="m")
    np.testing.assert_allclose(raw, pts * 1000.0, rtol=1e-12)


def test_csv_with_header_comments_and_whitespace(tmp_path: Path) -> None:
    p = tmp_path / "p.txt"
    p.write_text("# a comment\nx y z\n0 0 0\n1 0 0\n2 1 0\n3 1 1\n")
    np.testing.assert_allclose(io.load_points(p, units="cm")[-1], [0.03, 0.01, 0.01])


def test_sequence_csv_and_npy(tmp_path: Path) -> None:
    seq = np.stack([_arc(10), _arc(10) + np.array([0.0, 0.01, 0.0])])
    for suffix in (".csv", ".npy", ".json"):
        path = io.save_points(tmp_path / f"s{suffix}", seq)
        back = io.load_points(path)
        assert back.shape == (2, 10, 3)
        np.testing.assert_allclose(back, seq, atol=1e-15)


def test_npz_key_and_json_object(tmp_path: Path) -> None:
    pts = _arc(8)
    np.savez(tmp_path / "g.npz", nodes=pts, other=np.zeros(3))
    np.testing.assert_allclose(io.load_points(tmp_path / "g.npz"), pts)
    np.savez(tmp_path / "h.npz", a=pts, b=pts)
    with pytest.raises(ValueError, match="which array"):
        io.load_points(tmp_path / "h.npz")
    np.testing.assert_allclose(io.load_points(tmp_path / "h.npz", key="b"), pts)
    (tmp_path / "o.json").write_text(json.dumps({"points": pts.tolist()}))
    np.testing.assert_allclose(io.load_points(tmp_path / "o.json"), pts)


def test_missing_file_and_unknown_suffix(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        io.load_points(tmp_path / "nope.csv")
    (tmp_path / "p.xyz").write_text("0 0 0\n")
    with pytest.raises(ValueError, match="unknown file type"):
        io.load_points(tmp_path / "p.xyz")
    with pytest.raises(ValueError, match="units"):
        io.load_points(tmp_path / "p.xyz", units="inch")


# --- validation ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("points", "match"),
    [
        (np.zeros((5, 2)), "2 columns"),
        (np.zeros((5, 4)), "4 columns"),
        (np.array([[0, 0, 0], [1, 0, 0], [np.nan, 0, 0], [3, 0, 0], [4, 1, 0]]), "row"),
        (np.array([[0, 0, 0], [1, 0, 0]]), "too few"),
        (np.array([[0, 0, 0], [1, 0, 0], [1, 0, 0], [2, 0, 0], [3, 1, 0]]), "duplicated"),
        (_arc(10) * 1000.0, "absurd"),
        (_arc(10) * 1e-7, "absurd"),
    ],
)
def test_validate_rejects(points: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        io.validate_points(points)


def test_load_hints_at_mm_for_absurd_metres(tmp_path: Path) -> None:
    path = io.save_points(tmp_path / "p.csv", _arc(10), units="mm")
    with pytest.raises(ValueError, match="--units mm"):
        io.load_points(path)


def test_csv_wrong_columns_and_text(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("x,y\n0,0\n1,0\n2,0\n3,1\n")
    with pytest.raises(ValueError, match="expected 3 columns"):
        io.load_points(tmp_path / "a.csv")
    (tmp_path / "b.csv").write_text("0,0,0\n1,0,zz\n")
    with pytest.raises(ValueError, match="non-numeric"):
        io.load_points(tmp_path / "b.csv")


# --- resampling ----------------------------------------------------------------------------
def test_resample_equal_chords_on_arc() -> None:
    pts = _arc(500)
    nodes = io.resample(pts, 16)
    ell = np.linalg.norm(np.diff(nodes, axis=0), axis=1)
    # Equal chords to the bisection tolerance (1e-12 of the arc length).
    assert np.ptp(ell) < 1e-9 * ell.mean()
    np.testing.assert_array_equal(nodes[0], pts[0])
    np.testing.assert_array_equal(nodes[-1], pts[-1])
    # Nodes lie on the dense polyline, which is within its sagitta (r θ²/8 ≈ 3e-6 m) of the circle.
    r = np.hypot(nodes[:, 0], nodes[:, 2] - 0.2)
    assert np.abs(r - 0.2).max() < 4e-6


def test_resample_from_few_points_and_bad_n() -> None:
    line = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    nodes = io.resample(line, 4)
    np.testing.assert_allclose(nodes[:, 0], [0, 0.25, 0.5, 0.75, 1.0], atol=1e-12)
    with pytest.raises(ValueError, match="n_pieces"):
        io.resample(line, 2)


# --- smoothing -----------------------------------------------------------------------------
def _noisy(sigma: float, seed: int, clamps: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    true = _wire()
    y = true + np.random.default_rng(seed).normal(0.0, sigma, true.shape)
    for c in clamps:  # clamp poses are known exactly
        y[[c, c + 1]] = true[[c, c + 1]]
    return true, y


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean((a - b) ** 2)))


@pytest.mark.parametrize("method", ["bending", "energy"])
def test_smoothing_reduces_node_error_and_keeps_clamps(method: str) -> None:
    clamps = (0, 31)
    node_raw, node, angle_raw, angle = [], [], [], []
    for seed in range(5):
        true, y = _noisy(1e-3, seed, clamps)
        x = io.smooth(y, method, noise=1e-3, clamps=clamps)
        for c in clamps:
            np.testing.assert_array_equal(x[[c, c + 1]], y[[c, c + 1]])
        node_raw.append(_rms(y, true))
        node.append(_rms(x, true))
        phi = Rod(true).turning_angles()
        angle_raw.append(_rms(Rod(y).turning_angles(), phi))
        angle.append(_rms(Rod(x).turning_angles(), phi))
    # Noise of 1 mm on 12 mm pieces.  What the couples need is the turning angles: both
    # smoothers cut their error at least 3-fold (measured 0.06-0.16 of raw over these seeds).
    # The nodes themselves get closer to the truth too (measured 0.48-0.92 of raw).
    assert np.mean(angle) < 0.33 * np.mean(angle_raw)
    assert np.mean(node) < np.mean(node_raw)


def test_bending_discrepancy_rule_matches_noise() -> None:
    _, y = _noisy(5e-4, 1, (0, 31))
    r = io.smooth_bending(y, noise=5e-4, clamps=(0, 31))
    # The rule sets the rms displacement of the free coordinates to σ (bisection to 1e-3 in log λ).
    assert r.rms_displacement == pytest.approx(5e-4, rel=2e-3)
    assert r.fixed == (0, 1, 31, 32)


def test_bending_keeps_straight_line_and_zero_noise() -> None:
    line = np.c_[np.linspace(0, 0.3, 21), np.zeros(21), np.zeros(21)]
    np.testing.assert_allclose(io.smooth(line, weight=1e6), line, atol=1e-10)
    y = _noisy(1e-3, 0, ())[1]
    np.testing.assert_array_equal(io.smooth(y, noise=0.0), y)


def test_estimate_noise_recovers_sigma() -> None:
    for sigma in (2e-4, 1e-3):
        _, y = _noisy(sigma, 3, ())
        # 33 nodes x 3 coordinates: a median-based estimate within 30%.
        assert io.estimate_noise(y) == pytest.approx(sigma, rel=0.3)


def test_energy_rule_stops_when_J_stops_increasing() -> None:
    _, y = _noisy(1e-3, 2, (0, 31))
    mat = Material(bend_stiffness=2e-3, twist_stiffness=1.5e-3)
    r = io.smooth_energy(y, clamps=(0, 31), material=mat, noise=1e-3)
    assert r.iterations > 0
    # One more relaxation step from the result must not increase J (the stopping rule).
    e_y = io._der_energy(y, mat.bend_stiffness)
    j = (e_y - io._der_energy(r.nodes, mat.bend_stiffness)) - r.weight * np.linalg.norm(
        r.nodes - y, axis=1
    ).sum()
    assert j > 0
    # A weight far above the noise gradient stops at once.
    big = io.smooth_energy(y, clamps=(0, 31), material=mat, weight=1e6)
    assert big.iterations == 0
    np.testing.assert_array_equal(big.nodes, y)


def test_smooth_rejects_bad_method_and_options() -> None:
    y = _wire()
    with pytest.raises(ValueError, match="smoothing method"):
        io.smooth(y, "gcv")
    with pytest.raises(ValueError, match="unknown smoothing option"):
        io.smooth(y, "bending", step=0.1)
    with pytest.raises(ValueError, match="clamps"):
        io.smooth(y, clamps=(40,))
    with pytest.raises(ValueError, match="noise"):
        io.smooth(y, noise=-1.0)
