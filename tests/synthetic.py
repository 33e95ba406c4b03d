"""Exact synthetic balance cases with known answers (a shared test helper, no MuJoCo).

:func:`synthetic_case` builds an arbitrary smooth 3D rod (nodes and twisted frames), puts
chosen contact loads on chosen pieces, computes the clamp loads that make the whole rod
balanced, and then the elastic couples ``c^i`` that make *every piece* exactly balanced
(DESIGN.md section 4)::

    e^i × F^i + (p_i - x_i) × f_i + τ_i + (e^i / 2) × w_i + c^i = 0,   F^{i-1} = F^i + f_i + w_i,

with ``F^{n-1} = 0`` (nothing beyond the last node).  Pass the couples to the estimators as
``torques=`` and compare with :class:`SyntheticTruth`.  The couples are not those of any
elastic model (the shape is not an elastic equilibrium), so a positions-only twist solve
cannot be tested here: use the MuJoCo scenes for that.

Example
-------
>>> rod, mat, torques, truth = synthetic_case(32, contacts=[(10, (0.0, 0.4, -0.2), 0.5)])
>>> est = ds.estimate(rod, mat, torques=torques, clamps=truth.clamp_pieces)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

import ds2f_opt as ds
from ds2f_opt.mechanics import piece_weights, weight_beyond
from ds2f_opt.rod import zero_twist_frames
from ds2f_opt.so3 import skew

__all__ = ["SyntheticTruth", "smooth_nodes", "synthetic_case"]

FloatArray = NDArray[np.float64]

#: Default material: a 3 mm rubber-like cable (EI ≈ 2.0e-4 N·m², 0.04 kg/m).
DEFAULT_MATERIAL = ds.Material(bend_stiffness=2.0e-4, twist_stiffness=1.5e-4, mass_per_length=0.04)


@dataclass(frozen=True, eq=False)
class SyntheticTruth:
    """The loads of a synthetic case (world frame, SI).

    Attributes
    ----------
    contact_pieces : tuple of int
        Piece of each contact, in the order given.
    contact_forces, contact_points, contact_torques : ndarray, shape (m, 3)
        Force (N), point of application (m, on the piece's axis) and external couple (N·m).
    contact_fractions : ndarray, shape (m,)
        Position of each point along its piece (0 = node ``x_k``, 1 = node ``x_{k+1}``).
    clamp_pieces : tuple of int
    clamp_forces, clamp_torques, clamp_points : ndarray, shape (c, 3)
        Clamp reactions (N, N·m), applied at the clamp piece's centre.
    internal_forces : ndarray, shape (n, 3)
        Folded ``G^i = F^i - Σ_{j>i} w_j`` (N).
    forces_beyond : ndarray, shape (n, 3)
        Unfolded ``F^i`` (N).
    weights : ndarray, shape (n, 3)
        Piece weights (N).
    gravity : ndarray, shape (3,)
    couples : ndarray, shape (n, 3)
        The balancing elastic couples (N·m), the same array as the returned ``torques``.
    """

    contact_pieces: tuple[int, ...]
    contact_forces: FloatArray
    contact_points: FloatArray
    contact_torques: FloatArray
    contact_fractions: FloatArray
    clamp_pieces: tuple[int, ...]
    clamp_forces: FloatArray
    clamp_torques: FloatArray
    clamp_points: FloatArray
    internal_forces: FloatArray
    forces_beyond: FloatArray
    weights: FloatArray
    gravity: FloatArray
    couples: FloatArray


def _rotate(v: FloatArray, axis_angle: FloatArray) -> FloatArray:
    """Rodrigues rotation of the vectors ``v`` (m, 3) by rotation vectors (m, 3)."""
    th = np.linalg.norm(axis_angle, axis=-1, keepdims=True)
    k = np.divide(axis_angle, th, out=np.zeros_like(axis_angle), where=th > 0)
    return (
        v * np.cos(th)
        + np.cross(k, v) * np.sin(th)
        + k * np.sum(k * v, axis=-1, keepdims=True) * (1 - np.cos(th))
    )


def smooth_nodes(
    n: int,
    *,
    length: float = 0.5,
    max_turn: float = 0.25,
    unequal: bool = False,
    seed: int = 0,
) -> FloatArray:
    """Nodes of a smooth random 3D curve with ``n`` pieces.

    The tangent turns at each joint by a rotation vector that varies smoothly along the rod
    (a few random Fourier modes), scaled so the largest turning angle is ``max_turn``.

    Parameters
    ----------
    n : int
        Number of pieces (>= 3).
    length : float
        Total length in m.
    max_turn : float
        Largest turning angle at a joint (rad), in (0, 1).
    unequal : bool
        Piece lengths drawn in [0.6, 1.4] × the mean instead of equal.
    seed : int

    Returns
    -------
    ndarray, shape (n+1, 3)
    """
    if n < 3:
        raise ValueError(f"n must be >= 3, got {n}")
    rng = np.random.default_rng(seed)
    s = (np.arange(1, n) - 0.5) / n
    turn = np.zeros((n - 1, 3))
    for k in range(1, 4):
        turn += rng.normal(size=3) * np.sin(
            k * np.pi * s[:, None] * 1.7 + rng.uniform(0, 2 * np.pi)
        )
    turn += 0.3 * rng.normal(size=3)  # a net helical bias so the curve is genuinely 3D
    turn *= max_turn / np.linalg.norm(turn, axis=1).max()
    ell = np.full(n, length / n)
    if unequal:
        ell = rng.uniform(0.6, 1.4, size=n)
        ell *= length / ell.sum()
    t = np.empty((n, 3))
    t[0] = np.array([1.0, 0.0, 0.0])
    for j in range(1, n):
        # Only the component of the turn perpendicular to the tangent bends the curve.
        a = turn[j - 1] - (turn[j - 1] @ t[j - 1]) * t[j - 1]
        t[j] = _rotate(t[j - 1][None], a[None])[0]
        t[j] /= np.linalg.norm(t[j])
    x = np.zeros((n + 1, 3))
    x[1:] = np.cumsum(ell[:, None] * t, axis=0)
    return x


def synthetic_case(
    n: int,
    contacts: Sequence[tuple] = (),
    *,
    clamps: Sequence[int] | None = None,
    free_ends: bool = False,
    gravity: ArrayLike = (0.0, 0.0, -9.81),
    material: ds.Material | None = None,
    length: float = 0.5,
    max_turn: float = 0.25,
    unequal: bool = False,
    twist: float = 0.05,
    seed: int = 0,
    nodes: ArrayLike | None = None,
) -> tuple[ds.Rod, ds.Material, FloatArray, SyntheticTruth]:
    """An exactly balanced rod with chosen contact loads and the couples that balance it.

    Parameters
    ----------
    n : int
        Number of pieces.
    contacts : sequence of tuples
        ``(piece, force, fraction)`` or ``(piece, force, fraction, torque)``: force (3,) in N
        at ``x_piece + fraction * e^piece`` (``fraction`` in [0, 1]; 0 or 1 puts it on a
        node), optional external couple (3,) in N·m.
    clamps : sequence of int, optional
        Pieces held by clamps (force and couple at the piece centre, solved so the rod is in
        balance; minimum-norm split between several clamps).  Default: ``(0, n-1)``, or with
        ``free_ends=True`` two interior pieces ``(n//5, n-1-n//5)`` so both ends dangle.
    free_ends : bool
        See ``clamps``.
    gravity : array_like, shape (3,)
        m/s², any direction.
    material : Material, optional
        Default :data:`DEFAULT_MATERIAL` (only its mass matters for the balance).
    length, max_turn, unequal, seed
        Shape, see :func:`smooth_nodes`.
    twist : float
        Amplitude (rad) of the smooth random twist of the returned frames.
    nodes : array_like, shape (n+1, 3), optional
        Use these nodes (m) instead of a :func:`smooth_nodes` curve (``length``, ``max_turn``
        and ``unequal`` are then ignored): degenerate and hand-made shapes.

    Returns
    -------
    rod : Rod
        Nodes (n+1, 3) and frames (twisted zero-twist frames).
    material : Material
    torques : ndarray, shape (n, 3)
        Couples ``c^i`` (N·m) that balance every piece.
    truth : SyntheticTruth
    """
    mat = DEFAULT_MATERIAL if material is None else material
    g = np.asarray(gravity, dtype=np.float64)
    if nodes is None:
        x = smooth_nodes(n, length=length, max_turn=max_turn, unequal=unequal, seed=seed)
    else:
        x = np.array(nodes, dtype=np.float64)
        if x.shape != (n + 1, 3):
            raise ValueError(f"nodes must have shape ({n + 1}, 3), got {x.shape}")
    rng = np.random.default_rng(seed + 1000)
    psi = twist * np.sin(np.linspace(0, 2.5, n - 1) + rng.uniform(0, 6.0))
    rod = ds.Rod(x, zero_twist_frames(x, twist=psi))
    e = rod.edges
    w = piece_weights(rod, mat, g)
    if clamps is None:
        clamps = (n // 5, n - 1 - n // 5) if free_ends else (0, n - 1)
    clamp_pieces = tuple(int(c) for c in clamps)
    if not clamp_pieces:
        raise ValueError("at least one clamp is needed to hold the rod in balance")

    f = np.zeros((n, 3))  # external force on each piece
    mom = np.zeros((n, 3))  # (p - x_i) × f + τ on each piece, about x_i
    c_pieces, c_forces, c_points, c_torques, c_frac = [], [], [], [], []
    for item in contacts:
        if len(item) not in (3, 4):
            raise ValueError(f"a contact is (piece, force, fraction[, torque]), got {item!r}")
        k, force, frac = int(item[0]), np.asarray(item[1], dtype=np.float64), float(item[2])
        tau = np.asarray(item[3], dtype=np.float64) if len(item) == 4 else np.zeros(3)
        if not 0 <= k < n or not 0.0 <= frac <= 1.0:
            raise ValueError(
                f"contact piece must be in [0, {n - 1}] and fraction in [0, 1], got {item!r}"
            )
        p = rod.nodes[k] + frac * e[k]
        f[k] += force
        mom[k] += np.cross(p - rod.nodes[k], force) + tau
        c_pieces.append(k)
        c_forces.append(force)
        c_points.append(p)
        c_torques.append(tau)
        c_frac.append(frac)

    # Clamp loads: total force and moment (about the origin) of everything must vanish.
    total_f = f.sum(axis=0) + w.sum(axis=0)
    total_m = (np.cross(rod.nodes[:-1], f) + mom).sum(axis=0) + np.cross(rod.centres, w).sum(axis=0)
    lc = float(rod.lengths.sum())  # scales couples so the minimum-norm split is unit-fair
    a = np.zeros((6, 6 * len(clamp_pieces)))
    for j, k in enumerate(clamp_pieces):
        pk = rod.centres[k]
        a[:3, 6 * j : 6 * j + 3] = np.eye(3)
        a[3:, 6 * j : 6 * j + 3] = skew(pk)
        a[3:, 6 * j + 3 : 6 * j + 6] = np.eye(3) * lc
    sol = np.linalg.lstsq(a, -np.concatenate([total_f, total_m]), rcond=None)[0]
    cl_f, cl_t, cl_p = [], [], []
    for j, k in enumerate(clamp_pieces):
        fk, tk = sol[6 * j : 6 * j + 3], sol[6 * j + 3 : 6 * j + 6] * lc
        pk = rod.centres[k]
        f[k] += fk
        mom[k] += np.cross(pk - rod.nodes[k], fk) + tk
        cl_f.append(fk)
        cl_t.append(tk)
        cl_p.append(pk)

    # Forces beyond each piece, then the couples that balance each piece about x_i.
    beyond = np.zeros((n, 3))
    for i in range(n - 2, -1, -1):
        beyond[i] = beyond[i + 1] + f[i + 1] + w[i + 1]
    couples = -(np.cross(e, beyond) + mom + np.cross(0.5 * e, w))
    resid = np.linalg.norm(beyond[0] + f[0] + w[0])
    if resid > 1e-9 * max(1.0, np.abs(f).max()):
        raise RuntimeError(f"synthetic loads do not balance (residual force {resid:.3g} N)")
    internal = beyond - weight_beyond(w)

    def arr(v: list, m: int = 3) -> FloatArray:
        return np.array(v, dtype=np.float64).reshape(-1, m) if v else np.zeros((0, m))

    truth = SyntheticTruth(
        contact_pieces=tuple(c_pieces),
        contact_forces=arr(c_forces),
        contact_points=arr(c_points),
        contact_torques=arr(c_torques),
        contact_fractions=np.array(c_frac, dtype=np.float64),
        clamp_pieces=clamp_pieces,
        clamp_forces=arr(cl_f),
        clamp_torques=arr(cl_t),
        clamp_points=arr(cl_p),
        internal_forces=internal,
        forces_beyond=beyond,
        weights=w,
        gravity=g,
        couples=couples,
    )
    return rod, mat, couples, truth
