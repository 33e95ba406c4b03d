"""The fitted model of ``method="fit"``: parameters, residuals and Jacobians of the shape fit.

The model (DESIGN.md section 5, ``fit``) is the static equilibrium of the discrete cable rod
(:class:`ds2f_opt.statics.StaticRod`) with the clamp pieces held at their known poses and the
parameters ``θ = (f_1, r_1, ..., f_K, r_K, ψ, s)``:

- ``f_k`` (N), a dead point force on contact piece ``p_k`` at ``x_{p_k} + r_k e^{p_k}``, each
  component bounded by ``max_force``; ``r_k`` in [0, 1] only with ``fraction="fit"``;
- ``ψ`` (rad), one roll of every clamp run after the first about its own tangent, for
  positions-only input without clamp orientations (the uniform roll of every frame is a
  symmetry of the round rod with a straight rest shape, so the first clamp keeps the
  zero-twist frame of the start shape; with a given curved rest shape the first clamp's roll
  is fitted too); bounded within π of the initial estimate's twist (``roll0``; over the
  frames of a stream, that of the cold frame that started it, the clamp reference frames
  kept from frame to frame);
- ``s``, the free pieces' length relative to their base length, only with ``lengths="fit"``;
- ``c``, the rest-curvature nuisance (option ``rest_curvature`` > 0): for each of the two
  bending components of the rest joint rotation vectors, the coefficients ``z_k`` of the
  Karhunen-Loève modes of a Gaussian process in arc length with amplitude
  ``rest_curvature`` (1/m) and correlation length ``rest_length``
  (:func:`ds2f_opt.elastic.rest_curvature_modes`), ``ω^rest_j += A ℓ_{j-1} Σ_k V_jk √Λ_k z_k``
  with a standard normal prior; and (option ``clamp_angle`` > 0) a rest kink (rad, two
  bending components) at the joint next to each clamp, the clamp's true orientation off its
  observed piece's, with a zero-mean Gaussian prior of standard deviation ``clamp_angle``.
  The priors enter the residuals as the rows ``c / prior``.

The residuals are the free nodes' misfit ``(x_k(θ) - y_k) / σ`` (and the prior rows of the
nuisance), so ``χ² = |r|²`` is the weighted (penalised) least-squares criterion.
``x(θ)`` is the forward equilibrium (collocation and
Newton), started from a first-order prediction along the previous state's parameter
sensitivity, with continuation when Newton fails (:meth:`Fitter._homotopy`: predicted steps
turning no piece by more than :data:`HOMOTOPY_ROTATION`); ``∂x/∂θ`` follows from the forward
Jacobian by the implicit function theorem, so scipy's trust-region least squares (``trf``)
gets exact derivatives.  The data are never differentiated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import NDArray
from scipy.optimize import least_squares

from ...elastic import rest_curvature_modes, rest_shape
from ...problem import Problem
from ...registry import Options
from ...rod import FloatArray, minimal_rotations, zero_twist_frames
from ...so3 import exp_so3
from ...statics import ClampPose, LoadArrays, StaticRod

__all__ = [
    "DECREMENT_TOL",
    "FORCE_PRIOR_FACTOR",
    "FORCE_TYPICAL",
    "HOMOTOPY_ROTATION",
    "HOMOTOPY_STEPS",
    "LS_TOL",
    "MAX_FORCE_FACTOR",
    "UNEQUAL_LENGTHS",
    "FitResult",
    "Fitter",
    "State",
    "base_lengths",
    "force_prior",
    "parameter_covariance",
    "placement_prior",
    "point_loads",
    "reference_frames",
    "rest_nuisance",
    "wald_statistics",
]

#: Tolerance of the least squares (scipy's ``xtol``, ``ftol``, ``gtol``).
LS_TOL = 1e-8
#: A full fit that runs out of evaluations has converged when the χ² drop left by a
#: Gauss-Newton step from where it stopped (``rᵀ J (JᵀJ)⁻¹ Jᵀ r`` over the parameters off
#: their bounds) is below this: its parameters are within ~0.1 standard errors of the
#: linearised optimum (a creeping trust region in a flat, curved valley).
DECREMENT_TOL = 1e-2
#: Typical contact force (N): the unit of the force variables inside the least squares.
FORCE_TYPICAL = 0.1
#: Default bound of each force component: this many times ``EI / L²`` (L the rod length),
#: about ten times the force that bends a clamped rod by its own length.
MAX_FORCE_FACTOR = 1000.0
#: Default prior scale of a contact force's components (:func:`force_prior`), in ``EI / ℓ²``.
FORCE_PRIOR_FACTOR = 50.0
#: Free pieces whose smoothed lengths differ from their mean by more than this fraction are
#: rejected with ``lengths="fit"`` or ``"uniform"`` (one shared length cannot describe them).
UNEQUAL_LENGTHS = 0.25
#: Largest rotation (rad) of a piece in one predicted continuation step of the forward solve
#: (:meth:`Fitter._homotopy`).
HOMOTOPY_ROTATION = 0.4
#: Most continuation steps of one forward solve.
HOMOTOPY_STEPS = 40
#: Largest ``m · n · k`` of one matrix product in :func:`_product`: OpenBLAS runs larger
#: products on several threads, whose hand-over and spinning cost far more than such a
#: product on a loaded machine (measured ~16 ms against 36 µs for (99, 93) @ (93, 66)).
PRODUCT_BLOCK = 1 << 18


def force_prior(problem: Problem) -> float:
    """Default prior scale ``F0`` (N) of a contact force component (:meth:`Fitter.
    log_evidence`): :data:`FORCE_PRIOR_FACTOR` ``EI / ℓ²``, ``ℓ`` the length of the free
    pieces between the outermost clamp pieces (the whole wire with one clamp).  Between two
    clamps it deflects the middle of the span by about a quarter of its length (linear beam
    theory, ``δ = F ℓ³ / (192 EI)``): a contact that visibly deforms the wire."""
    lengths = problem.rod.lengths
    first, last = min(problem.clamps), max(problem.clamps)
    span = float(lengths[first + 1 : last].sum())
    if not span > 0:
        span = float(lengths.sum())
    return FORCE_PRIOR_FACTOR * problem.material.bend_stiffness / span**2


def placement_prior(placements: int, k: int) -> float:
    """``-2 ln`` of the prior of one set of ``k`` contact pieces among ``placements``
    candidate pieces, all sets equally likely: ``2 ln C(P, K)`` (``P`` at least ``k``)."""
    p = max(int(placements), k)
    return 2.0 * (math.lgamma(p + 1) - math.lgamma(k + 1) - math.lgamma(p - k + 1))


@dataclass
class State:
    """A forward equilibrium of the model: frames, run forces, loads and its parameters."""

    frames: FloatArray
    run_forces: FloatArray
    loads: LoadArrays
    rod: StaticRod
    rolls: FloatArray
    scale: float
    rest: FloatArray | None = None  # rest-nuisance coefficients of this state
    solver: Any = None  # factorised forward Jacobian at this state, once computed
    params: FloatArray | None = None  # fit parameters of this state ...
    pieces: tuple[int, ...] | None = None  # ... for these contact pieces
    dz_dp: FloatArray | None = None  # sensitivity of the Newton unknowns to the parameters
    node_jac: FloatArray | None = None  # ∂x/∂z of this state, once computed
    jac: FloatArray | None = None  # the fit's residual Jacobian at this state, once computed


@dataclass
class FitResult:
    """One least-squares fit of a contact set: parameters, χ², residuals and Jacobian."""

    pieces: tuple[int, ...]
    params: FloatArray
    chi2: float
    residual: FloatArray
    jac: FloatArray
    state: State
    success: bool
    nfev: int
    message: str = ""
    crit: float = math.inf
    extra: dict[str, Any] = field(default_factory=dict)


def parameter_covariance(jac: FloatArray, scale: float = 1.0) -> FloatArray:
    """``scale · (Jᵀ J)^+`` of the weighted residual Jacobian ``jac`` (m, q): the parameters'
    covariance (``scale = χ²/dof`` when σ was estimated from the data), shape (q, q)."""
    try:  # scipy's: numpy's eigh-based pinv stalls ~30 ms a call on a busy machine
        cov = scipy.linalg.pinvh(jac.T @ jac, rtol=1e-12)
    except (np.linalg.LinAlgError, ValueError):
        return np.full((jac.shape[1], jac.shape[1]), np.nan)
    return cov * max(scale, 1e-300)


def wald_statistics(forces: FloatArray, cov: FloatArray) -> FloatArray:
    """``W_k = f_kᵀ Cov(f_k)⁺ f_k`` of each contact force (k, 3), N, from the parameters'
    covariance ``cov`` (q, q), N², whose first ``3k`` rows are the forces; shape (k,).
    ``W_k`` is the linearised χ² rise without contact ``k`` (χ² with 3 degrees of freedom when
    its force is zero); ``inf`` where the covariance is not finite."""
    out = np.empty(len(forces))
    for i, f in enumerate(forces):
        block = cov[3 * i : 3 * i + 3, 3 * i : 3 * i + 3]
        try:
            out[i] = float(f @ scipy.linalg.pinvh(block, rtol=1e-12) @ f)
        except (np.linalg.LinAlgError, ValueError):
            out[i] = math.nan
    return out


def point_loads(
    n: int, pieces: tuple[int, ...], forces: FloatArray, fractions: FloatArray
) -> LoadArrays:
    """The :class:`~ds2f_opt.statics.LoadArrays` of dead point forces (k, 3), N, on
    ``pieces`` at ``fractions`` (k,) along them, for a rod of ``n`` pieces."""
    la = LoadArrays(np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)))
    for j, piece in enumerate(pieces):
        la.f[piece] += forces[j]
        la.rf[piece] += fractions[j] * forces[j]
    return la


def _block_scores(mtm: FloatArray, g: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Score statistics ``gᵀ M⁻¹ g`` and linearised parameters ``-M⁻¹ g`` of a batch of
    normal equations: ``mtm`` (B, q, q), ``g`` (B, q); a non-finite score is 0."""
    mtm = mtm + np.eye(mtm.shape[1])[None] * 1e-12 * np.trace(mtm, axis1=1, axis2=2)[:, None, None]
    try:
        sol = np.linalg.solve(mtm, g[:, :, None])[:, :, 0]
    except np.linalg.LinAlgError:
        sol = np.stack(
            [np.linalg.lstsq(mm, gg, rcond=None)[0] for mm, gg in zip(mtm, g, strict=True)]
        )
    s = np.einsum("ci,ci->c", g, sol)
    bad = ~np.isfinite(s)
    s[bad] = 0.0
    sol[bad] = 0.0
    return s, -sol


