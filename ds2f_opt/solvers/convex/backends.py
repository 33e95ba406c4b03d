"""The two backends of the convex program: CVXPY and Clarabel's conic form assembled directly.

Both solve, for the rows ``r = M z - beta`` of :mod:`.system` and per-piece weights
``λ_i``, ``μ_i``::

    minimise  Σ_i |r_i|²  +  Σ_i λ_i |G^{i-1} - G^i|  +  Σ_i μ_i |U_i|

with ``|.|`` the Euclidean norm (``penalty="group"``: a group fused lasso, an SOCP) or the
1-norm (``penalty="l1"``: a QP), and ``t^i·U_i = 0`` on the pieces that take no couple about
their tangent.  A backend is built once per :data:`~.system.Structure` and solved for any
system of that structure (:meth:`CvxpyProgram.solve`, :meth:`ClarabelProgram.solve`); a
failed solve is a :class:`PassResult` with ``ok=False``, never an exception.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ...rod import FloatArray
from .system import Structure, System, m_pattern

__all__ = [
    "DEFAULT_SOLVER_OPTIONS",
    "SOLVERS",
    "ClarabelProgram",
    "CvxpyProgram",
    "PassResult",
    "Program",
    "check_clarabel_settings",
    "check_solver",
    "failed_pass",
    "jump_linear",
    "make_program",
    "solve_unit",
]

#: Solvers each penalty can use (CVXPY names).
SOLVERS = {"group": ("CLARABEL", "ECOS", "SCS"), "l1": ("CLARABEL", "OSQP", "ECOS", "SCS")}
#: Tolerances that make the sparse solution's zeros clean (the solvers' defaults are loose).
DEFAULT_SOLVER_OPTIONS: dict[str, dict[str, Any]] = {
    "CLARABEL": {},
    "ECOS": {"abstol": 1e-9, "reltol": 1e-9, "feastol": 1e-9, "max_iters": 500},
    "SCS": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 200000},
    "OSQP": {"eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 200000, "polish": True},
}


@dataclass(frozen=True)
class PassResult:
    """One solve: ``G`` (n, 3) with ``G^{n-1} = 0`` and ``U`` (n, 3) in N, the outcome and the
    solver's statistics (objective in N², solve time in s)."""

    g: FloatArray
    u: FloatArray
    ok: bool
    accurate: bool
    status: str
    objective: float
    solve_time: float
    iterations: int


def failed_pass(n: int, status: str, solve_time: float = 0.0) -> PassResult:
    """The :class:`PassResult` of a solve that failed with ``status``."""
    nan = np.full((n, 3), np.nan)
    return PassResult(nan, nan, False, False, status, math.nan, solve_time, 0)


class Program(Protocol):
    """A backend's program for one structure."""

    def solve(self, sys: System, lam_w: FloatArray, mu_w: FloatArray) -> PassResult: ...


def check_solver(solver: str, penalty: str) -> str:
    """The solver's CVXPY name (upper case), checked against the penalty and the installation.

    Raises
    ------
    ValueError
        An unknown or uninstalled solver (the message lists the installed ones), or one that
        cannot solve the penalty's program.
    """
    name = solver.upper()
    if name != "CLARABEL":  # Clarabel: a dependency of CVXPY and the direct backend's solver
        import cvxpy as cp

        installed = sorted(cp.installed_solvers())
        if name not in installed:
            raise ValueError(
                f"solver {solver!r} is unknown or not installed; installed: {installed}"
            )
        if name not in SOLVERS[penalty]:
            usable = [s for s in SOLVERS[penalty] if s in installed]
            raise ValueError(
                f"solver {name!r} cannot solve the penalty={penalty!r} program; use one of {usable}"
            )
    return name


def check_clarabel_settings(solver_options: Mapping[str, Any]) -> None:
    """``ValueError`` for a name that is not a Clarabel setting (the direct backend)."""
    if not solver_options:
        return
    import clarabel

    settings = clarabel.DefaultSettings()
    for key in solver_options:
        if not hasattr(settings, key):
            raise ValueError(f"unknown Clarabel setting {key!r} in solver_options")


