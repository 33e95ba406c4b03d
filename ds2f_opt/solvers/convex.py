"""``method="convex"``: the balance equations as a group-sparse convex program (DESIGN.md §5).

Formulation
-----------
Unknowns: the folded internal forces ``G^0 .. G^{n-2}`` (N; boundary values ``G^{-1} = -W``
before the first node and ``G^{n-1} = 0`` beyond the last, :func:`~ds2f_opt.mechanics.
boundary_forces`), a couple slack ``s_i`` per piece (N·m) and, for positions-only input with
``twist="solve"``, the twist moment ``τ_j`` along the tangent at each joint ``j = 1 .. n-1``
(N·m, ``τ_0 = τ_n = 0``).  The balance of piece ``i`` is written with the force at its centre,
``(G^{i-1} + G^i) / 2`` (a contact at the piece centre then shows as a jump of ``G`` at that one
piece, not smeared over two), with the linear twist model of DESIGN.md §4
(``g^i <- g^i - (τ_{i+1} t^i - τ_i t^{i-1})``), and row-normalised by ``ℓ_i``::

    r_i = [ e^i × (G^{i-1} + G^i)/2 + s_i - g^i + τ_{i+1} t^i - τ_i t^{i-1} ] / ℓ_i      (N)

    minimise  Σ_i |r_i|²  +  Σ_i λ_i |G^{i-1} - G^i|  +  Σ_i μ_i |(s_i, τ_{i+1} - τ_i)| / ℓ_i

with ``|.|`` the Euclidean norm (``penalty="group"``: a group fused lasso, an SOCP) or the
1-norm (``penalty="l1"``: a QP).  ``g^i`` is the folded right-hand side
(:func:`~ds2f_opt.mechanics.folded_rhs`: gravity folded in).  The end jumps
``-W - G^0`` and ``G^{n-2}`` are the end pieces' forces (a clamp at an end), so clamped and
free ends need no special case.  Pieces named in ``clamps=`` are not penalised.

Pipeline: (1) solve with uniform weights; (2) ``reweight`` passes with
``λ_i = λ ε_d / (|ΔG_i| + ε_d)`` (and the same for the couple groups); (3) support = pieces
whose jump or couple group exceeds ``support_tol`` (relative to the force scale) or the noise
level; (4) ``refit``: with the support fixed, the force of every undisturbed run (and its
twist moment) by unpenalised least squares — a run containing piece 0 has ``G = -W`` and one
containing piece ``n-1`` has ``G = 0``, both with zero twist (free ends); (5) ``cleanup``: a
greedy pass that drops support pieces (section ends, whole sections) while every undisturbed
run still fits (a likelihood-ratio test at the noise level); (6)
:func:`~ds2f_opt.solvers.common.build_estimate` turns the runs into contacts, points/torques
(``position=``) and diagnostics.

Regularisation from the noise level
-----------------------------------
The rows ``r_i`` have a per-component noise ``σ`` (N).  It comes from ``torque_noise=`` (the
couple noise ``σ_c`` in N·m: ``σ = σ_c / ℓ̄``), else from ``noise=`` (node noise ``σ_x`` in m:
``σ_c = EI √6 σ_x / ℓ̄²``, the joint-angle noise ``√6 σ_x / ℓ`` times ``EI / ℓ``), else it is
estimated from the data: a low percentile of the least-squares residuals of all three-piece
windows, divided by the same percentile of ``χ²`` (robust to the few windows that straddle a
contact).  It is floored at ``1e-9`` of the force scale (noise-free input).  Then

    λ = α · 2σ√n,        μ = α · 2σ (√3 + √(2 ln n)),

``α = alpha`` (default 2): the optimality condition of a fused lasso makes the dual variable at
a jump a cumulative sum of ``2 r_i``, a random walk of size ``2σ√n`` under pure noise, so
``α ≈ 1–2`` keeps spurious jumps out at low noise; ``μ`` is the same bound for one piece's
three components (the largest of ``n`` of them).  ``lam=`` / ``mu=`` override both.

Options (keyword arguments of :func:`ds2f_opt.estimate` with ``method="convex"``)
---------------------------------------------------------------------------------
penalty : {"group", "l1"}
solver : str
    A CVXPY solver name: "CLARABEL" (default), "ECOS", "SCS" (group or l1), "OSQP" (l1 only).
solver_options : dict
    Passed to the solver (CVXPY keyword arguments; for the direct Clarabel backend, Clarabel
    settings names).
lam, mu : float
    Penalty weights (N), overriding the noise rule.
torque_noise : float
    Couple noise σ_c (N·m) for the noise rule.
alpha : float
    Multiplier of the noise rule (default 2).
reweight : int
    Reweighted passes after the first solve (default 2; 0 = off).
refit : bool
    Unpenalised least-squares refit on the support (default True).
cleanup : bool
    Greedy clean-up of the support (default True; needs ``refit``).
support_tol : float
    Jumps and couple groups below this fraction of the force scale count as zero (1e-6).
position : {"zero_torque", "midpoint"} or points (m, 3)
    The paper's point/torque modes (:func:`~ds2f_opt.solvers.common.build_estimate`).
backend : {"cvxpy", "clarabel", "auto"}
    "cvxpy" (default for :func:`solve`): the CVXPY formulation; "clarabel": the same program
    assembled directly in Clarabel's conic form (used by :class:`ConvexEstimator` for speed);
    "auto": "clarabel" when ``solver == "CLARABEL"``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ..estimate import Problem, make_problem
from ..mechanics import ElasticModel, skew
from ..results import Estimate, Status
from ..rod import FloatArray, Material, Rod
from .common import Run, build_estimate, check_options, position_mode, runs_from_mask

__all__ = ["OPTIONS", "ConvexEstimator", "ConvexSettings", "solve"]

#: Option names accepted by :func:`solve` (besides the common ``noise``/``clamps``/``twist``).
OPTIONS = (
    "alpha",
    "backend",
    "cleanup",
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
    "OSQP": {"eps_abs": 1e-10, "eps_rel": 1e-10, "max_iter": 400000, "polish": True},
}
#: Noise floor: a fraction of the force scale (noise-free input).
_SIGMA_FLOOR = 1e-9
#: Percentile of the window residuals used to estimate the noise.
_WINDOW_PERCENTILE = 25.0
#: Likelihood-ratio test level of the clean-up (probability of dropping a real contact).
_DROP_LEVEL = 1e-4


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
    alpha: float = 2.0
    reweight: int = 2
    refit: bool = True
    cleanup: bool = True
    support_tol: float = 1e-6
    position: str | FloatArray = "zero_torque"
    backend: str = "cvxpy"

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
        reweight = opts.get("reweight", 2)
        if isinstance(reweight, bool) or not isinstance(reweight, int | np.integer) or reweight < 0:
            raise ValueError(f"reweight must be a non-negative integer, got {reweight!r}")
        for name in ("refit", "cleanup"):
            if not isinstance(opts.get(name, True), bool | np.bool_):
                raise ValueError(f"{name} must be True or False, got {opts[name]!r}")
        return cls(
            penalty=penalty,
            solver=solver,
            solver_options=dict(so),
            lam=_opt_positive(opts, "lam", allow_zero=True),
            mu=_opt_positive(opts, "mu", allow_zero=True),
            torque_noise=_opt_positive(opts, "torque_noise", allow_zero=True),
            alpha=_opt_positive(opts, "alpha") or 2.0,
            reweight=int(reweight),
            refit=bool(opts.get("refit", True)),
            cleanup=bool(opts.get("cleanup", True)),
            support_tol=_opt_positive(opts, "support_tol") or 1e-6,
            position=position_mode(opts.get("position", "zero_torque")),
            backend=backend,
        )


def _opt_positive(opts: Mapping[str, Any], name: str, allow_zero: bool = False) -> float | None:
    if opts.get(name) is None:
        return None
    try:
        v = float(opts[name])
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a number, got {opts[name]!r}") from exc
    if not math.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(
            f"{name} must be a finite number {'>= 0' if allow_zero else '> 0'}, got {v}"
        )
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


# --------------------------------------------------------------------------------------
# The balance system (numpy)
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _System:
    """Data of the program for one rod.

    ``t`` (n, 3) tangents, ``ell`` (n,) lengths (m), ``b`` (n, 3) ``g^i / ℓ_i`` (N), ``W``
    (3,) total weight (N), ``beta`` (n, 3) the constant part of the rows
    (``b`` minus the ``G^{-1} = -W`` term of row 0), ``a_next``/``a_prev`` (n, 3) the twist
    coefficients ``ℓ̄ t^i / ℓ_i`` and ``ℓ̄ t^{i-1} / ℓ_i`` of the scaled twist unknowns
    ``T_j = τ_j / ℓ̄`` (N), ``inv_l`` (n,) ``ℓ̄ / ℓ_i``.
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
    inv_l: FloatArray
    force_scale: float

    @classmethod
    def from_problem(cls, problem: Problem) -> _System:
        rod = problem.rod
        n = rod.n
        t = rod.tangents
        ell = rod.lengths
        ellbar = float(ell.mean())
        g = problem.rhs
        b = g / ell[:, None]
        big_w = problem.weights.sum(axis=0)
        beta = b.copy()
        beta[0] -= 0.5 * np.cross(t[0], -big_w)
        twist = problem.twist == "solve"
        a_next = ellbar * t / ell[:, None]
        a_prev = np.zeros_like(t)
        a_prev[1:] = ellbar * t[:-1] / ell[1:, None]
        scale = max(float(np.linalg.norm(b, axis=1).max()), float(np.linalg.norm(big_w)))
        if scale <= 0:
            scale = float(problem.material.bend_stiffness / ellbar**2 * 1e-12)
        return cls(
            n=n,
            twist=twist,
            t=t,
            ell=ell,
            ellbar=ellbar,
            b=b,
            W=big_w,
            beta=beta,
            a_next=a_next,
            a_prev=a_prev,
            inv_l=ellbar / ell,
            force_scale=scale,
        )

    @property
    def nz(self) -> int:
        """Number of unknowns ``[G (3(n-1)), U (3n), T (n-1)]``."""
        return 3 * (self.n - 1) + 3 * self.n + (self.n - 1 if self.twist else 0)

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

    def couple_groups(self, u: FloatArray, tau: FloatArray) -> FloatArray:
        """Norm of ``(U_i, (τ_{i+1} - τ_i) / ℓ_i)`` per piece (N)."""
        h = np.sum(u**2, axis=1)
        if self.twist:
            h = h + (np.diff(tau) / self.ell) ** 2
        return np.sqrt(h)

    def residual_matrix(self) -> Any:
        """Sparse ``M`` (3n × nz) with rows ``r = M z - beta``."""
        import scipy.sparse as sp

        rows, cols, vals = self._m_triplets()
        return sp.csr_matrix((vals, (rows, cols)), shape=(3 * self.n, self.nz))

    def _m_triplets(self) -> tuple[np.ndarray, np.ndarray, FloatArray]:
        """Row, column and value arrays of ``M`` (fixed structure for given ``n`` and twist)."""
        n = self.n
        sk = skew(self.t) * 0.5  # (n, 3, 3)
        rows, cols, vals = [], [], []
        ii, aa, bb = np.meshgrid(np.arange(n), np.arange(3), np.arange(3), indexing="ij")
        # G^{i-1} (i >= 1) and G^i (i <= n-2), each with [t^i]_× / 2.
        for shift, sel in ((-1, (ii >= 1) & (aa != bb)), (0, (ii <= n - 2) & (aa != bb))):
            i, a, b = ii[sel], aa[sel], bb[sel]
            rows.append(3 * i + a)
            cols.append(3 * (i + shift) + b)
            vals.append(sk[i, a, b])
        # U_i
        off_u = 3 * (n - 1)
        i3 = np.arange(3 * n)
        rows.append(i3)
        cols.append(off_u + i3)
        vals.append(np.ones(3 * n))
        if self.twist:
            off_t = off_u + 3 * n  # T_j, j = 1 .. n-1, at off_t + j - 1
            i, a = np.meshgrid(np.arange(n), np.arange(3), indexing="ij")
            sel = i <= n - 2  # τ_{i+1} exists as an unknown
            rows.append(3 * i[sel] + a[sel])
            cols.append(off_t + i[sel])
            vals.append(self.a_next[i[sel], a[sel]])
            sel = i >= 1  # τ_i
            rows.append(3 * i[sel] + a[sel])
            cols.append(off_t + i[sel] - 1)
            vals.append(-self.a_prev[i[sel], a[sel]])
        return np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)


