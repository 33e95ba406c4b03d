"""Held-out static equilibria from an independent simulator: PyElastica (Cosserat rods).

The estimators are developed against MuJoCo's cable model; these scenes check them from
outside.  PyElastica discretises a shearable, extensible Cosserat rod with forces on nodes,
lumped node masses, Voronoi-length curvature and its own time integrator, so its equilibria
differ from ours at the ~1e-4 level of the balance equations — a small, realistic model
mismatch.

A force on node ``k`` of a Cosserat rod shows in our piece-wise balance as a disturbance of
the two pieces that share the node (``k-1`` and ``k``); the scenes record the node index and
both pieces.

Run (needs ``pip install pyelastica==1.0.0``, not a dependency of ds2f_opt)::

    python experiments/heldout/elastica_scenes.py --out tests/data/elastica

Each scene is written as ``<name>.npz`` with arrays ``nodes`` (n+1, 3) m, ``frames``
(n, 3, 3) (columns [d3, d1, d2] of PyElastica's directors), ``force_nodes`` (K,),
``forces`` (K, 3) N, ``clamp_pieces`` (C,), ``gravity`` (3,) m/s², and the material
``radius``, ``youngs_modulus``, ``shear_modulus``, ``density`` (SI), plus settle stats.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class ElasticaScene:
    """One held-out scene: geometry, clamps and node forces (SI units)."""

    name: str
    kind: str  # "clamped_u" | "dangling_u" | "cantilever" | "two_clamps"
    n_elements: int = 32
    length: float = 0.5
    radius: float = 5e-3
    youngs_modulus: float = 1e7
    shear_modulus: float = 1e7 / 1.5
    density: float = 1000.0
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    force_nodes: tuple[int, ...] = ()
    forces: tuple[tuple[float, float, float], ...] = ()
    clamp_inset: int = 6  # "dangling": clamps this many elements from each end
    extra: dict[str, float] = field(default_factory=dict)


def scenes() -> list[ElasticaScene]:
    """The held-out set: 1–3 node forces in 3D on four kinds of scene.

    ``clamped_u``: the authors' scene — 0.5 m of wire, both ends clamped 0.3 m apart, from a
    U-shaped start hanging under gravity.  ``dangling_u``: the paper's text scene — clamps 0.5 m
    apart along the wire and 0.3 m apart, 6 pieces dangling beyond each clamp.
    ``cantilever``: one clamped end, one free end, gravity.  ``two_clamps``: a taut straight
    wire between two clamps (nearly straight: a hard, poorly observable case).
    """
    stiff = {"youngs_modulus": 1e8, "shear_modulus": 1e8 / 3.0}
    return [
        ElasticaScene(
            "clamped_u_1", "clamped_u", force_nodes=(16,), forces=((0.0, 0.4, 0.3),), **stiff
        ),
        ElasticaScene(
            "clamped_u_2",
            "clamped_u",
            force_nodes=(10, 22),
            forces=((0.2, 0.4, 0.3), (0.1, -0.3, 0.5)),
            **stiff,
        ),
        ElasticaScene(
            "clamped_u_3",
            "clamped_u",
            force_nodes=(8, 16, 24),
            forces=((0.0, 0.3, 0.2), (0.3, -0.4, 0.1), (0.0, 0.2, -0.35)),
            **stiff,
        ),
        ElasticaScene(
            "clamped_u_close",
            "clamped_u",
            force_nodes=(13, 19),
            forces=((0.0, 0.5, 0.0), (0.0, -0.2, 0.4)),
            **stiff,
        ),
        ElasticaScene(
            "dangling_u_1",
            "dangling_u",
            n_elements=44,
            length=44 * 0.5 / 32,
            force_nodes=(22,),
            forces=((0.0, 0.3, 0.4),),
            **stiff,
        ),
        ElasticaScene(
            "dangling_u_2",
            "dangling_u",
            n_elements=44,
            length=44 * 0.5 / 32,
            force_nodes=(15, 28),
            forces=((0.1, 0.3, 0.1), (0.0, -0.2, 0.3)),
            **stiff,
        ),
        ElasticaScene(
            "cantilever_2",
            "cantilever",
            youngs_modulus=2e8,
            shear_modulus=2e8 / 3.0,
            force_nodes=(12, 24),
            forces=((0.0, 0.3, 0.2), (0.0, -0.2, 0.25)),
        ),
        ElasticaScene(
            "two_clamps_taut",
            "two_clamps",
            force_nodes=(10, 22),
            forces=((0.0, 0.4, 0.3), (0.1, -0.3, 0.5)),
        ),
    ]


def _u_shape(n_mid: int, n_out: int, piece: float, chord: float) -> np.ndarray:
    """Nodes of a circular arc of ``n_mid`` pieces with the given chord (hanging in -z, x-z
    plane), continued straight along its end tangents by ``n_out`` pieces at each end."""
    from scipy.optimize import brentq

    arc = n_mid * piece
    half = brentq(lambda a: np.sin(a) / a - chord / arc, 1e-6, np.pi - 1e-9)  # half angle
    radius = arc / (2 * half)
    phi = np.linspace(-half, half, n_mid + 1)
    centre = np.array([chord / 2, 0.0, radius * np.cos(half)])
    mid = np.stack(
        [centre[0] + radius * np.sin(phi), np.zeros_like(phi), centre[2] - radius * np.cos(phi)],
        axis=1,
    )
    t0 = mid[0] - mid[1]
    t1 = mid[-1] - mid[-2]
    t0, t1 = t0 / np.linalg.norm(t0), t1 / np.linalg.norm(t1)
    k = np.arange(n_out, 0, -1)[:, None] * piece
    before = mid[0] + k * t0
    after = mid[-1] + k[::-1] * t1
    return np.vstack([before, mid, after])


def simulate(scene: ElasticaScene, *, tol_v: float = 1e-7, tol_w: float = 1e-5) -> dict:
    """Run PyElastica to static equilibrium and return the arrays to save."""
    import elastica as ea

    class NodeForces(ea.NoForces):
        def __init__(self, idx: np.ndarray, forces: np.ndarray) -> None:
            super().__init__()
            self.idx = np.asarray(idx, dtype=np.int64)
            self.forces = np.asarray(forces, dtype=np.float64).reshape(-1, 3)

        def apply_forces(self, system, time=0.0) -> None:
            for k, f in zip(self.idx, self.forces, strict=True):
                system.external_forces[:, k] += f

    class Sim(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
        pass

    n = scene.n_elements
    piece = scene.length / n
    position = directors = None
    if scene.kind in ("clamped_u", "dangling_u"):
        from ds2f_opt.rod import zero_twist_frames

        n_out = 0 if scene.kind == "clamped_u" else scene.clamp_inset
        x0 = _u_shape(n - 2 * n_out, n_out, piece, 0.3)
        f0 = zero_twist_frames(x0)
        position = x0.T.copy()
        # PyElastica directors: rows d1, d2, d3 with d3 the tangent; ours are columns [t, a, b].
        directors = np.moveaxis(np.stack([f0[:, :, 1], f0[:, :, 2], f0[:, :, 0]], axis=1), 0, 2)
    sim = Sim()
    kwargs = {} if position is None else {"position": position, "directors": directors}
    rod = ea.CosseratRod.straight_rod(
        n,
        np.zeros(3),
        np.array([1.0, 0.0, 0.0]),
        np.array([0.0, 0.0, 1.0]),
        scene.length,
        scene.radius,
        scene.density,
        youngs_modulus=scene.youngs_modulus,
        shear_modulus=scene.shear_modulus,
        **kwargs,
    )
    sim.append(rod)
    if scene.kind in ("two_clamps", "clamped_u"):
        clamp_nodes, clamp_elems = (0, n), (0, n - 1)
        clamp_pieces = (0, n - 1)
    elif scene.kind == "dangling_u":
        a, b = scene.clamp_inset, n - 1 - scene.clamp_inset
        clamp_nodes, clamp_elems = (a, a + 1, b, b + 1), (a, b)
        clamp_pieces = (a, b)
    elif scene.kind == "cantilever":
        clamp_nodes, clamp_elems = (0, 1), (0,)
        clamp_pieces = (0,)
    else:
        raise ValueError(f"unknown scene kind {scene.kind!r}")
    sim.constrain(rod).using(
        ea.FixedConstraint,
        constrained_position_idx=clamp_nodes,
        constrained_director_idx=clamp_elems,
    )
    sim.add_forcing_to(rod).using(ea.GravityForces, acc_gravity=np.array(scene.gravity))
    if scene.force_nodes:
        sim.add_forcing_to(rod).using(
            NodeForces, idx=np.array(scene.force_nodes), forces=np.array(scene.forces)
        )
    dx = piece
    wave = np.sqrt(scene.youngs_modulus / scene.density)
    dt = 0.15 * dx / wave
    sim.dampen(rod).using(ea.AnalyticalLinearDamper, uniform_damping_constant=20.0, time_step=dt)
    sim.finalize()
    stepper = ea.PositionVerlet()
    t, t0, steps = 0.0, time.perf_counter(), 0
    v = w = np.inf
    for steps in range(1, 3_000_001):
        t = stepper.step(sim, t, dt)
        if steps % 2000 == 0:
            v = float(np.abs(rod.velocity_collection).max())
            w = float(np.abs(rod.omega_collection).max())
            if v < tol_v and w < tol_w:
                break
    q = np.moveaxis(rod.director_collection, 2, 0)  # (n, 3, 3), rows d1, d2, d3
    frames = np.stack([q[:, 2, :], q[:, 0, :], q[:, 1, :]], axis=2)
    return {
        "nodes": rod.position_collection.T.copy(),
        "frames": frames,
        "force_nodes": np.array(scene.force_nodes, dtype=np.int64),
        "forces": np.array(scene.forces, dtype=np.float64).reshape(-1, 3),
        "clamp_pieces": np.array(clamp_pieces, dtype=np.int64),
        "gravity": np.array(scene.gravity, dtype=np.float64),
        "radius": np.float64(scene.radius),
        "youngs_modulus": np.float64(scene.youngs_modulus),
        "shear_modulus": np.float64(scene.shear_modulus),
        "density": np.float64(scene.density),
        "kind": np.str_(scene.kind),
        "steps": np.int64(steps),
        "sim_time_s": np.float64(t),
        "wall_time_s": np.float64(time.perf_counter() - t0),
        "max_velocity": np.float64(v),
        "max_omega": np.float64(w),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", type=Path, default=Path("tests/data/elastica"))
    parser.add_argument("--only", nargs="*", default=None, help="scene names to (re)build")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for scene in scenes():
        if args.only and scene.name not in args.only:
            continue
        data = simulate(scene)
        np.savez(args.out / f"{scene.name}.npz", **data)
        print(
            f"{scene.name}: {int(data['steps'])} steps, {float(data['wall_time_s']):.1f} s, "
            f"|v| {float(data['max_velocity']):.1e} m/s, |ω| {float(data['max_omega']):.1e} rad/s"
        )


if __name__ == "__main__":
    main()
