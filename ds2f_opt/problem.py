"""The estimation problem every method receives: validated inputs, couples and weights."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .elastic import ElasticModel, elastic_torques
from .mechanics import folded_rhs, piece_weights
from .rod import MAX_MAGNITUDE, FloatArray, Material, Rod, as_float_array, zero_twist_frames

__all__ = ["Problem", "make_problem"]

_TWIST_MODES = ("solve", "zero")


@dataclass(frozen=True, eq=False)
class Problem:
    """A validated estimation problem, as every solver receives it.

    Attributes
    ----------
    rod : Rod
    material : Material
    model : {"cable", "der"}
    gravity : ndarray, shape (3,)
        m/s².
    weights : ndarray, shape (n, 3)
        Piece weights ``w_i`` (N).
    couples : ndarray, shape (n, 3)
        Elastic couples ``c^i`` (N·m): the caller's ``torques=``, else the model's from the
        given frames, else from zero-twist frames (the start of a twist solve).
    twist : {"given", "solve", "zero"}
        ``"given"`` when frames or torques were passed; otherwise the caller's choice for
        positions-only input.
    clamps : tuple of int
        Pieces held by clamps or grippers with known poses.
    noise : float or None
        Node position noise σ (m), where known.
    torques_given : bool
    """

    rod: Rod
    material: Material
    model: ElasticModel
    gravity: FloatArray
    weights: FloatArray
    couples: FloatArray
    twist: str
    clamps: tuple[int, ...]
    noise: float | None
    torques_given: bool = False

    @property
    def n(self) -> int:
        return self.rod.n

    @property
    def rhs(self) -> FloatArray:
        """Folded right-hand sides ``g^i`` for :attr:`couples`, shape (n, 3), N·m."""
        return folded_rhs(self.rod, self.couples, self.weights)

    def rhs_for(self, couples: FloatArray) -> FloatArray:
        """Folded right-hand sides for other couples (e.g. after a twist solve)."""
        return folded_rhs(self.rod, couples, self.weights)

    def couples_with_twist(self, twist_angles: ArrayLike) -> FloatArray:
        """Model couples of the rod's nodes with the given joint twist angles (rad, (n-1,))."""
        frames = zero_twist_frames(self.rod.nodes, twist=twist_angles)
        return elastic_torques(Rod(self.rod.nodes, frames), self.material, self.model)

    @property
    def torque_scale(self) -> float:
        """A scale of the balance equations (N·m): the largest ``|g^i|``, never zero."""
        g = np.linalg.norm(self.rhs, axis=1)
        scale = float(g.max()) if g.size else 0.0
        if scale > 0:
            return scale
        return float(self.material.bend_stiffness / self.rod.lengths.mean() * 1e-12)


def _validate_clamps(clamps: Iterable[int] | None, n: int) -> tuple[int, ...]:
    if clamps is None:
        return ()
    try:
        idx = tuple(sorted({int(c) for c in np.atleast_1d(np.asarray(clamps))}))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"clamps must be piece indices (integers), got {clamps!r}") from exc
    for c in idx:
        if not 0 <= c < n:
            raise ValueError(f"clamps must be piece indices in [0, {n - 1}], got {c}")
    return idx


def make_problem(
    rod: Rod,
    material: Material,
    *,
    gravity: ArrayLike = (0.0, 0.0, -9.81),
    torques: ArrayLike | None = None,
    model: ElasticModel = "cable",
    twist: str | None = None,
    noise: float | None = None,
    clamps: Iterable[int] | None = None,
) -> Problem:
    """Validate the inputs of :func:`estimate` and assemble a :class:`Problem`."""
    if not isinstance(rod, Rod):
        raise ValueError(f"rod must be a ds2f_opt.Rod, got {type(rod).__name__}")
    if not isinstance(material, Material):
        raise ValueError(f"material must be a ds2f_opt.Material, got {type(material).__name__}")
    if model not in ("cable", "der"):
        raise ValueError(f"model must be 'cable' or 'der', got {model!r}")
    weights = piece_weights(rod, material, gravity)
    g = np.asarray(gravity, dtype=np.float64)
    if twist is not None and twist not in _TWIST_MODES:
        raise ValueError(f"twist must be one of {_TWIST_MODES} or None, got {twist!r}")
    if noise is not None:
        try:
            noise = float(noise)
        except (TypeError, ValueError, OverflowError) as exc:
            raise ValueError(f"noise must be a non-negative number (m), got {noise!r}") from exc
        if not np.isfinite(noise) or noise < 0:
            raise ValueError(f"noise must be a finite non-negative number (m), got {noise}")
    if torques is not None:
        c = as_float_array(torques, "torques")  # a float64 copy; NaN, inf, complex rejected
        if c.shape != (rod.n, 3):
            raise ValueError(f"torques must have shape ({rod.n}, 3), got {c.shape}")
        if c.size and float(np.abs(c).max()) > MAX_MAGNITUDE:
            raise ValueError(
                f"torques must be at most {MAX_MAGNITUDE:g} N·m, got {float(np.abs(c).max()):.3g}"
            )
        mode = "given"
    else:
        c = elastic_torques(rod, material, model)
        mode = "given" if rod.frames_given else (twist or "solve")
    c.setflags(write=False)
    weights.setflags(write=False)
    g = g.copy()
    g.setflags(write=False)
    return Problem(
        rod=rod,
        material=material,
        model=model,
        gravity=g,
        weights=weights,
        couples=c,
        twist=mode,
        clamps=_validate_clamps(clamps, rod.n),
        noise=noise,
        torques_given=torques is not None,
    )
