"""ds.identify: known answers on synthetic equilibria, the white-loop photos, bad inputs."""

from __future__ import annotations

import json
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

import ds2f_opt as ds
from ds2f_opt.elastic import rest_curvature_basis, rest_from_rotations
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium

G = np.array([0.0, 0.0, -9.81])
N = 32
ELL = np.full(N, 0.6 / N)
PHOTOS = Path(__file__).parent / "data" / "real" / "white_loops.json"
#: The identify convention for positions-only input: column 2 of the first clamp's frame is
#: along t^0 × g (here -y for loops in the xz plane whose first piece leans to -x).
NORMAL = np.array([0.0, -1.0, 0.0])


def _frame(t: np.ndarray) -> np.ndarray:
    t = t / np.linalg.norm(t)
    return np.column_stack([t, np.cross(NORMAL, t), NORMAL])


def _loop(mat: ds.Material, gap: float, a0: float, a1: float, rest=None, loads=()) -> np.ndarray:
    """A hanging loop in the xz plane: both clamps near x = 0..gap, the first piece leaning
    a0 (rad) from straight down, the last arriving a1 from straight up."""
    r0 = _frame(np.array([-math.sin(a0), 0.0, -math.cos(a0)]))
    r1 = _frame(np.array([-math.sin(a1), 0.0, math.cos(a1)]))
    held = [
        ClampPose(0, np.zeros(3), r0),
        ClampPose(N - 1, np.array([gap, 0.0, 0.0]) - ELL[-1] * r1[:, 0], r1),
    ]
    eq = equilibrium(ELL, mat, held, loads, G, rest=rest)
    assert eq.converged
    return eq.nodes


def _noisy(nodes: np.ndarray, sigma: float, seed: int) -> ds.Rod:
    y = nodes + np.random.default_rng(seed).normal(0.0, sigma, nodes.shape)
    y[[0, 1, N - 1, N]] = nodes[[0, 1, N - 1, N]]  # the clamps' nodes are known
    return ds.Rod(y)


def test_bend_stiffness_from_one_noisy_loop() -> None:
    # μ g L³ / EI ≈ 106: the loop's shape shows the stiffness.  At σ = 0.2 mm the fit's own
    # standard error is ≈ 2-3%: the estimate must lie within 3.5 standard errors (a 1-in-2000
    # miss for a Gaussian estimate) and the noise be found within 20% (84 residuals).
    ei = 1e-3
    mat = ds.Material(ei, ei, 0.05)
    rod = _noisy(_loop(mat, 0.1, 0.3, -0.3), 2e-4, 0)
    ident = ds.identify(rod, mat.scaled(1.5), gravity=G, clamps=(0, N - 1))
    assert ident.success, ident.status
    s = ident.std["bend_stiffness"]
    assert 0.0 < s < 0.06 * ei
    assert abs(ident.material.bend_stiffness - ei) < 3.5 * s
    assert ident.noise[0] == pytest.approx(2e-4, rel=0.2)
    assert ident.material.twist_stiffness == 1.5 * ei  # not an unknown: kept
    assert ident.material.mass_per_length == 0.05
    assert ident.rest is None


def test_exact_shape_gives_exact_stiffness() -> None:
    ei = 1e-3
    mat = ds.Material(ei, ei, 0.05)
    rod = ds.Rod(_loop(mat, 0.2, 0.2, 0.4))
    ident = ds.identify(rod, mat.scaled(2.0), gravity=G, clamps=(0, N - 1), noise=1e-6)
    assert ident.material.bend_stiffness == pytest.approx(ei, rel=1e-5)
    assert ident.rms[0] < 1e-8


