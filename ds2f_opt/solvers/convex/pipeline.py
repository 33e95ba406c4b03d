"""The convex method's pipeline on one problem: smoothing, twist stages, program, refit.

1. Input (:func:`ds2f_opt.problem.smooth_input`, options ``smooth``, ``smooth_weight``): with
   ``noise=σ`` the nodes are smoothed by the bending fit (clamp nodes held); ``problem.noise``
   is kept, since the noise rule (:mod:`.noise`) is made for smoothed nodes with the raw σ.
2. Positions only, on clean data (the windows' noise level below ``CLEAN_DATA`` of the force
   scale): the first twist stage starts at the twist of the svd method's exact twist solve
   (:func:`initial_twist`); otherwise at zero twist.  Two stages: each solves the program
   with the couples at the previous stage's twist and ends with the twist refit on its
   support.
3. The program (:mod:`.backends`) with uniform weights, then ``reweight`` passes with
   ``λ_i = λ ε / (|ΔG_i| + ε)`` (the same for the slacks, ``ε = max(3σ, 10⁻³ F)``), solved in
   units of the force scale ``F``; a pass that keeps the support ends the reweighting.  In
   a stream, on clean data, a frame first solves with the weights of the previous frame's
   last pass, which ends the reweighting when it keeps that frame's support
   (:func:`convex_support`).
4. Support: pieces whose jump or slack exceeds ``max(support_tol · F, σ)``, and the clamps.
5. ``refit`` (:mod:`.refit`): unpenalised least squares on the support, positions only jointly
   with the twist; ``cleanup`` (:mod:`.cleanup`) first (positions only on clean data also
   before one-piece runs are merged away for the twist refit).
6. :func:`~ds2f_opt.sections.build_estimate`: contacts from the jumps between runs,
   points or couples (``position=``), diagnostics.  A failed or inaccurate solve gives
   ``success=False`` with the solver's status, never an exception; a data noise level above
   ``MAX_DATA_SIGMA`` of the force scale is flagged ``inaccurate``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ... import registry
from ..._jit import kernel, readonly
from ...problem import Problem, smooth_input
from ...registry import Options
from ...results import Estimate, Status, StatusCode
from ...rod import FloatArray
from ...sections import Run, build_estimate, rounding_force
from .backends import PassResult, Program, failed_pass, make_program, solve_unit
from .cleanup import cleanup
from .noise import MAX_DATA_SIGMA, noise_level, penalties, window_sigma
from .refit import RunFitter, merge_short_runs, twist_refit, undisturbed_runs
from .system import Structure, System

if TYPE_CHECKING:
    from ..twist import JointModel

__all__ = [
    "CLEAN_DATA",
    "CLEAN_WINDOW",
    "ProgramCache",
    "Programs",
    "Settled",
    "convex_support",
    "initial_twist",
    "run",
    "solve",
]

#: Windows whose exact fit residual is within this factor of the lower quartile give the
#: initial twist when the svd method's twist solve fails (positions only).
CLEAN_WINDOW = 10.0
#: Clean data: the zero-twist data noise (windows with one twist moment each) below this
#: fraction of the force scale (noise-free input).  Then the first stage starts at the svd
#: method's twist, and the clean-up runs before the twist refit too.
CLEAN_DATA = 1e-4
#: Twist stages of program + twist refit, positions only.
TWIST_STAGES = 2
#: A stream's warm pass ends the reweighting only when its support is clear-cut: every
#: jump or slack of a support piece (clamps aside) at least this many times the support
#: threshold, every other at most its inverse (:func:`convex_support`).  On clean frames the
#: supports' jumps are 1e4-1e5 thresholds and the others below 0.16 (docs/method.md).
WARM_MARGIN = 4.0
#: ... and when no support piece's force acts within this fraction of the piece's length
#: from a node it shares with an undisturbed piece (:func:`_at_a_node`).
NODE_TOL = 1e-4

#: ``programs(structure)``: the (cached) program of a system structure.
Programs = Callable[[Structure], Program]


class ProgramCache:
    """The programs of one set of options, one per structure, built on first use.

    Parameters
    ----------
    options : Options
        The convex method's options (``backend``, ``penalty``, ``solver``,
        ``solver_options``).
    dpp_max_n : int
        The CVXPY backend's programs for ``n <= dpp_max_n`` take every datum as a
        ``cp.Parameter`` (``data="parameters"``), larger ones constants
        (:class:`~.backends.CvxpyProgram`).
    """

    def __init__(self, options: Options, dpp_max_n: int = 0) -> None:
        self.options = options
        self.dpp_max_n = dpp_max_n
        self._programs: dict[Structure, Program] = {}

    def __call__(self, structure: Structure) -> Program:
        program = self._programs.get(structure)
        if program is None:
            data = "parameters" if structure[0] <= self.dpp_max_n else "constants"
            program = self._programs[structure] = make_program(structure, self.options, data)
        return program

    def __len__(self) -> int:
        return len(self._programs)


def initial_twist(problem: Problem, jm: JointModel) -> FloatArray:
    """Twist angles (rad, (n-1,)) for the first positions-only stage.

    The svd method's exact twist solve (window fits, then all undisturbed runs jointly,
    :mod:`ds2f_opt.solvers.twist`; its defaults, on these nodes) when it succeeds; otherwise
    :func:`_window_twist`.  A large twist (a 3D load between two clamps, up to 2.5 rad in the
    dangling scene) makes the zero-twist couples miss by far more than exact data allow; these
    angles do not.
    """
    n = problem.n
    if n < 5:
        return np.zeros(n - 1)
    est = registry.get("svd").run(problem, smooth="none")
    if est.success and est.twist_angles is not None:
        return np.array(est.twist_angles, dtype=np.float64)
    return _window_twist(problem, jm)


def _window_twist(problem: Problem, jm: JointModel) -> FloatArray:
    """Twist angles (rad, (n-1,)) from the exact three-piece window fits
    (:func:`ds2f_opt.solvers.twist.exact_window_fit`).

    The windows that fit (residual within ``CLEAN_WINDOW`` times the lower quartile) give the
    twist moment ``k_j ψ_j`` of their two inner joints, averaged per joint; joints without a
    clean window take the moment interpolated along the rod (it changes only at couples).
    """
    from ..twist import exact_window_fit

    n = problem.n
    fit = exact_window_fit(problem, 3, jm=jm)
    res = np.where(np.isfinite(fit.residuals), fit.residuals, np.inf)
    finite = res[np.isfinite(res)]
    if finite.size == 0:
        return np.zeros(n - 1)
    clean = res <= CLEAN_WINDOW * float(np.percentile(finite, 25)) + 1e-300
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


@dataclass(frozen=True)
class Settled:
    """A reweighting that ended on a pass keeping the previous pass's support: that pass's
    jump and slack norms ``|ΔG_i|``, ``|U_i|`` in units of the force scale ((n,) each) and
    the support ((n,) bool) — what a stream's next frame starts from (:func:`run`)."""

    jumps: FloatArray
    slacks: FloatArray
    mask: np.ndarray


