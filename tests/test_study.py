"""The experiment runner's parts: configs, scenario generation, noise, caches, aggregation."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from ds2f_opt.rod import Rod, zero_twist_frames
from ds2f_opt.sim import GroundTruth
from ds2f_opt.study import (
    EvalSpec,
    LoadSpec,
    MethodSpec,
    Reference,
    Scenario,
    _allowed_pieces,
    _direction,
    _pick_pieces,
    _random_design,
    _update_results_doc,
    aggregate,
    build_evals,
    find_config,
    load_config,
    noisy_rod,
)

# --- configs ---------------------------------------------------------------------------------


def test_every_study_config_loads_full_and_quick():
    for name in ("multicontact", "p1", "p2", "scale"):
        full = load_config(name)
        quick = load_config(name, quick=True)
        assert full["name"] == name
        assert isinstance(full["seed"], int)
        assert quick["_quick"] and not full["_quick"]
        # the quick overrides shrink the study but keep the seed and the wire
        assert quick["seed"] == full["seed"]
        assert quick["scenes"]["scene"] == full["scenes"]["scene"]


def test_quick_methods_are_a_subset_by_label():
    full = load_config("multicontact")
    quick = load_config("multicontact", quick=True)
    labels = [m["label"] for m in quick["methods"]]
    assert set(labels) <= {m["label"] for m in full["methods"]}
    assert labels == ["svd", "convex-group"]


def test_find_config_errors_name_the_known_studies(tmp_path):
    with pytest.raises(ValueError, match="multicontact"):
        find_config("no-such-study")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[[methods]]\nlabel = "svd"\n')
    with pytest.raises(ValueError, match="seed"):
        load_config(bad)
    bad.write_text('seed = 1\n[scenes]\ndesign = "spiral"\n[[methods]]\nlabel = "svd"\n')
    with pytest.raises(ValueError, match="design"):
        load_config(bad)
    bad.write_text('seed = 1\n[[methods]]\nlabel = "a"\n[[methods]]\nlabel = "a"\n')
    with pytest.raises(ValueError, match="distinct"):
        load_config(bad)


def test_build_evals_respects_method_restrictions():
    cfg = {
        "seed": 1,
        "evaluation": {
            "noise_mm": [0.0, 1.0],
            "inputs": ["frames", "positions"],
            "twist": ["solve", "zero"],
        },
        "methods": [
            {"label": "a", "method": "svd"},
            {"label": "b", "method": "convex", "twist": ["solve"], "noise_mm": [1.0]},
        ],
    }
    evals = build_evals(cfg)
    a = [e for e in evals if e.method.label == "a"]
    b = [e for e in evals if e.method.label == "b"]
    assert len(a) == 2 * 3  # σ × {frames, positions/solve, positions/zero}
    assert sorted(e.setting for e in b) == ["frames", "positions/solve"]
    assert {e.noise_mm for e in b} == {1.0}
    # keys differ between settings and are stable
    assert len({e.key() for e in evals}) == len(evals)
    assert evals[0].key() == build_evals(cfg)[0].key()


# --- scenario generation ---------------------------------------------------------------------

_N = 32
# A fake unloaded shape: a planar arc, clamps at both ends (the clamped scene's layout).
_ARC = np.column_stack(
    [np.sin(np.linspace(0, 2.5, _N + 1)), np.zeros(_N + 1), -np.cos(np.linspace(0, 2.5, _N + 1))]
)
_TAN = np.diff(_ARC, axis=0)
_TAN /= np.linalg.norm(_TAN, axis=1, keepdims=True)
_REF = Reference(clamp_pieces=(0, _N - 1), free_ends=(False, False), tangents=_TAN)


def _cfg(**scenes):
    base = {
        "kinds": ["clamped"],
        "n_pieces": [_N],
        "contacts": [1, 3, 5],
        "repeats": 6,
        "min_gap": 3,
        "clamp_gap": 3,
        "tangential_fraction": 0.3,
    }
    base.update(scenes)
    return {"seed": 11, "scenes": base}


def test_random_design_is_seeded_and_respects_its_constraints():
    sc, skipped = _random_design(_cfg(), lambda kind, n: _REF)
    again, _ = _random_design(_cfg(), lambda kind, n: _REF)
    assert skipped == []
    assert [s.spec_dict() for s in sc] == [s.spec_dict() for s in again]
    other, _ = _random_design({**_cfg(), "seed": 12}, lambda kind, n: _REF)
    assert [s.spec_dict() for s in sc] != [s.spec_dict() for s in other]
    n_tang = 0
    for s in sc:
        k = dict(s.tags)["K"]
        pieces = [ld.piece for ld in s.loads]
        assert len(pieces) == k
        assert pieces == sorted(pieces)
        assert np.all(np.diff(pieces) > 3)
        assert all(3 < p < _N - 1 - 3 for p in pieces)
        for ld in s.loads:
            m = float(np.linalg.norm(ld.force))
            assert 0.3 <= m <= 1.5
            assert 0.1 <= ld.fraction <= 0.9
            cosang = abs(np.dot(ld.force, _TAN[ld.piece])) / m
            if cosang > math.cos(math.radians(20.0)) - 1e-12:
                n_tang += 1
        assert dict(s.tags)["n_tangential"] <= k
    # 30% of the loads are drawn within 5-20° of the tangent (a random direction falls within
    # 20° of the tangent line with probability 1 - cos 20° = 6%): expect clearly more than 6%.
    total = sum(len(s.loads) for s in sc)
    assert n_tang / total > 0.15


def test_adding_grid_values_keeps_the_other_scenarios():
    small, _ = _random_design(_cfg(contacts=[3]), lambda kind, n: _REF)
    large, _ = _random_design(_cfg(contacts=[1, 3, 5]), lambda kind, n: _REF)
    k3 = [s.spec_dict() for s in large if dict(s.tags)["K"] == 3]
    assert k3 == [s.spec_dict() for s in small]


def test_infeasible_contact_counts_are_skipped_and_reported():
    sc, skipped = _random_design(_cfg(n_pieces=[_N], contacts=[7]), lambda kind, n: _REF)
    # 24 allowed pieces (4..27) hold at most 1 + 23 // 4 = 6 contacts 4 pieces apart
    assert sc == []
    assert len(skipped) == 6 and "K=7" in skipped[0]


def test_pick_pieces_and_allowed_pieces_edge_cases():
    rng = np.random.default_rng(0)
    assert _pick_pieces(rng, [1, 2, 3], 0, 3) == []
    assert _pick_pieces(rng, [5], 2, 3) is None
    assert _pick_pieces(rng, [0, 4, 8], 3, 3) == [0, 4, 8]
    dangling = Reference(clamp_pieces=(7, 24), free_ends=(True, True))
    allowed = _allowed_pieces(dangling, 32, 3, 2)
    assert allowed == [2, 3, *range(11, 21), 28, 29]


def test_nearly_tangential_direction_lies_in_its_cone():
    rng = np.random.default_rng(3)
    t = np.array([0.0, 0.6, 0.8])
    for _ in range(200):
        d = _direction(rng, t, True, (5.0, 20.0))
        assert np.linalg.norm(d) == pytest.approx(1.0)
        ang = math.degrees(math.acos(min(1.0, abs(float(d @ t)))))
        assert 5.0 - 1e-9 <= ang <= 20.0 + 1e-9
    with pytest.raises(ValueError, match="tangents"):
        _direction(rng, None, True, (5.0, 20.0))


def test_scenario_key_depends_on_content_and_simulator_only():
    a = Scenario(0, "clamped", 32, (LoadSpec(10, (0.0, 0.5, -0.3), 0.5),), tags=(("K", 1),))
    b = Scenario(5, "clamped", 32, (LoadSpec(10, (0.0, 0.5, -0.3), 0.5),), tags=(("K", 9),))
    c = Scenario(0, "clamped", 32, (LoadSpec(10, (0.0, 0.5, -0.3), 0.6),))
    assert a.key() == b.key()  # index and tags do not change the equilibrium
    assert a.key() != c.key()
    assert a.key("sim-v1") != a.key("sim-v2")


# --- noise -----------------------------------------------------------------------------------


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


# --- aggregation and docs ----------------------------------------------------------------------


def test_aggregate_micro_averages_and_errors_of_matched_contacts():
    def row(method, tp, fp, fn, t):
        return {
            "method": method,
            "tp": tp,
            "fp": fp,
            "fn": fn,
            "clamp_tp": 2,
            "clamp_fp": 0,
            "clamp_fn": 0,
            "success": 1,
            "time_s": t,
        }

    rows = [row("a", 1, 0, 1, 0.001), row("a", 2, 2, 0, 0.003), row("b", 0, 0, 1, 0.002)]
    crows = [
        {"method": "a", "matched": 1, "rel_err": 0.1, "angle_deg": 1.0, "pos_mm": 2.0},
        {"method": "a", "matched": 1, "rel_err": 0.3, "angle_deg": 3.0, "pos_mm": 4.0},
        {"method": "a", "matched": 0},
        {"method": "b", "matched": 0},
    ]
    out = {r["method"]: r for r in aggregate(rows, crows, ["method"])}
    a = out["a"]
    assert (a["frames"], a["contacts"]) == (2, 4)
    assert a["P"] == pytest.approx(3 / 5)
    assert a["R"] == pytest.approx(3 / 4)
    assert a["F1"] == pytest.approx(2 * 0.6 * 0.75 / 1.35)
    assert a["rel_med"] == pytest.approx(0.2)
    assert a["angle_med"] == pytest.approx(2.0)
    assert a["time_med_ms"] == pytest.approx(2.0)
    assert a["clamp_F1"] == 1.0
    b = out["b"]
    assert b["R"] == 0.0 and b["F1"] == 0.0 and math.isnan(b["rel_med"])


def test_results_doc_block_is_replaced_not_duplicated(tmp_path: Path):
    doc = tmp_path / "results.md"
    doc.write_text("# Results\n\nReading text.\n")
    _update_results_doc("p1", "table one", doc)
    _update_results_doc("p2", "table two", doc)
    _update_results_doc("p1", "table one, rerun", doc)
    text = doc.read_text()
    assert text.count("BEGIN GENERATED p1") == 1
    assert "table one, rerun" in text and "table one\n" not in text
    assert "table two" in text and text.startswith("# Results\n\nReading text.")


def test_method_spec_from_config_freezes_options():
    m = MethodSpec.from_config(
        {"label": "x", "method": "convex", "options": {"solver_options": {"a": [1, 2]}}}
    )
    ev = EvalSpec(0.5, "positions", "solve", m)
    assert ev.setting == "positions/solve"
    hash(m)  # frozen and hashable, so tasks pickle and compare
    assert m.kwargs == {"solver_options": {"a": [1, 2]}}


def test_pick_pieces_is_uniform_over_valid_sets():
    # pieces 0..7, two pieces more than 3 apart: the 10 sets (0,4) (0,5) (0,6) (0,7) (1,5)
    # (1,6) (1,7) (2,6) (2,7) (3,7).  5000 draws: each set 500 ± 21 (binomial σ); a χ² of the
    # 10 counts above 27.9 (p = 0.001 for 9 degrees of freedom) would reject uniformity.
    rng = np.random.default_rng(5)
    counts: dict[tuple[int, ...], int] = {}
    for _ in range(5000):
        key = tuple(_pick_pieces(rng, range(8), 2, 3))
        counts[key] = counts.get(key, 0) + 1
    assert len(counts) == 10
    assert all(b - a > 3 for a, b in counts)
    chi2 = sum((c - 500) ** 2 / 500 for c in counts.values())
    assert chi2 < 27.9


def test_method_restrictions_and_validation():
    m = MethodSpec.from_config({"label": "f", "method": "fit", "only": {"n": [32], "K": [1, 2]}})
    s32 = Scenario(0, "clamped", 32, (), tags=(("K", 2),))
    assert m.applies_to(s32)
    assert not m.applies_to(Scenario(0, "clamped", 20, (), tags=(("K", 2),)))
    assert not m.applies_to(Scenario(0, "clamped", 32, (), tags=(("K", 3),)))
    bad = MethodSpec.from_config({"label": "g", "method": "svd", "only": {"colour": ["red"]}})
    with pytest.raises(ValueError, match="colour"):
        bad.applies_to(s32)
    with pytest.raises(ValueError, match="unknown keys"):
        MethodSpec.from_config({"label": "h", "method": "svd", "optoins": {}})
    with pytest.raises(ValueError, match="not one of"):
        MethodSpec.from_config({"label": "x", "method": "magic"}).validate()
    with pytest.raises(ValueError, match="tol_c9"):
        MethodSpec.from_config({"label": "y", "method": "svd", "options": {"tol_c9": 1}}).validate()
    MethodSpec.from_config({"label": "z", "method": "svd", "options": {"tol_c2": 1e-4}}).validate()


def test_observe_with_smoothing_keeps_clamp_nodes_and_removes_noise():
    from ds2f_opt.study import observe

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
