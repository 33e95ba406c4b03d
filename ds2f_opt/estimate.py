"""``estimate()``: the entry point, dispatching a validated problem to a method."""

from __future__ import annotations

import importlib
import time
from collections.abc import Iterable
from typing import Any

from numpy.typing import ArrayLike

from .elastic import ElasticModel
from .problem import make_problem
from .results import Estimate
from .rod import Material, Rod

__all__ = ["METHODS", "estimate"]

#: Estimation methods and the solver module implementing each (``solve(problem, **options)``).
METHODS: dict[str, str] = {
    "svd": "ds2f_opt.solvers.svd",
    "convex": "ds2f_opt.solvers.convex",
    "fit": "ds2f_opt.solvers.fit",
}


def _solver(method: str) -> Any:
    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    return importlib.import_module(METHODS[method])


def estimate(
    rod: Rod,
    material: Material,
    method: str = "svd",
    gravity: ArrayLike = (0.0, 0.0, -9.81),
    torques: ArrayLike | None = None,
    model: ElasticModel = "cable",
    *,
    twist: str | None = None,
    noise: float | None = None,
    clamps: Iterable[int] | None = None,
    **options: Any,
) -> Estimate:
    """Estimate the external forces along a rod in static equilibrium from its shape.

    Parameters
    ----------
    rod : Rod
        The observed shape: nodes ``(n+1, 3)`` in m, frames if the twist is known.
    material : Material
    method : {"svd", "convex", "fit"}
        ``"svd"``: the paper's consistency conditions and least squares; ``"convex"``: the
        balance as a group-sparse convex program (CVXPY); ``"fit"``: fit of the static
        equilibrium shape to the (noisy) nodes.
    gravity : array_like, shape (3,)
        Gravitational acceleration in m/s².
    torques : array_like, shape (n, 3), optional
        Elastic couples ``c^i`` (N·m) overriding the model, e.g. a simulator's own.
    model : {"cable", "der"}
        Elastic model for the couples.
    twist : {"solve", "zero"}, optional
        Positions-only input (no frames, no torques): solve the twist (default) or assume
        zero twist (the paper's literal mode).  Ignored when frames or torques are given.
    noise : float, optional
        Node position noise σ in m, where the method uses it.
    clamps : iterable of int, optional
        Pieces held by clamps or grippers with known poses.
    **options
        Method options, documented in each solver module (``ds2f_opt.solvers.svd`` ...).

    Returns
    -------
    Estimate

    Raises
    ------
    ValueError
        On malformed input or unknown method or options.
    """
    solver = _solver(method)
    problem = make_problem(
        rod,
        material,
        gravity=gravity,
        torques=torques,
        model=model,
        twist=twist,
        noise=noise,
        clamps=clamps,
    )
    t0 = time.perf_counter()
    result: Estimate = solver.solve(problem, **options)
    elapsed = time.perf_counter() - t0
    # The solver's estimate is new and owns its diagnostics dict (Estimate copies the mapping
    # it is given), so the time is recorded in place rather than by copying the estimate.
    result.diagnostics.setdefault("time_s", elapsed)  # type: ignore[attr-defined]
    return result