def convex_support(
    sys: System,
    o: Options,
    program: Program,
    sigma: float,
    clamps: np.ndarray,
    diag: dict[str, Any],
    warm: Settled | None = None,
) -> tuple[PassResult, np.ndarray, Settled | None]:
    """Solve and reweight (module docstring, steps 3-4).

    ``warm`` (a stream's previous frame, with ``refit`` and ``reweight > 0``): one pass with
    the weights of that frame's last pass first; when it keeps that frame's support, the
    support is clear-cut (:data:`WARM_MARGIN`) and no force of it acts at a node next to
    an undisturbed piece (:func:`_at_a_node`), it is the frame's last pass
    (``diag["warm_start"]``), otherwise the passes run from uniform weights as without
    ``warm`` (``diag["warm_start_rejected"]``).

    Returns
    -------
    res : PassResult
        The last pass.
    mask : ndarray of bool, shape (n,)
        The support.
    settled : Settled or None
        The last pass, when it kept the previous pass's support (else ``None``).

    Adds the penalties and the solver's statistics (all passes) to ``diag``.
    """
    n = sys.n
    lam, mu, base_l, base_m = penalties(n, sigma, clamps, alpha=o.alpha, lam=o.lam, mu=o.mu)
    diag.update(lam=lam, mu=mu)
    scale = sys.force_scale
    eps = max(3.0 * sigma, 1e-3 * scale)
    unit = sys.unit()  # one object: the backends re-use its data across passes
    thr = max(o.support_tol * scale, sigma)

    t = readonly(sys.t)
    no_support = np.zeros(0, dtype=bool)

    def solve_pass(
        lam_w: FloatArray, mu_w: FloatArray, previous: np.ndarray = no_support
    ) -> tuple[PassResult, FloatArray, FloatArray, np.ndarray, bool]:
        """One pass: its result, the jumps' and slacks' norms (N, (n,) each), the support and
        whether it is a warm pass that ends the reweighting (keeping the support
        ``previous``, :func:`_pass_support`)."""
        res = solve_unit(program, unit, lam_w, mu_w, scale)
        diag["solve_time_s"] = diag.get("solve_time_s", 0.0) + res.solve_time
        diag["iterations"] = diag.get("iterations", 0) + res.iterations
        diag["passes"] = diag.get("passes", 0) + 1
        diag["solver_status"] = res.status
        if not res.ok:
            nan = np.full(n, np.nan)
            return res, nan, nan, np.ones(n, dtype=bool), False
        d, h, mask, kept = _pass_support(res.g, res.u, sys.W, thr, clamps, t, previous)
        return res, d, h, mask, kept

    def done(
        res: PassResult, mask: np.ndarray, settled: Settled | None
    ) -> tuple[PassResult, np.ndarray, Settled | None]:
        diag["objective"] = res.objective
        diag["support_convex"] = int(mask.sum())
        return res, mask, settled

    if warm is not None and warm.mask.shape == (n,) and o.refit and o.reweight > 0:
        lam_w, mu_w = _reweights(base_l, base_m, warm.jumps, warm.slacks, scale, eps)
        res, d, h, mask, kept = solve_pass(lam_w, mu_w, warm.mask)
        if kept:
            diag["warm_start"] = True
            return done(res, mask, Settled(d / scale, h / scale, mask))
        diag["warm_start_rejected"] = True
    lam_w, mu_w = base_l, base_m
    res = failed_pass(n, "not run")
    previous: np.ndarray | None = None
    mask = clamps.copy()
    settled: Settled | None = None
    for k in range(o.reweight + 1):
        res, d, h, mask, _ = solve_pass(lam_w, mu_w)
        if not res.ok:
            return res, mask, None
        # A reweighted pass that kept the support: further passes only shrink the bias,
        # which the refit removes anyway.
        if previous is not None and (mask == previous).all():
            settled = Settled(d / scale, h / scale, mask)
            if o.refit:
                break
        previous = mask
        if k < o.reweight:
            lam_w, mu_w = _reweights(base_l, base_m, d, h, 1.0, eps)
    return done(res, mask, settled)


