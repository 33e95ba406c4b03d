"""``estimate()``: the entry point, dispatching a validated problem to a method."""

from __future__ import annotations

import time
import warnings
from collections.abc import Iterable
from typing import Any

from numpy.typing import ArrayLike

from . import registry
from .elastic import ElasticModel
from .problem import make_problem
from .results import Estimate, EstimationWarning, WeakEstimateWarning
from .rod import Material, Rod

__all__ = ["estimate", "warn_if_weak"]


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
    rest: Rod | ArrayLike | None = None,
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
        equilibrium shape to the (noisy) nodes.  :func:`ds2f_opt.methods` lists them with
        their capabilities and options.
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
    rest : array_like, shape (n+1, 3), or Rod, optional
        The unloaded wire's nodes (m), in any rigid placement, with the same pieces: the
        couples are relative to this rest shape (:func:`ds2f_opt.elastic_torques`).  A Rod
        with frames also gives the rest twist and the material roll; without them the rest
        twist is zero and the rest frames are the nodes' zero-twist frames (MuJoCo's).  ``None``:
        straight at rest.  ``ds2f_opt.methods()[name].capabilities.rest`` tells with which
        inputs a method honours it.
    **options
        Method options, declared by each method (``ds2f_opt.methods()[name].options``).

    Returns
    -------
    Estimate

    Warns
    -----
    EstimationWarning
        The estimate is not a success (``est.status`` says why).
    WeakEstimateWarning
        A contact force is only weakly determined along the wire.

    Raises
    ------
    TypeError
        An argument of the wrong type, or an option the method does not declare.
    ValueError
        A malformed value (shape, range, unknown method).
    """
    m = registry.get(method)
    problem = make_problem(
        rod,
        material,
        gravity=gravity,
        torques=torques,
        model=model,
        twist=twist,
        noise=noise,
        clamps=clamps,
        method=m,
        options=options,
        rest=rest,
    )
    t0 = time.perf_counter()
    result: Estimate = m.solve(problem)
    elapsed = time.perf_counter() - t0
    # The solver's estimate is new and owns its diagnostics dict (Estimate copies the mapping
    # it is given), so the time is recorded in place rather than by copying the estimate.
    result.diagnostics.setdefault("time_s", elapsed)  # type: ignore[attr-defined]
    warn_if_weak(result, stacklevel=3)
    return result


def warn_if_weak(est: Estimate, *, stacklevel: int = 2) -> None:
    """Raise an :class:`~ds2f_opt.results.EstimationWarning` for an estimate that is not a
    success, a :class:`~ds2f_opt.results.WeakEstimateWarning` for a successful one with a
    weakly determined contact force (its component along a nearly straight run)."""
    if not est.success:
        warnings.warn(
            f"{est.method}: {est.status.code.value}: {est.status.message}",
            EstimationWarning,
            stacklevel=stacklevel,
        )
        return
    weak = [
        f"{c.first_piece}-{c.last_piece}" for c in est.contacts if c.tangential_weak and not c.clamp
    ]
    if weak:
        warnings.warn(
            f"{est.method}: the force along the wire is weakly determined at section(s) "
            f"{', '.join(weak)} (nearly straight neighbouring runs); see Contact.tangential_weak",
            WeakEstimateWarning,
            stacklevel=stacklevel,
        )
