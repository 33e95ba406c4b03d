"""``method="convex"``: the balance equations as a group-sparse convex program (DESIGN.md §5).

Formulation
-----------
Unknowns: the folded internal forces ``G^0 .. G^{n-2}`` (N; boundary values ``G^{-1} = -W``
before the first node and ``G^{n-1} = 0`` beyond the last, :func:`~ds2f_opt.mechanics.
boundary_forces`) and a couple slack ``s_i`` per piece (N·m).  The balance of piece ``i``
(DESIGN.md §4, the paper's torque balance) is written with the force at its centre,
``(G^{i-1} + G^i) / 2`` (a contact at the piece centre then shows as a jump of ``G`` at that one
piece, not smeared over two), and row-normalised by ``ℓ_i``::

    r_i = [ e^i × (G^{i-1} + G^i)/2 + s_i - g^i ] / ℓ_i                                  (N)

    minimise  Σ_i |r_i|²  +  Σ_i λ_i |G^{i-1} - G^i|  +  Σ_i μ_i |s_i| / ℓ_i

with ``|.|`` the Euclidean norm (``penalty="group"``: a group fused lasso, an SOCP) or the
1-norm (``penalty="l1"``: a QP).  ``g^i`` is the folded right-hand side
(:func:`~ds2f_opt.mechanics.folded_rhs`: gravity folded in).  The end jumps ``-W - G^0`` and
``G^{n-2}`` are the end pieces' forces (a clamp at an end), so clamped and free ends need no
special case.  Pieces named in ``clamps=`` are not penalised.

Twist (positions only, ``problem.twist == "solve"``).  The couples are those of the elastic
model with a twist angle ``ψ_j`` at every joint (:mod:`ds2f_opt.solvers.twist`), found in
``twist_passes`` stages (default 2): each stage solves the program with the couples at the
previous stage's twist (the first, on clean data, at the twist of the svd method's exact twist
solve of its undisturbed runs, ``initial_twist="auto"``, or of the well-fitting exact
three-piece window fits, ``"windows"``; else at zero twist) and ends with the twist refit on
its support.  On clean data (noise level below ``1e-4`` of the force scale) the lasso's
support is cleaned up (step 4, one twist moment per run) before its one-piece undisturbed
runs are merged into the sections beside them for the twist refit (which needs runs of two
pieces).  Measured on the multicontact study's scenes (n <= 50, positions only, noise-free):
without these two steps the support between two clamps (2.4 rad of twist, three contacts)
had single undisturbed pieces that the merge joined into one section from clamp to clamp,
and 11 of 340 contacts were missed with status ``ok``; with them all are found, at the same
errors (tests/test_convex_dangling.py); noisy shapes are not affected (the same F1, recall
and errors on experiments/convex_noise.py frames at σ = 0.1, 0.25 and 1 mm).

The twist moment of a rod changes only where a piece takes an external couple about its
tangent; a contact force exerts none, so with ``axial_couples="clamps"`` (the default for
positions-only input with known clamps) only the clamp pieces' slacks may have a tangential
component, and the twist refit carries the twist moment through the contacts.
``twist_in_program=True`` instead makes the joint twist moments ``τ_j`` unknowns of the
program (rows ``+ P'_{i+1} τ_{i+1} + Q'_i τ_i``, the linearisation of the couples, cable:
``P' ≈ t^{j-1} ≈ -Q'``, DESIGN.md §4's ``g^i <- g^i - τ(t^i - t^{i-1})``), the convex twin of the
svd twist solve.  Measured: the twist moments are weakly observable (only through ``τ φ``, the
turning angle), and as free unknowns they let the lasso spread a six-contact MuJoCo scene
over 25 of 32 pieces, where the staged couples give the exact support.

Pipeline
--------
1. Solve with uniform weights, then ``reweight`` passes with ``λ_i = λ ε / (|ΔG_i| + ε)``
   (the same for the couple slacks, ``ε = max(3σ, 10⁻³ F)``, ``F`` the force scale).
   The program is solved in units of ``F`` (solver tolerances independent of units).
2. Support: pieces whose jump or slack exceeds ``max(support_tol · F, σ)``, and the clamps.
3. ``refit``: with the support fixed, unpenalised least squares — each undisturbed run has one
   ``G``; a run containing piece 0 has ``G = -W`` and one containing piece ``n-1`` has ``G = 0``
   (free ends); positions only: jointly with the twist angle of every joint (Gauss-Newton on
   the model's couples, ``twist_method="exact"``, or one linearised step).
4. ``cleanup``: greedy — drop the end piece of a disturbed section, a whole section, carve an
   undisturbed stretch out of a section, or replace two sections at most 3 pieces apart by one
   piece between them, whichever raises the residual least, while the rise stays within the
   ``1 - 10⁻⁴`` quantile of ``σ² χ²`` (degrees of freedom: the re-admitted balance rows minus
   the freed run parameters); repeat until no move passes.  This removes the spread of a clamp
   couple over the pieces next to it (a contact 3 pieces from a clamp is then separated),
   spurious pieces next to contacts, and spurious sections.
5. :func:`~ds2f_opt.solvers.common.build_estimate`: contacts from the jumps between runs,
   points or couples (``position=``), diagnostics (objective, solver status, solve time,
   iterations, conditioning).

Regularisation from the noise level
-----------------------------------
The rows ``r_i`` have a per-component noise ``σ`` (N).  Estimated from the data (always):
``σ_d = 1.5 ×`` the lower quartile of the least-squares residuals of all three-piece windows
(one ``G`` each, and one twist moment positions only), divided by the same quartile of
``χ²``; the quartile is robust to the windows that straddle a contact (when the 10th
percentile is below 0.3 of it, most windows are disturbed and the 10th percentile is used);
the factor 1.5 was measured on smoothed MuJoCo shapes (windows absorb part of the smoothing
residual that runs do not).  ``torque_noise=`` (couple noise ``σ_c`` in N·m) gives
``σ = σ_c / ℓ̄`` instead.  The node noise ``noise=`` (``σ_x`` in m) floors the data estimate
at the couple noise a smoother leaves: raw nodes have ``σ_c = EI √6 σ_x / ℓ̄²`` (joint-angle
noise ``√6 σ_x / ℓ`` times ``EI / ℓ``), smoothed ones far less (5–40× at σ_x = 0.1–1 mm), so
``σ = max(σ_d, 0.05 σ_c/ℓ̄ sqrt(0.064 ℓ̄ / σ_x))`` — measured best for F1 on clamped 32-piece
scenes smoothed by :func:`ds2f_opt.io.smooth` (0.05 of the raw noise at 1 mm, 0.035 at 2 mm);
the floor only acts at high noise, where windows miss the smoother's long-wavelength errors.
``σ`` is floored at ``10⁻⁶ F`` (noise-free input).  Then

    λ = α · 2σ√n,        μ = α · 2σ (√3 + √(2 ln n)),

``α = alpha`` (default 1.5): the optimality condition of a fused lasso makes the dual variable
at a jump a cumulative sum of ``2 r_i``, a random walk of size ``2σ√n`` under pure noise, so
``α ≈ 1–2`` keeps spurious jumps out; ``μ`` is the same bound for one piece's three components
(the largest of ``n``).  ``lam=`` / ``mu=`` override them (one of them alone sets the other by
the same ratio).  The clean-up tests use ``σ``.  An estimate whose data noise exceeds 0.2 F is
flagged ``inaccurate``.

Options (keyword arguments of :func:`ds2f_opt.estimate` with ``method="convex"``)
---------------------------------------------------------------------------------
penalty : {"group", "l1"}
solver : str
    A CVXPY solver name: "CLARABEL" (default), "ECOS", "SCS" (group or l1), "OSQP" (l1 only).
    An unknown or uninstalled name raises ``ValueError`` listing the installed solvers.
solver_options : dict
    Passed to the solver (CVXPY keyword arguments; for the direct Clarabel backend, Clarabel
    settings names).
lam, mu : float
    Penalty weights (N), overriding the noise rule.
torque_noise : float
    Couple noise σ_c (N·m) for the noise rule.
alpha : float
    Multiplier of the noise rule (default 1.5).
reweight : int
    Reweighted passes after the first solve (default 2; 0 = off).
refit : bool
    Unpenalised least-squares refit on the support (default True).
cleanup : bool
    Greedy clean-up of the support (default True; needs ``refit``).
support_tol : float
    Jumps and slacks below this fraction of the force scale count as zero (1e-6).
position : {"zero_torque", "midpoint"} or points (m, 3)
    The paper's point/torque modes (:func:`~ds2f_opt.solvers.common.build_estimate`).
twist_method : {"exact", "linear"}
    Positions only: the refit's twist model (default "exact").
twist_passes : int
    Positions only: stages of program + twist refit (default 2).
initial_twist : {"auto", "windows", "zero"}
    Positions only: the twist of the first stage (default "auto": the svd method's exact twist
    solve when the data are clean, falling back to the window fits when it fails; zero on
    noisy shapes, where window fits give wild angles; "windows": the window fits).
twist_in_program : bool
    Positions only: joint twist moments as unknowns of the program (default False).
axial_couples : {"auto", "clamps", "any"}
    Which pieces may take a couple about their tangent: "clamps" (the pieces in ``clamps=``),
    "any", or "auto" (default): "clamps" for positions-only input with known clamps, else "any".
backend : {"cvxpy", "clarabel", "auto"}
    "cvxpy" (default for :func:`solve`): the CVXPY formulation; "clarabel": the same program
    assembled directly in Clarabel's conic form (slacks eliminated; the default of
    :class:`ConvexEstimator`, for speed); "auto": "clarabel" when ``solver == "CLARABEL"``.

Failures: a failed or inaccurate solve returns ``success=False`` with the solver's status
(``status.code`` ``"solver_failed"`` or ``"inaccurate"``), never an exception.

Streams of frames: :class:`ConvexEstimator` builds the program once per rod structure and
re-solves it for every frame (direct Clarabel backend: a frame refills ``A`` and ``b``, a
reweighted pass only ``q``).  Measured per 32-piece frame (``benchmarks/bench_convex.py``,
fastest frames on the shared machine): about 0.9 ms per Clarabel pass (2–3 passes) and
1.5 ms for the rest of the pipeline (0.5 ms of it in ``make_problem`` and ``build_estimate``).
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import math
import re
import time
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..elastic import ElasticModel, joint_terms
from ..problem import Problem, make_problem
from ..results import Estimate, Status
from ..rod import FloatArray, Material, Rod
from ..so3 import skew
from .common import (
    Run,
    build_estimate,
    check_options,
    position_mode,
    rounding_force,
    runs_from_mask,
)

__all__ = ["OPTIONS", "ConvexEstimator", "ConvexSettings", "solve"]

#: Option names accepted by :func:`solve` (besides the common ``noise``/``clamps``/``twist``).
OPTIONS = (
    "alpha",
    "axial_couples",
    "backend",
    "cleanup",
    "initial_twist",
    "lam",
    "mu",
    "penalty",
    "position",
    "refit",
    "reweight",
    "solver",
    "solver_options",
    "support_tol",
    "torque_noise",
    "twist_in_program",
    "twist_method",
    "twist_passes",
)
_PENALTIES = ("group", "l1")
_BACKENDS = ("cvxpy", "clarabel", "auto")
#: Solvers each penalty can use (CVXPY names).
_SOLVERS = {"group": ("CLARABEL", "ECOS", "SCS"), "l1": ("CLARABEL", "OSQP", "ECOS", "SCS")}
#: Tolerances that make the sparse solution's zeros clean (the solvers' defaults are loose).
_DEFAULT_SOLVER_OPTIONS: dict[str, dict[str, Any]] = {
    "CLARABEL": {},
    "ECOS": {"abstol": 1e-9, "reltol": 1e-9, "feastol": 1e-9, "max_iters": 500},
    "SCS": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200000},
    "OSQP": {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 200000, "polish": True},
}
#: Noise floor: a fraction of the force scale (noise-free input).  It keeps the penalty well
#: above the solvers' absolute tolerances (the program is solved in units of the force scale).
_SIGMA_FLOOR = 1e-6
#: Fewer windows than this: no noise estimate from the data (the floor applies).
_MIN_NOISE_WINDOWS = 10
#: A noise level estimated from the data above this fraction of the force scale: the data are
#: too noisy for the balance equations and the estimate is flagged "inaccurate".  Measured on
#: smoothed positions-only MuJoCo shapes: 0.005–0.05 at node noise 0.1–2 mm, where the
#: estimates are still useful; model mismatch 1e-8 .. 2e-5 (PyElastica held-out scenes).
_MAX_DATA_SIGMA = 0.2
#: When the low percentile of the window residuals is below this fraction of the
#: ``_WINDOW_PERCENTILE`` one, most windows are disturbed (exact data with many contacts): the
#: low percentile is used.  Noisy data give 0.6–1.05 (measured).
_CONTAMINATION_RATIO = 0.3
_LOW_PERCENTILE = 10.0
#: Percentile of the window residuals used to estimate the noise, and the measured factor
#: from window residuals to run residuals.
_WINDOW_PERCENTILE = 25.0
_WINDOW_FACTOR = 1.5
#: The couple noise left by the bending smoother (discrepancy rule, clamp nodes kept), as a
#: fraction of the raw couple noise at node noise σ_x = _SMOOTHED_REF piece lengths, scaling
#: as sqrt(σ_x) (measured on clamped 32-piece MuJoCo scenes at σ_x = 0.1–2 mm: the best floor
#: for F1 was 0.05 at 1 mm and 0.035 at 2 mm of the raw noise).
_SMOOTHED_FRACTION = 0.05
_SMOOTHED_REF = 0.064
#: Likelihood-ratio test level of the clean-up (probability of dropping a real contact).
_DROP_LEVEL = 1e-4
#: Longest disturbed section whose inside the clean-up tries to carve into a run, and the
#: largest gap between two sections that the clean-up tries to merge into one piece.
_MAX_CARVE = 32
_MAX_MERGE_GAP = 3
#: Windows whose exact fit residual is within this factor of the lower quartile give the
#: initial twist (positions only).
_CLEAN_WINDOW = 10.0
#: "auto" initial twist: window fits only when the zero-twist data noise (windows with one
#: twist moment each) is below this fraction of the force scale (noise-free input).
_CLEAN_DATA = 1e-4
#: Gauss-Newton iterations of the exact twist refit.
_TWIST_ITERATIONS = 8


# --------------------------------------------------------------------------------------
# Settings
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ConvexSettings:
    """Validated options of the convex method (see the module docstring)."""

    penalty: str = "group"
    solver: str = "CLARABEL"
    solver_options: Mapping[str, Any] = field(default_factory=dict)
    lam: float | None = None
    mu: float | None = None
    torque_noise: float | None = None
    alpha: float = 1.5
    reweight: int = 2
    refit: bool = True
    cleanup: bool = True
    support_tol: float = 1e-6
    position: str | FloatArray = "zero_torque"
    backend: str = "cvxpy"
    twist_method: str = "exact"
    axial_couples: str = "auto"
    twist_passes: int = 2
    twist_in_program: bool = False
    initial_twist: str = "auto"

    @classmethod
    def from_options(
        cls, options: Mapping[str, Any], default_backend: str = "cvxpy"
    ) -> ConvexSettings:
        """Validate keyword options (``ValueError`` on unknown names or bad values)."""
        opts = dict(options)
        check_options("convex", opts, OPTIONS)
        penalty = opts.get("penalty", "group")
        if penalty not in _PENALTIES:
            raise ValueError(f"penalty must be one of {_PENALTIES}, got {penalty!r}")
        solver = _check_solver(opts.get("solver", "CLARABEL"), penalty)
        so = opts.get("solver_options") or {}
        if not isinstance(so, Mapping):
            raise ValueError(f"solver_options must be a dict, got {type(so).__name__}")
        backend = opts.get("backend", default_backend)
        if backend not in _BACKENDS:
            raise ValueError(f"backend must be one of {_BACKENDS}, got {backend!r}")
        if backend == "auto":
            backend = "clarabel" if solver == "CLARABEL" else "cvxpy"
        if backend == "clarabel" and solver != "CLARABEL":
            raise ValueError(f"backend='clarabel' needs solver='CLARABEL', got solver={solver!r}")
        twist_method = opts.get("twist_method", "exact")
        if twist_method not in ("exact", "linear"):
            raise ValueError(f"twist_method must be 'exact' or 'linear', got {twist_method!r}")
        axial = opts.get("axial_couples", "auto")
        if axial not in ("auto", "clamps", "any"):
            raise ValueError(f"axial_couples must be 'auto', 'clamps' or 'any', got {axial!r}")
        initial = opts.get("initial_twist", "auto")
        if initial not in ("auto", "windows", "zero"):
            raise ValueError(f"initial_twist must be 'auto', 'windows' or 'zero', got {initial!r}")
        passes = opts.get("twist_passes", 2)
        if isinstance(passes, bool) or not isinstance(passes, int | np.integer) or passes < 1:
            raise ValueError(f"twist_passes must be a positive integer, got {passes!r}")
        reweight = opts.get("reweight", 2)
        if isinstance(reweight, bool) or not isinstance(reweight, int | np.integer) or reweight < 0:
            raise ValueError(f"reweight must be a non-negative integer, got {reweight!r}")
        for name in ("refit", "cleanup", "twist_in_program"):
            if not isinstance(opts.get(name, True), bool | np.bool_):
                raise ValueError(f"{name} must be True or False, got {opts[name]!r}")
        return cls(
            penalty=penalty,
            solver=solver,
            solver_options=dict(so),
            lam=_opt_positive(opts, "lam", allow_zero=True),
            mu=_opt_positive(opts, "mu", allow_zero=True),
            torque_noise=_opt_positive(opts, "torque_noise", allow_zero=True),
            alpha=_opt_positive(opts, "alpha") or 1.5,
            reweight=int(reweight),
            refit=bool(opts.get("refit", True)),
            cleanup=bool(opts.get("cleanup", True)),
            support_tol=_opt_positive(opts, "support_tol") or 1e-6,
            position=position_mode(opts.get("position", "zero_torque")),
            backend=backend,
            twist_method=twist_method,
            axial_couples=axial,
            twist_passes=int(passes),
            twist_in_program=bool(opts.get("twist_in_program", False)),
            initial_twist=initial,
        )


def _opt_positive(opts: Mapping[str, Any], name: str, allow_zero: bool = False) -> float | None:
    if opts.get(name) is None:
        return None
    try:
        v = float(opts[name])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {opts[name]!r}") from exc
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        expected = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {expected}, got {v}")
    return v


def _check_solver(solver: Any, penalty: str) -> str:
    import cvxpy as cp

    installed = sorted(cp.installed_solvers())
    if not isinstance(solver, str):
        raise ValueError(f"solver must be a solver name (one of {installed}), got {solver!r}")
    name = solver.upper()
    if name not in installed:
        raise ValueError(f"solver {solver!r} is unknown or not installed; installed: {installed}")
    if name not in _SOLVERS[penalty]:
        usable = [s for s in _SOLVERS[penalty] if s in installed]
        raise ValueError(
            f"solver {name!r} cannot solve the penalty={penalty!r} program; use one of {usable}"
        )
    return name


def _axial_pieces(problem: Problem, mode: str) -> np.ndarray:
    """Pieces whose couple slack may have a component along the tangent, (n,) bool."""
    n = problem.n
    if mode == "auto":
        mode = "clamps" if problem.twist == "solve" and problem.clamps else "any"
    if mode == "any":
        return np.ones(n, dtype=bool)
    out = np.zeros(n, dtype=bool)
    out[list(problem.clamps)] = True
    return out


def _initial_twist(problem: Problem, jm: Any, runs_solve: bool = True) -> FloatArray:
    """Twist angles (rad, (n-1,)) for the first positions-only stage.

    With ``runs_solve``: the svd method's exact twist solve (window fits, then all undisturbed
    runs jointly, :mod:`ds2f_opt.solvers.twist`) when it succeeds.  Otherwise the exact
    three-piece window fits (:func:`ds2f_opt.solvers.twist.exact_window_fit`); the
    windows that fit (residual within ``_CLEAN_WINDOW`` times the lower quartile) give the
    twist moment ``k_j ψ_j`` of their two inner joints, averaged per joint; joints without a
    clean window take the moment interpolated along the rod (it changes only at couples).
    A large twist (a 3D load between two clamps, up to 2.5 rad in the dangling scene) makes
    the zero-twist couples miss by far more than exact data allow; these angles do not.
    """
    from .twist import exact_window_fit

    n = problem.n
    if n < 5:
        return np.zeros(n - 1)
    if runs_solve:
        from . import svd

        est = svd.solve(problem)
        if est.success and est.twist_angles is not None:
            return np.array(est.twist_angles, dtype=np.float64)
    fit = exact_window_fit(problem, 3, jm=jm)
    res = np.where(np.isfinite(fit.residuals), fit.residuals, np.inf)
    finite = res[np.isfinite(res)]
    if finite.size == 0:
        return np.zeros(n - 1)
    clean = res <= _CLEAN_WINDOW * float(np.percentile(finite, 25)) + 1e-300
    k = jm.stiffness
    total = np.zeros(n - 1)
    count = np.zeros(n - 1)
    w = np.flatnonzero(clean)
    for off in (1, 2):  # joints w+1 and w+2 are inside window w
        j = w + off
        ok = j <= n - 1
        np.add.at(total, j[ok] - 1, k[j[ok] - 1] * fit.angles[w[ok], off])
        np.add.at(count, j[ok] - 1, 1.0)
    known = count > 0
    if not known.any():
        return np.zeros(n - 1)
    idx = np.arange(n - 1)
    tau = np.interp(idx, idx[known], total[known] / count[known])
    return tau / k


# --------------------------------------------------------------------------------------
# The balance system (numpy)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class _System:
    """Data of the program for one rod.

    ``t`` (n, 3) tangents, ``ell`` (n,) lengths (m), ``b`` (n, 3) ``g^i / ℓ_i`` (N), ``W``
    (3,) total weight (N), ``beta`` (n, 3) the constant part of the rows (``b`` minus the
    ``G^{-1} = -W`` term of row 0), ``a_next``/``a_prev`` (n, 3) the coefficients of the
    scaled twist unknowns ``T_j = τ_j / ℓ̄`` (N) in row ``i``: ``+a_next_i T_{i+1} - a_prev_i
    T_i`` (``a_next_i = ℓ̄ P'_{i+1} / ℓ_i``, ``a_prev_i = -ℓ̄ Q'_i / ℓ_i``), ``axial`` (n,) the
    pieces whose slack may have a tangential component; positions only: ``jm`` the joint model
    of the twist solve, ``psi0`` (n-1,) the twist angles (rad) the couples ``couples0`` (n, 3)
    and the twist directions are linearised about; ``rhs`` (n, 3) the folded right-hand sides
    ``g^i`` of ``couples0`` (N·m).
    """

    n: int
    twist: bool
    t: FloatArray
    ell: FloatArray
    ellbar: float
    b: FloatArray
    W: FloatArray
    beta: FloatArray
    a_next: FloatArray
    a_prev: FloatArray
    axial: np.ndarray
    force_scale: float
    jm: Any = None
    psi0: Any = None
    couples0: Any = None
    positions_only: bool = False
    rhs: Any = None

    @classmethod
    def from_problem(
        cls,
        problem: Problem,
        axial_mode: str = "auto",
        psi0: FloatArray | None = None,
        twist_unknowns: bool = False,
    ) -> _System:
        """The system of ``problem``.  Positions only: couples with the twist angles ``psi0``
        (rad per joint, default 0) and, with ``twist_unknowns``, the twist moments of the
        joints as unknowns of the program (linearised about ``psi0``)."""
        rod = problem.rod
        n = rod.n
        t = rod.tangents
        ell = rod.lengths
        ellbar = float(ell.mean())
        couples0 = problem.couples
        positions_only = problem.twist == "solve"
        a_next = np.zeros_like(t)
        a_prev = np.zeros_like(t)
        jm = None
        psi = np.zeros(max(n - 1, 0))
        if positions_only:
            from .twist import joint_model

            jm = joint_model(problem)
            if psi0 is not None:
                psi = np.asarray(psi0, dtype=np.float64)
            p_, q_, dp, dq = joint_terms(jm, np.arange(1, n), psi)
            couples0 = jm.base.copy()
            couples0[:-1] += p_
            couples0[1:] += q_
            k = jm.stiffness[:, None]
            a_next[:-1] = ellbar * dp / k / ell[:-1, None]
            a_prev[1:] = -ellbar * dq / k / ell[1:, None]
        rhs = problem.rhs_for(couples0)
        b = rhs / ell[:, None]
        big_w = problem.weights.sum(axis=0)
        beta = b.copy()
        beta[0] -= 0.5 * _cross3(t[0], -big_w)
        scale = max(float(np.linalg.norm(b, axis=1).max()), float(np.linalg.norm(big_w)))
        if scale <= 0:
            scale = float(problem.material.bend_stiffness / ellbar**2 * 1e-12)
        return cls(
            n=n,
            twist=positions_only and twist_unknowns,
            t=t,
            ell=ell,
            ellbar=ellbar,
            b=b,
            W=big_w,
            beta=beta,
            a_next=a_next,
            a_prev=a_prev,
            axial=_axial_pieces(problem, axial_mode),
            force_scale=scale,
            jm=jm,
            psi0=psi,
            couples0=couples0,
            positions_only=positions_only,
            rhs=rhs,
        )

    @property
    def nz(self) -> int:
        """Number of unknowns ``[G (3(n-1)), U (3n), T (n-1)]``."""
        return 3 * (self.n - 1) + 3 * self.n + (self.n - 1 if self.twist else 0)

    @property
    def structure(self) -> tuple[int, bool, tuple[int, ...]]:
        """What fixes the sparsity pattern: ``n``, twist, the non-axial pieces."""
        return self.n, self.twist, tuple(int(i) for i in np.flatnonzero(~self.axial))

    def unpack(self, z: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``G`` (n, 3) incl. ``G^{n-1} = 0``, ``U`` (n, 3), ``tau`` (n+1,) joint moments (N·m)."""
        n = self.n
        g = np.zeros((n, 3))
        g[:-1] = z[: 3 * (n - 1)].reshape(n - 1, 3)
        u = z[3 * (n - 1) : 3 * (n - 1) + 3 * n].reshape(n, 3)
        tau = np.zeros(n + 1)
        if self.twist:
            tau[1:n] = z[3 * (n - 1) + 3 * n :] * self.ellbar
        return g, u, tau

    def jumps(self, g: FloatArray) -> FloatArray:
        """``d_i = G^{i-1} - G^i`` for every piece, shape (n, 3), N."""
        before = np.vstack([-self.W[None], g[:-1]])
        return before - g

    @functools.cached_property
    def m_values(self) -> FloatArray:
        """The values of :meth:`m_triplets` (computed once per system)."""
        return self.m_triplets()[2]

    def residual_matrix(self) -> Any:
        """Sparse ``M`` (3n × nz) with rows ``r = M z - beta``."""
        import scipy.sparse as sp

        rows, cols, vals = self.m_triplets()
        return sp.csr_matrix((vals, (rows, cols)), shape=(3 * self.n, self.nz))

    def m_triplets(self) -> tuple[np.ndarray, np.ndarray, FloatArray]:
        """Row, column and value arrays of ``M`` (a fixed structure for given ``n``, twist)."""
        rows, cols, src = _m_pattern(self.n, self.twist)
        # The values gathered from one flat source array: [t^i]_× / 2, 1 (the U identity),
        # a_next, -a_prev (the pattern is cached per structure; only this gather is per rod).
        parts = [skew(self.t).ravel() * 0.5, np.ones(1)]
        if self.twist:
            parts += [self.a_next.ravel(), -self.a_prev.ravel()]
        return rows, cols, np.concatenate(parts)[src]


