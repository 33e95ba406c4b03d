"""The method contract: every registered method runs the same known-answer cases, chosen by the
capabilities it declares (ds2f_opt.registry), and keeps the contract's promises.

Known answers:

- ``synthetic.synthetic_case``: any shape, chosen loads and the couples that balance every
  piece exactly, given as ``torques=`` (methods that accept them): exact to rounding;
- a static equilibrium of the discrete cable rod between two clamps (the forward model), given
  as positions only (every method): the balance-equation methods are exact to the twist
  solve's tolerance; the fit to its documented noise floor.
"""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from synthetic import synthetic_case

import ds2f_opt as ds
from ds2f_opt import registry
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium

NAMES = registry.names()
MAT = ds.Material(bend_stiffness=2.0e-4, twist_stiffness=1.5e-4, mass_per_length=0.04)


def with_capability(name: str, value: object = True) -> list[str]:
    return [m for m in NAMES if getattr(registry.get(m).capabilities, name) == value]


def forward_case(n: int = 24) -> tuple[ds.Rod, list[tuple[int, np.ndarray]]]:
    """A cable equilibrium clamped at pieces 0 and n-1 with two contacts, and its true loads."""
    ell = np.full(n, 0.5 / n)
    r0 = Rotation.from_rotvec([0.0, 0.3, 0.0]).as_matrix()
    r1 = Rotation.from_rotvec([0.0, -0.3, 0.0]).as_matrix()
    end = np.array([0.85 * ell.sum(), 0.0, 0.0])
    clamps = [ClampPose(0, np.zeros(3), r0), ClampPose(n - 1, end - ell[-1] * r1[:, 0], r1)]
    loads = [(n // 3, (0.0, 0.05, -0.02)), (2 * n // 3, (0.02, -0.03, 0.01))]
    eq = equilibrium(ell, MAT, clamps, [PointLoad(p, f, 0.5) for p, f in loads], (0, 0, -9.81))
    assert eq.converged
    truth = [(p, np.asarray(f)) for p, f in loads]
    truth += [(0, eq.clamp_forces[0]), (n - 1, eq.clamp_forces[1])]
    return ds.Rod(eq.nodes), truth


def assert_sections_carry(est: ds.Estimate, loads: list, rtol: float) -> None:
    """Every section's force is the sum of the true loads on its pieces; none is missed."""
    scale = max(float(np.linalg.norm(f)) for _, f in loads)
    covered: set[int] = set()
    for c in est.contacts:
        inside = [f for p, f in loads if c.first_piece <= p <= c.last_piece]
        expected = np.sum(inside, axis=0) if inside else np.zeros(3)
        np.testing.assert_allclose(c.force, expected, atol=rtol * scale)
        covered.update(c.pieces)
    assert all(p in covered for p, _ in loads)


# --- declarations ----------------------------------------------------------------------------


def test_methods_lists_every_registered_method() -> None:
    listed = ds.methods()
    assert tuple(listed) == NAMES and set(NAMES) >= {"svd", "convex", "fit"}
    for name, m in listed.items():
        assert m.name == name
        text = m.describe()
        assert all(o.name in text for o in m.options)


@pytest.mark.parametrize("name", NAMES)
def test_defaults_are_admissible_and_declared_once(name: str) -> None:
    m = registry.get(name)
    assert dict(m.parse_options({})) == dict(m.defaults)
    assert set(m.defaults) == set(m.option_names)
    for o in m.options:
        if o.default is not None:
            m.parse_options({o.name: o.default})


@pytest.mark.parametrize("name", NAMES)
def test_unknown_option_and_wrong_type_are_type_errors(name: str) -> None:
    m = registry.get(name)
    with pytest.raises(TypeError, match="unknown option"):
        m.parse_options({"no_such_option": 1})
    for o in m.options:
        if "any" not in o.kinds:
            with pytest.raises(TypeError, match=o.name):
                m.parse_options({o.name: object()})


@pytest.mark.parametrize("name", NAMES)
def test_inadmissible_values_are_value_errors(name: str) -> None:
    m = registry.get(name)
    for o in m.options:
        if o.choices is not None:
            with pytest.raises(ValueError, match=o.name):
                m.parse_options({o.name: "no-such-choice"})
        if o.low is not None and "float" in o.kinds:
            with pytest.raises(ValueError, match=o.name):
                m.parse_options({o.name: o.low - 1.0})


# --- capabilities ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", with_capability("torques"))
def test_given_couples_give_exact_forces(name: str) -> None:
    rod, mat, torques, truth = synthetic_case(24, [(9, (0.3, 0.5, -0.3), 0.5)], seed=3)
    est = ds.estimate(rod, mat, method=name, torques=torques, clamps=truth.clamp_pieces)
    assert est.success and est.status.code is ds.StatusCode.OK
    (c,) = est.external_contacts
    assert c.first_piece <= 9 <= c.last_piece
    np.testing.assert_allclose(c.force, truth.contact_forces[0], atol=1e-9)


@pytest.mark.parametrize("name", with_capability("torques", False))
def test_methods_without_torques_refuse_them(name: str) -> None:
    rod, mat, torques, truth = synthetic_case(16, [(7, (0.3, 0.5, -0.3), 0.5)], seed=4)
    with pytest.raises(ValueError, match="torques"):
        ds.estimate(rod, mat, method=name, torques=torques, clamps=truth.clamp_pieces)


@pytest.mark.parametrize("name", NAMES)
def test_equilibrium_from_positions_only(name: str) -> None:
    rod, loads = forward_case()
    est = ds.estimate(rod, MAT, method=name, clamps=(0, rod.n - 1))
    assert est.success and est.twist == "solve"
    # The fit's shared piece length and noise floor leave ~1% on exact shapes.
    assert_sections_carry(est, loads, rtol=2e-2 if name == "fit" else 1e-5)


@pytest.mark.parametrize("name", with_capability("needs_clamps"))
def test_methods_that_need_clamps_say_so(name: str) -> None:
    rod, _ = forward_case(12)
    with pytest.raises(ValueError, match="clamps"):
        ds.estimate(rod, MAT, method=name)


@pytest.mark.parametrize("name", NAMES)
def test_unsupported_models_are_refused(name: str) -> None:
    rod, _ = forward_case(12)
    for model in {"cable", "der"} - set(registry.get(name).capabilities.models):
        with pytest.raises(ValueError, match="model"):
            ds.estimate(rod, MAT, method=name, model=model, clamps=(0, 11))


@pytest.mark.parametrize("name", with_capability("noisy_input", "smooths"))
def test_methods_that_smooth_do_so_only_for_noisy_input(name: str) -> None:
    rod, _ = forward_case(16)
    clean = ds.estimate(rod, MAT, method=name, clamps=(0, 15))
    assert "smooth" not in clean.diagnostics
    noisy = ds.Rod(rod.nodes + np.random.default_rng(0).normal(0, 2e-4, rod.nodes.shape))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ds.EstimationWarning)
        est = ds.estimate(noisy, MAT, method=name, noise=2e-4, clamps=(0, 15))
        kept = ds.estimate(noisy, MAT, method=name, noise=2e-4, clamps=(0, 15), smooth="none")
    assert est.diagnostics["smooth"] == "bending"
    assert "smooth" not in kept.diagnostics


@pytest.mark.parametrize("name", with_capability("uncertainty"))
def test_methods_with_uncertainty_report_it(name: str) -> None:
    rod, _ = forward_case(16)
    est = ds.estimate(rod, MAT, method=name, clamps=(0, 15), noise=1e-5)
    assert all(c.force_std is not None and c.force_std.shape == (3,) for c in est.contacts)
    assert np.isfinite(est.diagnostics["chi2_dof"])


# --- one meaning of success; results a person can read ------------------------------------


@pytest.mark.parametrize("name", NAMES)
def test_a_failed_estimate_warns(name: str) -> None:
    """A straight taut wire between clamps does not determine its tension."""
    n = 16
    nodes = np.linspace(0.0, 0.5, n + 1)[:, None] * np.array([1.0, 0.0, 0.0])
    with pytest.warns(ds.EstimationWarning, match="unobservable"):
        est = ds.estimate(ds.Rod(nodes), MAT, method=name, gravity=(0, 0, 0), clamps=(0, n - 1))
    assert not est.success and est.status.code is ds.StatusCode.UNOBSERVABLE


@pytest.mark.parametrize("name", NAMES)
def test_estimate_round_trips_through_json(name: str) -> None:
    rod, _ = forward_case(16)
    est = ds.estimate(rod, MAT, method=name, clamps=(0, 15))
    d = json.loads(json.dumps(est.to_dict()))
    assert d["units"]["force"] == "N" and d["units"]["point"] == "m"
    back = ds.Estimate.from_dict(d)
    assert back.status == est.status and back.method == est.method
    assert len(back.contacts) == len(est.contacts)
    for a, b in zip(back.contacts, est.contacts, strict=True):
        assert (a.first_piece, a.last_piece, a.clamp) == (b.first_piece, b.last_piece, b.clamp)
        np.testing.assert_array_equal(a.force, b.force)
        np.testing.assert_array_equal(a.point, b.point)
    np.testing.assert_array_equal(back.internal_forces, est.internal_forces)
    np.testing.assert_array_equal(back.disturbed, est.disturbed)
    assert len(repr(est)) < 200 and name in repr(est)
    table = est.summary()
    assert table.splitlines()[0].startswith(f"method {name}")
    assert len(table.splitlines()) == 2 + len(est.contacts)