@kernel
def _pass_support(
    g: FloatArray,
    u: FloatArray,
    w: FloatArray,
    thr: float,
    clamps: np.ndarray,
    t: FloatArray,
    previous: np.ndarray,
) -> tuple[FloatArray, FloatArray, np.ndarray, bool]:
    """A pass's jump norms ``|ΔG_i|`` (``ΔG_i = G^{i-1} - G^i``, ``G^{-1} = -W``) and slack
    norms ``|U_i|`` (N, (n,) each), its support (the pieces where either exceeds ``thr``,
    and the clamps; (n,) bool) and whether it is a stream's warm pass that ends the
    reweighting (:func:`convex_support`): it keeps the support ``previous`` ((n,) bool; empty:
    no warm pass), the support is clear-cut (:func:`_clear_cut`) and none of its forces acts
    at a node next to an undisturbed piece (:func:`_at_a_node`; ``t`` the tangents)."""
    n = g.shape[0]
    jumps = np.empty((n, 3))
    d = np.empty(n)
    h = np.empty(n)
    mask = np.empty(n, dtype=np.bool_)
    for i in range(n):
        for a in range(3):
            before = -w[a] if i == 0 else g[i - 1, a]
            jumps[i, a] = before - g[i, a]
        j0, j1, j2 = jumps[i, 0], jumps[i, 1], jumps[i, 2]
        d[i] = math.sqrt(j0 * j0 + j1 * j1 + j2 * j2)
        u0, u1, u2 = u[i, 0], u[i, 1], u[i, 2]
        h[i] = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
        mask[i] = d[i] > thr or h[i] > thr or clamps[i]
    kept = previous.size == n
    for i in range(previous.size):
        if mask[i] != previous[i]:
            kept = False
            break
    if kept:
        kept = _clear_cut(d, h, mask, clamps, thr) and not _at_a_node(t, jumps, u, mask, clamps)
    return d, h, mask, kept