@functools.lru_cache(maxsize=32)
def _m_pattern(n: int, twist: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns and value sources of :meth:`_System.m_triplets`: the value of entry ``k``
    is ``flat[src[k]]`` with ``flat = [skew(t)/2 (9n), 1, a_next (3n), -a_prev (3n)]``."""
    rows, cols, src = [], [], []
    ii, aa, bb = np.meshgrid(np.arange(n), np.arange(3), np.arange(3), indexing="ij")
    # G^{i-1} (i >= 1) and G^i (i <= n-2), each with [t^i]_× / 2 (no diagonal: zero).
    for shift, sel in ((-1, (ii >= 1) & (aa != bb)), (0, (ii <= n - 2) & (aa != bb))):
        i, a, b = ii[sel], aa[sel], bb[sel]
        rows.append(3 * i + a)
        cols.append(3 * (i + shift) + b)
        src.append(9 * i + 3 * a + b)
    off_u = 3 * (n - 1)
    i3 = np.arange(3 * n)
    rows.append(i3)
    cols.append(off_u + i3)
    src.append(np.full(3 * n, 9 * n))
    if twist:
        off_t = off_u + 3 * n  # T_j, j = 1 .. n-1, at off_t + j - 1
        i, a = np.meshgrid(np.arange(n), np.arange(3), indexing="ij")
        sel = i <= n - 2  # T_{i+1}
        rows.append(3 * i[sel] + a[sel])
        cols.append(off_t + i[sel])
        src.append(9 * n + 1 + 3 * i[sel] + a[sel])
        sel = i >= 1  # T_i
        rows.append(3 * i[sel] + a[sel])
        cols.append(off_t + i[sel] - 1)
        src.append(12 * n + 1 + 3 * i[sel] + a[sel])
    out = tuple(np.concatenate(x).astype(np.int64) for x in (rows, cols, src))
    for arr in out:
        arr.setflags(write=False)
    return out  # type: ignore[return-value]


def _cross3(a: FloatArray, b: FloatArray) -> FloatArray:
    """``np.cross`` of two 3-vectors (the same products; numpy's general one costs ~15 µs)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _probe_system(structure: tuple[int, bool, tuple[int, ...]]) -> _System:
    """A system with generic (non-zero) data, for building sparsity patterns."""
    n, twist, non_axial = structure
    rng = np.random.default_rng(0)
    t = rng.normal(size=(n, 3))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    axial = np.ones(n, dtype=bool)
    axial[list(non_axial)] = False
    a_prev = np.zeros_like(t)
    a_prev[1:] = t[:-1]
    return _System(
        n=n,
        twist=twist,
        t=t,
        ell=np.ones(n),
        ellbar=1.0,
        b=np.zeros((n, 3)),
        W=np.zeros(3),
        beta=np.zeros((n, 3)),
        a_next=t.copy(),
        a_prev=a_prev,
        axial=axial,
        force_scale=1.0,
    )


# --------------------------------------------------------------------------------------
# Solution of one pass
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _PassResult:
    """One solve: ``G`` (n, 3) with ``G^{n-1} = 0``, ``U`` (n, 3) (N), joint moments ``tau``
    (n+1,) in N·m, the outcome and the solver's statistics."""

    g: FloatArray
    u: FloatArray
    tau: FloatArray
    ok: bool
    accurate: bool
    status: str
    objective: float
    solve_time: float
    iterations: int


def _failed_pass(n: int, status: str, solve_time: float = 0.0) -> _PassResult:
    nan = np.full((n, 3), np.nan)
    return _PassResult(
        nan, nan, np.full(n + 1, np.nan), False, False, status, math.nan, solve_time, 0
    )


# --------------------------------------------------------------------------------------
# Backend 1: the CVXPY formulation
# --------------------------------------------------------------------------------------
class _CvxpyProgram:
    """The program written in CVXPY for one rod structure.

    ``data="parameters"``: every datum is a ``cp.Parameter`` (DPP): the problem is
    canonicalised once and re-solved for new rods.  ``data="constants"``: only the penalty
    weights are parameters (the reweighted passes of one rod re-use the canonicalisation; a
    new rod rebuilds the problem) — the DPP compile with SOC terms grows as n² (DESIGN §7).
    """

    def __init__(
        self,
        structure: tuple[int, bool, tuple[int, ...]],
        penalty: str,
        solver: str,
        solver_options: Mapping[str, Any],
        data: str = "parameters",
    ) -> None:
        self.structure = structure
        self.n, self.twist, self.non_axial = structure
        self.penalty, self.solver = penalty, solver
        self.options = {**_DEFAULT_SOLVER_OPTIONS.get(solver, {}), **dict(solver_options)}
        self.data = data
        self._problem: Any = None
        self._params: dict[str, Any] = {}
        self._vars: dict[str, Any] = {}
        self._sys: _System | None = None
        if data == "parameters":
            self._build(None)

    def _build(self, sys: _System | None) -> None:
        import cvxpy as cp

        n, twist = self.n, self.twist
        values = _cvxpy_data(sys, self.non_axial) if sys is not None else {}

        def datum(name: str, shape: tuple[int, ...]) -> Any:
            if sys is None:
                p = cp.Parameter(shape, name=name)
                self._params[name] = p
                return p
            return values[name]

        lam_w = cp.Parameter(n, nonneg=True, name="lam_w")
        mu_w = cp.Parameter(n, nonneg=True, name="mu_w")
        self._params["lam_w"], self._params["mu_w"] = lam_w, mu_w
        g = cp.Variable((n - 1, 3), name="G")
        u = cp.Variable((n, 3), name="U")
        # G^{-1} = -W as a variable fixed by a constraint: a parameter inside the norms would
        # make the problem non-DPP (a parameter times a parameter-dependent expression).
        g_before = cp.Variable((1, 3), name="G_before")
        cons = [g_before == datum("minus_w", (1, 3))]
        zero = np.zeros((1, 3))
        gc = (cp.vstack([zero, g]) + cp.vstack([g, zero])) / 2.0
        res = (
            cp.multiply(datum("tp1", (n, 3)), gc[:, [2, 0, 1]])
            - cp.multiply(datum("tp2", (n, 3)), gc[:, [1, 2, 0]])
            + u
            - datum("beta", (n, 3))
        )
        jumps = cp.vstack([g_before, g]) - cp.vstack([g, zero])
        self._vars = {"G": g, "U": u}
        if twist:
            tv = cp.Variable(n - 1, name="T")
            tfull = cp.hstack([np.zeros(1), tv, np.zeros(1)])
            res = (
                res
                + cp.multiply(datum("a_next", (n, 3)), cp.reshape(tfull[1:], (n, 1), order="C"))
                - cp.multiply(datum("a_prev", (n, 3)), cp.reshape(tfull[:-1], (n, 1), order="C"))
            )
            self._vars["T"] = tv
        if self.non_axial:
            idx = list(self.non_axial)
            t_ax = datum("t_ax", (len(idx), 3))
            cons.append(cp.sum(cp.multiply(t_ax, u[idx, :]), axis=1) == 0)
        if self.penalty == "group":
            pen = lam_w @ cp.norm(jumps, 2, axis=1) + mu_w @ cp.norm(u, 2, axis=1)
        else:
            pen = lam_w @ cp.sum(cp.abs(jumps), axis=1) + mu_w @ cp.sum(cp.abs(u), axis=1)
        self._problem = cp.Problem(cp.Minimize(cp.sum_squares(res) + pen), cons)

    def solve(self, sys: _System, lam_w: FloatArray, mu_w: FloatArray) -> _PassResult:
        import cvxpy as cp

        if self.data == "parameters":
            for name, value in _cvxpy_data(sys, self.non_axial).items():
                if name in self._params:
                    self._params[name].value = value
        elif self._sys is not sys or self._problem is None:
            self._params = {}
            self._build(sys)
            self._sys = sys
        self._params["lam_w"].value = np.asarray(lam_w, dtype=np.float64)
        self._params["mu_w"].value = np.asarray(mu_w, dtype=np.float64)
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "inaccurate" is reported by the status
                self._problem.solve(solver=self.solver, warm_start=True, **self.options)
        except cp.error.SolverError as exc:
            return _failed_pass(self.n, f"solver_error: {exc}", time.perf_counter() - t0)
        except (ValueError, TypeError, ArithmeticError) as exc:
            return _failed_pass(
                self.n, f"solver_error: {type(exc).__name__}: {exc}", time.perf_counter() - t0
            )
        elapsed = time.perf_counter() - t0
        status = str(self._problem.status)
        stats = self._problem.solver_stats
        g_val = self._vars["G"].value
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or g_val is None:
            return _failed_pass(self.n, status, elapsed)
        g = np.zeros((self.n, 3))
        g[:-1] = g_val
        u = np.asarray(self._vars["U"].value, dtype=np.float64)
        tau = np.zeros(self.n + 1)
        if self.twist:
            tau[1 : self.n] = np.asarray(self._vars["T"].value) * sys.ellbar
        return _PassResult(
            g,
            u,
            tau,
            True,
            status == cp.OPTIMAL,
            status,
            float(self._problem.value),
            float(stats.solve_time) if stats.solve_time is not None else elapsed,
            int(stats.num_iters or 0),
        )


def _cvxpy_data(sys: _System, non_axial: tuple[int, ...]) -> dict[str, Any]:
    t = sys.t
    return {
        "tp1": t[:, [1, 2, 0]],
        "tp2": t[:, [2, 0, 1]],
        "beta": sys.beta,
        "minus_w": -sys.W[None],
        "a_next": sys.a_next,
        "a_prev": sys.a_prev,
        "t_ax": t[list(non_axial)] if non_axial else np.zeros((0, 3)),
    }


# --------------------------------------------------------------------------------------
# Backend 2: the same program in Clarabel's conic form
# --------------------------------------------------------------------------------------
class _ClarabelProgram:
    """The program assembled directly for Clarabel (``min ½xᵀPx + qᵀx, Ax + s = b, s ∈ K``).

    ``x = [G, T, r, e]``: the force unknowns ``G`` (and twist moments ``T``), the rows ``r``
    and the epigraph variables ``e`` of the penalties; the slacks are eliminated,
    ``U = r - (M_G G + M_T T) + beta``, so each row appears once (in its couple cone) and
    ``P = 2I`` on ``r``: the objective is ``|r|² + penalty`` itself, free of the constant
    ``|beta|²`` that ``P = 2MᵀM`` would carry (the relative gap tolerance would then no longer
    resolve the nearly exact fits of noise-free data).  ``"group"``: second-order cones
    ``[td_i; d_i]`` and ``[tu_i; U_i]``; ``"l1"``: one non-negative cone ``e ± (d, U) >= 0``;
    the no-axial-couple pieces add zero-cone rows ``t^i·U_i = t^i·r_i + t^i·beta_i = 0``.  The
    sparsity pattern depends only on :attr:`_System.structure` and the penalty: a new rod only
    refills values into a template of ``A.data`` (Clarabel's data update, no new symbolic
    factorisation), and a reweighted pass of the same rod only ``q``.  Clarabel is an
    interior-point method: no warm start.
    """

    def __init__(
        self,
        structure: tuple[int, bool, tuple[int, ...]],
        penalty: str,
        solver_options: Mapping[str, Any],
    ) -> None:
        import clarabel
        import scipy.sparse as sp

        self.structure = structure
        n, twist, non_axial = structure
        self.n, self.penalty = n, penalty
        self._clarabel = clarabel
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False  # keeps the data-update path available
        # Measured: iterative refinement costs ~35% of the solve time and does not change the
        # solution at the default tolerances.  (Equilibration stays on: without it the optimal
        # value came out 1e-6 relative off, for a gain within the timing noise.)
        settings.iterative_refinement_enable = False
        for key, value in dict(solver_options).items():
            if not hasattr(settings, key):
                raise ValueError(f"unknown Clarabel setting {key!r} in solver_options")
            setattr(settings, key, value)
        self.settings = settings

        probe = _probe_system(structure)
        m_rows, m_cols, _ = probe.m_triplets()
        self._m_rows_all, self._m_cols_all = m_rows, m_cols
        nz = probe.nz
        off_u = 3 * (n - 1)
        n_g = off_u
        n_t = n - 1 if twist else 0
        # M entries on G and T (the U entries are the identity, eliminated).
        keep = (m_cols < off_u) | (m_cols >= off_u + 3 * n)
        self._m_keep = np.flatnonzero(keep)
        mr = m_rows[keep]
        mc = m_cols[keep]
        mc = np.where(mc >= off_u + 3 * n, mc - 3 * n, mc)  # T after G
        self._nz, self._n_g, self._n_t = nz, n_g, n_t
        off_r = n_g + n_t
        nr = 3 * n
        off_e = off_r + nr
        na = np.asarray(non_axial, dtype=np.int64)
        self._non_axial = na
        ur = np.arange(nr)
        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[FloatArray | str] = []  # strings: refilled per rod
        cones: list[Any] = []
        # Zero cone: t^i·r_i = -t^i·beta_i on the no-axial-couple pieces.
        rows.append(np.repeat(np.arange(na.size), 3))
        cols.append((off_r + 3 * na[:, None] + np.arange(3)[None]).ravel())
        vals.append("T")
        if na.size:
            cones.append(clarabel.ZeroConeT(int(na.size)))
        base = int(na.size)
        jr, jc, jv = _jump_linear(n)  # d = D G + d0, row 3i + a
        if penalty == "group":
            # [td_i; d_i] in SOC(4): s = b - A x with A = -[1; D_i], b = [0; d0_i].
            rows += [base + 4 * np.arange(n), base + 4 * (jr // 3) + 1 + jr % 3]
            cols += [off_e + np.arange(n), jc]
            vals += [-np.ones(n), -jv]
            self._d0_rows = (base + 4 * np.arange(n)[:, None] + 1 + np.arange(3)[None]).ravel()
            base += 4 * n
            # [tu_i; U_i] in SOC(4), U = r - M_G G - M_T T + beta: A = [-1; M, -I], b = [0; beta].
            u_rows = base + 4 * (ur // 3) + 1 + ur % 3
            rows += [base + 4 * np.arange(n), u_rows[mr], u_rows]
            cols += [off_e + n + np.arange(n), mc, off_r + ur]
            vals += [-np.ones(n), "M", -np.ones(nr)]
            self._beta_rows = u_rows
            base += 4 * n
            cones += [clarabel.SecondOrderConeT(4) for _ in range(2 * n)]
            self._q_slices = ((slice(off_e, off_e + n), 1), (slice(off_e + n, off_e + 2 * n), 1))
            n_x = off_e + 2 * n
        else:
            vd = off_e + ur
            vu = off_e + nr + ur
            # vd - d >= 0, vd + d >= 0 (d = D G + d0).
            rows += [base + jr, base + ur, base + nr + jr, base + nr + ur]
            cols += [jc, vd, jc, vd]
            vals += [jv, -np.ones(nr), -jv, -np.ones(nr)]
            self._d0_rows = np.stack([base + ur, base + nr + ur])
            base += 2 * nr
            # vu - U >= 0: A = [-M, +I_r, -I_vu], b = -beta; vu + U >= 0: A = [M, -I_r, -I_vu].
            rows += [
                base + mr,
                base + ur,
                base + ur,
                base + nr + mr,
                base + nr + ur,
                base + nr + ur,
            ]
            cols += [mc, off_r + ur, vu, mc, off_r + ur, vu]
            vals += ["-M", np.ones(nr), -np.ones(nr), "M", -np.ones(nr), -np.ones(nr)]
            self._beta_rows = np.stack([base + ur, base + nr + ur])
            base += 2 * nr
            cones.append(clarabel.NonnegativeConeT(4 * nr))
            self._q_slices = ((slice(off_e, off_e + nr), 3), (slice(off_e + nr, off_e + 2 * nr), 3))
            n_x = off_e + 2 * nr
        self._cones = cones
        self._vals = vals
        self._n_x, self._n_rows = n_x, base
        self._off_r = off_r
        a_rows, a_cols = np.concatenate(rows), np.concatenate(cols)
        ids = np.arange(1, a_rows.size + 1, dtype=np.float64)
        self._a = sp.csc_matrix((ids, (a_rows, a_cols)), shape=(base, n_x))
        if self._a.nnz != a_rows.size:
            raise RuntimeError("duplicate entries in the conic assembly")
        perm = self._a.data.astype(np.int64) - 1
        # Refill template of A.data (CSC order): the constant entries, and where the per-rod
        # values go (M, -M, the tangents of the no-axial-couple pieces).
        where = np.empty_like(perm)
        where[perm] = np.arange(perm.size)
        self._a_template = np.zeros(perm.size)
        self._a_slots: dict[str, np.ndarray] = {}
        start = 0
        for v, r in zip(vals, rows, strict=True):
            sl = where[start : start + r.size]
            if isinstance(v, str):
                self._a_slots[v] = sl
            else:
                self._a_template[sl] = v
            start += r.size
        self._a.data[:] = self._a_template
        p_diag = np.zeros(n_x)
        p_diag[off_r : off_r + nr] = 2.0
        self._p = sp.csc_matrix(sp.diags(p_diag))
        self._p.eliminate_zeros()
        self._solver: Any = None
        self._loaded: _System | None = None  # the system whose A and b the solver holds

    def _q(self, lam_w: FloatArray, mu_w: FloatArray) -> FloatArray:
        """``q``: the penalty weights on the epigraph variables."""
        q = np.zeros(self._n_x)
        for (sl, rep), w in zip(self._q_slices, (lam_w, mu_w), strict=True):
            q[sl] = w if rep == 1 else np.repeat(w, rep)
        return q

    def _data(
        self, sys: _System, lam_w: FloatArray, mu_w: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``q``, ``A.data`` and ``b`` for one rod and one set of weights."""
        if sys.structure != self.structure:
            raise ValueError(f"rod structure {sys.structure} does not match {self.structure}")
        m = sys.m_values[self._m_keep]
        av = self._a_template.copy()
        av[self._a_slots["M"]] = m
        if "-M" in self._a_slots:
            av[self._a_slots["-M"]] = -m
        na = self._non_axial
        av[self._a_slots["T"]] = sys.t[na].ravel()
        b = np.zeros(self._n_rows)
        beta = sys.beta.ravel()
        b[: na.size] = -np.einsum("ij,ij->i", sys.t[na], sys.beta[na])
        if self.penalty == "group":
            b[self._d0_rows[:3]] = -sys.W  # d0 = (-W, 0, ..., 0): G^{-1} = -W
            b[self._beta_rows] = beta
        else:
            b[self._d0_rows[0, :3]] = sys.W
            b[self._d0_rows[1, :3]] = -sys.W
            b[self._beta_rows[0]] = -beta
            b[self._beta_rows[1]] = beta
        return self._q(lam_w, mu_w), av, b

    def solve(self, sys: _System, lam_w: FloatArray, mu_w: FloatArray) -> _PassResult:
        """One solve.  The reweighted passes of one system (the same object) change only
        ``q``: ``A`` and ``b`` are then left in the solver (measured: the same iterates)."""
        same = self._solver is not None and sys is self._loaded
        if same:
            q = self._q(lam_w, mu_w)
        else:
            q, av, b = self._data(sys, lam_w, mu_w)
        t0 = time.perf_counter()
        try:
            if self._solver is None:
                self._a.data[:] = av
                self._solver = self._clarabel.DefaultSolver(
                    self._p, q, self._a, b, self._cones, self.settings
                )
            elif same:
                self._solver.update(q=q)
            else:
                self._solver.update(q=q, A=av, b=b)
            self._loaded = sys
            sol = self._solver.solve()
        except Exception as exc:  # Clarabel raises a plain Exception on bad data
            self._solver, self._loaded = None, None
            return _failed_pass(
                self.n, f"solver_error: {type(exc).__name__}: {exc}", time.perf_counter() - t0
            )
        elapsed = time.perf_counter() - t0
        status = str(sol.status)
        accurate = status == "Solved"
        if not (accurate or status == "AlmostSolved"):
            self._solver, self._loaded = None, None
            return _failed_pass(self.n, status, elapsed)
        x = np.asarray(sol.x)
        n, n_g, n_t = self.n, self._n_g, self._n_t
        z = np.zeros(self._nz)
        z[:n_g] = x[:n_g]
        z[n_g + 3 * n :] = x[n_g : n_g + n_t]
        r = x[self._off_r : self._off_r + 3 * n]
        # U = r - (M z with U = 0) + beta (M's triplets, as a bincount: no sparse matrix).
        rows, cols = self._m_rows_all, self._m_cols_all
        mz = np.bincount(rows, weights=sys.m_values * z[cols], minlength=3 * n)
        z[n_g : n_g + 3 * n] = r - mz + sys.beta.ravel()
        g, u, tau = sys.unpack(z)
        return _PassResult(
            g, u, tau, True, accurate, status, float(sol.obj_val), elapsed, int(sol.iterations)
        )


def _jump_linear(n: int) -> tuple[np.ndarray, np.ndarray, FloatArray]:
    """Triplets of ``D`` (3n × 3(n-1)): ``d_i = G^{i-1} - G^i`` (row ``3i + a``)."""
    rows, cols, vals = [], [], []
    for a in range(3):
        i = np.arange(1, n)
        rows.append(3 * i + a)
        cols.append(3 * (i - 1) + a)
        vals.append(np.ones(n - 1))
        i = np.arange(0, n - 1)
        rows.append(3 * i + a)
        cols.append(3 * i + a)
        vals.append(-np.ones(n - 1))
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


# --------------------------------------------------------------------------------------
# Noise level
# --------------------------------------------------------------------------------------
def _window_sigma(sys: _System) -> float:
    """Row noise σ (N) from the least-squares residuals of all three-piece windows.

    Each window has one ``G`` (and, positions only, one twist moment): the
    ``_WINDOW_PERCENTILE`` percentile of the window residual sums of squares divided by the
    same percentile of ``χ²`` with ``9 - p`` degrees of freedom, times ``_WINDOW_FACTOR``.
    Windows that straddle a contact (large residuals) do not move a low percentile; when the
    ``_LOW_PERCENTILE`` estimate is far below it (most windows disturbed), that one is used.
    """
    n = sys.n
    p = 4 if sys.positions_only else 3
    blocks = np.zeros((n, 3, p))
    blocks[:, :, :3] = skew(sys.t)
    if sys.positions_only:
        blocks[:, :, 3] = sys.a_next - sys.a_prev
    ata = np.einsum("nkp,nkq->npq", blocks, blocks)
    atb = np.einsum("nkp,nk->np", blocks, sys.b)
    nw = ata[:-2] + ata[1:-1] + ata[2:]
    cw = atb[:-2] + atb[1:-1] + atb[2:]
    # Batched normal equations with a relative ridge of 1e-12 (straight windows are singular
    # along the tangent; the ridge leaves their residual unchanged to ~1e-12).
    diag = np.arange(p)
    nw[:, diag, diag] += 1e-12 * np.trace(nw, axis1=1, axis2=2)[:, None]
    nw[:, diag, diag] += 1e-300
    x = np.linalg.solve(nw, cw[..., None])[..., 0]
    rss = np.zeros(n - 2)
    for k in range(3):
        r = np.einsum("nkp,np->nk", blocks[k : n - 2 + k], x) - sys.b[k : n - 2 + k]
        rss += np.sum(r**2, axis=1)
    q, q_low = _percentiles(rss, (_WINDOW_PERCENTILE, _LOW_PERCENTILE))
    sigma = math.sqrt(max(float(q), 0.0) / _chi2_ppf(_WINDOW_PERCENTILE / 100.0, 9 - p))
    low = math.sqrt(max(float(q_low), 0.0) / _chi2_ppf(_LOW_PERCENTILE / 100.0, 9 - p))
    if low < _CONTAMINATION_RATIO * sigma:
        sigma = low
    return _WINDOW_FACTOR * sigma


def _percentiles(values: FloatArray, qs: tuple[float, ...]) -> list[float]:
    """``np.percentile(values, qs)`` (linear method, the same arithmetic) for a few
    percentiles of a 1-D array, without numpy's general machinery (~40 µs a call)."""
    a = np.sort(values)
    if a.size == 0 or not math.isfinite(float(a[-1])):  # empty or NaN/inf: numpy's answer
        return [float(v) for v in np.percentile(values, qs)]
    last = a.size - 1
    out = []
    for q in qs:
        virtual = last * (q / 100.0)
        prev = math.floor(virtual)
        gamma = virtual - prev
        lo, hi = float(a[min(prev, last)]), float(a[min(prev + 1, last)])
        diff = hi - lo
        out.append(hi - diff * (1.0 - gamma) if gamma >= 0.5 else lo + diff * gamma)
    return out


def _noise_level(problem: Problem, sys: _System, settings: ConvexSettings) -> tuple[float, str]:
    """Row noise σ (N) and where it came from (module docstring, "Regularisation")."""
    floor = _SIGMA_FLOOR * sys.force_scale
    if settings.torque_noise is not None:
        return max(settings.torque_noise / sys.ellbar, floor), "torque_noise"
    data = _window_sigma(sys) if sys.n - 2 >= _MIN_NOISE_WINDOWS else 0.0
    if problem.noise is not None:
        sigma_c = problem.material.bend_stiffness * math.sqrt(6.0) * problem.noise / sys.ellbar**2
        raw = sigma_c / sys.ellbar
        rel = problem.noise / sys.ellbar
        if rel > 0:
            smoothed = _SMOOTHED_FRACTION * raw * math.sqrt(_SMOOTHED_REF / rel)
            if smoothed > data:
                return max(smoothed, floor), "noise"
    return max(data, floor), "data"


# --------------------------------------------------------------------------------------
# Refit on a support: runs (independent) and, positions only, runs with the twist (joint)
# --------------------------------------------------------------------------------------
class _RunFitter:
    """Unpenalised least-squares force of undisturbed runs, cached.

    A run ``k .. l`` has one ``G`` for all its pieces (rows ``[t^i]_× G = b^i``); a run
    containing piece 0 has ``G = -W`` and one containing piece ``n-1`` has ``G = 0``.  With
    ``twist_dir`` (n, 3), an interior run also has one correction of its twist moment along
    those row directions (the clean-up's runs of a positions-only problem: the twist of the
    refit it starts from was fitted on another support).
    """

    def __init__(self, sys: _System, b: FloatArray, twist_dir: FloatArray | None = None) -> None:
        self.sys = sys
        self.b = b
        self.blocks = skew(sys.t)
        if twist_dir is not None:
            self.blocks = np.concatenate([self.blocks, twist_dir[:, :, None]], axis=2)
        self.p = self.blocks.shape[2]
        self._cache: dict[tuple[int, int], tuple[FloatArray, float, int]] = {}
        # From prefetch, not yet fitted: (AᵀA, Aᵀb, bᵀb, x) of interior runs.
        self._solved: dict[tuple[int, int], tuple[FloatArray, FloatArray, float, FloatArray]] = {}
        # Prefix sums of the normal equations: a run's fit in O(1) (the clean-up tries many).
        z = np.zeros((1,))
        self._ata = np.concatenate(
            [
                np.zeros((1, self.p, self.p)),
                np.cumsum(np.einsum("nkp,nkq->npq", self.blocks, self.blocks), axis=0),
            ]
        )
        self._atb = np.concatenate(
            [np.zeros((1, self.p)), np.cumsum(np.einsum("nkp,nk->np", self.blocks, b), axis=0)]
        )
        self._bb = np.concatenate([z, np.cumsum(np.einsum("nk,nk->n", b, b))])

    def fit(self, k: int, l: int) -> tuple[FloatArray, float, int]:
        """``(G, rss, free parameters)`` of run ``k .. l`` (N, N², count), from the normal
        equations (the residual to ~1e-16 of ``Σ|b|²``, far below the noise floor)."""
        key = (k, l)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        n = self.sys.n
        if k == 0 and l == n - 1:
            out = (np.zeros(3), math.inf, 0)
        else:
            pre = self._solved.pop(key, None)
            if pre is not None:  # interior run, from prefetch (the same values)
                ata, atb, bb, x = pre
                npar = self.p
            else:
                ata = self._ata[l + 1] - self._ata[k]
                atb = self._atb[l + 1] - self._atb[k]
                bb = float(self._bb[l + 1] - self._bb[k])
                npar = 0
                x = np.zeros(self.p)
                if k == 0:
                    x[:3] = -self.sys.W
                elif l < n - 1:
                    npar = self.p
                    try:
                        x = np.linalg.solve(ata, atb)
                    except np.linalg.LinAlgError:
                        x = self.exact(k, l)
            rss = bb - 2.0 * float(x @ atb) + float(x @ ata @ x)
            out = (x[:3], max(rss, 0.0), npar)
        self._cache[key] = out
        return out

    def prefetch(self, pairs: Iterable[tuple[int, int]]) -> None:
        """Solve the normal equations of the uncached interior runs among ``pairs`` in one
        batched call (what :meth:`fit` then uses; a singular batch is left to :meth:`fit`)."""
        n = self.sys.n
        todo = sorted(
            {(k, l) for k, l in pairs if 0 < k and l < n - 1}
            - self._cache.keys()
            - self._solved.keys()
        )
        if not todo:
            return
        kl = np.array(todo)
        ata = self._ata[kl[:, 1] + 1] - self._ata[kl[:, 0]]
        atb = self._atb[kl[:, 1] + 1] - self._atb[kl[:, 0]]
        bb = (self._bb[kl[:, 1] + 1] - self._bb[kl[:, 0]]).tolist()
        try:
            x = np.linalg.solve(ata, atb[..., None])[..., 0]
        except np.linalg.LinAlgError:
            return
        self._solved.update(zip(todo, zip(ata, atb, bb, x, strict=True), strict=True))

    def exact(self, k: int, l: int) -> FloatArray:
        """``[G, ...]`` of run ``k .. l`` by an orthogonal least-squares solve (the final
        forces: no squared condition number)."""
        n = self.sys.n
        x = np.zeros(self.p)
        if k == 0:
            x[:3] = -self.sys.W
        elif l < n - 1:
            a = self.blocks[k : l + 1].reshape(-1, self.p)
            x = np.linalg.lstsq(a, self.b[k : l + 1].ravel(), rcond=None)[0]
        return x


@dataclass(frozen=True)
class _TwistFit:
    """Joint refit with the twist: run forces, angles (rad), couples (N·m), rows' rhs (N)."""

    forces: list[FloatArray]
    angles: FloatArray
    couples: FloatArray
    b: FloatArray
    iterations: int
    converged: bool


def _twist_refit(
    problem: Problem, sys: _System, mask: np.ndarray, psi0: FloatArray, exact: bool
) -> _TwistFit:
    """Least squares on a support with the twist angle of every joint (positions only).

    Unknowns: ``G`` of every interior run, the twist angle ``ψ_j`` of every joint, and the
    couple slack of every disturbed piece (tangential component only on ``axial`` pieces).
    Rows: all pieces.  ``exact``: Gauss-Newton on ``ψ`` with the model's couples
    (:func:`ds2f_opt.elastic.joint_terms`), else one linear step from ``psi0``.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    jm = sys.jm
    n = sys.n
    ell = sys.ell
    t = sys.t
    joints = np.arange(1, n)
    runs = runs_from_mask(~mask)
    # Column layout: G of interior runs, then s_j = k_j δψ_j / ℓ̄ (N), then slacks.
    col = 0
    g_cols: list[int | None] = []
    fixed_rows = np.zeros((n, 3))
    sk = skew(t)
    run_of = np.full(n, -1)
    for r, (k, l) in enumerate(runs):
        run_of[k : l + 1] = r
        if k == 0 and l < n - 1:
            fixed_rows[k : l + 1] = sk[k : l + 1] @ -sys.W
            g_cols.append(None)
        elif l == n - 1:
            g_cols.append(None)
        else:
            g_cols.append(col)
            col += 3
    off_s = col
    col += n - 1
    slack: list[tuple[int, FloatArray]] = []  # (piece, basis (3, m))
    for i in np.flatnonzero(mask):
        if sys.axial[i]:
            basis = np.eye(3)
        else:
            ref = np.eye(3)[int(np.argmin(np.abs(t[i])))]
            n1 = np.cross(t[i], ref)
            n1 /= np.linalg.norm(n1)
            basis = np.stack([n1, np.cross(t[i], n1)], axis=1)
        slack.append((int(i), basis))
    off_u = col
    col += sum(bs.shape[1] for _, bs in slack)
    ncol = col
    # Static entries: G blocks of the interior runs' pieces and the slack bases.
    rr, cc, vv = [], [], []
    pieces = np.flatnonzero(run_of >= 0)
    gcol = np.array([-1 if g_cols[r] is None else g_cols[r] for r in run_of[pieces]])
    pieces, gcol = pieces[gcol >= 0], gcol[gcol >= 0]
    ia, ib = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    rr.append((3 * pieces[:, None, None] + ia[None]).ravel())
    cc.append((gcol[:, None, None] + ib[None]).ravel())
    vv.append(sk[pieces].ravel())
    c0 = off_u
    for i, basis in slack:
        m = basis.shape[1]
        ia, ib = np.meshgrid(np.arange(3), np.arange(m), indexing="ij")
        rr.append((3 * i + ia).ravel())
        cc.append((c0 + ib).ravel())
        vv.append(basis.ravel())
        c0 += m
    # Twist columns: joint j on the rows of pieces j-1 and j.
    jj = np.arange(1, n)
    a3 = np.arange(3)
    tw_rows = np.concatenate([(3 * (jj - 1))[:, None] + a3, (3 * jj)[:, None] + a3]).ravel()
    tw_cols = np.concatenate([np.repeat(off_s + jj - 1, 3), np.repeat(off_s + jj - 1, 3)])
    rows_all = np.concatenate([*rr, tw_rows])
    cols_all = np.concatenate([*cc, tw_cols])
    static = np.concatenate(vv)
    psi = np.array(psi0, dtype=np.float64)
    k_j = jm.stiffness
    scale_prev = sys.ellbar / k_j  # δψ_j = s_j ℓ̄ / k_j
    forces: list[FloatArray] = []
    converged = not exact
    iterations = 0
    for iterations in range(1, (_TWIST_ITERATIONS if exact else 1) + 1):  # noqa: B007
        p_, q_, dp, dq = joint_terms(jm, joints, psi)
        c = jm.base.copy()
        c[:-1] += p_
        c[1:] += q_
        b = -(c + jm.gravity_term) / ell[:, None]
        tw_vals = np.concatenate(
            [
                dp * (scale_prev / ell[:-1])[:, None],
                dq * (scale_prev / ell[1:])[:, None],
            ]
        ).ravel()
        am = sp.csr_matrix(
            (np.concatenate([static, tw_vals]), (rows_all, cols_all)), shape=(3 * n, ncol)
        )
        y = (b - fixed_rows).ravel()
        # Normal equations on unit columns with a 1e-14 ridge (joints inside disturbed
        # sections that take axial couples are undetermined: they get no step).
        norms = np.sqrt(np.asarray(am.multiply(am).sum(axis=0)).ravel())
        norms[norms == 0] = 1.0
        an = am @ sp.diags(1.0 / norms)
        h = (an.T @ an).tocsc()
        h = h + sp.identity(ncol, format="csc") * 1e-14
        rhs = an.T @ y
        # Sparse LU (SuperLU, one thread): a dense LAPACK solve of this size was measured
        # 100× slower on the shared 2-core machine (BLAS threads contending).
        x = spla.spsolve(h, rhs) / norms
        dpsi = x[off_s : off_s + n - 1] * scale_prev
        forces = []
        for r, (k, _) in enumerate(runs):
            gc = g_cols[r]
            if gc is not None:
                forces.append(x[gc : gc + 3].copy())
            elif k == 0:
                forces.append(-sys.W.copy())
            else:
                forces.append(np.zeros(3))
        psi = psi + dpsi
        if exact and float(np.abs(dpsi).max(initial=0.0)) < 1e-12:
            converged = True
            break
    if exact:
        p_, q_, _, _ = joint_terms(jm, joints, psi)
        couples = jm.base.copy()
        couples[:-1] += p_
        couples[1:] += q_
    else:
        # Linearised couples about psi0.
        couples = c.copy()
        couples[:-1] += dp * dpsi[:, None]
        couples[1:] += dq * dpsi[:, None]
    b = -(couples + jm.gravity_term) / ell[:, None]
    return _TwistFit(forces, psi, couples, b, iterations, converged)


def _merge_short_runs(mask: np.ndarray, min_run: int = 2) -> np.ndarray:
    """Interior undisturbed runs shorter than ``min_run`` join the disturbed pieces around them
    (one piece does not determine its force: ``[e]_×`` has rank 2)."""
    out = np.array(mask, dtype=bool)
    n = out.size
    for run in _UNDISTURBED_RUN.finditer(out.tobytes()):
        k, l = run.start(), run.end() - 1
        if k > 0 and l < n - 1 and l - k + 1 < min_run:
            out[k : l + 1] = True
    return out


@functools.lru_cache(maxsize=64)
def _chi2_ppf(q: float, df: int) -> float:
    """``χ²`` quantile (cached: scipy's ppf costs ~0.1 ms a call)."""
    from scipy.stats import chi2

    return float(chi2.ppf(q, df))


@functools.lru_cache(maxsize=16)
def _chi2_quantiles(max_df: int, level: float) -> FloatArray:
    from scipy.stats import chi2

    out = np.asarray(chi2.ppf(1.0 - level, np.arange(1, max_df + 1)), dtype=np.float64)
    out.setflags(write=False)
    return out


def _cleanup(
    mask: np.ndarray, fitter: _RunFitter, sigma: float, clamps: np.ndarray
) -> tuple[np.ndarray, int]:
    """Greedy clean-up of the support: simpler supports while the runs still fit.

    Moves (never touching a known clamp piece): drop the first or last piece of a disturbed
    section; drop a whole section; carve an undisturbed stretch of >= 2 pieces out of a
    section of at most ``_MAX_CARVE`` pieces; replace two sections at most ``_MAX_MERGE_GAP``
    pieces apart by one piece between them (a contact whose smoothed kink looks like two).
    A move changes the balance rows in the runs and the runs' free parameters; it is
    acceptable when the rise of the residual sum of squares stays within the
    ``1 - _DROP_LEVEL`` quantile of ``σ² χ²`` with ``df = 3 Δrows + Δ(free parameters removed)``
    degrees of freedom (a likelihood-ratio test of the nested model).  The most acceptable move
    (smallest ratio to its quantile) is applied, and so on until none is acceptable.
    """
    n = mask.size
    sigma2 = sigma**2
    quant = _chi2_quantiles(3 * n + 8, _DROP_LEVEL)
    mask = _merge_short_runs(mask)

    # The masks are handled as bytes (b"\x01" disturbed): candidate masks, their runs (regular
    # expressions over the bytes) and the score cache key are then one object, and a move
    # costs microseconds (the clean-up of a 32-piece rod scores tens of candidates per move).
    clamp_count = [0, *itertools.accumulate(int(c) for c in clamps)]  # clamps in [a, b]

    def clamped(a: int, b: int) -> bool:
        return clamp_count[b + 1] > clamp_count[a]

    scores: dict[bytes, tuple[float, int, int]] = {}

    def runs(key: bytes) -> list[tuple[int, int]]:
        return [(m.start(), m.end() - 1) for m in _UNDISTURBED_RUN.finditer(key)]

    def score(key: bytes) -> tuple[float, int, int]:
        hit = scores.get(key)
        if hit is not None:
            return hit
        rss, rows, npar = 0.0, 0, 0
        for k, l in runs(key):
            _, r, p = fitter.fit(k, l)
            rss += r
            rows += l - k + 1
            npar += p
        scores[key] = (rss, rows, npar)
        return scores[key]

    current = np.ascontiguousarray(mask, dtype=bool).tobytes()
    drops = 0
    while True:
        cands: list[bytes] = []

        def add(
            first: int, last: int, on: int = -1, base: bytes = current, out: list[bytes] = cands
        ) -> None:
            new = bytearray(base)
            new[first : last + 1] = bytes(last - first + 1)
            if on >= 0:
                new[on] = 1
            out.append(bytes(new))

        sections = [(m.start(), m.end() - 1) for m in _DISTURBED_RUN.finditer(current)]
        for s, e in sections:
            if e > s and not clamps[s]:
                add(s, s)
            if e > s and not clamps[e]:
                add(e, e)
            if not clamped(s, e):
                add(s, e)
            for a in range(s + 1, e - 1 if e - s < _MAX_CARVE else s + 1):
                for b in range(a + 1, e):
                    if not clamped(a, b):
                        add(a, b)
        for (s1, e1), (s2, e2) in itertools.pairwise(sections):
            if s2 - e1 - 1 <= _MAX_MERGE_GAP and not clamped(s1, e2):
                for p in range(s1, e2 + 1):
                    add(s1, e2, p)
        # Skip no-ops and masks with a one-piece interior run (:func:`_merge_short_runs`).
        cands = [new for new in cands if new != current and _SHORT_RUN not in new]
        fitter.prefetch(run for new in [current, *cands] if new not in scores for run in runs(new))
        cur = score(current)
        best: tuple[float, bytes] | None = None
        for new in cands:
            rss, rows, npar = score(new)
            df = 3 * (rows - cur[1]) + (cur[2] - npar)
            if not math.isfinite(rss) or df <= 0:
                continue
            ratio = max(rss - cur[0], 0.0) / sigma2 / quant[min(df, quant.size) - 1]
            if ratio <= 1.0 and (best is None or ratio < best[0]):
                best = (ratio, new)
        if best is None:
            return np.frombuffer(current, dtype=bool).copy(), drops
        current = best[1]
        drops += 1


#: Runs of a support mask as bytes (``mask.tobytes()``: 1 disturbed, 0 undisturbed), and an
#: interior undisturbed run of one piece (what :func:`_merge_short_runs` removes).
_UNDISTURBED_RUN = re.compile(b"\x00+")
_DISTURBED_RUN = re.compile(b"\x01+")
_SHORT_RUN = b"\x01\x00\x01"


# --------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------
def _make_program(
    structure: tuple[int, bool, tuple[int, ...]], settings: ConvexSettings, data: str
) -> Any:
    if settings.backend == "clarabel":
        return _ClarabelProgram(structure, settings.penalty, settings.solver_options)
    return _CvxpyProgram(
        structure, settings.penalty, settings.solver, settings.solver_options, data
    )


def _unit_system(sys: _System) -> _System:
    """The system divided by its force scale (the program is homogeneous of degree one in
    ``b, W, λ, μ``), so that the solver's tolerances do not depend on units: loads of 1e-9 N
    and of 1e9 N are solved alike."""
    s = sys.force_scale
    return dataclasses.replace(sys, b=sys.b / s, W=sys.W / s, beta=sys.beta / s, force_scale=1.0)


def _solve_unit(
    program: Any, unit: _System, lam: FloatArray, mu: FloatArray, scale: float
) -> _PassResult:
    """One pass on the unit system (:func:`_unit_system`), results back in N."""
    res = program.solve(unit, lam / scale, mu / scale)
    return dataclasses.replace(
        res,
        g=res.g * scale,
        u=res.u * scale,
        tau=res.tau * scale,
        objective=res.objective * scale * scale,
    )


def _penalties(
    sys: _System, settings: ConvexSettings, sigma: float, clamps: np.ndarray
) -> tuple[float, float, FloatArray, FloatArray]:
    """``λ = α 2σ√n``, ``μ = α 2σ(√3 + √(2 ln n))`` (one given: the other by the same ratio)
    and the per-piece base weights (known clamps unpenalised; a tiny weight keeps the
    epigraph variables bounded)."""
    n = sys.n
    ratio = (math.sqrt(3.0) + math.sqrt(2.0 * math.log(n))) / math.sqrt(n)
    lam = settings.alpha * 2.0 * sigma * math.sqrt(n)
    if settings.lam is not None:
        lam = settings.lam
    elif settings.mu is not None:
        lam = settings.mu / ratio
    mu = settings.mu if settings.mu is not None else lam * ratio
    return lam, mu, np.where(clamps, 1e-9 * lam, lam), np.where(clamps, 1e-9 * mu, mu)


def _convex_support(
    sys: _System,
    settings: ConvexSettings,
    program: Any,
    sigma: float,
    clamps: np.ndarray,
    diag: dict[str, Any],
) -> tuple[_PassResult, np.ndarray]:
    """Solve and reweight (pipeline steps 1-2): the last pass and the support mask."""
    n = sys.n
    lam, mu, base_l, base_m = _penalties(sys, settings, sigma, clamps)
    diag.update(lam=lam, mu=mu)
    eps = max(3.0 * sigma, 1e-3 * sys.force_scale)
    unit = _unit_system(sys)  # one object: the CVXPY constants mode re-uses it across passes
    lam_w, mu_w = base_l, base_m
    res = _failed_pass(n, "not run")
    thr = max(settings.support_tol * sys.force_scale, sigma)
    previous: np.ndarray | None = None
    mask = clamps.copy()
    for k in range(settings.reweight + 1):
        res = _solve_unit(program, unit, lam_w, mu_w, sys.force_scale)
        diag["solve_time_s"] = diag.get("solve_time_s", 0.0) + res.solve_time
        diag["iterations"] = diag.get("iterations", 0) + res.iterations
        diag["passes"] = diag.get("passes", 0) + 1
        diag["solver_status"] = res.status
        if not res.ok:
            return res, np.ones(n, dtype=bool)
        d = np.linalg.norm(sys.jumps(res.g), axis=1)
        h = np.linalg.norm(res.u, axis=1)
        mask = (d > thr) | (h > thr) | clamps
        # A reweighted pass that kept the support: further passes only shrink the bias,
        # which the refit removes anyway.
        if previous is not None and (mask == previous).all() and settings.refit:
            break
        previous = mask
        if k < settings.reweight:
            lam_w = base_l * eps / (d + eps)
            mu_w = base_m * eps / (h + eps)
    diag["objective"] = res.objective
    diag["support_convex"] = int(mask.sum())
    return res, mask


def _run(
    problem: Problem, settings: ConvexSettings, programs: Any, started: float | None = None
) -> Estimate:
    """The whole method on one problem (module docstring, "Pipeline").

    ``programs(structure)`` returns the (cached) program for a system structure; with
    ``started`` (a ``time.perf_counter()`` value), ``diagnostics["time_s"]`` is the time since.
    Positions only: ``twist_passes`` stages, each with the couples at the twist found by the
    previous one (the first at zero twist), each ending with the twist refit on its support.
    """
    n = problem.n
    clamps = np.zeros(n, dtype=bool)
    clamps[list(problem.clamps)] = True
    positions_only = problem.twist == "solve"
    exact = settings.twist_method == "exact"
    stages = settings.twist_passes if positions_only and not settings.twist_in_program else 1
    diag: dict[str, Any] = {
        "backend": settings.backend,
        "solver": settings.solver,
        "penalty": settings.penalty,
    }
    psi: FloatArray | None = None
    if positions_only and settings.initial_twist != "zero":
        zero = _System.from_problem(problem, settings.axial_couples)
        # "auto": only on clean data (window fits of noisy shapes give wild angles).
        use = settings.initial_twist == "windows" or (
            _window_sigma(zero) < _CLEAN_DATA * zero.force_scale
        )
        if use:
            psi = _initial_twist(problem, zero.jm, settings.initial_twist == "auto")
    couples = problem.couples
    twist_angles = None
    runs: list[Run] = []
    mask = clamps.copy()
    res = _failed_pass(n, "not run")
    sys: _System | None = None
    source = "data"
    sigma = 0.0
    for stage in range(stages):
        sys = _System.from_problem(
            problem, settings.axial_couples, psi0=psi, twist_unknowns=settings.twist_in_program
        )
        sigma, source = _noise_level(problem, sys, settings)
        diag.update(sigma=sigma, sigma_source=source, force_scale=sys.force_scale, stages=stage + 1)
        res, mask = _convex_support(sys, settings, programs(sys.structure), sigma, clamps, diag)
        if not res.ok:
            status = Status(False, "solver_failed", f"{settings.solver}: {res.status}")
            if started is not None:
                diag["time_s"] = time.perf_counter() - started
            return build_estimate(problem, [], method="convex", status=status, diagnostics=diag)
        runs = []
        if settings.refit:
            b_fit, psi_fit = sys.b, sys.psi0
            tdir = (sys.a_next - sys.a_prev) if positions_only else None
            if positions_only:
                if settings.cleanup and sigma < _CLEAN_DATA * sys.force_scale:
                    # Clean data: clean the lasso's support up before one-piece runs are
                    # merged away (module docstring, "Twist").
                    mask, drops = _cleanup(mask, _RunFitter(sys, sys.b, tdir), sigma, clamps)
                    diag["cleanup_drops"] = diag.get("cleanup_drops", 0) + drops
                mask = _merge_short_runs(mask)
                tf = _twist_refit(problem, sys, mask, sys.psi0, exact)
                b_fit, psi_fit = tf.b, tf.angles
            fitter = None
            if settings.cleanup:
                fitter = _RunFitter(sys, b_fit, tdir)
                mask, drops = _cleanup(mask, fitter, sigma, clamps)
                diag["cleanup_drops"] = diag.get("cleanup_drops", 0) + drops
            else:
                mask = _merge_short_runs(mask)
            pairs = runs_from_mask(~mask)
            if positions_only:
                tf = _twist_refit(problem, sys, mask, psi_fit if exact else sys.psi0, exact)
                forces = tf.forces
                couples, twist_angles, psi = tf.couples, tf.angles, tf.angles
                diag["twist_iterations"] = tf.iterations
                diag["twist_converged"] = tf.converged
            else:
                if fitter is None:  # else the clean-up's (the same rows: b_fit = sys.b)
                    fitter = _RunFitter(sys, sys.b)
                forces = [fitter.exact(k, l)[:3] for k, l in pairs]
            runs = [
                Run(k, l, np.asarray(f, dtype=np.float64))
                for (k, l), f in zip(pairs, forces, strict=True)
            ]
        else:
            for k, l in runs_from_mask(~mask):
                force = (
                    -sys.W
                    if k == 0
                    else (np.zeros(3) if l == n - 1 else res.g[k : l + 1].mean(axis=0))
                )
                runs.append(Run(k, l, np.asarray(force, dtype=np.float64)))
            if positions_only:
                couples, twist_angles = sys.couples0.copy(), sys.psi0.copy()
                if sys.twist:
                    tj = res.tau[1:n, None] / sys.ellbar
                    couples[:-1] += sys.a_next[:-1] * sys.ell[:-1, None] * tj
                    couples[1:] -= sys.a_prev[1:] * sys.ell[1:, None] * tj
                    twist_angles = sys.psi0 + res.tau[1:n] / sys.jm.stiffness
                psi = twist_angles
    assert sys is not None
    diag["support_final"] = int(mask.sum())
    status = None
    if not res.accurate:
        status = Status(False, "inaccurate", f"{settings.solver}: {res.status}")
    elif source == "data" and sigma > _MAX_DATA_SIGMA * max(
        sys.force_scale, rounding_force(problem)
    ):
        status = Status(
            False,
            "inaccurate",
            f"the noise level estimated from the data is {sigma / sys.force_scale:.2g} of the "
            "force scale: most windows are disturbed or the shape is noisy (pass noise=)",
        )
    est = build_estimate(
        problem,
        runs,
        method="convex",
        couples=couples,
        # The system's g^i when the couples are its own (frames given: not recomputed).
        rhs=sys.rhs if couples is sys.couples0 else None,
        position=settings.position,
        status=status,
        twist_angles=twist_angles,
        diagnostics=diag,
    )
    extra = {"conditioning": est.diagnostics.get("min_run_conditioning", math.nan)}
    if started is not None:
        extra["time_s"] = time.perf_counter() - started
    return dataclasses.replace(est, diagnostics={**est.diagnostics, **extra})


# --------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------
def solve(problem: Problem, **options: Any) -> Estimate:
    """Estimate the contacts of ``problem`` with the sparse convex program.

    Parameters
    ----------
    problem : Problem
        From :func:`ds2f_opt.problem.make_problem` (``noise``, ``clamps`` and ``twist`` are
        read from it).
    **options
        See the module docstring (``penalty``, ``solver``, ``solver_options``, ``lam``,
        ``mu``, ``torque_noise``, ``alpha``, ``reweight``, ``refit``, ``cleanup``,
        ``support_tol``, ``position``, ``twist_method``, ``axial_couples``, ``backend``).

    Returns
    -------
    Estimate
        ``success=False`` with the solver's status when a solve fails or is inaccurate.

    Raises
    ------
    ValueError
        Unknown options or values; an unknown or uninstalled solver (the message lists the
        installed ones).
    """
    settings = ConvexSettings.from_options(options)
    cache: dict[tuple[int, bool, tuple[int, ...]], Any] = {}

    def programs(structure: tuple[int, bool, tuple[int, ...]]) -> Any:
        if structure not in cache:
            cache[structure] = _make_program(structure, settings, data="constants")
        return cache[structure]

    return _run(problem, settings, programs)


class ConvexEstimator:
    """The convex method for a stream of shapes of one rod (one program, many solves).

    The program is built once per rod structure (``n``, twist mode, clamps) and re-solved per
    frame: with the direct Clarabel backend (the default here) only the numeric data are
    refilled; with the CVXPY backend the data are ``cp.Parameter`` s (DPP) for
    ``n <= dpp_max_n`` and constants otherwise, with only the penalty weights as parameters
    (the first DPP compile grows as n² with SOC terms, DESIGN.md §7).  Clarabel is an
    interior-point solver (no warm start); CVXPY passes ``warm_start=True`` to the others.

    Parameters
    ----------
    n : int
        Pieces per rod (a rod of another size builds another program).
    material : Material
    gravity, model, twist, noise, clamps
        As for :func:`ds2f_opt.estimate`.
    dpp_max_n : int
        Largest ``n`` whose CVXPY program is fully parametrised.
    **options
        The convex method's options (module docstring); ``backend`` defaults to ``"auto"``.

    Examples
    --------
    >>> est = ConvexEstimator(32, material, clamps=(0, 31))
    >>> for nodes in frames:
    ...     result = est.estimate(ds.Rod(nodes))
    """

    def __init__(
        self,
        n: int,
        material: Material,
        *,
        gravity: ArrayLike = (0.0, 0.0, -9.81),
        model: ElasticModel = "cable",
        twist: str | None = None,
        noise: float | None = None,
        clamps: Iterable[int] | None = None,
        dpp_max_n: int = 100,
        **options: Any,
    ) -> None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 3:
            raise ValueError(f"n must be an integer >= 3 (pieces), got {n!r}")
        if not isinstance(material, Material):
            raise ValueError(f"material must be a ds2f_opt.Material, got {type(material).__name__}")
        self.n = int(n)
        self.material = material
        self.settings = ConvexSettings.from_options(options, default_backend="auto")
        self._common: dict[str, Any] = {
            "gravity": gravity,
            "model": model,
            "twist": twist,
            "noise": noise,
            "clamps": clamps,
        }
        self.dpp_max_n = int(dpp_max_n)
        self._programs: dict[tuple[int, bool, tuple[int, ...]], Any] = {}

    def _program(self, structure: tuple[int, bool, tuple[int, ...]]) -> Any:
        if structure not in self._programs:
            data = "parameters" if structure[0] <= self.dpp_max_n else "constants"
            self._programs[structure] = _make_program(structure, self.settings, data)
        return self._programs[structure]

    def estimate(self, rod: Rod, torques: ArrayLike | None = None) -> Estimate:
        """Estimate the contacts of one frame.

        Parameters
        ----------
        rod : Rod
            The frame's shape (nodes (n+1, 3), frames if known).
        torques : array_like, shape (n, 3), optional
            Elastic couples overriding the model (N·m).

        Returns
        -------
        Estimate
            ``diagnostics["time_s"]`` is the wall time of the whole call.
        """
        t0 = time.perf_counter()
        problem = make_problem(rod, self.material, torques=torques, **self._common)
        return _run(problem, self.settings, self._program, started=t0)
