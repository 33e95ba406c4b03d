"""Estimator configurations of a study and the settings they run in."""

from __future__ import annotations

import pytest

from ds2f_opt.lab.design import Scenario
from ds2f_opt.lab.evals import EvalSpec, MethodSpec, build_evals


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


def test_method_spec_from_config_freezes_options():
    m = MethodSpec.from_config(
        {"label": "x", "method": "convex", "options": {"solver_options": {"a": [1, 2]}}}
    )
    ev = EvalSpec(0.5, "positions", "solve", m)
    assert ev.setting == "positions/solve"
    hash(m)  # frozen and hashable, so tasks pickle and compare
    assert m.kwargs == {"solver_options": {"a": [1, 2]}}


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
