"""The twist solve's closed-form couples (ds2f_opt.solvers.twist) against the rod model."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import DEFAULT_MATERIAL, smooth_nodes

import ds2f_opt as ds
from ds2f_opt import elastic
from ds2f_opt.problem import make_problem
from ds2f_opt.solvers import twist as tw


@pytest.mark.parametrize("model", ["cable", "der"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_twist_couples_equal_the_model_with_twisted_frames(model: str, seed: int) -> None:
    """Closed form == elastic_torques of zero_twist_frames(twist=ψ), to rounding."""
    x = smooth_nodes(24, max_turn=0.5, unequal=True, seed=seed)
    p = make_problem(ds.Rod(x), DEFAULT_MATERIAL, model=model)
    psi = np.random.default_rng(seed).uniform(-1.0, 1.0, p.n - 1)
    c = tw.twist_couples(p, psi)
    frames = ds.zero_twist_frames(x, twist=psi)
    ref = ds.elastic_torques(ds.Rod(x, frames), DEFAULT_MATERIAL, model)
    assert np.abs(c - ref).max() <= 1e-13 * np.abs(ref).max()
    # Zero twist reproduces the positions-only couples of the problem.
    assert np.abs(tw.twist_couples(p, np.zeros(p.n - 1)) - p.couples).max() <= 1e-15


@pytest.mark.parametrize("model", ["cable", "der"])
@pytest.mark.parametrize("psi0", [0.0, 1e-4, 0.3, -1.2])
def test_joint_term_derivatives(model: str, psi0: float) -> None:
    """Analytic dP/dψ, dQ/dψ against central differences (h = 1e-6: error ~h², ~1e-9 rel)."""
    x = smooth_nodes(12, max_turn=0.4, seed=3)
    shift = x[6] + (x[6] - x[5]) - x[7]
    x[7:] += shift  # joint 6 straight (t^5 = t^6): the axis b is arbitrary there
    p = make_problem(ds.Rod(x), DEFAULT_MATERIAL, model=model)
    jm = tw.joint_model(p)
    j = np.arange(1, p.n)
    psi = np.full(p.n - 1, psi0)
    _, _, dp, dq = elastic.joint_terms(jm, j, psi)
    h = 1e-6
    p1, q1, _, _ = elastic.joint_terms(jm, j, psi + h)
    p0, q0, _, _ = elastic.joint_terms(jm, j, psi - h)
    scale = np.abs(dp).max()
    assert np.abs((p1 - p0) / (2 * h) - dp).max() <= 1e-7 * scale
    assert np.abs((q1 - q0) / (2 * h) - dq).max() <= 1e-7 * scale


def test_straight_rod_twist_is_pure_torsion() -> None:
    """On a straight rod a twist ψ_j gives the joint moment GJ ψ_j / ℓ along the axis."""
    n = 10
    x = np.zeros((n + 1, 3))
    x[:, 0] = np.linspace(0.0, 0.3, n + 1)
    p = make_problem(ds.Rod(x), DEFAULT_MATERIAL)
    psi = np.linspace(-0.4, 0.5, n - 1)
    c = tw.twist_couples(p, psi)
    m = DEFAULT_MATERIAL.twist_stiffness * psi / 0.03
    expected = np.zeros(n)
    expected[:-1] += m
    expected[1:] -= m
    assert np.allclose(c[:, 0], expected, rtol=1e-12, atol=1e-15)
    assert np.allclose(c[:, 1:], 0.0, atol=1e-15)


def test_bad_inputs() -> None:
    p = make_problem(ds.Rod(smooth_nodes(8)), DEFAULT_MATERIAL)
    with pytest.raises(ValueError, match="angles"):
        tw.twist_couples(p, np.zeros(3))
    with pytest.raises(ValueError, match="overlap"):
        tw.solve_twist(p, [(0, 3), (3, 6)])
    with pytest.raises(ValueError, match="runs"):
        tw.linear_twist(p, [(5, 9)])