def _product(a: FloatArray, b: FloatArray) -> FloatArray:
    """``a @ b`` of (m, k) and (k, n) arrays, in column blocks of at most
    :data:`PRODUCT_BLOCK` multiply-adds each (one BLAS thread)."""
    m, k = a.shape
    cols = max(1, PRODUCT_BLOCK // max(m * k, 1))
    if b.shape[1] <= cols:
        return a @ b
    return np.hstack([a @ b[:, i : i + cols] for i in range(0, b.shape[1], cols)])


def base_lengths(problem: Problem, smoothed: FloatArray, mode: str) -> FloatArray:
    """Piece lengths of the model at length scale 1 (m), shape (n,).

    ``mode`` (option ``lengths``, resolved): ``"data"`` the rod's own lengths; ``"clamps"`` the
    clamp pieces' mean length; ``"fit"``/``"uniform"`` the smoothed free pieces' mean length.
    The clamp pieces always keep their (exact) data lengths.

    Raises
    ------
    ValueError
        ``"fit"``/``"uniform"`` with smoothed free pieces further than
        :data:`UNEQUAL_LENGTHS` from their mean.
    """
    n = problem.n
    data_len = problem.rod.lengths
    is_clamp = np.zeros(n, dtype=bool)
    is_clamp[list(problem.clamps)] = True
    if mode == "data":
        base = data_len.copy()
    elif mode == "clamps":
        base = np.full(n, float(data_len[is_clamp].mean()))
    else:
        sm_len = np.linalg.norm(np.diff(smoothed, axis=0), axis=1)
        free_mean = float(sm_len[~is_clamp].mean())
        # One shared length (and the smoother) assume near-equal pieces; strongly unequal
        # ones would bend the fitted shape wrongly and invent forces.
        spread = float(np.abs(sm_len[~is_clamp] / free_mean - 1.0).max())
        if spread > UNEQUAL_LENGTHS:
            raise ValueError(
                f"method='fit' with lengths={mode!r} needs near-equal pieces "
                f"(within {UNEQUAL_LENGTHS:.0%} of their mean), got a spread of {spread:.0%}"
                "; resample the shape (ds2f_opt.io.resample) or pass lengths='data'"
            )
        base = np.where(is_clamp, data_len, free_mean)
    base[is_clamp] = data_len[is_clamp]
    return base


def reference_frames(
    problem: Problem,
    smoothed: FloatArray,
    clamp_frames: dict[int, FloatArray] | None,
    kept: FloatArray | None = None,
) -> FloatArray:
    """Reference frames (n, 3, 3) whose clamp pieces' frames hold the model's clamps.

    The given rod frames, else the zero-twist frames of the smoothed shape; the frames of
    ``clamp_frames`` (option, checked) replace those of their clamp pieces.  Else ``kept``
    (C, 3, 3), the clamp pieces' reference frames of a previous fit of the same wire, does,
    each turned by the minimal rotation from its column 0 onto its clamp piece's tangent: a
    roll about the tangent then means the same clamp orientation as in that fit.
    """
    rod = problem.rod
    ref = rod.frames if rod.frames_given else zero_twist_frames(smoothed)
    if clamp_frames is not None:
        ref = ref.copy()
        for c, f in clamp_frames.items():
            ref[c] = f
    elif kept is not None and not rod.frames_given:
        ref = ref.copy()
        cl = list(problem.clamps)
        ref[cl] = minimal_rotations(kept[:, :, 0], rod.tangents[cl]) @ kept
    return ref


class Fitter:
    """Residuals, Jacobians and fits of the equilibrium model against one measured shape.

    Parameters
    ----------
    problem : Problem
        The measured nodes (``problem.rod``), material, gravity and clamps.
    sigma : float
        Node noise σ (m) weighting the residuals.
    smoothed : ndarray, shape (n+1, 3)
        The smoothed shape (m): Newton's start and the reference of zero twist.
    opts : Options
        The checked options (:func:`~ds2f_opt.solvers.fit.options.check_problem`) with
        ``lengths`` resolved (not ``"auto"``).
    roll0 : ndarray, optional
        Start roll of each clamp run after the first (rad); default (or of another size) zero.
    scale0 : float
        Start length scale.
    warm : FitState, optional
        A previous fit of the same wire with its equilibrium (``frames``, ``run_forces``): the
        start state is Newton at its loads from its frames instead of the contact-free
        equilibrium of the smoothed shape.  With fitted rolls and its ``reference``, the model
        keeps that fit's clamp reference frames and starts from its rolls (``roll0`` stays
        the centre of the rolls' bounds).
    reference : ndarray, shape (C, 3, 3), optional
        Clamp reference frames of a previous fit to keep with fitted rolls (default
        ``warm.reference``; :func:`reference_frames`).
    """

    def __init__(
        self,
        problem: Problem,
        sigma: float,
        smoothed: FloatArray,
        opts: Options,
        roll0: FloatArray | None = None,
        scale0: float = 1.0,
        warm: Any = None,
        reference: FloatArray | None = None,
    ) -> None:
        rod = problem.rod
        self.problem = problem
        self.n = rod.n
        self.opts = opts
        self.sigma = sigma
        self.y = rod.nodes
        self.base_lengths = base_lengths(problem, smoothed, opts.lengths)
        self.fit_scale = opts.lengths == "fit"
        # rest_curvature="auto" is chosen between models by solve(); a fitter of its own is the
        # straight-rest (or given-rest) model.
        curvature = 0.0 if opts.rest_curvature == "auto" else float(opts.rest_curvature)
        self.rest_map, self.rest_prior = rest_nuisance(
            problem, self.base_lengths, curvature, opts.rest_length, opts.clamp_angle
        )
        self.n_rest = self.rest_prior.size
        self.base_rest = None if problem.rest is None else rest_shape(problem.rest).rotations
        # Force components are bounded (a weakly determined component must not run away).
        total = float(rod.lengths.sum())
        self.max_force = (
            float(opts.max_force)
            if opts.max_force is not None
            else MAX_FORCE_FACTOR * problem.material.bend_stiffness / total**2
        )
        #: Prior scale F0 (N) of a contact force's components (:meth:`log_evidence`).
        self.force_prior = (
            float(opts.force_prior) if opts.force_prior != "auto" else force_prior(problem)
        )
        self.fit_fraction = opts.fraction == "fit"
        self.fixed_fraction = 0.5 if self.fit_fraction else float(opts.fraction)
        # Reference clamp frames: given frames, or the zero-twist frames of the smoothed shape
        # (then every clamp run after the first gets a roll parameter), or clamp_frames=.
        self.frames_known = rod.frames_given or opts.clamp_frames is not None
        # twist="zero" (the paper's literal mode): the clamps' frames are the zero-twist ones.
        fixed_roll = self.frames_known or problem.twist == "zero"
        if reference is None and warm is not None:
            reference = warm.reference
        #: A previous fit's clamp reference frames, kept (fitted rolls only), or None.
        self.kept_reference = None if fixed_roll else reference
        ref = reference_frames(problem, smoothed, opts.clamp_frames, self.kept_reference)
        self.ref_frames = ref
        self.clamp_pieces = tuple(problem.clamps)
        template = StaticRod(
            self.base_lengths,
            problem.material,
            [ClampPose(c, self.y[c], ref[c]) for c in problem.clamps],
            problem.gravity,
            rest=problem.rest,
        )
        self.template = template
        # A given curved rest shape breaks the uniform-roll symmetry: the first clamp's roll
        # against the rest shape's material frames is fitted too.
        self.roll_first = not fixed_roll and problem.rest is not None
        self.n_roll = 0 if fixed_roll else len(template.clamp_runs) - 1 + self.roll_first
        if self.roll_first and roll0 is not None and np.size(roll0) == self.n_roll - 1:
            roll0 = np.concatenate([[0.0], np.asarray(roll0, float).ravel()])
        # A start roll of another size (another clamp layout, or frames now known) is dropped.
        known = roll0 is not None and np.size(roll0) == self.n_roll
        self.roll0 = np.asarray(roll0, float) if known else np.zeros(self.n_roll)
        #: The rolls the fit starts from: a kept previous fit's, else ``roll0``.
        self.roll_start = self.roll0
        if warm is not None and self.kept_reference is not None and warm.rolls.size == self.n_roll:
            self.roll_start = np.array(warm.rolls, dtype=np.float64)
        #: ``(roll index, first, stop)``: the clamp frames ``first:stop`` (in the order of the
        #: clamp pieces) turned by each roll (clamp run ``r`` has roll ``r - 1``, or ``r`` with
        #: :attr:`roll_first`).
        self._roll_blocks: list[tuple[int, int, int]] = []
        if self.n_roll:
            k, shift = 0, 0 if self.roll_first else 1
            for r, (s, e) in enumerate(template.clamp_runs):
                if r >= shift:
                    self._roll_blocks.append((r - shift, k, k + e + 1 - s))
                k += e + 1 - s
        self.scale0 = float(scale0)
        #: The last :meth:`rod_for` call's key (rolls, scale, rest) and model.
        self._last_rod: tuple[tuple[bytes, float, bytes | None], StaticRod] | None = None
        free_nodes = np.flatnonzero(~template.fixed_nodes)
        self.free_nodes = free_nodes
        self.rows = (3 * free_nodes[:, None] + np.arange(3)[None]).ravel()
        #: Data residuals (the prior rows of the nuisance follow them).
        self.m = self.rows.size
        #: Every residual of a failed forward solve: its χ² exceeds that of any shape of the
        #: wire (no node is more than twice the wire's length from its datum), so a step into
        #: a failure is always rejected, whatever σ.
        self.failed_residual = max(1e6 / max(self.m, 1), 2.0 * total / sigma)
        self.smoothed = smoothed
        # Forward tolerance (scaled residual ~ rotation error, rad): node errors ~ tol · L stay
        # three orders below σ, between 1e-12 and 1e-8.
        self.tol = float(np.clip(1e-3 * sigma / total, 1e-12, 1e-8))
        self._cache: dict[bytes, tuple[State, bool]] = {}
        self.homotopy_steps = 0
        self.evaluations = 0
        self.newton_iterations = 0
        self.predicted = 0
        self.anchor: State | None = None
        self.last = self._warm_state(warm) if warm is not None else None
        if self.last is None:
            self.last = self._initial_state()
        self.start_state = self.last

    def _warm_state(self, warm: Any) -> State | None:
        """Newton at a previous fit's loads from its equilibrium frames (clamp pieces set to
        this model's clamp frames); ``None`` when it does not apply or converge."""
        frames, run_forces = warm.frames, warm.run_forces
        if frames is None or run_forces is None or frames.shape != (self.n, 3, 3):
            return None
        model = self.rod_for(self.roll_start, self.scale0, np.zeros(self.n_rest))
        if run_forces.shape != (model.n_inner, 3):
            return None
        la = point_loads(self.n, warm.pieces, warm.forces, np.asarray(warm.fractions))
        start = np.array(frames)
        start[list(model.clamp_pieces)] = model.clamp_frames
        out, rf, ok, it, _ = model.newton(
            la, start, np.array(run_forces), tol=self.tol, max_iter=12
        )
        self.newton_iterations += it
        if not ok:
            return None
        self.start_ok = True
        return State(out, rf, la, model, self.roll_start.copy(), self.scale0, np.zeros(self.n_rest))

    def _initial_state(self) -> State:
        """An equilibrium without contacts to start from: Newton from the smoothed shape;
        where that fails, of the fixed-point homotopy from the smoothed shape
        (:meth:`StaticRod.solve_from`: the equilibrium on its branch) and the guessed shape
        brought to gravity as a slowly loaded wire (:meth:`StaticRod.solve` with ``direct=
        False``: weightless first, a stable equilibrium), the converged one whose nodes are
        nearer the data (the two can be different equilibria: a buckled wire's other
        branch, free ends that the guessed shape does not bring down)."""
        model = self.rod_for(self.roll_start, self.scale0, np.zeros(self.n_rest))
        zero = model.load_arrays(())
        frames0 = model.initial_frames(self.smoothed)
        frames, rf, ok, it, _ = model.newton(zero, frames0, None, tol=self.tol, max_iter=25)
        self.newton_iterations += it
        if not ok:
            best = math.inf
            for out in (
                model.solve_from(zero, frames0, tol=self.tol),
                model.solve(zero, model.initial_frames(), tol=self.tol, direct=False),
            ):
                self.newton_iterations += out[3]
                if not out[2]:
                    continue
                miss = (model.nodes(out[0]) - self.y).ravel()[self.rows]
                if float(miss @ miss) < best:
                    best = float(miss @ miss)
                    frames, rf, ok = out[0], out[1], True
        self.start_ok = ok
        return State(
            frames, rf, zero, model, self.roll_start.copy(), self.scale0, np.zeros(self.n_rest)
        )

    # ---------------------------------------------------------------- parameters
    def n_params(self, k: int) -> int:
        """Number of parameters of a model with ``k`` contacts."""
        return (
            3 * k
            + (k if self.fit_fraction else 0)
            + self.n_roll
            + (1 if self.fit_scale else 0)
            + self.n_rest
        )

    def per_contact(self) -> int:
        """Parameters per contact: force and, when fitted, fraction."""
        return 4 if self.fit_fraction else 3

    def dof(self, k: int) -> int:
        """Residual degrees of freedom of a model with ``k`` contacts (at least 1); each
        nuisance coefficient, held by its prior row, is not counted."""
        return max(self.m - self.n_params(k) + self.n_rest, 1)

    def rest_coefficients(self, p: FloatArray) -> FloatArray:
        """The rest-nuisance coefficients of ``p`` (its last :attr:`n_rest` entries)."""
        return np.asarray(p[p.size - self.n_rest :], float)

    def rest_rotations(self, coefficients: FloatArray) -> FloatArray | None:
        """Rest joint rotation vectors (n-1, 3), rad, of the given (or straight) rest shape
        plus the nuisance ``coefficients``; ``None`` for a straight rest and no nuisance."""
        if not self.n_rest:
            return self.base_rest
        extra = (self.rest_map @ coefficients).reshape(self.n - 1, 3)
        return extra if self.base_rest is None else self.base_rest + extra

    def unpack(self, p: FloatArray, k: int) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """Forces (k, 3) in N, fractions (k,), rolls (n_roll,) in rad and length scale."""
        forces = p[: 3 * k].reshape(k, 3)
        i = 3 * k
        if self.fit_fraction:
            fr = p[i : i + k]
            i += k
        else:
            fr = np.full(k, self.fixed_fraction)
        rolls = p[i : i + self.n_roll]
        i += self.n_roll
        scale = float(p[i]) if self.fit_scale else 1.0
        return forces, fr, rolls, scale

    def pack(
        self,
        forces: FloatArray,
        fractions: FloatArray,
        rolls: FloatArray,
        scale: float,
        rest: FloatArray | None = None,
    ) -> FloatArray:
        """The parameter vector of :meth:`unpack`'s parts and the rest coefficients
        (default zero)."""
        parts = [np.asarray(forces, float).reshape(-1)]
        if self.fit_fraction:
            parts.append(np.asarray(fractions, float).reshape(-1))
        parts.append(np.asarray(rolls, float).reshape(-1))
        if self.fit_scale:
            parts.append(np.array([scale]))
        if self.n_rest:
            parts.append(np.zeros(self.n_rest) if rest is None else np.asarray(rest, float))
        return np.concatenate(parts)

    def bounds(self, k: int) -> tuple[FloatArray, FloatArray]:
        """Lower and upper bounds of the parameters of a model with ``k`` contacts."""
        q = self.n_params(k)
        lo, hi = np.full(q, -np.inf), np.full(q, np.inf)
        lo[: 3 * k], hi[: 3 * k] = -self.max_force, self.max_force
        i = 3 * k
        if self.fit_fraction:
            lo[i : i + k], hi[i : i + k] = 0.0, 1.0
            i += k
        # Rolls stay within π of the initial twist (beyond, joints wrap and the solution
        # branch of the forward model is lost).
        lo[i : i + self.n_roll] = self.roll0 - math.pi
        hi[i : i + self.n_roll] = self.roll0 + math.pi
        i += self.n_roll
        if self.fit_scale:
            lo[i], hi[i] = 0.8, 1.2
        return lo, hi

    def rod_for(self, rolls: FloatArray, scale: float, rest: FloatArray | None = None) -> StaticRod:
        """The forward model with these clamp rolls (rad), length scale and rest-nuisance
        coefficients (default zero)."""
        key = (
            np.asarray(rolls, float).tobytes(),
            float(scale),
            None if rest is None or not self.n_rest else np.asarray(rest, float).tobytes(),
        )
        if self._last_rod is not None and self._last_rod[0] == key:
            return self._last_rod[1]  # the same model again (e.g. a homotopy after a prediction)
        t = self.template
        # The template has the base lengths (scale 1).
        lengths = (
            None
            if scale == 1.0
            else np.where(t.is_clamp, self.base_lengths, scale * self.base_lengths)
        )
        frames = None
        if self.n_roll:
            frames = t.clamp_frames.copy()
            v = np.zeros((self.n_roll, 3))
            v[:, 0] = rolls
            turns = exp_so3(v)
            for roll, first, stop in self._roll_blocks:
                for j in range(first, stop):
                    frames[j] = frames[j] @ turns[roll]
        if lengths is None:
            model = t if frames is None else t.rolled(frames)
        else:
            model = t.variant(lengths, frames)
        if self.n_rest:
            coef = np.zeros(self.n_rest) if rest is None else rest
            model = model.with_rest_rotations(self.rest_rotations(coef))
        self._last_rod = (key, model)
        return model

    # ---------------------------------------------------------------- evaluation
    def evaluate(self, p: FloatArray, pieces: tuple[int, ...]) -> tuple[State, bool]:
        """The equilibrium at parameters ``p`` for contact ``pieces`` (cached) and whether the
        forward solve converged."""
        key = np.asarray(p, float).tobytes() + np.asarray(pieces, np.int64).tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        k = len(pieces)
        if not np.all(np.isfinite(p)):
            return self.last, False
        forces, fr, rolls, scale = self.unpack(np.asarray(p, float), k)
        la = point_loads(self.n, pieces, forces, fr)
        rolls = np.asarray(rolls, float)
        rest = self.rest_coefficients(np.asarray(p, float))
        state, ok = self._predicted(p, pieces, la, rolls, scale, rest)
        if state is None:
            state, ok = self._homotopy(self.last, la, rolls, scale, rest)
        if not ok:
            state, ok = self._from_data(state, la, rolls, scale, rest)
        state.params = np.array(p, dtype=np.float64)
        state.pieces = tuple(pieces)
        if ok:
            self.last = state
        if len(self._cache) > 256:
            self._cache.clear()
        self._cache[key] = (state, ok)
        return state, ok

    def _predicted(
        self,
        p: FloatArray,
        pieces: tuple[int, ...],
        la: LoadArrays,
        rolls: FloatArray,
        scale: float,
        rest: FloatArray,
    ) -> tuple[State | None, bool]:
        """Newton from the first-order step of the anchor state along its parameter
        sensitivity (same pieces only); ``(None, False)`` when not possible or not converged."""
        last = self.anchor
        if (
            last is None
            or last.dz_dp is None
            or last.pieces != tuple(pieces)
            or last.params is None
        ):
            return None, False
        model = self.rod_for(rolls, scale, rest)
        frames, rf = model.apply_step(last.frames, last.run_forces, last.dz_dp @ (p - last.params))
        frames, rf, ok, it, _res = model.newton(
            la, frames, rf, tol=self.tol, max_iter=12, solver=last.solver
        )
        self.newton_iterations += it
        self.evaluations += 1
        self.predicted += 1
        if not ok:
            return None, False
        return State(frames, rf, la, model, rolls, scale, rest), True

    def _homotopy(
        self, start: State, la: LoadArrays, rolls: FloatArray, scale: float, rest: FloatArray
    ) -> tuple[State, bool]:
        """Equilibrium at (loads, rolls, scale, rest) by Newton from ``start``, else by
        continuation along the straight line from the start's parameters: each step goes as
        far toward the target as a Newton step from the current equilibrium turns no piece by
        more than :data:`HOMOTOPY_ROTATION` (that step, scaled, is the predictor; Newton
        corrects it), the allowed rotation halved on failure (given up after five failures in
        a row or :data:`HOMOTOPY_STEPS` steps)."""
        rest0 = start.rest if start.rest is not None else np.zeros(self.n_rest)

        def at(s: float) -> tuple[StaticRod, LoadArrays, FloatArray, float, FloatArray]:
            r_s = start.rolls + s * (rolls - start.rolls)
            sc = start.scale + s * (scale - start.scale)
            c_s = rest0 + s * (rest - rest0)
            return self.rod_for(r_s, sc, c_s), start.loads.toward(la, s), r_s, sc, c_s

        target, l_1, r_1, sc_1, c_1 = at(1.0)
        frames, rf, ok, it, _res = target.newton(
            l_1, start.frames, start.run_forces, tol=self.tol, max_iter=25, solver=start.solver
        )
        self.evaluations += 1
        self.newton_iterations += it
        if ok:
            return State(frames, rf, l_1, target, r_1, sc_1, c_1), True
        clamps = list(target.clamp_pieces)
        nf3 = 3 * target.n_free
        self.homotopy_steps += 1
        cur, s_done, theta = start, 0.0, HOMOTOPY_ROTATION
        for _ in range(HOMOTOPY_STEPS):
            if theta < HOMOTOPY_ROTATION / 16.0:
                break
            solver = cur.solver
            if solver is None:
                solver = cur.solver = cur.rod.factor(cur.frames, cur.run_forces, cur.loads)
            toward = cur.frames.copy()
            toward[clamps] = target.clamp_frames
            step = -solver.solve(target.residual(toward, cur.run_forces, l_1))
            big = float(np.abs(step[:nf3]).max(initial=0.0))
            if not np.isfinite(big):
                break
            frac = 1.0 if big <= theta else theta / big
            s_try = 1.0 if frac == 1.0 else s_done + frac * (1.0 - s_done)
            model, l_s, r_s, sc, c_s = at(s_try)
            pred, pred_rf = model.apply_step(toward, cur.run_forces, frac * step)
            frames, rf, ok, it, _res = model.newton(
                l_s, pred, pred_rf, tol=self.tol, max_iter=25, solver=solver
            )
            self.evaluations += s_try == 1.0
            self.newton_iterations += it
            if not ok:
                theta *= 0.5
                self.homotopy_steps += 1
                continue
            cur = State(frames, rf, l_s, model, r_s, sc, c_s)
            if s_try == 1.0:
                return cur, True
            s_done, theta = s_try, min(2.0 * theta, HOMOTOPY_ROTATION)
        return State(frames, rf, l_1, target, r_1, sc_1, c_1), False

    def _from_data(
        self, failed: State, la: LoadArrays, rolls: FloatArray, scale: float, rest: FloatArray
    ) -> tuple[State, bool]:
        """Newton at the full loads from the frames of the start shape (the smoothed data),
        where continuation from the previous equilibrium failed: the loaded wire may sit on
        another branch than the unloaded one (e.g. a buckled wire between close clamps);
        ``(failed, False)`` when that does not converge either."""
        model = self.rod_for(rolls, scale, rest)
        frames, rf, ok, it, _res = model.newton(
            la, model.initial_frames(self.smoothed), None, tol=self.tol, max_iter=25
        )
        self.newton_iterations += it
        if not ok:
            return failed, False
        return State(frames, rf, la, model, rolls, scale, rest), True

    def residual(self, p: FloatArray, pieces: tuple[int, ...]) -> FloatArray:
        """Weighted residuals ``(x_k(θ) - y_k) / σ`` of the free nodes, then the nuisance's
        prior rows ``c / prior``: shape (m + n_rest,)."""
        state, ok = self.evaluate(p, pieces)
        if not ok:
            return np.full(self.m + self.n_rest, self.failed_residual)
        x = state.rod.nodes(state.frames)
        data = ((x - self.y).ravel()[self.rows]) / self.sigma
        if not self.n_rest:
            return data
        return np.concatenate(
            [data, self.rest_coefficients(np.asarray(p, float)) / self.rest_prior]
        )

    def data_chi2(self, r: FitResult) -> float:
        """The data part of a fit's χ² (without the nuisance's prior rows)."""
        d = r.residual[: self.m]
        return float(d @ d) if math.isfinite(r.chi2) else math.inf

    def chi2_excess(self, r: FitResult) -> float:
        """How far a fit's data χ² lies above its degrees of freedom, in standard deviations
        of χ² (``(χ² - dof) / √(2 dof)``): near 0 (within a few) for a right model at the
        right σ."""
        dof = self.dof(len(r.pieces))
        return (self.data_chi2(r) - dof) / math.sqrt(2.0 * dof)

    def rms_node_residual(self, r: FitResult) -> float:
        """RMS of a fit's node residuals per coordinate (m): ``σ √(χ²_data / m)``."""
        return float(np.sqrt(self.data_chi2(r) / max(self.m, 1)) * self.sigma)

    def forward_parameter_jacobian(
        self, state: State, p: FloatArray, pieces: tuple[int, ...]
    ) -> tuple[FloatArray, FloatArray | None]:
        """∂(forward residual)/∂θ (size, q) and the direct ∂x/∂θ (3(n+1), q) (None: zero, no
        fitted length)."""
        model = state.rod
        k = len(pieces)
        forces, fr, _rolls, _scale = self.unpack(p, k)
        q = self.n_params(k)
        jp = np.zeros((model.size, q))
        direct = np.zeros((3 * (self.n + 1), q)) if self.fit_scale else None
        if k:
            jp[:, : 3 * k] = model.load_jacobian(state.frames, pieces, fr)
        i = 3 * k
        if self.fit_fraction:
            if k:
                jp[:, i : i + k] = model.fraction_jacobian(state.frames, pieces, forces)
            i += k
        # The joints' derivatives of the state's factorisation, when it has one.
        joints = None if state.solver is None else state.solver.moment_jacobians
        for r in range(self.n_roll):
            jp[:, i + r] = model.roll_jacobian(
                state.frames, r + (0 if self.roll_first else 1), joints
            )
        i += self.n_roll
        if self.fit_scale:
            dres, dx = model.scale_jacobian(
                state.frames, state.run_forces, state.loads, self.base_lengths
            )
            jp[:, i] = dres
            direct[:, i] = dx.ravel()  # type: ignore[index]
            i += 1
        if self.n_rest:
            jp[:, i:] = model.rest_jacobian(state.frames) @ self.rest_map
        return jp, direct

    def jacobian(self, p: FloatArray, pieces: tuple[int, ...]) -> FloatArray:
        """∂(residual)/∂θ, shape (m, q), by the implicit function theorem; the state becomes
        the anchor of the next prediction."""
        state, ok = self.evaluate(p, pieces)
        q = self.n_params(len(pieces))
        if not ok:
            return np.zeros((self.m + self.n_rest, q))
        if state.jac is not None:  # the state is that of (p, pieces): evaluate's cache key
            self.anchor = state
            return state.jac.copy()
        lu, nj = self.factor(state)
        jp, direct = self.forward_parameter_jacobian(state, np.asarray(p, float), pieces)
        dz = -lu.solve(jp)
        state.dz_dp = dz
        self.anchor = state
        dx = nj @ dz
        if direct is not None:
            dx += direct
        out = dx[self.rows] / self.sigma
        if self.n_rest:
            prior = np.zeros((self.n_rest, q))
            prior[:, q - self.n_rest :] = np.diag(1.0 / self.rest_prior)
            out = np.vstack([out, prior])
        state.jac = out
        return out.copy()

    def factor(self, state: State) -> tuple[Any, FloatArray]:
        """The factorised forward Jacobian of ``state`` (cached on it) and ∂x/∂z."""
        model = state.rod
        if state.solver is None:
            state.solver = model.factor(state.frames, state.run_forces, state.loads)
        if state.node_jac is None:
            state.node_jac = model.node_jacobian(state.frames)
        return state.solver, state.node_jac

    # ---------------------------------------------------------------- fits
    def typical(self, k: int) -> FloatArray:
        """Typical size of each parameter: the least-squares variables are ``(θ - θ0) / typ``."""
        parts = [np.full(3 * k, FORCE_TYPICAL)]
        if self.fit_fraction:
            parts.append(np.full(k, 0.25))
        parts.append(np.full(self.n_roll, 0.25))
        if self.fit_scale:
            parts.append(np.array([1e-3]))
        parts.append(self.rest_prior)
        return np.concatenate(parts)

    def fit(
        self,
        pieces: tuple[int, ...],
        p0: FloatArray,
        max_nfev: int | None = None,
        tol: float = LS_TOL,
    ) -> FitResult:
        """Least-squares fit of the contact set ``pieces`` from parameters ``p0`` (``tol``:
        scipy's ``xtol``, ``ftol`` and ``gtol``)."""
        pieces = tuple(int(p) for p in pieces)
        k = len(pieces)
        lo, hi = self.bounds(k)
        p0 = np.asarray(p0, float).copy()
        width = hi - lo
        margin = np.where(np.isfinite(width), 1e-9 * width, 0.0)
        p0 = np.clip(p0, lo + margin, hi - margin)
        typ = self.typical(k)
        center = p0.copy()
        center[: 3 * k] = 0.0

        def to_p(u: FloatArray) -> FloatArray:
            return center + typ * u

        def fun(u: FloatArray) -> FloatArray:
            return self.residual(to_p(u), pieces)

        def jac(u: FloatArray) -> FloatArray:
            return self.jacobian(to_p(u), pieces) * typ[None, :]

        u0 = (p0 - center) / typ
        try:
            sol = least_squares(
                fun,
                u0,
                jac=jac,
                bounds=((lo - center) / typ, (hi - center) / typ),
                method="trf",
                x_scale=1.0,
                max_nfev=self.opts.max_nfev if max_nfev is None else max_nfev,
                xtol=tol,
                ftol=tol,
                gtol=tol,
            )
            p, ok_ls, msg, nfev = to_p(sol.x), sol.status > 0, str(sol.message), int(sol.nfev)
            free = sol.active_mask == 0
        except (ValueError, np.linalg.LinAlgError) as exc:
            p, ok_ls, msg, nfev = p0, False, f"{type(exc).__name__}: {exc}", 0
            free = np.zeros(len(p0), dtype=bool)
        state, ok = self.evaluate(p, pieces)
        res = self.residual(p, pieces)
        jac_p = self.jacobian(p, pieces)
        chi2 = float(res @ res) if ok else math.inf
        if ok and not ok_ls and max_nfev is None and nfev > 0 and free.any():
            gn = jac_p[:, free] @ np.linalg.lstsq(jac_p[:, free], res, rcond=None)[0]
            drop = float(gn @ gn)
            if drop < DECREMENT_TOL:
                ok_ls, msg = True, f"{msg} (within {drop:.1e} of the optimum's χ²)"
        return FitResult(pieces, p, chi2, res, jac_p, state, bool(ok and ok_ls), nfev, msg)

    def prior_scales(self, k: int) -> FloatArray:
        """Prior width of each parameter of a model with ``k`` contacts (:meth:`log_evidence`):
        ``F0`` (:attr:`force_prior`, N) for the force components (Gaussian prior), ``R/√(2π)``
        for a uniform prior of range ``R`` (fractions: 1; rolls: 2π rad; length scale: its
        bounds' width), the nuisance's prior standard deviations; shape (q,)."""
        parts = [np.full(3 * k, self.force_prior)]
        if self.fit_fraction:
            parts.append(np.full(k, 1.0 / math.sqrt(2.0 * math.pi)))
        parts.append(np.full(self.n_roll, math.sqrt(2.0 * math.pi)))
        if self.fit_scale:
            parts.append(np.array([0.4 / math.sqrt(2.0 * math.pi)]))
        parts.append(self.rest_prior)
        return np.concatenate(parts)

    def log_evidence(self, result: FitResult, placements: int) -> float:
        """``-2 ln p(y | model)`` of a fitted contact set by Laplace's method, up to a constant
        common to the models of one problem (the same data and σ); ``inf`` for a fit without a
        finite χ².

        ``-2 ln p ≈ χ² + |f|² / F0² + ln det(S (Jᵀ J + D) S) + 2 ln C(P, K)``: ``χ²`` with the
        nuisance's prior rows, ``f`` the forces with a Gaussian prior ``N(0, F0² I)``
        (``D`` its precision on the force components), ``J`` the weighted residual Jacobian,
        ``S`` :meth:`prior_scales` (uniform priors of fractions, rolls and length scale; the
        nuisance's Gaussian prior, held by its prior rows), and the ``K`` contacts' pieces
        uniform among the ``C(P, K)`` sets of ``placements`` candidate pieces.  For a linear
        model with Gaussian priors it is the exact marginal likelihood.  Unlike BIC, the price
        of a contact grows with how well the data determine its force (the Occam factor
        ``ln det``) and with its size against ``F0`` — a rest curvature explained by large
        invented contacts costs more than the nuisance that explains it (docs/method.md
        section 10)."""
        if not math.isfinite(result.chi2):
            return math.inf
        k = len(result.pieces)
        scales = self.prior_scales(k)
        hess = result.jac.T @ result.jac
        idx = np.arange(3 * k)
        hess[idx, idx] += 1.0 / self.force_prior**2
        sign, logdet = np.linalg.slogdet(scales[:, None] * hess * scales[None, :])
        if sign <= 0:
            return math.inf
        forces = result.params[: 3 * k]
        return float(
            result.chi2
            + forces @ forces / self.force_prior**2
            + logdet
            + placement_prior(placements, k)
        )

    def nuisance_columns(self, result: FitResult, rest_map: FloatArray) -> FloatArray:
        """∂(data residual)/∂c of extra rest joint rotations ``rest_map @ c`` at a fit's
        equilibrium, by the implicit function theorem: shape (m, rest_map.shape[1])."""
        state = result.state
        lu, nj = self.factor(state)
        dz = -lu.solve(state.rod.rest_jacobian(state.frames) @ rest_map)
        return (nj @ dz)[self.rows] / self.sigma

    def penalty_per_contact(self) -> float:
        """BIC penalty of one contact: ``penalty · q · ln(m)``."""
        return self.opts.penalty * self.per_contact() * math.log(max(self.m, 2))

    def criterion(self, result: FitResult) -> float:
        """``BIC = χ² + K · penalty_per_contact``."""
        return result.chi2 + len(result.pieces) * self.penalty_per_contact()

    # ---------------------------------------------------------------- score test
    def _new_force_sensitivity(self, result: FitResult, candidates: list[int]) -> FloatArray:
        """``P A``: the residuals' sensitivity to a new force on each candidate piece, projected
        orthogonal to the current parameters; shape (m, C, 3), from one factorisation."""
        state = result.state
        lu, nj = self.factor(state)
        lj = state.rod.load_jacobian(state.frames, candidates, 0.5)
        a = -_product(nj[self.rows], lu.solve(lj)) / self.sigma  # (m, 3C)
        if self.n_rest:  # a new force does not enter the prior rows
            a = np.vstack([a, np.zeros((self.n_rest, a.shape[1]))])
        j = result.jac
        if j.size:
            jtj = j.T @ j
            jtj += np.eye(jtj.shape[0]) * 1e-12 * max(float(np.trace(jtj)), 1e-300)
            a = a - j @ np.linalg.solve(jtj, j.T @ a)
        return a.reshape(a.shape[0], len(candidates), 3)

    def scores(self, result: FitResult, candidates: list[int]) -> tuple[FloatArray, FloatArray]:
        """Predicted χ² drop and linearised force for a new contact on each candidate piece.

        The score (Lagrange-multiplier) statistic ``S_j = g_jᵀ (A_jᵀ P A_j)^{-1} g_j`` with
        ``A_j`` the residuals' sensitivity to a force on piece ``j``, ``P`` the projector
        orthogonal to the current parameters and ``g_j = A_jᵀ r``, for all candidates from one
        factorisation.
        """
        if not candidates:
            return np.zeros(0), np.zeros((0, 3))
        a = self._new_force_sensitivity(result, candidates)
        mtm = np.einsum("mci,mcj->cij", a, a)
        g = np.einsum("mci,m->ci", a, result.residual)
        return _block_scores(mtm, g)

    def pair_scores(
        self, result: FitResult, candidates: list[int], min_separation: int
    ) -> tuple[FloatArray, NDArray[np.intp], FloatArray]:
        """The score test for two new contacts at once, on every pair of candidate pieces at
        least ``min_separation`` apart.

        ``S_ij = g_ijᵀ (A_ijᵀ P A_ij)^{-1} g_ij`` with ``A_ij = [A_i A_j]`` (six columns): far
        from the data (the contact-free model of a shape bent by two loads) the best single
        contact of :meth:`scores` can sit where neither load is while the best pair is at both.

        Returns
        -------
        drops : ndarray, shape (P,)
            Predicted χ² drop of each pair, best first.
        pairs : ndarray of int, shape (P, 2)
            Indices into ``candidates``.
        forces : ndarray, shape (P, 2, 3)
            Linearised forces (N).
        """
        c = np.asarray(candidates)
        ii, jj = np.nonzero(c[None, :] - c[:, None] >= min_separation)
        if not ii.size:
            return np.zeros(0), np.zeros((0, 2), dtype=np.intp), np.zeros((0, 2, 3))
        a = self._new_force_sensitivity(result, candidates)
        gram = np.einsum("mci,mdj->cdij", a, a)  # (C, C, 3, 3)
        g = np.einsum("mci,m->ci", a, result.residual)
        mtm = np.empty((ii.size, 6, 6))
        mtm[:, :3, :3] = gram[ii, ii]
        mtm[:, :3, 3:] = gram[ii, jj]
        mtm[:, 3:, :3] = gram[jj, ii]
        mtm[:, 3:, 3:] = gram[jj, jj]
        s, f = _block_scores(mtm, np.hstack([g[ii], g[jj]]))
        order = np.argsort(-s)
        return s[order], np.stack([ii, jj], axis=1)[order], f[order].reshape(-1, 2, 3)

    # ---------------------------------------------------------------- start vectors
    def start_params(
        self,
        base: FitResult | None,
        pieces: tuple[int, ...],
        forces: dict[int, FloatArray],
        fractions: dict[int, float] | None = None,
    ) -> FloatArray:
        """Parameters for ``pieces``: forces from ``forces`` (else zero), the rest from ``base``."""
        k = len(pieces)
        f = np.array([forces.get(p, np.zeros(3)) for p in pieces]).reshape(k, 3)
        fr = np.array([(fractions or {}).get(p, 0.5) for p in pieces])
        rest = None
        if base is not None:
            _, _, rolls, scale = self.unpack(base.params, len(base.pieces))
            rest = self.rest_coefficients(base.params)
            if not base.pieces and np.any(np.abs(rolls - self.roll0) > math.pi - 1e-6):
                # The contact-free fit's roll is unconstrained (here it sits on a bound).
                rolls = self.roll_start
        else:
            rolls, scale = self.roll_start, self.scale0
        return self.pack(f, fr, rolls, scale, rest)

    def contact_forces(self, r: FitResult) -> tuple[dict[int, FloatArray], dict[int, float]]:
        """Forces (N) and fractions of a fit's contacts by piece."""
        forces, fr, _, _ = self.unpack(r.params, len(r.pieces))
        return (
            {p: forces[i] for i, p in enumerate(r.pieces)},
            {p: float(fr[i]) for i, p in enumerate(r.pieces)},
        )


def rest_nuisance(
    problem: Problem,
    lengths: FloatArray,
    curvature_prior: float,
    correlation: float,
    clamp_prior: float,
) -> tuple[FloatArray, FloatArray]:
    """The map (3(n-1), q) from the rest-nuisance coefficients to rest joint rotation vectors
    and their prior standard deviations (q,): the Karhunen-Loève modes of each bending
    component (:func:`~ds2f_opt.elastic.rest_curvature_modes` with correlation length
    ``correlation`` in m, scaled by ``curvature_prior`` in 1/m; unit prior) when
    ``curvature_prior > 0``, two kink angles (rad, prior ``clamp_prior``) at the joint next to
    each clamp run's free side when ``clamp_prior > 0``."""
    n = problem.n
    cols: list[FloatArray] = []
    prior: list[float] = []
    if curvature_prior > 0:
        basis = rest_curvature_modes(lengths, correlation)  # (n-1, q), unit amplitude
        for comp in (1, 2):
            for b in range(basis.shape[1]):
                c = np.zeros((n - 1, 3))
                c[:, comp] = curvature_prior * basis[:, b]
                cols.append(c.ravel())
                prior.append(1.0)
    if clamp_prior > 0:
        is_clamp = np.zeros(n, dtype=bool)
        is_clamp[list(problem.clamps)] = True
        joints = set()
        for c in problem.clamps:
            if c > 0 and not is_clamp[c - 1]:
                joints.add(c)  # joint c between free piece c-1 and clamp c
            if c + 1 < n and not is_clamp[c + 1]:
                joints.add(c + 1)
        for j in sorted(joints):
            for comp in (1, 2):
                c = np.zeros((n - 1, 3))
                c[j - 1, comp] = 1.0
                cols.append(c.ravel())
                prior.append(clamp_prior)
    if not cols:
        return np.zeros((3 * (n - 1), 0)), np.zeros(0)
    return np.column_stack(cols), np.array(prior)