@kernel
def _reweights(
    base_l: FloatArray, base_m: FloatArray, d: FloatArray, h: FloatArray, unit: float, eps: float
) -> tuple[FloatArray, FloatArray]:
    """The reweighted pass's weights ``λ_i ε / (|ΔG_i| + ε)`` and ``μ_i ε / (|U_i| + ε)`` (N,
    (n,) each) from the base weights and a pass's jumps and slacks ``d``, ``h`` (``unit`` N
    each)."""
    n = d.size
    lam = np.empty(n)
    mu = np.empty(n)
    for i in range(n):
        lam[i] = base_l[i] * eps / (d[i] * unit + eps)
        mu[i] = base_m[i] * eps / (h[i] * unit + eps)
    return lam, mu


@kernel
def _clear_cut(
    d: FloatArray, h: FloatArray, mask: np.ndarray, clamps: np.ndarray, thr: float
) -> bool:
    """Whether the support of a pass is :data:`WARM_MARGIN` clear of the threshold ``thr``:
    jumps and slacks ``d``, ``h`` (N, (n,)); the clamp pieces do not count (a NaN is not
    clear)."""
    on_min = WARM_MARGIN * thr
    off_max = thr / WARM_MARGIN
    for i in range(d.size):
        v = math.nan if math.isnan(d[i]) or math.isnan(h[i]) else max(d[i], h[i])
        if mask[i]:
            if not clamps[i] and not v >= on_min:
                return False
        elif not v <= off_max:
            return False
    return True


@kernel
def _at_a_node(
    t: FloatArray, jumps: FloatArray, slacks: FloatArray, mask: np.ndarray, clamps: np.ndarray
) -> bool:
    """Whether a support piece's force acts at a node it shares with an undisturbed piece
    (within :data:`NODE_TOL` of the piece's length; the clamp pieces aside).  ``t``: the
    tangents, ``jumps``, ``slacks``: a pass's ``ΔG_i`` and ``U_i`` (N), (n, 3) each.

    A force ``f`` at the fraction ``φ`` of piece ``i`` is the jump ``ΔG_i = f`` with the
    slack ``U_i = (φ - ½) t^i × f`` in the rows.  At a node it fits the pieces on both sides
    exactly (and any split of it), so with the neighbour undisturbed the one-shot passes
    choose between the two by rounding, and a stream's warm start must not decide for them.
    (A node inside a disturbed section is not such a choice: the support keeps both pieces.)
    A neighbour beyond a rod end counts as disturbed (no piece to move the force to).
    """
    n = mask.size
    edge = 0.5 - NODE_TOL
    for i in range(n):
        if not mask[i] or clamps[i]:
            continue
        c0 = t[i, 1] * jumps[i, 2] - t[i, 2] * jumps[i, 1]
        c1 = t[i, 2] * jumps[i, 0] - t[i, 0] * jumps[i, 2]
        c2 = t[i, 0] * jumps[i, 1] - t[i, 1] * jumps[i, 0]
        cc = (c0 * c0 + c2 * c2) + c1 * c1
        if not cc > 0.0:
            continue
        phi = ((slacks[i, 0] * c0 + slacks[i, 2] * c2) + slacks[i, 1] * c1) / cc
        if phi >= edge and i + 1 < n and not mask[i + 1]:
            return True
        if phi <= -edge and i > 0 and not mask[i - 1]:
            return True
    return False