def make_program(structure: Structure, options: Mapping[str, Any], data: str) -> Program:
    """The program for ``structure`` of the convex method's ``options`` (``backend``,
    ``penalty``, ``solver``, ``solver_options``); ``data`` is the CVXPY program's mode
    (:class:`CvxpyProgram`)."""
    if options["backend"] == "clarabel":
        return ClarabelProgram(structure, options["penalty"], options["solver_options"])
    return CvxpyProgram(
        structure, options["penalty"], options["solver"], options["solver_options"], data
    )


def solve_unit(
    program: Program, unit: System, lam: FloatArray, mu: FloatArray, scale: float
) -> PassResult:
    """One pass on the unit system (:meth:`~.system.System.unit`) with the weights ``lam``,
    ``mu`` in N; the results back in N."""
    res = program.solve(unit, lam / scale, mu / scale)
    return PassResult(
        res.g * scale,
        res.u * scale,
        res.ok,
        res.accurate,
        res.status,
        res.objective * scale * scale,
        res.solve_time,
        res.iterations,
    )


def jump_linear(n: int) -> tuple[np.ndarray, np.ndarray, FloatArray]:
    """Triplets of ``D`` (3n × 3(n-1)): ``d_i = G^{i-1} - G^i`` (row ``3i + a``) without the
    constant ``G^{-1} = -W``."""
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
# Backend 1: the CVXPY formulation
# --------------------------------------------------------------------------------------
class CvxpyProgram:
    """The program written in CVXPY for one rod structure.

    ``data="parameters"``: every datum is a ``cp.Parameter`` (DPP): the problem is
    canonicalised once and re-solved for new rods.  ``data="constants"``: only the penalty
    weights are parameters (the reweighted passes of one rod re-use the canonicalisation; a
    new rod rebuilds the problem) — the DPP compile with SOC terms grows as n² (DESIGN §7).
    """

    def __init__(
        self,
        structure: Structure,
        penalty: str,
        solver: str,
        solver_options: Mapping[str, Any],
        data: str = "parameters",
    ) -> None:
        self.structure = structure
        self.n, self.non_axial = structure
        self.penalty, self.solver = penalty, solver
        self.options = {**DEFAULT_SOLVER_OPTIONS.get(solver, {}), **dict(solver_options)}
        self.data = data
        self._problem: Any = None
        self._params: dict[str, Any] = {}
        self._vars: dict[str, Any] = {}
        self._sys: System | None = None
        if data == "parameters":
            self._build(None)

    def _build(self, sys: System | None) -> None:
        import cvxpy as cp

        n = self.n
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
        if self.non_axial:
            idx = list(self.non_axial)
            t_ax = datum("t_ax", (len(idx), 3))
            cons.append(cp.sum(cp.multiply(t_ax, u[idx, :]), axis=1) == 0)
        if self.penalty == "group":
            pen = lam_w @ cp.norm(jumps, 2, axis=1) + mu_w @ cp.norm(u, 2, axis=1)
        else:
            pen = lam_w @ cp.sum(cp.abs(jumps), axis=1) + mu_w @ cp.sum(cp.abs(u), axis=1)
        self._problem = cp.Problem(cp.Minimize(cp.sum_squares(res) + pen), cons)

    def _load(self, sys: System, lam_w: FloatArray, mu_w: FloatArray) -> None:
        """Set the data of ``sys`` (or rebuild for it, ``data="constants"``) and the weights."""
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

    def solve(self, sys: System, lam_w: FloatArray, mu_w: FloatArray) -> PassResult:
        """One solve of ``sys`` with the weights ``lam_w``, ``mu_w`` (n,)."""
        import cvxpy as cp

        self._load(sys, lam_w, mu_w)
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # "inaccurate" is reported by the status
                self._problem.solve(solver=self.solver, warm_start=True, **self.options)
        except cp.error.SolverError as exc:
            return failed_pass(self.n, f"solver_error: {exc}", time.perf_counter() - t0)
        except (ValueError, TypeError, ArithmeticError) as exc:
            return failed_pass(
                self.n, f"solver_error: {type(exc).__name__}: {exc}", time.perf_counter() - t0
            )
        elapsed = time.perf_counter() - t0
        status = str(self._problem.status)
        stats = self._problem.solver_stats
        g_val = self._vars["G"].value
        if status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or g_val is None:
            return failed_pass(self.n, status, elapsed)
        g = np.zeros((self.n, 3))
        g[:-1] = g_val
        return PassResult(
            g,
            # C order, as the Clarabel backend's (one compiled specialisation downstream).
            np.ascontiguousarray(self._vars["U"].value, dtype=np.float64),
            True,
            status == cp.OPTIMAL,
            status,
            float(self._problem.value),
            float(stats.solve_time) if stats.solve_time is not None else elapsed,
            int(stats.num_iters or 0),
        )