def test_hung_weight_without_mass() -> None:
    # A weightless wire with a known 0.05 N weight hung at its middle: the load sets the scale.
    ei = 1e-3
    mat = ds.Material(ei, ei, 0.0)
    load = (N // 2, 0.5, (0.0, 0.0, -0.05))
    rod = ds.Rod(_loop(mat, 0.1, 0.3, -0.3, loads=[PointLoad(load[0], load[2], load[1])]))
    ident = ds.identify(rod, mat.scaled(0.7), gravity=G, loads=[[load]], noise=1e-6)
    assert ident.material.bend_stiffness == pytest.approx(ei, rel=1e-5)


def test_shared_curved_rest_from_three_shapes() -> None:
    # A smooth in-plane rest curvature (RMS ≈ 2.4 1/m) shared by three loops with different
    # clamp placements, σ = 0.3 mm.  The straight-rest model cannot fit them (misfit several
    # σ); with the rest shape unknown the misfit falls to the noise and the stiffness is found
    # within 3.5 of its standard errors.
    ei = 1e-3
    mat = ds.Material(ei, ei, 0.05)
    basis = rest_curvature_basis(ELL, 8)
    omega = np.zeros((N - 1, 3))
    omega[:, 2] = basis @ np.array([2.0, -3.0, 1.5, 4.0, -2.0, 1.0, -1.5, 2.5])
    rest = rest_from_rotations(omega, ELL)
    places = ((0.1, 0.3, -0.3), (0.2, 0.2, 0.4), (0.05, 0.5, 0.1))
    rods = [_noisy(_loop(mat, *p, rest=rest), 3e-4, k) for k, p in enumerate(places)]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ds.EstimationWarning)
        straight = ds.identify(rods, mat.scaled(1.5), gravity=G)
        curved = ds.identify(rods, mat.scaled(1.5), gravity=G, unknowns=("bend_stiffness", "rest"))
    assert straight.rms.max() > 2.5 * 3e-4
    assert curved.success, curved.status
    assert curved.rms.max() < 1.2 * 3e-4
    assert abs(curved.material.bend_stiffness - ei) < 3.5 * curved.std["bend_stiffness"]
    assert curved.rest is not None and curved.rest.shape == (N + 1, 3)
    seg = np.linalg.norm(np.diff(curved.rest, axis=0), axis=1)
    mean = np.mean([r.lengths for r in rods], axis=0)
    np.testing.assert_allclose(seg, mean, rtol=1e-9)  # the rods' mean piece lengths


def test_twist_stiffness_of_a_planar_loop_is_not_determined() -> None:
    ei = 1e-3
    mat = ds.Material(ei, ei, 0.05)
    rod = _noisy(_loop(mat, 0.1, 0.3, -0.3), 2e-4, 1)
    with pytest.warns(ds.WeakEstimateWarning, match="twist_stiffness is not determined"):
        ident = ds.identify(
            rod, mat.scaled(1.5), gravity=G, unknowns=("bend_stiffness", "twist_stiffness")
        )
    assert ident.std["twist_stiffness"] > ident.material.twist_stiffness
    assert "twist_stiffness" in ident.status.message
    d = json.loads(json.dumps(ident.to_dict()))
    assert d["unknowns"] == ["bend_stiffness", "twist_stiffness"]
    assert d["units"]["bend_stiffness"] == "N·m²"
    assert "bend_stiffness" in ident.summary() and "Identification(" in repr(ident)


def _photos() -> tuple[list[ds.Rod], list[float], float]:
    data = json.loads(PHOTOS.read_text())
    rods, authors = [], []
    for trial in data["trials"].values():
        xy = np.asarray(trial["points_xy"], dtype=float)
        rods.append(ds.Rod(np.c_[xy, np.zeros(len(xy))]))
        authors.append(float(trial["bend_stiffness"]))
    return rods, authors, float(data["mass_per_length"])


def test_white_loops_one_photo_each() -> None:
    # Issue 14's acceptance: from one photo, within 20% of the authors' identification of that
    # trial (median over photos), and a standard error covering the spread over the trials.
    rods, authors, mu = _photos()
    guess = 1.5 * float(np.median(authors))
    mat = ds.Material(guess, guess, mu)
    g = (0.0, 9.81, 0.0)
    values, stds = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ds.EstimationWarning)
        for rod in rods:
            ident = ds.identify(rod, mat, gravity=g, clamps=(0, rod.n - 1))
            assert ident.success, ident.status
            values.append(ident.material.bend_stiffness)
            stds.append(ident.std["bend_stiffness"])
    ratios = np.array(values) / np.array(authors)
    assert np.median(np.abs(ratios - 1.0)) <= 0.2
    assert min(stds) >= np.std(values, ddof=1)


