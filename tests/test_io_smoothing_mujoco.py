"""Smoothing measured shapes reduces the force error (MuJoCo ground truth, σ = 1 mm).

The force of a contact is the jump of the folded internal force ``G`` between the undisturbed
runs on either side (the paper's ``f = F_R^k - F_R^l``; ``G`` of a run by least squares over its
pieces, as the svd method pools it).  The sections are given (pieces 2-13 and 17-29 around the
contact on piece 15, clamps on 0 and 31), so the test measures how much force information the
smoothed positions carry, not the window detector: the window detector itself fails at this
noise with or without smoothing (DESIGN.md section 7: the window method breaks from ~0.1 mm).
"""

from __future__ import annotations

import numpy as np
import pytest

import ds2f_opt as ds
from ds2f_opt import io
from ds2f_opt.problem import make_problem
from ds2f_opt.so3 import skew

pytest.importorskip("mujoco")

SIGMA = 1e-3
SEEDS = range(6)
RUNS = ((2, 13), (17, 29))


@pytest.fixture(scope="module")
def truth():  # type: ignore[no-untyped-def]
    from ds2f_opt.sim import Load, SceneSpec, simulate

    spec = SceneSpec(kind="clamped", n_pieces=32)
    return simulate(spec, [Load(15, (0.0, 0.5, -0.3))], tol=1e-6)


def _run_force(problem, first: int, last: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    a = skew(problem.rod.edges[first : last + 1]).reshape(-1, 3)
    return np.linalg.lstsq(a, problem.rhs[first : last + 1].reshape(-1), rcond=None)[0]


def _force_error(truth, nodes: np.ndarray) -> float:  # type: ignore[no-untyped-def]
    # Positions only, zero-twist couples (the paper's camera mode).
    problem = make_problem(ds.Rod(nodes), truth.material, gravity=truth.gravity, twist="zero")
    f = _run_force(problem, *RUNS[0]) - _run_force(problem, *RUNS[1])
    f0 = truth.load_forces[0]
    return float(np.linalg.norm(f - f0) / np.linalg.norm(f0))


def _noisy(truth, seed: int) -> np.ndarray:  # type: ignore[no-untyped-def]
    y = truth.nodes.copy()
    free = np.ones(y.shape[0], dtype=bool)
    free[[0, 1, 31, 32]] = False  # clamp poses are known
    y[free] += np.random.default_rng(seed).normal(0.0, SIGMA, (int(free.sum()), 3))
    return y


def test_exact_shape_gives_the_force(truth) -> None:  # type: ignore[no-untyped-def]
    # Zero-twist couples on the exact shape: ~1e-3 relative (DESIGN.md section 7: ~1%).
    assert _force_error(truth, truth.nodes) < 0.01


@pytest.mark.parametrize("method", ["bending", "energy"])
def test_smoothing_reduces_force_error_at_1mm(truth, method: str) -> None:  # type: ignore[no-untyped-def]
    raw, smoothed = [], []
    for seed in SEEDS:
        y = _noisy(truth, seed)
        opts = {"material": truth.material} if method == "energy" else {}
        x = io.smooth(y, method, noise=SIGMA, clamps=truth.clamp_pieces, **opts)
        np.testing.assert_array_equal(x[[0, 1, 31, 32]], y[[0, 1, 31, 32]])
        raw.append(_force_error(truth, y))
        smoothed.append(_force_error(truth, x))
    # Measured (seeds 0-7): raw median 9.1 (905%), bending 0.19, energy 0.30.  Joint-angle noise
    # of √6 σ/ℓ ≈ 0.16 rad swamps the force without smoothing.
    assert np.median(raw) > 2.0
    assert np.median(smoothed) < 0.45
    assert np.median(smoothed) < 0.1 * np.median(raw)


def test_bending_beats_energy_at_1mm(truth) -> None:  # type: ignore[no-untyped-def]
    """The bending fit with the discrepancy rule is the better smoother (DESIGN.md section 7)."""
    bend, energy = [], []
    for seed in SEEDS:
        y = _noisy(truth, seed)
        bend.append(_force_error(truth, io.smooth(y, "bending", noise=SIGMA, clamps=(0, 31))))
        energy.append(
            _force_error(
                truth,
                io.smooth(y, "energy", noise=SIGMA, clamps=(0, 31), material=truth.material),
            )
        )
    assert np.median(bend) < np.median(energy)
