"""Loads and balance of the rod: piece weights, gravity folding, the balance equations.

Pure functions, arrays in and arrays out (DESIGN.md section 4, docs/method.md sections 2 and
4).  Notation follows the paper (``ds2f_paper.tex``, section "Formulation"): ``c^i`` is the
elastic couple ON piece ``i`` from its two joints (the elastic model, :mod:`ds2f_opt.elastic`),
``F^i`` the force ON piece ``i`` from everything beyond node ``x_{i+1}``.

Balance of piece ``i`` about ``x_i`` (the paper's torque balance, eq. for ``τ_total``, with the
weight ``w_i`` at the piece centre)::

    e^i × F^i + (p_i - x_i) × f_i + τ_i + (e^i / 2) × w_i + c^i = 0,   F^{i-1} = F^i + f_i + w_i.

Folding gravity, ``G^i = F^i - Σ_{j>i} w_j`` (sum of non-gravity forces beyond piece ``i``) and
an undisturbed piece satisfies ``e^i × G^i = g^i`` with
``g^i = -c^i - e^i × (Σ_{j>i} w_j + w_i / 2)``.  ``G`` is piecewise constant and jumps by the
contact force: ``G^{i-1} = G^i + f_i``.  Boundary values: ``G^{n-1} = 0`` beyond the last node
(nothing is beyond it; a clamp there is a force on piece ``n-1`` itself) and ``G^{-1} = -W``
before the first node, ``W`` the rod's total weight.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._jit import kernel, readonly
from .rod import MAX_MAGNITUDE, FloatArray, Material, Rod, as_float_array
from .so3 import cross

__all__ = [
    "balance_residual",
    "boundary_forces",
    "folded_rhs",
    "piece_weights",
    "section_moment",
    "weight_beyond",
]


def _gravity_vector(gravity: ArrayLike) -> FloatArray:
    # A float64 3-vector or a tuple of three Python numbers (the default) within the bound:
    # checked in Python arithmetic (NaN fails the comparison), without numpy's reductions.
    # Anything else, or any failure, takes the general checks below (and their messages).
    if type(gravity) is np.ndarray and gravity.dtype == np.float64 and gravity.shape == (3,):
        x, y, z = gravity.tolist()
        if abs(x) <= MAX_MAGNITUDE and abs(y) <= MAX_MAGNITUDE and abs(z) <= MAX_MAGNITUDE:
            return gravity.copy()
    elif type(gravity) is tuple and len(gravity) == 3:
        x, y, z = gravity
        if (
            all(type(v) is float or type(v) is int for v in gravity)
            and abs(x) <= MAX_MAGNITUDE
            and abs(y) <= MAX_MAGNITUDE
            and abs(z) <= MAX_MAGNITUDE
        ):
            return np.array(gravity, dtype=np.float64)
    try:
        g = as_float_array(gravity, "gravity")
    except ValueError as exc:
        raise ValueError(f"gravity must be a finite 3-vector in m/s²: {exc}") from exc
    if g.shape != (3,):
        raise ValueError(f"gravity must be a finite 3-vector in m/s², got shape {g.shape}")
    if float(np.abs(g).max()) > MAX_MAGNITUDE:
        raise ValueError(f"gravity must be at most {MAX_MAGNITUDE:g} m/s², got {g!r}")
    return g


def piece_weights(
    rod: Rod, material: Material, gravity: ArrayLike = (0.0, 0.0, -9.81)
) -> FloatArray:
    """Weight of each piece, ``w_i = μ l_i g``, shape (n, 3), N (acting at the piece centre)."""
    return weights_of(rod, material, _gravity_vector(gravity))


def weights_of(rod: Rod, material: Material, g: FloatArray) -> FloatArray:
    """:func:`piece_weights` for a gravity vector checked already (float64, shape (3,), m/s²;
    :func:`ds2f_opt.problem.make_problem` and a stream's frames)."""
    return _weights(rod.lengths, material.mass_per_length, readonly(g))


@kernel
def _weights(lengths: FloatArray, mass_per_length: float, g: FloatArray) -> FloatArray:
    """``(μ l_i) g`` (n, 3): numpy's ``μ * l[:, None] * g[None, :]``, product for product."""
    out = np.empty((lengths.shape[0], 3))
    for i in range(lengths.shape[0]):
        m = mass_per_length * lengths[i]
        out[i, 0], out[i, 1], out[i, 2] = m * g[0], m * g[1], m * g[2]
    return out


def weight_beyond(weights: FloatArray) -> FloatArray:
    """``Σ_{j>i} w_j`` for each piece, shape (n, 3), N."""
    total = np.cumsum(weights[::-1], axis=0)[::-1]
    return total - weights


def folded_rhs(rod: Rod, couples: FloatArray, weights: FloatArray) -> FloatArray:
    """Right-hand sides ``g^i = -c^i - e^i × (Σ_{j>i} w_j + w_i / 2)`` (DESIGN.md section 4).

    An undisturbed piece satisfies ``e^i × G^i = g^i`` (the paper's ``[e^i]_× F^i = -c^i`` with
    the gravity term of the paper's section "Formulation" folded in).

    Parameters
    ----------
    rod : Rod
    couples : ndarray, shape (n, 3)
        Elastic couples ``c^i`` in N·m.
    weights : ndarray, shape (n, 3)
        Piece weights ``w_i`` in N.

    Returns
    -------
    ndarray, shape (n, 3)
        N·m.
    """
    return _folded_rhs(rod.edges, readonly(couples), readonly(weights))


@kernel
def _folded_rhs(edges: FloatArray, couples: FloatArray, weights: FloatArray) -> FloatArray:
    n = edges.shape[0]
    out = np.empty((n, 3))
    b0 = b1 = b2 = 0.0  # Σ_{j>i} w_j
    for i in range(n - 1, -1, -1):
        a0 = b0 + 0.5 * weights[i, 0]
        a1 = b1 + 0.5 * weights[i, 1]
        a2 = b2 + 0.5 * weights[i, 2]
        e0, e1, e2 = edges[i, 0], edges[i, 1], edges[i, 2]
        out[i, 0] = -couples[i, 0] - (e1 * a2 - e2 * a1)
        out[i, 1] = -couples[i, 1] - (e2 * a0 - e0 * a2)
        out[i, 2] = -couples[i, 2] - (e0 * a1 - e1 * a0)
        b0 += weights[i, 0]
        b1 += weights[i, 1]
        b2 += weights[i, 2]
    return out


def balance_residual(rod: Rod, internal_forces: FloatArray, rhs: FloatArray) -> FloatArray:
    """Torque balance residual ``e^i × G^i - g^i`` of every piece, shape (n, 3), N·m.

    Zero on undisturbed pieces at equilibrium; on a disturbed piece it equals
    ``-((p_i - x_i) × f_i + τ_i)`` with ``G^i`` the force beyond the piece.
    """
    return cross(rod.edges, internal_forces) - rhs


def boundary_forces(weights: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Folded internal force before the first node and beyond the last one.

    Returns
    -------
    before : ndarray, shape (3,)
        ``G^{-1} = -W`` (minus the total weight), N.
    beyond : ndarray, shape (3,)
        ``G^{n-1} = 0``: nothing lies beyond the last node (a clamp there is a force on piece
        ``n-1`` itself), N.
    """
    return -weights.sum(axis=0), np.zeros(3)


def section_moment(
    rod: Rod,
    couples: FloatArray,
    weights: FloatArray,
    first: int,
    last: int,
    force_beyond: FloatArray,
) -> FloatArray:
    """Moment the section's own contact loads must supply, about ``x_first``.

    For a disturbed section ``first .. last`` carrying one resultant force ``f`` at point ``p``
    and a couple ``τ``, its moment balance about ``x_s`` (the paper's equation for ``τ_{D_j}``)
    reads ``(p - x_s) × f + τ = h`` with::

        h = -(x_{last+1} - x_s) × F^{last} - Σ_i (x̄_i - x_s) × w_i - Σ_i c^i,

    ``F^{last} = G^{last} + Σ_{j>last} w_j`` the (unfolded) force from beyond the section.

    Parameters
    ----------
    rod : Rod
    couples : ndarray, shape (n, 3)
    weights : ndarray, shape (n, 3)
    first, last : int
        Inclusive piece range of the section.
    force_beyond : ndarray, shape (3,)
        Folded internal force ``G^{last}`` beyond the section, N.

    Returns
    -------
    ndarray, shape (3,)
        ``h`` in N·m.
    """
    xs = rod.nodes[first]
    sl = slice(first, last + 1)
    w_after = weights[last + 1 :].sum(axis=0)
    f_beyond = np.asarray(force_beyond, dtype=np.float64) + w_after
    arm_end = rod.nodes[last + 1] - xs
    h = -cross(arm_end, f_beyond)
    nodes = rod.nodes[first : last + 2]
    centres = 0.5 * (nodes[:-1] + nodes[1:])
    h -= cross(centres - xs, weights[sl]).sum(axis=0)
    h -= couples[sl].sum(axis=0)
    return h
