"""The observed rods: noise spares the clamp nodes, frames follow the noisy tangents, smoothing."""

from __future__ import annotations

import numpy as np
import pytest

from ds2f_opt.lab.evals import EvalSpec, MethodSpec
from ds2f_opt.lab.observe import noisy_rod, observe
from ds2f_opt.rod import Rod, zero_twist_frames
from ds2f_opt.sim import GroundTruth


def _fake_truth(n=12):
    s = np.linspace(0.0, 1.2, n + 1)
    nodes = np.column_stack([0.3 * s, 0.05 * np.sin(3 * s), -0.1 * s**2])
    frames = zero_twist_frames(nodes, twist=np.full(n - 1, 0.02))
    z3 = np.zeros((n, 3))
    return GroundTruth(
        nodes=nodes,
        frames=frames,
        couples=z3,
        internal_forces=z3,
        load_pieces=np.array([5]),
        load_fractions=np.array([0.5]),
        load_points=0.5 * (nodes[5] + nodes[6])[None],
        load_forces=np.array([[0.0, 0.0, -1.0]]),
        load_couples=np.zeros((1, 3)),
        clamp_pieces=np.array([0, n - 1]),
        clamp_forces=np.zeros((2, 3)),
        clamp_couples=np.zeros((2, 3)),
        bend_stiffness=1e-3,
        twist_stiffness=1e-3,
        mass_per_length=0.05,
        gravity=np.array([0.0, 0.0, -9.81]),
        kind="clamped",
        n=n,
        steps=0,
        wall_time_s=0.0,
        max_qvel=0.0,
        converged=True,
        balance_residual=0.0,
        tol=1e-6,
        spec_json="{}",
        aids_json="{}",
    )


def test_noise_spares_clamp_nodes_and_scales_with_sigma():
    gt = _fake_truth()
    z = np.random.default_rng(1).standard_normal(gt.nodes.shape)
    rod = noisy_rod(gt, 1e-3, frames=False, noise=z)
    d = rod.nodes - gt.nodes
    clamp_nodes = [0, 1, gt.n - 1, gt.n]
    np.testing.assert_array_equal(d[clamp_nodes], 0.0)
    free = [j for j in range(gt.n + 1) if j not in clamp_nodes]
    np.testing.assert_allclose(d[free], 1e-3 * z[free], rtol=0, atol=1e-15)
    assert not rod.frames_given
    # σ = 0 returns the true shape exactly, with the simulator's frames
    exact = noisy_rod(gt, 0.0, frames=True)
    np.testing.assert_array_equal(exact.nodes, gt.nodes)
    np.testing.assert_allclose(exact.frames, gt.frames, atol=1e-12)
    with pytest.raises(ValueError, match="noise"):
        noisy_rod(gt, 1e-3, frames=False)


def test_noisy_frames_follow_the_noisy_tangents_and_keep_the_twist():
    gt = _fake_truth()
    z = np.random.default_rng(2).standard_normal(gt.nodes.shape)
    rod = noisy_rod(gt, 2e-3, frames=True, noise=z)
    assert rod.frames_given
    np.testing.assert_allclose(rod.frames[:, :, 0], rod.tangents, atol=1e-12)

    # the twist between neighbouring frames relative to parallel transport is unchanged to
    # first order: compare the relative roll angles of the noisy and true frame sequences
    def roll(r: Rod) -> np.ndarray:
        ref = zero_twist_frames(r.nodes, first_frame=r.frames[0])
        c = np.einsum("nk,nk->n", ref[:, :, 1], r.frames[:, :, 1])
        s = np.einsum("nk,nk->n", ref[:, :, 2], r.frames[:, :, 1])
        return np.arctan2(s, c)

    true_roll = roll(gt.rod(frames=True))
    assert np.max(np.abs(roll(rod) - true_roll)) < 0.02  # ~ (noise angle)² level
    assert np.max(np.abs(true_roll)) > 0.1  # the fake rod is twisted: the test can fail


def test_observe_with_smoothing_keeps_clamp_nodes_and_removes_noise():
    gt = _fake_truth(n=30)
    z = np.random.default_rng(4).standard_normal(gt.nodes.shape)
    m = MethodSpec.from_config({"label": "s", "method": "svd", "smooth": "bending"})
    raw = MethodSpec.from_config({"label": "r", "method": "svd"})
    smoothed, t_smooth = observe(gt, EvalSpec(1.0, "positions", "solve", m), z)
    noisy, t_raw = observe(gt, EvalSpec(1.0, "positions", "solve", raw), z)
    assert t_raw == 0.0 and t_smooth > 0.0
    clamp_nodes = [0, 1, gt.n - 1, gt.n]
    np.testing.assert_array_equal(smoothed.nodes[clamp_nodes], gt.nodes[clamp_nodes])
    # a smooth arc under 1 mm node noise: the smoother must bring the nodes closer to the truth
    err_noisy = np.sqrt(np.mean((noisy.nodes - gt.nodes) ** 2))
    err_smooth = np.sqrt(np.mean((smoothed.nodes - gt.nodes) ** 2))
    assert err_smooth < 0.7 * err_noisy
    framed, _ = observe(gt, EvalSpec(1.0, "frames", "given", m), z)
    np.testing.assert_allclose(framed.frames[:, :, 0], framed.tangents, atol=1e-12)
