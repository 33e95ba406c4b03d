"""Issue 15's acceptance for point clouds: a 200-point camera frame of a clamped wire with one
contact, σ = 0.5 mm, in order and fully shuffled, gives the contact the exact ordered nodes give
at that noise; a branching or gapped cloud is refused by the CLI with exit code 2 and one line.

The wire: the README's (0.5 m, 32 pieces, both end pieces clamped, ends 0.42 m apart), pushed
on piece 12 by (0, 0.4, -0.2) N, an exact equilibrium of the static forward model.  The camera
sees 200 points spread evenly along the wire (the equilibrium's polyline) with independent
Gaussian noise σ = 0.5 mm per coordinate; the clamps' poses are known, so their nodes are
replaced by the exact ones after ``io.prepare_points`` (as the README does).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

import ds2f_opt as ds
from ds2f_opt import cli, io
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium

MAT = ds.Material.round(radius=3e-3, youngs_modulus=3e7, shear_modulus=1e7, density=2000)
N = 32
SIGMA = 5e-4
FORCE = np.array([0.0, 0.4, -0.2])
PIECE = 12
#: Node indices fixed by the clamps (pieces 0 and 31).
HELD = [0, 1, N - 1, N]


@pytest.fixture(scope="module")
def wire() -> np.ndarray:
    """The exact nodes (N + 1, 3) of the pushed wire (m)."""
    ell = np.full(N, 0.5 / N)
    held = [
        ClampPose(0, np.zeros(3), np.eye(3)),
        ClampPose(N - 1, [0.42 - ell[-1], 0, 0], np.eye(3)),
    ]
    eq = equilibrium(ell, MAT, held, [PointLoad(PIECE, FORCE, 0.5)])
    assert eq.converged
    return np.asarray(eq.nodes)


def _along(x: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points at arc lengths ``s`` (m) along the polyline ``x``."""
    seg = np.linalg.norm(np.diff(x, axis=0), axis=1)
    cum = np.r_[0.0, np.cumsum(seg)]
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    r = ((s - cum[k]) / seg[k])[:, None]
    return x[k] + r * (x[k + 1] - x[k])


def _camera(x: np.ndarray, m: int, seed: int) -> np.ndarray:
    """``m`` noisy points (σ = 0.5 mm) spread evenly along the wire, in order, m."""
    length = float(np.linalg.norm(np.diff(x, axis=0), axis=1).sum())
    pts = _along(x, np.linspace(0.0, length, m))
    return pts + np.random.default_rng(seed).normal(0.0, SIGMA, pts.shape)


def _fit(x: np.ndarray, nodes: np.ndarray) -> ds.Estimate:
    """The camera default (method="fit") on nodes whose clamp nodes are the known ones."""
    nodes = np.array(nodes)
    nodes[HELD] = x[HELD]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ds.WeakEstimateWarning)
        return ds.estimate(ds.Rod(nodes), MAT, method="fit", noise=SIGMA, clamps=(0, N - 1))


def _contact(est: ds.Estimate) -> ds.Contact:
    assert est.success, est.status
    assert len(est.external_contacts) == 1, est.external_contacts
    return est.external_contacts[0]


def test_camera_frame_in_order_and_shuffled_gives_the_nodes_contact(wire: np.ndarray) -> None:
    pts = _camera(wire, 200, seed=0)
    ordered = io.prepare_points(pts, N, expected_length=0.5)
    shuffled_pts = pts[np.random.default_rng(1).permutation(len(pts))]
    shuffled = io.prepare_points(shuffled_pts, N, expected_length=0.5, start=pts[0])
    # Ordering a fully shuffled frame recovers the frame's own order: the same nodes.
    np.testing.assert_allclose(shuffled, ordered, rtol=0.0, atol=1e-12)
    # The resampled nodes lie on the wire to the noise: within 4σ per coordinate plus the
    # chord error of a 200-point polyline (a fraction of a micrometre here).
    assert float(np.abs(ordered - wire).max()) < 4 * SIGMA
    reference = wire + np.random.default_rng(2).normal(0.0, SIGMA, wire.shape)
    cam, ref = _contact(_fit(wire, ordered)), _contact(_fit(wire, reference))
    # The same contact: the pushed piece, found from the camera frame as from the nodes.
    assert (cam.first_piece, cam.last_piece) == (ref.first_piece, ref.last_piece)
    assert cam.first_piece <= PIECE <= cam.last_piece
    # Its force at this noise: a 0.45 N push seen through 0.5 mm of noise on 15.6 mm pieces
    # (couple noise ~ EI·σ/ℓ² is comparable to the push's own couple): the fit's measured error
    # at σ = 0.5 mm is ~5-45 % over seeds for a push this small, so within 50 % in magnitude
    # and 30° in direction, for both inputs.
    for c in (cam, ref):
        f = c.force
        cos = float(f @ FORCE) / (np.linalg.norm(f) * np.linalg.norm(FORCE))
        assert np.degrees(np.arccos(min(cos, 1.0))) < 30.0
        assert 0.5 < np.linalg.norm(f) / np.linalg.norm(FORCE) < 1.5


MATERIAL = ["--bend-stiffness", f"{MAT.bend_stiffness:g}", "--twist-stiffness", "1e-3"]


def _branch(x: np.ndarray) -> np.ndarray:
    """The 200-point frame and a 0.12 m branch of 48 points leaving the wire's middle node."""
    pts = _camera(x, 200, seed=3)
    side = np.cross(x[N // 2 + 1] - x[N // 2], [0.0, 0.0, 1.0])
    side /= np.linalg.norm(side)
    arm = x[N // 2] + np.linspace(0.0025, 0.12, 48)[:, None] * side
    return np.concatenate([pts, arm + np.random.default_rng(4).normal(0.0, SIGMA, arm.shape)])


def _gap(x: np.ndarray) -> np.ndarray:
    """The 200-point frame without its points between 0.2 and 0.28 m along the wire."""
    pts = _camera(x, 200, seed=5)
    s = np.linspace(0.0, float(np.linalg.norm(np.diff(x, axis=0), axis=1).sum()), 200)
    return pts[(s < 0.2) | (s > 0.28)]


@pytest.mark.parametrize(("make", "fragment"), [(_branch, "branch"), (_gap, "gap")])
@pytest.mark.parametrize("shuffle", [False, True], ids=["in-order", "shuffled"])
def test_branching_or_gapped_cloud_is_exit_2_and_one_line(
    wire: np.ndarray,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    make: object,
    fragment: str,
    shuffle: bool,
) -> None:
    pts = make(wire)  # type: ignore[operator]
    if shuffle:
        pts = pts[np.random.default_rng(6).permutation(len(pts))]
    path = io.save_points(tmp_path / "cloud.csv", pts, units="mm")
    code = cli.main(["estimate", str(path), "--units", "mm", "--noise", "0.0005", *MATERIAL])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == cli.EXIT_BAD_INPUT == 2, err
    assert len(lines) == 1 and lines[0].startswith("ds2f-opt: error:"), err
    assert "Traceback" not in err and fragment in lines[0], err