def _cvxpy_data(sys: System, non_axial: tuple[int, ...]) -> dict[str, Any]:
    t = sys.t
    return {
        "tp1": t[:, [1, 2, 0]],
        "tp2": t[:, [2, 0, 1]],
        "beta": sys.beta,
        "minus_w": -sys.W[None],
        "t_ax": t[list(non_axial)] if non_axial else np.zeros((0, 3)),
    }


# --------------------------------------------------------------------------------------
# Backend 2: the same program in Clarabel's conic form
# --------------------------------------------------------------------------------------
@dataclass
class _Assembly:
    """Triplets of Clarabel's ``A`` as they are added (a value array, or the name of values
    refilled per rod) and the cones of its rows."""

    rows: list[np.ndarray] = field(default_factory=list)
    cols: list[np.ndarray] = field(default_factory=list)
    vals: list[FloatArray | str] = field(default_factory=list)
    cones: list[Any] = field(default_factory=list)
    n_rows: int = 0

    def add(self, rows: np.ndarray, cols: np.ndarray, vals: FloatArray | str) -> None:
        self.rows.append(rows)
        self.cols.append(cols)
        self.vals.append(vals)


@dataclass(frozen=True)
class _Layout:
    """Where a penalty's cones put the per-rod data: rows of ``b`` for the jumps' constant
    ``d0`` and for ``beta``, the slices of ``q`` for the weights (with their repeat), and the
    number of variables."""

    d0_rows: np.ndarray
    beta_rows: np.ndarray
    q_slices: tuple[tuple[slice, int], tuple[slice, int]]
    n_x: int


def _zero_cone(asm: _Assembly, non_axial: np.ndarray, off_r: int) -> None:
    """``t^i·r_i = -t^i·beta_i`` on the no-axial-couple pieces (``t^i·U_i = 0``)."""
    import clarabel

    na = non_axial
    asm.add(
        np.repeat(np.arange(na.size), 3),
        (off_r + 3 * na[:, None] + np.arange(3)[None]).ravel(),
        "tangents",
    )
    if na.size:
        asm.cones.append(clarabel.ZeroConeT(int(na.size)))
    asm.n_rows += int(na.size)