# --------------------------------------------------------------------------------------
# Solution of one pass
# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _PassResult:
    """One solve: ``G`` (n, 3) with ``G^{n-1} = 0``, ``U`` (n, 3), joint moments ``tau``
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


def _failed_pass(n: int, status: str) -> _PassResult:
    nan = np.full((n, 3), np.nan)
    return _PassResult(nan, nan, np.full(n + 1, np.nan), False, False, status, math.nan, 0.0, 0)


# --------------------------------------------------------------------------------------
# Backend 1: the CVXPY formulation
# --------------------------------------------------------------------------------------
class _CvxpyProgram:
    """The program written in CVXPY for one rod size.

    ``data="parameters"``: every datum is a ``cp.Parameter`` (DPP): the problem is
    canonicalised once and re-solved for new rods.  ``data="constants"``: only the penalty
    weights are parameters (the reweighted passes of one rod re-use the canonicalisation; a
    new rod rebuilds the problem) — the DPP compile with SOC terms grows as n² (DESIGN §7).
    """

    def __init__(
        self,
        n: int,
        twist: bool,
        penalty: str,
        solver: str,
        solver_options: Mapping[str, Any],
        data: str = "parameters",
    ) -> None:
        self.n, self.twist, self.penalty, self.solver = n, twist, penalty, solver
        self.options = {**_DEFAULT_SOLVER_OPTIONS.get(solver, {}), **dict(solver_options)}
        self.data = data
        self._problem: Any = None
        self._params: dict[str, Any] = {}
        self._vars: dict[str, Any] = {}
        self._sys_id: int | None = None
        if data == "parameters":
            self._build(None)

    def _build(self, sys: _System | None) -> None:
        import cvxpy as cp

        n, twist = self.n, self.twist

        def datum(name: str, shape: tuple[int, ...], value: FloatArray | None) -> Any:
            if sys is None:
                p = cp.Parameter(shape, name=name)
                self._params[name] = p
                return p
            return value

        arrays = _cvxpy_data(sys) if sys is not None else {}
        tp1 = datum("tp1", (n, 3), arrays.get("tp1"))
        tp2 = datum("tp2", (n, 3), arrays.get("tp2"))
        beta = datum("beta", (n, 3), arrays.get("beta"))
        minus_w = datum("minus_w", (1, 3), arrays.get("minus_w"))
        lam_w = cp.Parameter(n, nonneg=True, name="lam_w")
        mu_w = cp.Parameter(n, nonneg=True, name="mu_w")
        self._params["lam_w"], self._params["mu_w"] = lam_w, mu_w

        g = cp.Variable((n - 1, 3), name="G")
        u = cp.Variable((n, 3), name="U")
        zero = np.zeros((1, 3))
        gc = (cp.vstack([zero, g]) + cp.vstack([g, zero])) / 2.0
        res = cp.multiply(tp1, gc[:, [2, 0, 1]]) - cp.multiply(tp2, gc[:, [1, 2, 0]]) + u - beta
        jumps = cp.vstack([minus_w, g]) - cp.vstack([g, zero])
        self._vars = {"G": g, "U": u}
        if twist:
            a_next = datum("a_next", (n, 3), arrays.get("a_next"))
            a_prev = datum("a_prev", (n, 3), arrays.get("a_prev"))
            inv_l = datum("inv_l", (n,), arrays.get("inv_l"))
            tv = cp.Variable(n - 1, name="T")
            tfull = cp.hstack([np.zeros(1), tv, np.zeros(1)])
            res = (
                res
                + cp.multiply(a_next, cp.reshape(tfull[1:], (n, 1), order="C"))
                - cp.multiply(a_prev, cp.reshape(tfull[:-1], (n, 1), order="C"))
            )
            dt = cp.multiply(inv_l, tfull[1:] - tfull[:-1])
            groups = cp.hstack([u, cp.reshape(dt, (n, 1), order="C")])
            self._vars["T"] = tv
        else:
            groups = u
        if self.penalty == "group":
            pen = lam_w @ cp.norm(jumps, 2, axis=1) + mu_w @ cp.norm(groups, 2, axis=1)
        else:
            pen = lam_w @ cp.sum(cp.abs(jumps), axis=1) + mu_w @ cp.sum(cp.abs(groups), axis=1)
        self._problem = cp.Problem(cp.Minimize(cp.sum_squares(res) + pen))

    def solve(self, sys: _System, lam_w: FloatArray, mu_w: FloatArray) -> _PassResult:
        import cvxpy as cp

        if self.data == "parameters":
            for name, value in _cvxpy_data(sys).items():
                if name in self._params:
                    self._params[name].value = value
        elif self._sys_id != id(sys) or self._problem is None:
            self._params = {}
            self._build(sys)
            self._sys_id = id(sys)
        self._params["lam_w"].value = np.asarray(lam_w, dtype=np.float64)
        self._params["mu_w"].value = np.asarray(mu_w, dtype=np.float64)
        t0 = time.perf_counter()
        try:
            self._problem.solve(solver=self.solver, warm_start=True, **self.options)
        except cp.error.SolverError as exc:
            return _failed_pass(self.n, f"solver_error: {exc}")
        except (ValueError, ArithmeticError) as exc:
            return _failed_pass(self.n, f"solver_error: {type(exc).__name__}: {exc}")
        elapsed = time.perf_counter() - t0
        status = str(self._problem.status)
        stats = self._problem.solver_stats
        ok = status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
        g_val = self._vars["G"].value
        if not ok or g_val is None:
            return _failed_pass(self.n, status)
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


def _cvxpy_data(sys: _System) -> dict[str, Any]:
    t = sys.t
    return {
        "tp1": t[:, [1, 2, 0]],
        "tp2": t[:, [2, 0, 1]],
        "beta": sys.beta,
        "minus_w": -sys.W[None],
        "a_next": sys.a_next,
        "a_prev": sys.a_prev,
        "inv_l": sys.inv_l,
    }


# --------------------------------------------------------------------------------------
# Backend 2: the same program in Clarabel's conic form
# --------------------------------------------------------------------------------------
class _ClarabelProgram:
    """The program assembled directly for Clarabel (``min ½xᵀPx + qᵀx, Ax + s = b, s ∈ K``).

    ``x = [z, r, e]``: ``z`` the unknowns of :class:`_System`, ``r`` the rows (``M z - r =
    beta``, a zero cone) and ``e`` the epigraph variables of the penalties (one per group and
    piece for ``"group"``: second-order cones; one per component for ``"l1"``: non-negative
    cones).  ``P = 2I`` on ``r`` keeps the objective ``|r|² + penalty`` free of the constant
    ``|beta|²`` (with ``P = 2MᵀM`` that constant dominates and the relative gap tolerance no
    longer resolves the nearly exact fits of noise-free data).  The sparsity patterns depend
    only on ``n``, the twist mode and the penalty, so a new rod refills values (Clarabel's
    data update, no new symbolic factorisation).
    """

    def __init__(
        self, n: int, twist: bool, penalty: str, solver_options: Mapping[str, Any]
    ) -> None:
        import clarabel
        import scipy.sparse as sp

        self.n, self.twist, self.penalty = n, twist, penalty
        self._clarabel = clarabel
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.presolve_enable = False  # keeps the data-update path available
        for key, value in dict(solver_options).items():
            if not hasattr(settings, key):
                raise ValueError(f"unknown Clarabel setting {key!r} in solver_options")
            setattr(settings, key, value)
        self.settings = settings

        probe = _probe_system(n, twist)
        m_rows, m_cols, _ = probe._m_triplets()
        self._m_rows, self._m_cols = m_rows, m_cols
        nz = probe.nz
        self._nz = nz
        gsz = 4 if twist else 3  # size of a couple group
        self.gsz = gsz

        # Cone rows: jump and couple groups as linear maps of z.
        jr, jc, jv = self._jump_linear(n)  # d = D z + d0, row 3i + a
        gr, gcol, gk = self._group_linear(n, twist)  # h = H z, row gsz*i + a
        self._grp_kind, self._grp_piece = gk, gr // gsz
        nr = 3 * n
        # Zero cone: s = beta - (M z - r) = 0.  "M": the entries of M (refilled).
        rows: list[np.ndarray] = [m_rows, np.arange(nr)]
        cols: list[np.ndarray] = [m_cols, nz + np.arange(nr)]
        vals: list[FloatArray | str] = ["M", -np.ones(nr)]  # "grp"/"-grp": couple groups
        cones: list[Any] = [clarabel.ZeroConeT(nr)]
        off_e = nz + nr
        if penalty == "group":
            # [td_i; d_i] in SOC(4): s = b - A x with A = -[1; D_i], b = [0; d0_i].
            rows += [nr + 4 * np.arange(n), nr + 4 * (jr // 3) + 1 + jr % 3]
            cols += [off_e + np.arange(n), jc]
            vals += [-np.ones(n), -jv]
            self._d0_rows = (nr + 4 * np.arange(n)[:, None] + 1 + np.arange(3)[None]).ravel()
            base = nr + 4 * n
            cones += [clarabel.SecondOrderConeT(4) for _ in range(n)]
            # [tu_i; h_i] in SOC(gsz + 1).
            rows += [base + (gsz + 1) * np.arange(n), base + (gsz + 1) * (gr // gsz) + 1 + gr % gsz]
            cols += [off_e + n + np.arange(n), gcol]
            vals += [-np.ones(n), "-grp"]
            n_rows = base + (gsz + 1) * n
            cones += [clarabel.SecondOrderConeT(gsz + 1) for _ in range(n)]
            self._q_slices = (
                (slice(off_e, off_e + n), 1),
                (slice(off_e + n, off_e + 2 * n), 1),
            )
            n_x = off_e + 2 * n
        else:
            k = gsz * n
            vd = off_e + np.arange(3 * n)
            vu = off_e + 3 * n + np.arange(k)
            # vd - d >= 0, vd + d >= 0, vu - h >= 0, vu + h >= 0 (non-negative cone).
            rows += [nr + jr, nr + np.arange(3 * n), nr + 3 * n + jr, nr + 3 * n + np.arange(3 * n)]
            cols += [jc, vd, jc, vd]
            vals += [jv, -np.ones(3 * n), -jv, -np.ones(3 * n)]
            self._d0_rows = np.stack([nr + np.arange(3 * n), nr + 3 * n + np.arange(3 * n)])
            base = nr + 6 * n
            rows += [base + gr, base + np.arange(k), base + k + gr, base + k + np.arange(k)]
            cols += [gcol, vu, gcol, vu]
            vals += ["grp", -np.ones(k), "-grp", -np.ones(k)]
            n_rows = base + 2 * k
            cones.append(clarabel.NonnegativeConeT(n_rows - nr))
            self._q_slices = (
                (slice(off_e, off_e + 3 * n), 3),
                (slice(off_e + 3 * n, off_e + 3 * n + k), gsz),
            )
            n_x = off_e + 3 * n + k
        self._cones = cones
        self._vals = vals
        self._n_x, self._n_rows = n_x, n_rows
        a_rows, a_cols = np.concatenate(rows), np.concatenate(cols)
        ids = np.arange(1, a_rows.size + 1, dtype=np.float64)
        self._a = sp.csc_matrix((ids, (a_rows, a_cols)), shape=(n_rows, n_x))
        p_diag = np.zeros(n_x)
        p_diag[nz : nz + nr] = 2.0
        self._p = sp.csc_matrix(sp.diags(p_diag))
        self._p.eliminate_zeros()
        if self._a.nnz != a_rows.size:
            raise RuntimeError("duplicate entries in the conic assembly")
        self._a_perm = self._a.data.astype(np.int64) - 1
        self._solver: Any = None

    @staticmethod
    def _jump_linear(n: int) -> tuple[np.ndarray, np.ndarray, FloatArray]:
        """Triplets of ``D`` (3n × nz): ``d_i = G^{i-1} - G^i`` (row ``3i + a``)."""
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

    @staticmethod
    def _group_linear(n: int, twist: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rows (blocks of ``gsz``), columns and kinds (0: ``U``, ±1: ``±T``) of the couple
        groups ``h_i = (U_i, ℓ̄/ℓ_i (T_{i+1} - T_i))``."""
        gsz = 4 if twist else 3
        off_u = 3 * (n - 1)
        rows, cols, kinds = [], [], []
        for a in range(3):
            rows.append(gsz * np.arange(n) + a)
            cols.append(off_u + 3 * np.arange(n) + a)
            kinds.append(np.zeros(n, dtype=np.int64))
        if twist:
            off_t = off_u + 3 * n
            i = np.arange(0, n - 1)  # +T_{i+1}
            rows.append(gsz * i + 3)
            cols.append(off_t + i)
            kinds.append(np.ones(n - 1, dtype=np.int64))
            i = np.arange(1, n)  # -T_i
            rows.append(gsz * i + 3)
            cols.append(off_t + i - 1)
            kinds.append(-np.ones(n - 1, dtype=np.int64))
        return np.concatenate(rows), np.concatenate(cols), np.concatenate(kinds)

    def _data(
        self, sys: _System, lam_w: FloatArray, mu_w: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``q``, ``A.data`` and ``b`` for one rod and one set of weights."""
        _, _, m_vals = sys._m_triplets()
        q = np.zeros(self._n_x)
        for (sl, rep), w in zip(self._q_slices, (lam_w, mu_w), strict=True):
            q[sl] = np.repeat(w, rep)
        grp = np.where(self._grp_kind == 0, 1.0, self._grp_kind * sys.inv_l[self._grp_piece])
        sub = {"M": m_vals, "grp": grp, "-grp": -grp}
        parts = [sub[v] if isinstance(v, str) else v for v in self._vals]
        av = np.concatenate(parts)[self._a_perm]
        b = np.zeros(self._n_rows)
        b[: 3 * self.n] = sys.beta.ravel()
        d0 = np.zeros(3 * self.n)
        d0[:3] = -sys.W
        if self.penalty == "group":
            b[self._d0_rows] = d0
        else:
            b[self._d0_rows[0]] = -d0
            b[self._d0_rows[1]] = d0
        return q, av, b

    def solve(self, sys: _System, lam_w: FloatArray, mu_w: FloatArray) -> _PassResult:
        q, av, b = self._data(sys, lam_w, mu_w)
        t0 = time.perf_counter()
        try:
            if self._solver is None:
                self._a.data[:] = av
                self._solver = self._clarabel.DefaultSolver(
                    self._p, q, self._a, b, self._cones, self.settings
                )
            else:
                self._solver.update(q=q, A=av, b=b)
            sol = self._solver.solve()
        except Exception as exc:  # Clarabel raises plain Exception on bad data
            self._solver = None
            return _failed_pass(self.n, f"solver_error: {type(exc).__name__}: {exc}")
        elapsed = time.perf_counter() - t0
        status = str(sol.status)
        accurate = status == "Solved"
        if not (accurate or status == "AlmostSolved"):
            self._solver = None
            return _failed_pass(self.n, status)
        z = np.asarray(sol.x)[: self._nz]
        g, u, tau = sys.unpack(z)
        objective = float(sol.obj_val)
        return _PassResult(
            g, u, tau, True, accurate, status, objective, elapsed, int(sol.iterations)
        )


def _probe_system(n: int, twist: bool) -> _System:
    """A system with generic (non-zero) data, for building sparsity patterns."""
    rng = np.random.default_rng(0)
    t = rng.normal(size=(n, 3))
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    ell = np.ones(n)
    a_prev = np.zeros_like(t)
    a_prev[1:] = t[:-1]
    return _System(
        n=n,
        twist=twist,
        t=t,
        ell=ell,
        ellbar=1.0,
        b=np.zeros((n, 3)),
        W=np.zeros(3),
        beta=np.zeros((n, 3)),
        a_next=t.copy(),
        a_prev=a_prev,
        inv_l=ell.copy(),
        force_scale=1.0,
    )


# --------------------------------------------------------------------------------------
# Noise level and the refit of undisturbed runs (numpy)
# --------------------------------------------------------------------------------------
def _row_blocks(sys: _System) -> FloatArray:
    """Per-piece blocks ``A_i`` (n, 3, p) of a run's unknowns ``[G, T]`` (T: scaled twist)."""
    p = 4 if sys.twist else 3
    a = np.zeros((sys.n, 3, p))
    a[:, :, :3] = skew(sys.t)
    if sys.twist:
        a[:, :, 3] = sys.a_next - sys.a_prev
    return a


def _window_sigma(sys: _System, blocks: FloatArray) -> float:
    """Row noise σ (N) from the least-squares residuals of all three-piece windows.

    The ``_WINDOW_PERCENTILE`` percentile of the window residual sums of squares divided by the
    same percentile of ``χ²`` with ``9 - p`` degrees of freedom: windows that straddle a
    contact (large residuals) do not move a low percentile.
    """
    from scipy.stats import chi2

    n, p = sys.n, blocks.shape[2]
    ata = np.einsum("nkp,nkq->npq", blocks, blocks)
    atb = np.einsum("nkp,nk->np", blocks, sys.b)
    nw = ata[:-2] + ata[1:-1] + ata[2:]
    cw = atb[:-2] + atb[1:-1] + atb[2:]
    x = np.einsum("npq,nq->np", np.linalg.pinv(nw, hermitian=True), cw)
    rss = np.zeros(n - 2)
    for k in range(3):
        r = np.einsum("nkp,np->nk", blocks[k : n - 2 + k], x) - sys.b[k : n - 2 + k]
        rss += np.sum(r**2, axis=1)
    dof = 9 - p
    q = float(np.percentile(rss, _WINDOW_PERCENTILE))
    return math.sqrt(max(q, 0.0) / float(chi2.ppf(_WINDOW_PERCENTILE / 100.0, dof)))


def _noise_level(
    problem: Problem, sys: _System, settings: ConvexSettings, blocks: FloatArray
) -> tuple[float, str]:
    """Row noise σ (N) and where it came from (module docstring, "Regularisation")."""
    floor = _SIGMA_FLOOR * sys.force_scale
    if settings.torque_noise is not None:
        return max(settings.torque_noise / sys.ellbar, floor), "torque_noise"
    if problem.noise is not None:
        sigma_c = problem.material.bend_stiffness * math.sqrt(6.0) * problem.noise / sys.ellbar**2
        return max(sigma_c / sys.ellbar, floor), "noise"
    return max(_window_sigma(sys, blocks), floor), "data"


class _RunFitter:
    """Unpenalised least-squares force (and twist moment) of undisturbed runs, cached.

    A run ``k .. l`` has one ``G`` (and one scaled twist moment ``T``) for all its pieces;
    a run containing piece 0 has ``G = -W`` and one containing piece ``n-1`` has ``G = 0``,
    both with zero twist (free ends carry no twist moment).
    """

    def __init__(self, sys: _System, blocks: FloatArray) -> None:
        self.sys = sys
        self.blocks = blocks
        self.p = blocks.shape[2]
        self._cache: dict[tuple[int, int], tuple[FloatArray, float, int]] = {}

    def fixed(self, k: int, l: int) -> FloatArray | None:
        if k == 0:
            return np.concatenate([-self.sys.W, np.zeros(self.p - 3)])
        if l == self.sys.n - 1:
            return np.zeros(self.p)
        return None

    def fit(self, k: int, l: int) -> tuple[FloatArray, float, int]:
        """``(x, rss, free parameters)`` of run ``k .. l``; ``x = [G (N), T (N)]``."""
        key = (k, l)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        a = self.blocks[k : l + 1].reshape(-1, self.p)
        b = self.sys.b[k : l + 1].ravel()
        if k == 0 and l == self.sys.n - 1:
            out = (np.zeros(self.p), math.inf, 0)
        else:
            x = self.fixed(k, l)
            npar = 0
            if x is None:
                x = np.linalg.lstsq(a, b, rcond=None)[0]
                npar = self.p
            r = a @ x - b
            out = (x, float(r @ r), npar)
        self._cache[key] = out
        return out


def _merge_short_runs(mask: np.ndarray, min_run: int = 2) -> np.ndarray:
    """Interior undisturbed runs shorter than ``min_run`` join the disturbed pieces around them
    (one piece does not determine its force: ``[e]_×`` has rank 2)."""
    out = mask.copy()
    n = out.size
    for k, l in runs_from_mask(~out):
        if k > 0 and l < n - 1 and l - k + 1 < min_run:
            out[k : l + 1] = True
    return out


def _chi2_quantiles(max_df: int, level: float) -> FloatArray:
    from scipy.stats import chi2

    return np.asarray(chi2.ppf(1.0 - level, np.arange(1, max_df + 1)), dtype=np.float64)


def _cleanup(
    mask: np.ndarray, fitter: _RunFitter, sigma: float, clamps: np.ndarray
) -> tuple[np.ndarray, int]:
    """Greedy clean-up: drop support pieces while the runs they rejoin still fit.

    Candidates: the first or last piece of a disturbed section, or a whole section (never a
    known clamp piece).  Dropping re-admits ``3·k`` balance rows and changes the runs' free
    parameters; the candidate is acceptable when the rise of the residual sum of squares is
    within the ``1 - _DROP_LEVEL`` quantile of ``σ² χ²`` with that many degrees of freedom.
    The most acceptable candidate (smallest ratio to its quantile) is applied, and so on.
    """
    n = mask.size
    sigma2 = sigma**2
    quant = _chi2_quantiles(3 * n + 8, _DROP_LEVEL)
    mask = _merge_short_runs(mask)
    drops = 0
    while True:
        runs = runs_from_mask(~mask)
        fits = {r: fitter.fit(*r) for r in runs}
        best: tuple[float, np.ndarray] | None = None
        for s, e in runs_from_mask(mask):
            cands: list[list[int]] = []
            if e > s and not clamps[s]:
                cands.append([s])
            if e > s and not clamps[e]:
                cands.append([e])
            if not clamps[s : e + 1].any():
                cands.append(list(range(s, e + 1)))
            for drop in cands:
                new = mask.copy()
                new[drop] = False
                lo, hi = drop[0], drop[-1]
                # The new run containing the dropped pieces, and the old runs inside it.
                k = lo
                while k > 0 and not new[k - 1]:
                    k -= 1
                l = hi
                while l < n - 1 and not new[l + 1]:
                    l += 1
                _, rss_new, p_new = fitter.fit(k, l)
                old = [r for r in runs if r[0] >= k and r[1] <= l]
                rss_old = sum(fits[r][1] for r in old)
                p_old = sum(fits[r][2] for r in old)
                df = 3 * len(drop) + p_old - p_new
                if not math.isfinite(rss_new) or df <= 0:
                    continue
                ratio = max(rss_new - rss_old, 0.0) / sigma2 / quant[min(df, quant.size) - 1]
                if ratio <= 1.0 and (best is None or ratio < best[0]):
                    best = (ratio, new)
        if best is None:
            return mask, drops
        mask = best[1]
        drops += 1


# --------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------
def _make_program(n: int, twist: bool, settings: ConvexSettings, data: str) -> Any:
    if settings.backend == "clarabel":
        return _ClarabelProgram(n, twist, settings.penalty, settings.solver_options)
    return _CvxpyProgram(n, twist, settings.penalty, settings.solver, settings.solver_options, data)


def _failure(problem: Problem, code: str, message: str, diagnostics: dict[str, Any]) -> Estimate:
    return build_estimate(
        problem, [], method="convex", status=Status(False, code, message), diagnostics=diagnostics
    )


def _run(problem: Problem, settings: ConvexSettings, program: Any) -> Estimate:
    """The whole method on one problem (module docstring, "Pipeline")."""
    sys = _System.from_problem(problem)
    n = sys.n
    blocks = _row_blocks(sys)
    clamps = np.zeros(n, dtype=bool)
    clamps[list(problem.clamps)] = True
    sigma, source = _noise_level(problem, sys, settings, blocks)
    lam = settings.lam if settings.lam is not None else settings.alpha * 2.0 * sigma * math.sqrt(n)
    mu = (
        settings.mu
        if settings.mu is not None
        else settings.alpha * 2.0 * sigma * (math.sqrt(3.0) + math.sqrt(2.0 * math.log(n)))
    )
    # Known clamps are not penalised (a tiny weight keeps the epigraph variables bounded).
    base_l = np.where(clamps, 1e-9 * lam, lam)
    base_m = np.where(clamps, 1e-9 * mu, mu)
    diag: dict[str, Any] = {
        "backend": settings.backend,
        "solver": settings.solver,
        "penalty": settings.penalty,
        "lam": lam,
        "mu": mu,
        "sigma": sigma,
        "sigma_source": source,
        "force_scale": sys.force_scale,
    }
    eps = max(3.0 * sigma, 1e-3 * sys.force_scale)
    lam_w, mu_w = base_l, base_m
    solve_time, iterations, passes = 0.0, 0, 0
    res: _PassResult | None = None
    for k in range(settings.reweight + 1):
        res = program.solve(sys, lam_w, mu_w)
        passes += 1
        solve_time += res.solve_time
        iterations += res.iterations
        if not res.ok:
            diag.update(
                solver_status=res.status,
                passes=passes,
                solve_time_s=solve_time,
                iterations=iterations,
            )
            return _failure(problem, "solver_failed", f"{settings.solver}: {res.status}", diag)
        if k < settings.reweight:
            d = np.linalg.norm(sys.jumps(res.g), axis=1)
            h = sys.couple_groups(res.u, res.tau)
            lam_w = base_l * eps / (d + eps)
            mu_w = base_m * eps / (h + eps)
    assert res is not None
    diag.update(
        solver_status=res.status,
        objective=res.objective,
        passes=passes,
        solve_time_s=solve_time,
        iterations=iterations,
    )
    d = np.linalg.norm(sys.jumps(res.g), axis=1)
    h = sys.couple_groups(res.u, res.tau)
    thr = max(settings.support_tol * sys.force_scale, sigma)
    mask = (d > thr) | (h > thr) | clamps
    diag["support_convex"] = int(mask.sum())
    fitter = _RunFitter(sys, blocks)
    if settings.refit and settings.cleanup:
        mask, drops = _cleanup(mask, fitter, sigma, clamps)
        diag["cleanup_drops"] = drops
    elif settings.refit:
        mask = _merge_short_runs(mask)
    diag["support_final"] = int(mask.sum())

    runs: list[Run] = []
    tau_joint = np.full(n + 1, np.nan)
    tau_joint[0] = tau_joint[n] = 0.0
    for k, l in runs_from_mask(~mask):
        if settings.refit:
            x, _, _ = fitter.fit(k, l)
            if not np.all(np.isfinite(x)):
                continue
            force = x[:3]
            tau_run = x[3] * sys.ellbar if sys.twist else 0.0
        else:
            force = res.g[k : l + 1].mean(axis=0) if l < n - 1 else np.zeros(3)
            if k == 0:
                force = -sys.W
            tau_run = float(res.tau[k : l + 2].mean()) if sys.twist else 0.0
        runs.append(Run(k, l, np.asarray(force, dtype=np.float64)))
        tau_joint[k : l + 2] = tau_run
    couples = problem.couples
    twist_angles = None
    if sys.twist:
        tau_joint = _fill_gaps(tau_joint)
        t = sys.t
        c_tw = tau_joint[1:, None] * t
        c_tw[1:] -= tau_joint[1:n, None] * t[:-1]
        couples = problem.couples + c_tw
        twist_angles = tau_joint[1:n] * sys.ell[:-1] / problem.material.twist_stiffness
    status = None
    if not res.accurate:
        status = Status(False, "inaccurate", f"{settings.solver}: {res.status}")
    est = build_estimate(
        problem,
        runs,
        method="convex",
        couples=couples,
        position=settings.position,
        status=status,
        twist_angles=twist_angles,
        diagnostics=diag,
    )
    if "min_run_conditioning" in est.diagnostics:
        diag["conditioning"] = est.diagnostics["min_run_conditioning"]
    return est


def _fill_gaps(values: FloatArray) -> FloatArray:
    """Linear interpolation over NaN entries (joints inside disturbed sections)."""
    out = values.copy()
    bad = ~np.isfinite(out)
    if bad.any():
        idx = np.arange(out.size)
        out[bad] = np.interp(idx[bad], idx[~bad], out[~bad])
    return out


# --------------------------------------------------------------------------------------
# Public entry points
# --------------------------------------------------------------------------------------
def solve(problem: Problem, **options: Any) -> Estimate:
    """Estimate the contacts of ``problem`` with the sparse convex program.

    Parameters
    ----------
    problem : Problem
        From :func:`ds2f_opt.estimate.make_problem` (``noise``, ``clamps`` and ``twist`` are
        read from it).
    **options
        See the module docstring (``penalty``, ``solver``, ``solver_options``, ``lam``,
        ``mu``, ``torque_noise``, ``alpha``, ``reweight``, ``refit``, ``cleanup``,
        ``support_tol``, ``position``, ``backend``).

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
    program = _make_program(problem.n, problem.twist == "solve", settings, data="constants")
    return _run(problem, settings, program)


class ConvexEstimator:
    """The convex method for a stream of shapes of one rod (one program, many solves).

    The program for ``n`` pieces is built once and re-solved per frame: with the direct Clarabel
    backend (``backend="auto"`` and the Clarabel solver) only the numeric data are refilled;
    with the CVXPY backend the data are ``cp.Parameter`` s (DPP) for ``n <= dpp_max_n`` and
    constants otherwise (the first DPP compile grows as n², DESIGN.md §7).  Clarabel is an
    interior-point solver (no warm start); CVXPY passes ``warm_start=True`` to the others.

    Parameters
    ----------
    n : int
        Pieces per rod (a rod of another size rebuilds the program).
    material : Material
    gravity, model, twist, noise, clamps
        As for :func:`ds2f_opt.estimate`.
    dpp_max_n : int
        Largest ``n`` whose CVXPY program is fully parametrised.
    **options
        The convex method's options (module docstring); ``backend`` defaults to ``"auto"``.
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
        self._common = {
            "gravity": gravity,
            "model": model,
            "twist": twist,
            "noise": noise,
            "clamps": clamps,
        }
        self.dpp_max_n = int(dpp_max_n)
        self._programs: dict[tuple[int, bool], Any] = {}

    def _program(self, n: int, twist: bool) -> Any:
        key = (n, twist)
        if key not in self._programs:
            data = "parameters" if n <= self.dpp_max_n else "constants"
            self._programs[key] = _make_program(n, twist, self.settings, data)
        return self._programs[key]

    def estimate(self, rod: Rod, torques: ArrayLike | None = None) -> Estimate:
        """Estimate the contacts of one frame.

        Parameters
        ----------
        rod : Rod
            The frame's shape (``n + 1`` nodes).
        torques : array_like, shape (n, 3), optional
            Elastic couples overriding the model (N·m).

        Returns
        -------
        Estimate
        """
        t0 = time.perf_counter()
        problem = make_problem(rod, self.material, torques=torques, **self._common)
        est = _run(problem, self.settings, self._program(problem.n, problem.twist == "solve"))
        diagnostics = dict(est.diagnostics)
        diagnostics["time_s"] = time.perf_counter() - t0
        import dataclasses

        return dataclasses.replace(est, diagnostics=diagnostics)