def test_import_and_name() -> None:
    assert callable(ds.identify)
    assert ds.Identification.__name__ == "Identification"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rods": "nodes"}, "rods must be a ds2f_opt.Rod or a sequence of Rods, got str"),
        ({"rods": []}, "at least one Rod, got an empty sequence"),
        ({"rods": [np.zeros((5, 3))]}, "must be ds2f_opt.Rod objects, got ndarray at index 0"),
        ({"mat": 1.0}, "mat must be a ds2f_opt.Material, got float"),
        ({"unknowns": ("stiffness",)}, "unknowns must be among .* got 'stiffness'"),
        ({"unknowns": ()}, "at least one of"),
        ({"gravity": (0, 1)}, r"gravity must be a finite 3-vector .* got shape \(2,\)"),
        ({"clamps": (0, 40)}, r"clamp piece 40 is outside the rods' 10 pieces \[0, 9\]"),
        ({"clamps": ()}, "at least one clamped piece"),
        ({"loads": [None, None]}, r"one entry per rod \(1\), got 2"),
        ({"loads": [[(3, 0.5, (0, 0))]]}, r"load force must be a finite 3-vector .* \(2,\)"),
        ({"loads": [[(30, 0.5, (0, 0, 1))]]}, r"load piece must be in \[0, 9\], got 30"),
        ({"loads": [[(3, 1.5, (0, 0, 1))]]}, r"load fraction must be in \[0, 1\], got 1.5"),
        ({"rest": np.zeros((4, 3))}, r"rest must have shape \(11, 3\)"),
        ({"mat": ds.Material(1e-3, 1e-3, 0.0)}, "mass_per_length must be known .* got mass"),
        ({"noise": -1.0}, "noise must be a positive number of metres, got -1.0"),
    ],
)
def test_bad_input(kwargs: dict, match: str) -> None:
    x = np.c_[np.linspace(0, 0.3, 11), np.zeros(11), np.zeros(11)]
    base = {"rods": ds.Rod(x), "mat": ds.Material(1e-3, 1e-3, 0.05)}
    base.update(kwargs)
    rods, mat = base.pop("rods"), base.pop("mat")
    with pytest.raises(ValueError, match=match):
        ds.identify(rods, mat, **base)


def test_rods_of_different_pieces() -> None:
    a = ds.Rod(np.c_[np.linspace(0, 0.3, 11), np.zeros(11), np.zeros(11)])
    b = ds.Rod(np.c_[np.linspace(0, 0.3, 9), np.zeros(9), np.zeros(9)])
    with pytest.raises(ValueError, match="rod 0 has 10 pieces, rod 1 has 8"):
        ds.identify([a, b], ds.Material(1e-3, 1e-3, 0.05))


def test_cli_identify(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from ds2f_opt import io
    from ds2f_opt.cli import main

    ei = 1e-3
    mat = ds.Material(ei, ei, 0.05)
    rod = _noisy(_loop(mat, 0.1, 0.3, -0.3), 2e-4, 0)
    f = io.save_points(tmp_path / "loop.csv", rod.nodes, units="mm")
    out = tmp_path / "ident.json"
    argv = [
        "identify", str(f), "--units", "mm", "--mass-per-length", "0.05",
        "--bend-stiffness", "1.5e-3", "--gravity", "0", "0", "-9.81", "--json", str(out),
    ]  # fmt: skip
    assert main(argv) == 0
    assert "bend_stiffness" in capsys.readouterr().out
    d = json.loads(out.read_text())
    assert d["success"] and d["unknowns"] == ["bend_stiffness"]
    # the same fit as the API (the file holds the nodes to 1e-6 mm)
    api = ds.identify(rod, mat.scaled(1.5), gravity=G)
    assert d["material"]["bend_stiffness"] == pytest.approx(api.material.bend_stiffness, rel=1e-4)
    # a bad input: one line, exit 2
    assert main([*argv[:4], "--mass-per-length", "0", "--bend-stiffness", "1e-3"]) == 2
    assert "mass_per_length must be known" in capsys.readouterr().err


def test_rest_curvature_from_five_shapes_and_not_from_one() -> None:
    # experiments/identify_rest.py: a random 3D Fourier rest curvature (RMS 2.5 1/m, not the
    # B-spline family identify fits), five loops with different clamps and hung weights,
    # σ = 0.4 mm, positions only.  Measured over 6 seeds: RMS curvature error 0.32-0.46 of
    # the truth's RMS (median 0.36), the error per reported standard error 0.99-1.93 (RMS
    # over joints); one shape: error 0.55-0.91, standard errors 0.5-0.7 of the truth's RMS
    # and a WeakEstimateWarning.  Bounds: the worst seeds' values with some margin.
    from experiments.identify_rest import measure

    five = measure(0, 5, 4e-4, 2.5, frames=False, basis=8)
    assert five["ok"] and not five["weak"]
    assert five["err"] < 0.5
    assert 0.5 < five["z_rest"] < 2.0  # the standard errors cover the error (neither way off)
    assert abs(five["z_ei"]) < 3.5
    one = measure(0, 1, 4e-4, 2.5, frames=False, basis=8)
    assert one["weak"]  # a WeakEstimateWarning: the rest shape is not determined
    assert one["std_rel"] > 0.4 and one["err"] > five["err"]
