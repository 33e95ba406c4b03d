"""The fit over the frames of one wire: each frame starts from the previous frame's fit.

A camera sees the wire 15-40 times a second, and between two frames the contacts move
little.  :class:`FitStream` (the method's :class:`~ds2f_opt.registry.Stream`) starts each
fit from the previous frame's :class:`~.start.FitState` (option ``initial=``: its contacts,
fractions, twist and length; the search then skips the initial estimator and the search
from no contact) when

- the previous fit succeeded, and
- the wire did not jump: the RMS displacement of the nodes since the previous frame is at
  most :data:`JUMP_PIECES` mean piece lengths beyond what the node noise explains
  (:func:`jumped`).

A fitted roll between the clamps (positions only, two clamps, no ``clamp_frames=``) starts
from the previous fit's roll, and the model keeps that fit's clamp reference frames
(:class:`~.start.FitState` ``reference``, each turned onto its clamp piece's tangent now), so
that a roll means the same clamp orientation in every frame.  Its bounds stay those of the
cold frame that started the stream: within π of that frame's initial-estimate twist
(``roll_centre``), as in a one-shot fit.  The roll is the fit's one weakly determined,
non-convex parameter: bounds re-centred on each previous roll let it walk along its valley,
frame by frame, to rolls of lower χ² and worse forces (docs/method.md, "Implementation
history: fit method", streams).

A warm frame is short (:meth:`~.search.Search.warm`): the forward model starts from the
previous equilibrium (:class:`~.start.FitState` ``frames``, ``run_forces``, ``nodes``: Newton
at the previous loads and rolls; no smoothing, no initial estimator), the previous contacts are
fitted again, and a contact is added or removed only where the score test or the Wald
statistic asks for it — one least-squares fit of 5–8 evaluations on most frames.

Otherwise the frame is fitted cold, as :func:`~ds2f_opt.solvers.fit.solve` alone does.  A
warm-started fit that does not succeed (not converged, or χ²/dof above the inaccuracy
limit at a given σ: the contacts changed more than the local search follows) is fitted
again cold, and that estimate is returned (``diagnostics["warm_start_rejected"]`` holds the
warm fit's status message).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from ...problem import Problem
from ...registry import Options
from ...results import Estimate
from ...rod import FloatArray

__all__ = ["JUMP_PIECES", "NOISE_ALLOWANCE", "FitStream", "jumped"]

#: The wire jumped when its nodes moved (RMS) more than this many mean piece lengths.
JUMP_PIECES = 0.5
#: ... beyond this many times the RMS displacement that node noise σ alone gives (√6 σ).
NOISE_ALLOWANCE = 3.0


def jumped(previous: FloatArray, nodes: FloatArray, sigma: float) -> bool:
    """Whether the wire moved too far between two frames for a warm start.

    Parameters
    ----------
    previous, nodes : ndarray, shape (n+1, 3)
        The nodes of the previous and of this frame (m).
    sigma : float
        Node noise σ (m); the difference of two noisy frames has an RMS of ``√6 σ`` per node.

    Returns
    -------
    bool
        ``RMS |Δx| > JUMP_PIECES · ℓ̄ + NOISE_ALLOWANCE · √6 σ`` (ℓ̄ the mean piece length
        of this frame).
    """
    ell = float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).mean())
    rms = math.sqrt(float(np.mean(np.sum((nodes - previous) ** 2, axis=1))))
    return rms > JUMP_PIECES * ell + NOISE_ALLOWANCE * math.sqrt(6.0) * sigma


class FitStream:
    """``method="fit"`` over the frames of one wire, warm-started (module docstring).

    Parameters
    ----------
    options : Options
        The fit's validated options; a given ``initial=`` starts the first frame.
    solve : callable
        ``solve(problem) -> Estimate``, the fit of one frame.
    """

    def __init__(self, options: Options, solve: Callable[[Problem], Estimate]) -> None:
        self._solve = solve
        self._previous: Estimate | None = options.initial
        self._nodes: FloatArray | None = None

    def update(self, problem: Problem) -> Estimate:
        """Fit one frame, from the previous frame's fit when it may start it."""
        start = self._start(problem)
        # Cold: what the fit alone does (a given initial= starts the first frame only).
        cold = dataclasses.replace(problem, options=problem.options.replace(initial=None))
        if start is None:
            est = self._solve(cold)
        else:
            warm = dataclasses.replace(problem, options=problem.options.replace(initial=start))
            est = self._solve(warm)
            if not est.success:
                rejected = est.status.message
                est = self._solve(cold)
                # The fit's estimate is new and owns its diagnostics dict.
                est.diagnostics["warm_start_rejected"] = rejected  # type: ignore[index]
        self._previous = est
        self._nodes = np.array(problem.rod.nodes)
        return est

    def _start(self, problem: Problem) -> Estimate | None:
        """The previous fit, if it may start this frame's (module docstring)."""
        prev = self._previous
        if prev is None or not prev.success or prev.n != problem.n:
            return None
        if self._nodes is not None:
            sigma = problem.noise
            if sigma is None:
                sigma = float(prev.diagnostics.get("noise", 0.0))
            if jumped(self._nodes, problem.rod.nodes, sigma):
                return None
        return prev
