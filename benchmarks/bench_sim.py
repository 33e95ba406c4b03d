"""Settling speed of the MuJoCo cable scenes (ds2f_opt.sim).

Run::

    .venv/bin/python benchmarks/bench_sim.py            # 30 / 40 / 60 pieces
    .venv/bin/python benchmarks/bench_sim.py 32 48      # other sizes

For each size: the raw ``mj_step`` cost, and a settle of the clamped scene (0.5 m wire) from the
U start with one 3D load at mid-span to ``max|qvel| < tol`` for two tolerances — steps, wall
time, time per step (incl. re-applying the load every step) and the relative balance residual
of the unloaded pieces.  Timings are wall-clock on a shared machine: compare within one run.
"""

from __future__ import annotations

import sys
import time

import mujoco
from bench_common import machine_state

from ds2f_opt.sim import CableSim, Load, SceneSpec, simulate

TOLS = (1e-6, 1e-8)


def raw_step_ms(n: int, steps: int = 300) -> float:
    """Mean wall time of one ``mj_step`` (no Python load update), ms."""
    sim = CableSim(SceneSpec(n_pieces=n))
    mujoco.mj_step(sim.model, sim.data, nstep=20)  # warm up
    t0 = time.perf_counter()
    mujoco.mj_step(sim.model, sim.data, nstep=steps)
    return (time.perf_counter() - t0) / steps * 1e3


def main(sizes: list[int]) -> None:
    print(machine_state())
    header = (
        f"{'n':>4} {'mj_step ms':>10} {'tol':>7} {'steps':>6} {'settle s':>9} "
        f"{'ms/step':>8} {'converged':>9} {'balance':>9}"
    )
    print(header)
    print("-" * len(header))
    for n in sizes:
        raw = raw_step_ms(n)
        spec = SceneSpec(kind="clamped", n_pieces=n)
        load = Load(piece=n // 2 - 1, force=(0.2, 0.5, -0.3))
        for tol in TOLS:
            gt = simulate(spec, [load], tol=tol, max_steps=40000)
            per_step = gt.wall_time_s / max(gt.steps, 1) * 1e3
            print(
                f"{n:>4} {raw:>10.3f} {tol:>7.0e} {gt.steps:>6} {gt.wall_time_s:>9.2f} "
                f"{per_step:>8.3f} {gt.converged!s:>9} {gt.balance_residual:>9.1e}"
            )


if __name__ == "__main__":
    main([int(a) for a in sys.argv[1:]] or [30, 40, 60])
