"""The convex method's declared options, their cross-option rules and ``METHOD``."""

from __future__ import annotations

import dataclasses
from typing import Any

from ... import registry
from ...problem import SMOOTH, SMOOTH_WEIGHT, TWIST_METHOD
from ...registry import Method, choice, flag, integer, number, value
from ...sections import POSITION
from .backends import check_clarabel_settings, check_solver
from .pipeline import solve

__all__ = ["METHOD", "OPTIONS", "check"]

_NON_NEGATIVE: dict[str, Any] = {"low": 0.0}
_POSITIVE: dict[str, Any] = {"low": 0.0, "low_open": True}

OPTIONS = (
    choice(
        "penalty",
        "group",
        ("group", "l1"),
        "penalty of jumps and slacks: Euclidean norms (an SOCP) or 1-norms (a QP)",
    ),
    value(
        "solver",
        "CLARABEL",
        "a CVXPY solver name: CLARABEL, ECOS, SCS (either penalty) or OSQP (l1 only)",
        kinds=("str",),
    ),
    value(
        "solver_options",
        None,
        "passed to the solver (CVXPY keyword arguments; Clarabel settings for backend clarabel)",
        kinds=("mapping",),
    ),
    choice(
        "backend",
        "cvxpy",
        ("cvxpy", "clarabel", "auto"),
        "the CVXPY formulation, the same program assembled for Clarabel, or auto: "
        "clarabel when solver is CLARABEL",
    ),
    number("lam", None, "weight λ of the jumps (N), overriding the noise rule", **_NON_NEGATIVE),
    number(
        "mu", None, "weight μ of the couple slacks (N), overriding the noise rule", **_NON_NEGATIVE
    ),
    number("torque_noise", None, "couple noise σ_c (N·m) for the noise rule", **_NON_NEGATIVE),
    number("alpha", 1.5, "multiplier α of the noise rule's λ and μ", **_POSITIVE),
    integer("reweight", 2, "reweighted passes after the first solve (0: off)", low=0),
    flag("refit", True, "unpenalised least-squares refit on the support"),
    flag("cleanup", True, "greedy clean-up of the support (with refit)"),
    number(
        "support_tol",
        1e-6,
        "jumps and slacks below this fraction of the force scale count as zero",
        **_POSITIVE,
    ),
    POSITION,
    TWIST_METHOD,
    choice(
        "axial_couples",
        "auto",
        ("auto", "clamps", "any"),
        "pieces that may take a couple about their tangent (auto: the clamps for "
        "positions-only input with known clamps, else any)",
    ),
    SMOOTH,
    SMOOTH_WEIGHT,
)


def check(values: dict[str, Any]) -> dict[str, Any]:
    """Cross-option rules: the solver must be installed and able to solve the penalty's
    program; ``backend="auto"`` resolves to ``"clarabel"`` for ``solver="CLARABEL"`` (else
    ``"cvxpy"``); ``backend="clarabel"`` needs ``solver="CLARABEL"`` and Clarabel setting
    names in ``solver_options``."""
    values["solver"] = solver = check_solver(values["solver"], values["penalty"])
    if values["backend"] == "auto":
        values["backend"] = "clarabel" if solver == "CLARABEL" else "cvxpy"
    if values["backend"] == "clarabel" and solver != "CLARABEL":
        raise ValueError(
            f"convex: backend='clarabel' needs solver='CLARABEL', got solver={solver!r}"
        )
    values["solver_options"] = dict(values["solver_options"] or {})
    if values["backend"] == "clarabel":
        check_clarabel_settings(values["solver_options"])
    return values


def _stream(options: registry.Options) -> registry.Stream:
    """The method's stream (:class:`.stream.ConvexStream`): programs built once, re-solved."""
    from .stream import ConvexStream

    return ConvexStream(options)


METHOD = Method(
    name="convex",
    summary="the balance equations as a group-sparse convex program, reweighted, refitted "
    "and cleaned up",
    options=OPTIONS,
    # The inputs of the svd method (whose twist solve it runs inside), and it separates
    # contacts closer than the paper's windows allow.
    capabilities=dataclasses.replace(registry.get("svd").capabilities, multiple_contacts=True),
    solve=solve,
    check=check,
    stream=_stream,
    # A stream re-solves one program per frame: the direct Clarabel backend (for the default
    # solver) instead of the CVXPY formulation.
    stream_options={"backend": "auto"},
)
