"""Where the fit starts: another method's estimate, a previous frame, and the piece lengths.

- ``init=`` (:func:`initial_guess`): the svd or convex method, reached through the registry,
  on the smoothed shape (its own smoothing off): its contacts (the middle piece of each
  section) and its solved twist between the clamps.
- ``initial=`` (:func:`warm_start`): the :class:`FitState` of a previous fit of the same wire
  (``Estimate.warm_start``): its contacts, fractions, clamp rolls (with its clamp reference
  frames and the centre of its rolls' bounds) and length scale.
- ``lengths="auto"`` (:func:`auto_lengths`): the clamp pieces' length when they agree with each
  other and with the smoothed free pieces, else a fitted one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ... import registry
from ...problem import Problem, make_problem
from ...results import Estimate
from ...rod import FloatArray, Rod
from .search import Start

__all__ = [
    "CLAMP_LENGTH_AGREEMENT",
    "INIT_METHODS",
    "FitState",
    "auto_lengths",
    "initial_guess",
    "warm_start",
]

#: ``lengths="auto"`` takes the clamp pieces' length when the smoothed free pieces agree with
#: it to this fraction (smoothing shortens them a little: docs/method.md, fit history).
CLAMP_LENGTH_AGREEMENT = 0.02
#: The methods ``init=`` may run, in the order ``init="auto"`` tries them.
INIT_METHODS = ("svd", "convex")


@dataclass(frozen=True, eq=False)
class FitState:
    """What the next frame of the same wire starts from (``Estimate.warm_start`` of a fit).

    Attributes
    ----------
    pieces : tuple of int
        Contact pieces, in order along the rod.
    fractions : tuple of float
        Point of each contact along its piece (0 at ``x_p``, 1 at ``x_{p+1}``).
    forces : ndarray, shape (k, 3)
        Contact forces (N), read-only.
    rolls : ndarray, shape (r,)
        Roll of each clamp run after the first (rad; empty when the clamp frames are known or
        ``twist="zero"``), read-only.
    length_scale : float
        Fitted length of the free pieces relative to their base length (1 unless
        ``lengths="fit"``).
    frames : ndarray, shape (n, 3, 3) or None
        The fitted equilibrium's frames: the next frame's forward model starts from them
        (Newton at the previous loads, no smoothing of the new nodes).
    nodes : ndarray, shape (n+1, 3) or None
        The fitted equilibrium's nodes (m): the next frame's start shape.
    run_forces : ndarray, shape (r, 3) or None
        The fitted equilibrium's run forces (N), with ``frames``.
    reference : ndarray, shape (C, 3, 3) or None
        With fitted rolls: the clamp pieces' frames at zero roll, which the next frame's
        model keeps (:func:`~.model.reference_frames`), so that ``rolls`` and
        ``roll_centre`` mean the same clamp orientations there.
    roll_centre : ndarray, shape (r,) or None
        With fitted rolls: the centre of their bounds (rad; they stay within π of it), the
        initial estimate's twist of the cold fit that started the stream.
    """

    pieces: tuple[int, ...]
    fractions: tuple[float, ...]
    forces: FloatArray
    rolls: FloatArray
    length_scale: float = 1.0
    frames: FloatArray | None = None
    run_forces: FloatArray | None = None
    nodes: FloatArray | None = None
    reference: FloatArray | None = None
    roll_centre: FloatArray | None = None

    def __post_init__(self) -> None:
        put = object.__setattr__
        put(self, "pieces", tuple(int(p) for p in self.pieces))
        put(self, "fractions", tuple(float(r) for r in self.fractions))
        for name, shape in (("forces", (len(self.pieces), 3)), ("rolls", (-1,))):
            arr = np.array(getattr(self, name), dtype=np.float64).reshape(shape)
            arr.setflags(write=False)
            put(self, name, arr)
        if len(self.fractions) != len(self.pieces):
            raise ValueError("FitState: one fraction per contact piece")
        put(self, "length_scale", float(self.length_scale))
        for name in ("frames", "run_forces", "nodes", "reference", "roll_centre"):
            arr = getattr(self, name)
            if arr is not None:
                arr = np.array(arr, dtype=np.float64)
                arr.setflags(write=False)
                put(self, name, arr)


def warm_start(state: FitState) -> tuple[Start, FloatArray, float]:
    """The search start, the centre of the rolls' bounds (rad; ``roll_centre``, else the
    rolls) and the length scale of a previous fit's state (the fit starts from its
    ``rolls``: :class:`~.model.Fitter`, ``warm``)."""
    forces = {p: state.forces[i].copy() for i, p in enumerate(state.pieces)}
    fracs = dict(zip(state.pieces, state.fractions, strict=True))
    centre = state.rolls if state.roll_centre is None else state.roll_centre
    return Start(tuple(forces), forces, fracs), np.array(centre), state.length_scale


def initial_guess(
    problem: Problem, smoothed: FloatArray, sigma: float, init: str
) -> tuple[list[Start], float, str]:
    """Contacts of a noise-free estimator run on the smoothed shape, and its twist.

    Parameters
    ----------
    problem : Problem
    smoothed : ndarray, shape (n+1, 3)
        The smoothed nodes (m).
    sigma : float
        Node noise of the raw data (m), for the estimator's thresholds.
    init : {"auto", "svd", "convex", "none"}
        The estimator; ``"auto"`` tries :data:`INIT_METHODS` in order until one runs.

    Returns
    -------
    starts : list of Start
        At most one: the estimator's contacts at the middle piece of each section.
    twist : float
        The estimator's solved twist between the first and last clamp (rad), else 0.
    used : str
        The estimator that gave the start, or ``"none"``.
    """
    if init == "none":
        return [], 0.0, "none"
    for name in INIT_METHODS if init == "auto" else (init,):
        est = _run_method(problem, smoothed, sigma, name)
        if est is None:
            continue
        forces: dict[int, FloatArray] = {}
        for c in est.external_contacts:
            piece = int(np.clip(round(0.5 * (c.first_piece + c.last_piece)), 0, problem.n - 1))
            forces[piece] = forces.get(piece, np.zeros(3)) + c.force
        twist = 0.0
        if est.twist_angles is not None and len(problem.clamps) >= 2:
            a, b = problem.clamps[0], problem.clamps[-1]
            twist = float(np.sum(est.twist_angles[a:b]))
        return [Start(tuple(forces), forces, {})], twist, name
    return [], 0.0, "none"


def _run_method(problem: Problem, smoothed: FloatArray, sigma: float, name: str) -> Estimate | None:
    """Method ``name`` on the smoothed shape (positions only: twist solved), or None when it
    is not available or fails."""
    rod = problem.rod
    try:
        method = registry.get(name)
        sub = make_problem(
            Rod(smoothed, rod.frames if rod.frames_given else None),
            problem.material,
            gravity=problem.gravity,
            model=problem.model,
            twist="solve" if not rod.frames_given else None,
            noise=sigma,
            clamps=problem.clamps,
            method=method,
        )
        # The shape is smoothed already: a method that smooths noisy input must not again.
        off = {"smooth": "none"} if "smooth" in method.option_names else {}
        return method.run(sub, **off)
    except (ImportError, ModuleNotFoundError):
        return None
    except (ValueError, RuntimeError, ArithmeticError, np.linalg.LinAlgError):
        return None


def auto_lengths(problem: Problem, smoothed: FloatArray) -> str:
    """``lengths="auto"``: "clamps" when the clamp pieces share a length that the smoothed
    free pieces agree with, else "fit"."""
    if not problem.clamps:
        return "fit"
    ell = problem.rod.lengths
    lc = ell[list(problem.clamps)]
    free = np.ones(problem.n, dtype=bool)
    free[list(problem.clamps)] = False
    if not free.any():
        return "clamps"
    sm = np.linalg.norm(np.diff(smoothed, axis=0), axis=1)[free].mean()
    agree = float(lc.max() - lc.min()) <= 1e-4 * float(lc.mean())
    close = abs(sm / float(lc.mean()) - 1.0) <= CLAMP_LENGTH_AGREEMENT
    return "clamps" if agree and close else "fit"