def _penalty_cones(
    asm: _Assembly, penalty: str, n: int, mr: np.ndarray, mc: np.ndarray, off_r: int
) -> _Layout:
    """The cones of the penalty's epigraphs.

    ``"group"``: second-order cones ``[td_i; d_i]`` and ``[tu_i; U_i]`` (``U = r - M_G G +
    beta``); ``"l1"``: one non-negative cone ``vd ± d >= 0``, ``vu ± U >= 0``.  ``mr``, ``mc``:
    the rows and columns of ``M``'s entries on ``G``; ``off_r``: the first column of ``r``.
    """
    import clarabel

    nr = 3 * n
    off_e = off_r + nr
    ur = np.arange(nr)
    base = asm.n_rows
    jr, jc, jv = jump_linear(n)  # d = D G + d0, row 3i + a
    if penalty == "group":
        # [td_i; d_i] in SOC(4): s = b - A x with A = -[1; D_i], b = [0; d0_i].
        asm.add(base + 4 * np.arange(n), off_e + np.arange(n), -np.ones(n))
        asm.add(base + 4 * (jr // 3) + 1 + jr % 3, jc, -jv)
        d0_rows = (base + 4 * np.arange(n)[:, None] + 1 + np.arange(3)[None]).ravel()
        base += 4 * n
        # [tu_i; U_i] in SOC(4), U = r - M_G G + beta: A = [-1; M, -I], b = [0; beta].
        beta_rows = base + 4 * (ur // 3) + 1 + ur % 3
        asm.add(base + 4 * np.arange(n), off_e + n + np.arange(n), -np.ones(n))
        asm.add(beta_rows[mr], mc, "M")
        asm.add(beta_rows, off_r + ur, -np.ones(nr))
        asm.cones += [clarabel.SecondOrderConeT(4) for _ in range(2 * n)]
        asm.n_rows = base + 4 * n
        width, rep = n, 1
    else:
        vd = off_e + ur
        vu = off_e + nr + ur
        # vd - d >= 0, vd + d >= 0 (d = D G + d0).
        asm.add(base + jr, jc, jv)
        asm.add(base + ur, vd, -np.ones(nr))
        asm.add(base + nr + jr, jc, -jv)
        asm.add(base + nr + ur, vd, -np.ones(nr))
        d0_rows = np.stack([base + ur, base + nr + ur])
        base += 2 * nr
        # vu - U >= 0: A = [-M, +I_r, -I_vu], b = -beta; vu + U >= 0: A = [M, -I_r, -I_vu].
        asm.add(base + mr, mc, "-M")
        asm.add(base + ur, off_r + ur, np.ones(nr))
        asm.add(base + ur, vu, -np.ones(nr))
        asm.add(base + nr + mr, mc, "M")
        asm.add(base + nr + ur, off_r + ur, -np.ones(nr))
        asm.add(base + nr + ur, vu, -np.ones(nr))
        beta_rows = np.stack([base + ur, base + nr + ur])
        asm.cones.append(clarabel.NonnegativeConeT(4 * nr))
        asm.n_rows = base + 2 * nr
        width, rep = nr, 3
    q_slices = ((slice(off_e, off_e + width), rep), (slice(off_e + width, off_e + 2 * width), rep))
    return _Layout(d0_rows, beta_rows, q_slices, off_e + 2 * width)


def _csc_template(asm: _Assembly, n_x: int) -> tuple[Any, FloatArray, dict[str, np.ndarray]]:
    """``A`` as a CSC matrix with its constant entries, the template of ``A.data`` (CSC
    order) and where the per-rod values of each name go in it."""
    import scipy.sparse as sp

    a_rows, a_cols = np.concatenate(asm.rows), np.concatenate(asm.cols)
    ids = np.arange(1, a_rows.size + 1, dtype=np.float64)
    a = sp.csc_matrix((ids, (a_rows, a_cols)), shape=(asm.n_rows, n_x))
    if a.nnz != a_rows.size:
        raise RuntimeError("duplicate entries in the conic assembly")
    perm = a.data.astype(np.int64) - 1
    where = np.empty_like(perm)
    where[perm] = np.arange(perm.size)
    template = np.zeros(perm.size)
    slots: dict[str, np.ndarray] = {}
    start = 0
    for v, r in zip(asm.vals, asm.rows, strict=True):
        sl = where[start : start + r.size]
        if isinstance(v, str):
            slots[v] = sl
        else:
            template[sl] = v
        start += r.size
    a.data[:] = template
    return a, template, slots


def _clarabel_settings(solver_options: Mapping[str, Any]) -> Any:
    import clarabel

    settings = clarabel.DefaultSettings()
    settings.verbose = False
    settings.presolve_enable = False  # keeps the data-update path available
    # Iterative refinement costs ~35% of the solve time and does not change the solution at
    # the default tolerances (equilibration stays on: docs/method.md, implementation history).
    settings.iterative_refinement_enable = False
    check_clarabel_settings(solver_options)
    for key, value in dict(solver_options).items():
        setattr(settings, key, value)
    return settings


class ClarabelProgram:
    """The program assembled directly for Clarabel (``min ½xᵀPx + qᵀx, Ax + s = b, s ∈ K``).

    ``x = [G, r, e]``: the force unknowns ``G``, the rows ``r`` and the epigraph variables
    ``e`` of the penalties; the slacks are eliminated, ``U = r - M_G G + beta``, so each row
    appears once (in its couple cone) and ``P = 2I`` on ``r``: the objective is
    ``|r|² + penalty`` itself, free of the constant ``|beta|²`` that ``P = 2MᵀM`` would carry
    (the relative gap tolerance would then no longer resolve the nearly exact fits of
    noise-free data).  ``"group"``: second-order cones ``[td_i; d_i]`` and ``[tu_i; U_i]``;
    ``"l1"``: one non-negative cone ``e ± (d, U) >= 0``; the no-axial-couple pieces add
    zero-cone rows ``t^i·U_i = t^i·r_i + t^i·beta_i = 0``.  The sparsity pattern depends only
    on the structure and the penalty: a new rod only refills values into a template of
    ``A.data`` (Clarabel's data update, no new symbolic factorisation), and a reweighted pass
    of the same rod only ``q``.  Clarabel is an interior-point method: no warm start.
    """

    def __init__(
        self, structure: Structure, penalty: str, solver_options: Mapping[str, Any]
    ) -> None:
        import clarabel
        import scipy.sparse as sp

        self.structure = structure
        n, non_axial = structure
        self.n, self.penalty = n, penalty
        self._clarabel = clarabel
        self.settings = _clarabel_settings(solver_options)
        m_rows, m_cols, m_src = m_pattern(n)
        off_r = 3 * (n - 1)  # x = [G (3(n-1)), r (3n), e]
        self._n_g = off_r
        # M's entries on G (its U entries, the identity, are eliminated): rows, columns and
        # the sources of their values in [t^i]_× / 2 (n, 3, 3) flattened.
        keep = np.flatnonzero(m_cols < off_r)
        mr, mc = m_rows[keep], m_cols[keep]
        self._mg_rows, self._mg_cols, self._mg_src = mr, mc, m_src[keep]
        self._non_axial = np.asarray(non_axial, dtype=np.int64)
        asm = _Assembly()
        _zero_cone(asm, self._non_axial, off_r)
        self._layout = _penalty_cones(asm, penalty, n, mr, mc, off_r)
        self._cones = asm.cones
        self._n_x, self._n_rows = self._layout.n_x, asm.n_rows
        self._a, self._a_template, self._a_slots = _csc_template(asm, self._n_x)
        p_diag = np.zeros(self._n_x)
        p_diag[off_r : off_r + 3 * n] = 2.0
        self._p = sp.csc_matrix(sp.diags(p_diag))
        self._p.eliminate_zeros()
        self._solver: Any = None
        # The system whose A and b the solver holds, and the values of its M on G.
        self._loaded: System | None = None
        self._loaded_mg: FloatArray | None = None

    def _q(self, lam_w: FloatArray, mu_w: FloatArray) -> FloatArray:
        """``q``: the penalty weights on the epigraph variables."""
        q = np.zeros(self._n_x)
        for (sl, rep), w in zip(self._layout.q_slices, (lam_w, mu_w), strict=True):
            q[sl] = w if rep == 1 else np.repeat(w, rep)
        return q

    def _data(
        self, sys: System, lam_w: FloatArray, mu_w: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """``q``, ``A.data`` and ``b`` for one rod and one set of weights, and the values of
        ``M``'s entries on ``G``."""
        if sys.structure != self.structure:
            raise ValueError(f"rod structure {sys.structure} does not match {self.structure}")
        m = (sys.skew_t.ravel() * 0.5)[self._mg_src]
        av = self._a_template.copy()
        av[self._a_slots["M"]] = m
        if "-M" in self._a_slots:
            av[self._a_slots["-M"]] = -m
        b = np.zeros(self._n_rows)
        na = self._non_axial
        if na.size:
            av[self._a_slots["tangents"]] = sys.t[na].ravel()
            b[: na.size] = -np.einsum("ij,ij->i", sys.t[na], sys.beta[na])
        beta = sys.beta.ravel()
        lay = self._layout
        if self.penalty == "group":
            b[lay.d0_rows[:3]] = -sys.W  # d0 = (-W, 0, ..., 0): G^{-1} = -W
            b[lay.beta_rows] = beta
        else:
            b[lay.d0_rows[0, :3]] = sys.W
            b[lay.d0_rows[1, :3]] = -sys.W
            b[lay.beta_rows[0]] = -beta
            b[lay.beta_rows[1]] = beta
        return self._q(lam_w, mu_w), av, b, m

    def _run_solver(
        self, sys: System, q: FloatArray, data: tuple[FloatArray, FloatArray] | None
    ) -> Any:
        """Solve with ``q`` and, unless ``data`` is ``None`` (the system already loaded),
        ``A.data`` and ``b`` of ``sys``."""
        if self._solver is None:
            assert data is not None
            self._a.data[:] = data[0]
            self._solver = self._clarabel.DefaultSolver(
                self._p, q, self._a, data[1], self._cones, self.settings
            )
        elif data is None:
            self._solver.update(q=q)
        else:
            self._solver.update(q=q, A=data[0], b=data[1])
        self._loaded = sys
        return self._solver.solve()

    def solve(self, sys: System, lam_w: FloatArray, mu_w: FloatArray) -> PassResult:
        """One solve of ``sys`` with the weights ``lam_w``, ``mu_w`` (n,).

        The reweighted passes of one system (the same object) change only ``q``: ``A`` and
        ``b`` are then left in the solver (measured: the same iterates).
        """
        data: tuple[FloatArray, FloatArray] | None = None
        if self._solver is not None and sys is self._loaded and self._loaded_mg is not None:
            q, m = self._q(lam_w, mu_w), self._loaded_mg
        else:
            q, av, b, m = self._data(sys, lam_w, mu_w)
            data = (av, b)
        t0 = time.perf_counter()
        try:
            sol = self._run_solver(sys, q, data)
        except Exception as exc:  # Clarabel raises a plain Exception on bad data
            self._solver, self._loaded, self._loaded_mg = None, None, None
            return failed_pass(
                self.n, f"solver_error: {type(exc).__name__}: {exc}", time.perf_counter() - t0
            )
        self._loaded_mg = m
        elapsed = time.perf_counter() - t0
        status = str(sol.status)
        accurate = status == "Solved"
        if not (accurate or status == "AlmostSolved"):
            self._solver, self._loaded, self._loaded_mg = None, None, None
            return failed_pass(self.n, status, elapsed)
        x = np.asarray(sol.x)
        n, n_g = self.n, self._n_g
        g = np.zeros((n, 3))
        g[:-1] = x[:n_g].reshape(n - 1, 3)
        # U = r - M_G G + beta (M's entries on G, as a bincount: no sparse matrix).
        mz = np.bincount(self._mg_rows, weights=m * x[self._mg_cols], minlength=3 * n)
        u = (x[n_g : n_g + 3 * n] - mz + sys.beta.ravel()).reshape(n, 3)
        return PassResult(
            g, u, True, accurate, status, float(sol.obj_val), elapsed, int(sol.iterations)
        )