@dataclass(frozen=True)
class _Stage:
    """What a stage found: the runs with their forces, the support, the couples of the rows
    and (positions only) the twist angles (rad), the next stage's start."""

    runs: list[Run]
    mask: np.ndarray
    couples: FloatArray
    twist_angles: FloatArray | None


def _count_drops(diag: dict[str, Any], drops: int) -> None:
    diag["cleanup_drops"] = diag.get("cleanup_drops", 0) + drops


def _refit_stage(
    sys: System,
    o: Options,
    mask: np.ndarray,
    sigma: float,
    clamps: np.ndarray,
    diag: dict[str, Any],
) -> _Stage:
    """Clean-up and unpenalised refit on the program's support (module docstring, step 5)."""
    exact = o.twist_method == "exact"
    b_fit, psi_fit = sys.b, sys.psi0
    tdir = sys.twist_dir if sys.positions_only else None
    if sys.positions_only:
        if o.cleanup and sigma < CLEAN_DATA * sys.force_scale:
            # Clean data: clean the lasso's support up before one-piece runs are merged away.
            mask, drops = cleanup(mask, RunFitter(sys, sys.b, tdir), sigma, clamps)
            _count_drops(diag, drops)
        mask = merge_short_runs(mask)
        tf = twist_refit(sys, mask, sys.psi0, exact)
        b_fit, psi_fit = tf.b, tf.angles
    fitter = RunFitter(sys, b_fit, tdir)
    if o.cleanup:
        mask, drops = cleanup(mask, fitter, sigma, clamps)
        _count_drops(diag, drops)
    else:
        mask = merge_short_runs(mask)
    pairs = undisturbed_runs(mask)
    if not sys.positions_only:
        forces = [fitter.exact(k, l)[:3] for k, l in pairs]
        return _Stage(_runs(pairs, forces), mask, sys.couples0, None)
    tf = twist_refit(sys, mask, psi_fit if exact else sys.psi0, exact)
    diag["twist_iterations"] = tf.iterations
    diag["twist_converged"] = tf.converged
    return _Stage(_runs(pairs, tf.forces), mask, tf.couples, tf.angles)


def _runs(pairs: list[tuple[int, int]], forces: list[FloatArray]) -> list[Run]:
    return [
        Run(k, l, np.asarray(f, dtype=np.float64)) for (k, l), f in zip(pairs, forces, strict=True)
    ]


def _plain_stage(sys: System, res: PassResult, mask: np.ndarray) -> _Stage:
    """Runs of the program's support with the program's own forces (no refit): the mean
    ``G`` of an interior run, the boundary values at the ends."""
    n = sys.n
    pairs = undisturbed_runs(mask)
    forces = [
        -sys.W if k == 0 else (np.zeros(3) if l == n - 1 else res.g[k : l + 1].mean(axis=0))
        for k, l in pairs
    ]
    angles = sys.psi0 if sys.positions_only else None
    return _Stage(_runs(pairs, forces), mask, sys.couples0, angles)


def _first_twist(problem: Problem, axial_couples: str) -> FloatArray | None:
    """The first stage's twist angles (positions only): :func:`initial_twist` on clean data,
    else ``None`` (zero twist: window fits of noisy shapes give wild angles)."""
    zero = System.from_problem(problem, axial_couples)
    if window_sigma(zero) < CLEAN_DATA * zero.force_scale:
        assert zero.jm is not None
        return initial_twist(problem, zero.jm)
    return None


def _status(
    problem: Problem, sys: System, res: PassResult, sigma: float, source: str, solver: str
) -> Status | None:
    """``inaccurate`` for an inaccurate last pass or a data noise level above
    ``MAX_DATA_SIGMA`` of the force scale; else ``None`` (the default status)."""
    if not res.accurate:
        return Status(StatusCode.INACCURATE, f"{solver}: {res.status}")
    # (rounding_force only when σ exceeds MAX_DATA_SIGMA of the force scale already)
    if (
        source == "data"
        and sigma > MAX_DATA_SIGMA * sys.force_scale
        and sigma > MAX_DATA_SIGMA * max(sys.force_scale, rounding_force(problem))
    ):
        return Status(
            StatusCode.INACCURATE,
            f"the noise level estimated from the data is {sigma / sys.force_scale:.2g} of the "
            "force scale: most windows are disturbed or the shape is noisy (pass noise=)",
        )
    return None


