"""Known-answer cases for the convex estimator (helpers, no tests of their own).

``balanced_case`` builds an exactly balanced rod: any node polyline, chosen contact loads
(force, point along the piece, couple), clamps whose reactions close the force and moment
balance, and the elastic couples that the balance of every piece then requires
(DESIGN.md section 4).  Passing those couples as ``torques=`` gives an estimation problem
whose answer is known to rounding.  ``smooth_nodes`` is a small energy-regularised smoother
that keeps the clamp nodes (a local stand-in for ``ds2f_opt.io``'s smoother).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

import ds2f_opt as ds
from ds2f_opt.mechanics import piece_weights

MAT = ds.Material(bend_stiffness=2e-3, twist_stiffness=1.5e-3, mass_per_length=0.02)
GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class Load:
    """A contact load on one piece: force (N) at ``x_i + fraction·e^i``, couple (N·m)."""

    piece: int
    force: tuple[float, float, float]
    fraction: float = 0.5
    couple: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Case:
    rod: ds.Rod
    torques: np.ndarray
    loads: tuple[Load, ...]
    clamp_pieces: tuple[int, ...]
    clamp_forces: np.ndarray  # (k, 3) reaction forces on the clamp pieces (N)


def wavy_nodes(n: int, length: float = 0.5, amp: float = 0.06, seed: int = 0) -> np.ndarray:
    """A smooth non-planar polyline of ``n`` pieces (m)."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, n + 1)
    ph = rng.uniform(0, 2 * np.pi, 3)
    x = np.stack(
        [
            length * s,
            amp * np.sin(2.0 * np.pi * 1.3 * s + ph[0]),
            amp * np.cos(2.0 * np.pi * 0.9 * s + ph[1]) + 0.3 * amp * np.sin(7 * s + ph[2]),
        ],
        axis=1,
    )
    return x


def balanced_case(
    nodes: np.ndarray,
    loads: list[Load],
    clamps: tuple[int, ...] = (0,),
    material: ds.Material = MAT,
    gravity: np.ndarray = GRAVITY,
    clamp_load: tuple[float, float, float] = (0.2, -0.1, 0.3),
) -> Case:
    """An exactly balanced rod with the given loads; the first clamp closes the balance.

    Further clamps (beyond the first) carry ``clamp_load`` (N) at their centre with a couple.
    """
    rod = ds.Rod(nodes)
    n = rod.n
    e = rod.edges
    w = piece_weights(rod, material, gravity)
    f = np.zeros((n, 3))
    arm = np.zeros((n, 3))  # p_i - x_i
    tau = np.zeros((n, 3))
    for ld in loads:
        f[ld.piece] += ld.force
        arm[ld.piece] = ld.fraction * e[ld.piece]
        tau[ld.piece] += ld.couple
    for k in clamps[1:]:
        f[k] += clamp_load
        arm[k] = 0.5 * e[k]
        tau[k] += np.array([0.01, -0.02, 0.015])
    k0 = clamps[0]
    # The first clamp's force: total external force + weight = 0.
    f[k0] = 0.0
    f[k0] = -(f.sum(axis=0) + w.sum(axis=0))
    arm[k0] = 0.5 * e[k0]
    # F^i: force on piece i from beyond x_{i+1}.
    big_f = np.zeros((n, 3))
    for i in range(n - 2, -1, -1):
        big_f[i] = big_f[i + 1] + f[i + 1] + w[i + 1]
    c = -(np.cross(e, big_f) + np.cross(arm, f) + tau + np.cross(0.5 * e, w))
    # Moment balance: the first clamp's couple makes Σ c^i = 0 (internal couples telescope).
    c[k0] -= c.sum(axis=0)
    clamp_forces = np.array([f[k] for k in clamps])
    return Case(rod, c, tuple(loads), tuple(clamps), clamp_forces)


def smooth_nodes(nodes: np.ndarray, weight: float, fixed: tuple[int, ...] = ()) -> np.ndarray:
    """Minimise ``|y - x|² + weight·Σ|Δ²y|²`` with the listed nodes held at their values."""
    m = nodes.shape[0]
    d2 = sp.diags([1.0, -2.0, 1.0], [0, 1, 2], shape=(m - 2, m))
    a = (sp.identity(m) + weight * (d2.T @ d2)).tocsr()
    rhs = nodes.copy()
    free = np.setdiff1d(np.arange(m), np.asarray(fixed, dtype=int))
    fx = np.asarray(fixed, dtype=int)
    out = nodes.copy()
    if fx.size:
        rhs = rhs[free] - a[free][:, fx] @ nodes[fx]
        out[free] = spsolve(a[free][:, free].tocsc(), rhs)
    else:
        out = spsolve(a.tocsc(), rhs)
    return np.asarray(out)
