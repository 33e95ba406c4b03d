"""method="fit" against MuJoCo ground truth (positions only, known clamp poses).

The quick test settles one 16-piece scene; the slow one checks the σ = 0.5 mm one-contact
claim of docs (experiments/fit_noise.py) on 20 frames of the 32-piece clamped scene.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

import ds2f_opt as ds
from ds2f_opt.sim import Load, SceneSpec, simulate

EXPERIMENT = Path(__file__).resolve().parents[1] / "experiments" / "fit_noise.py"


def load_experiment():
    spec = importlib.util.spec_from_file_location("fit_noise", EXPERIMENT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["fit_noise"] = module
    spec.loader.exec_module(module)
    return module


def test_fit_recovers_a_mujoco_load() -> None:
    """Noise-free MuJoCo shape, positions only: the force to the settling accuracy, and at
    σ = 0.5 mm within four standard errors."""
    spec = SceneSpec(kind="clamped", n_pieces=16)
    force = np.array([0.15, 0.45, -0.3])
    gt = simulate(spec, [Load(piece=6, force=tuple(force), fraction=0.35)], tol=1e-9)
    assert gt.converged
    clamps = tuple(int(c) for c in gt.clamp_pieces)
    common = dict(
        method="fit",
        gravity=gt.gravity,
        clamps=clamps,
        clamp_frames=np.asarray(gt.frames)[list(clamps)],
        init="svd",
    )
    est = ds.estimate(ds.Rod(gt.nodes), gt.material, noise=0.0, **common)
    (c,) = est.external_contacts
    assert c.first_piece == 6
    # MuJoCo settled to max|qvel| < 1e-9: nodes to ~1e-9 m, the force to ~1e-6 relative.
    assert np.linalg.norm(c.force - force) < 1e-4 * np.linalg.norm(force)
    rng = np.random.default_rng(0)
    y = np.array(gt.nodes)
    free = np.ones(len(y), dtype=bool)
    for k in clamps:
        free[k] = free[k + 1] = False
    y[free] += rng.normal(0.0, 5e-4, (int(free.sum()), 3))
    est = ds.estimate(ds.Rod(y), gt.material, noise=5e-4, **common)
    (c,) = est.external_contacts
    assert abs(c.first_piece - 6) <= 1
    assert np.all(np.abs(c.force - force) < 4 * c.force_std + 1e-3)


@pytest.mark.slow
def test_half_millimetre_noise_one_contact_claim(tmp_path_factory: pytest.TempPathFactory) -> None:
    """σ = 0.5 mm, one 0.3–1.5 N contact, 20 frames (10 scenes × 2 draws): median relative
    force error <= 5 %, median angle <= 2°, located (on the piece or a neighbour) in >= 95 %
    of frames, a spurious contact in <= 5 % (the acceptance of the fit; measured on 48 frames
    in docs: 3.7 %, 1.4°, 100 %, 0 %)."""
    fn = load_experiment()
    cache = tmp_path_factory.mktemp("fit-noise-scenes")
    rows = []
    for seed in range(10):
        gt = fn.make_scene(1, seed, cache)
        for draw in range(2):
            rng = np.random.default_rng([seed, draw, 1, 500])
            nodes = fn.noisy_nodes(gt, 5e-4, rng)
            est, elapsed = fn.run_fit(gt, nodes, 5e-4, "known")
            row = fn.score(gt, est)
            row["time"] = elapsed
            rows.append(row)
    s = fn.summarise(rows)
    assert s["median_rel"] <= 0.05
    assert s["median_angle"] <= 2.0
    assert s["located"] >= 0.95
    assert s["spurious_frames"] <= 0.05


@pytest.mark.slow
@pytest.mark.parametrize("noise", [5e-4, None])
def test_dangling_wire_two_loads_found_past_a_misleading_svd_start(
    tmp_path_factory: pytest.TempPathFactory, noise: float | None
) -> None:
    """The paper's dangling wire (welds on pieces 13 and 44), two loads, σ = 0.5 mm,
    positions only, the default init, σ given or not: the search from svd's estimate (twist
    1.3 rad off) ends on one contact at 2.8 times its force, far outside the noise (χ²/dof
    3.9 for 160 degrees of freedom at the given σ); the second search from convex's finds
    both, within four standard errors, and fits the noise."""
    fn = load_experiment()
    gt = fn.make_scene(2, 1, tmp_path_factory.mktemp("fit-dangling"), kind="dangling")
    loads = dict(zip(gt.load_pieces.tolist(), gt.load_forces, strict=True))
    assert sorted(loads) == [17, 41]
    nodes = fn.noisy_nodes(gt, 5e-4, np.random.default_rng([1, 0, 2, 500]))
    est = ds.estimate(
        ds.Rod(nodes),
        gt.material,
        method="fit",
        gravity=gt.gravity,
        clamps=tuple(int(c) for c in gt.clamp_pieces),
        noise=noise,
    )
    assert est.success
    assert est.diagnostics["init"] == "svd+convex"
    assert est.diagnostics["chi2_dof"] < 1.3
    found = {c.first_piece: c for c in est.external_contacts}
    assert sorted(found) == [17, 41]
    for piece, force in loads.items():
        c = found[piece]
        assert c.force_std is not None
        assert np.all(np.abs(c.force - force) < 4 * c.force_std + 1e-3)