def run(
    problem: Problem,
    programs: Programs,
    started: float | None = None,
    warm: dict[int, Settled] | None = None,
) -> Estimate:
    """The whole method on one problem (module docstring).

    Parameters
    ----------
    problem : Problem
        With the convex method's options (``problem.options``).
    programs : callable
        ``programs(structure)``: the (cached) program of a system structure
        (:class:`ProgramCache`).
    started : float, optional
        A ``time.perf_counter()`` value: ``diagnostics["time_s"]`` is then the time since.
    warm : dict, optional
        A stream's record of its previous frame: the :class:`Settled` reweighting of each
        twist stage, read as :func:`convex_support`'s ``warm`` and updated in place.  Only
        on clean data (the noise level ``σ`` below ``CLEAN_DATA`` of the force scale): a
        stage on noisy data, or whose reweighting did not settle, is removed.  ``None``:
        every pass from uniform weights (one estimate).
    """
    o = problem.options
    problem, smoother, smooth_s = smooth_input(problem, o.smooth, o.smooth_weight)
    diag: dict[str, Any] = {"backend": o.backend, "solver": o.solver, "penalty": o.penalty}
    if smoother != "none":
        diag.update(smooth=smoother, smooth_time_s=smooth_s)
    n = problem.n
    clamps = np.zeros(n, dtype=bool)
    clamps[list(problem.clamps)] = True
    positions_only = problem.twist == "solve"
    psi = _first_twist(problem, o.axial_couples) if positions_only else None
    for k in range(TWIST_STAGES if positions_only else 1):
        sys = System.from_problem(problem, o.axial_couples, psi0=psi)
        sigma, source = noise_level(problem, sys, o.torque_noise)
        diag.update(sigma=sigma, sigma_source=source, force_scale=sys.force_scale, stages=k + 1)
        # The warm start on clean data only: under noise the one-shot support changes from
        # frame to frame with the noise, and a warm start would keep the previous one.
        clean = sigma < CLEAN_DATA * sys.force_scale
        prev = warm.get(k) if warm is not None and clean else None
        res, mask, settled = convex_support(
            sys, o, programs(sys.structure), sigma, clamps, diag, prev
        )
        if warm is not None:
            if settled is None or not clean:
                warm.pop(k, None)
            else:
                warm[k] = settled
        if not res.ok:
            status = Status(StatusCode.SOLVER_FAILED, f"{o.solver}: {res.status}")
            if started is not None:
                diag["time_s"] = time.perf_counter() - started
            return build_estimate(problem, [], method="convex", status=status, diagnostics=diag)
        if o.refit:
            stage = _refit_stage(sys, o, mask, sigma, clamps, diag)
        else:
            stage = _plain_stage(sys, res, mask)
        psi = stage.twist_angles
    diag["support_final"] = int(stage.mask.sum())
    est = build_estimate(
        problem,
        stage.runs,
        method="convex",
        couples=stage.couples,
        # The system's g^i when the couples are its own.
        rhs=sys.rhs if stage.couples is sys.couples0 else None,
        position=o.position,
        status=_status(problem, sys, res, sigma, source, o.solver),
        twist_angles=stage.twist_angles,
        diagnostics=diag,
    )
    # The estimate is new and owns its diagnostics dict (as in ds2f_opt.stream).
    d: dict[str, Any] = est.diagnostics  # type: ignore[assignment]
    d["conditioning"] = d.get("min_run_conditioning", math.nan)
    if started is not None:
        d["time_s"] = time.perf_counter() - started
    return est


def solve(problem: Problem) -> Estimate:
    """Estimate the contacts of ``problem`` with the sparse convex program.

    Parameters
    ----------
    problem : Problem
        From :func:`ds2f_opt.problem.make_problem` with the convex method's options
        (``noise``, ``clamps`` and ``twist`` are read from it).

    Returns
    -------
    Estimate
        ``success=False`` with the solver's status when a solve fails or is inaccurate.
    """
    return run(problem, ProgramCache(problem.options))
