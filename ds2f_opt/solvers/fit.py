"""``method="fit"``: contact forces from noisy measured shapes by fitting a static rod.

Smooth-then-differentiate estimators take second differences of the measured nodes (the
couples), which amplifies node noise by ``~1/ℓ²`` (DESIGN.md section 7).  This method never
differentiates the data: it fits the static equilibrium shape of the discrete cable rod
(:mod:`ds2f_opt.statics`) to the measured nodes, with the contact forces as parameters.

Model
-----
The clamp pieces (``clamps=``, required) have known poses: their nodes are exact and are held.
With ``clamp_frames=`` (a gripper's known orientation) or given rod frames the clamp frames are
known.  For positions-only input without them the roll of each clamp about its own tangent is
unknown; the uniform roll of every frame is a symmetry of the round rod, so the first clamp is
fixed at the zero-twist frame of the observed shape and every further clamp run gets one roll
parameter ``ψ`` (the twist between the clamps, equivalently the twist moment), started from
the initial estimate's solved twist and bounded within π of it (``twist="zero"``: no roll
parameter, the clamps keep the zero-twist frames).  Contact ``k`` is a dead point
force ``f_k`` on piece ``p_k`` at ``x_{p_k} + r_k e^{p_k}`` (``fraction="fit"``: ``r_k`` in
[0, 1] is fitted; otherwise fixed); force components are bounded by ``max_force``.  The free
pieces share one length: the clamp pieces' (exact) one, or a fitted one (``lengths=``).
Forces on the piece next to a clamp are not identifiable (only their moment about the clamp's
node shapes the rod), so those pieces are never candidates.

Fit
---
Weighted least squares of the model's free nodes against the measured ones::

    χ²(θ) = Σ_{free nodes k} |x_k(θ) - y_k|² / σ²,   θ = (f_1, r_1, ..., f_K, r_K, ψ, s),

``σ`` from ``noise=`` or estimated from third differences of the nodes
(:func:`ds2f_opt.io.estimate_noise`).  ``x(θ)`` is the forward equilibrium (collocation and
Newton, :mod:`ds2f_opt.statics`), started from a first-order prediction along the state's
parameter sensitivity, with continuation when Newton fails; ``∂x/∂θ`` follows from the forward
Jacobian by the implicit function theorem, so scipy's trust-region least squares (``trf``)
gets exact derivatives.  The data are never differentiated; the measured shape is smoothed
(:func:`ds2f_opt.io.smooth`, clamp nodes held) only to start Newton and the initial estimate.

Where and how many contacts
---------------------------
Forward selection with a score (Lagrange-multiplier) test: at the current fit, the predicted
drop of χ² from a force on every candidate piece is ``S_j = g_jᵀ (A_jᵀ P A_j)^{-1} g_j``
(``A_j`` the sensitivity of the residuals to a force on piece ``j``, ``P`` the projector
orthogonal to the current parameters, ``g_j = A_jᵀ r``), computed for all pieces at once from
one factorisation.  The best local maxima of ``S`` above half a contact's penalty are fitted
(the start force is the linearised one, damped), then contacts are pruned while that lowers
the criterion, re-placed where the score test puts them given the others, and slid along the
rod: with fitted fractions a contact's point is continuous along the rod (fraction 1 on piece
``k`` is fraction 0 on piece ``k + 1``), so a contact whose fraction ends on a bound moves on
to the next piece.  The search runs from the initial estimate (``init=``: the svd or convex
estimate of the smoothed shape; ``initial=``: a previous frame) and from the contact-free
model; the number of contacts minimises ``BIC = χ² + penalty · K · q · ln(m)`` (``q``
parameters per contact, ``m`` residuals; ``penalty=1``: the Bayesian information criterion);
``max_contacts`` bounds ``K``.  ``χ²/dof`` is reported in the diagnostics.

Uncertainty
-----------
``Cov(θ) = (Jᵀ J)^{-1}`` of the weighted residual Jacobian at the optimum (times ``χ²/dof``
when ``σ`` was estimated).  Each contact's per-component standard errors go into
``Contact.force_std``; the clamp reactions get theirs by the chain rule.  ``tangential_weak``
is set when the standard error of the force along the local tangent exceeds a quarter of the
force magnitude (the rule of :func:`~ds2f_opt.solvers.common.build_estimate`), or when that
component is at least ``TANGENTIAL_STD_RATIO`` times worse determined than the normal ones.

Options (keyword arguments of :func:`ds2f_opt.estimate` with ``method="fit"``)
------------------------------------------------------------------------------
max_contacts : int
    Most contacts besides the clamps (default 4).
pieces : sequence of int
    Fix the contact pieces (no search); forces start from zero or ``init``.
fraction : "fit" or float
    Fit the point of each force along its piece (default) or fix it (e.g. 0.5).
lengths : {"auto", "fit", "clamps", "uniform", "data"}
    Free-piece lengths: ``"clamps"``: the clamp pieces' length (their nodes are exact; right
    when all pieces are equal, as MuJoCo's and :func:`ds2f_opt.io.resample`'s are); ``"fit"``:
    one fitted length; ``"uniform"``: one length from the smoothed shape; ``"data"``: the input
    rod's own lengths (noise-free input).  ``"auto"`` (default): ``"data"`` with ``noise=0``;
    else ``"clamps"`` when the clamp pieces agree with each other (0.01 %) and the smoothed free
    pieces agree with them (2 %); else ``"fit"``.  (On noise-free MuJoCo frames the simulator's
    own piece lengths vary by ~1e-8 relative; the data lengths bring the fit's median force
    error from 1.5e-7 to 1e-8, the svd method's level.)  A fitted length is a parameter
    correlated with the forces along the wire: measured on the two-contact MuJoCo frames of
    experiments/fit_noise.py at σ = 1 mm, 30 % median force error with it against 24 % with
    the clamps' length (and 26 % when a fitted length is kept wherever BIC prefers it: it lets
    some fits slide into a wrong minimum).
penalty : float
    Multiplier of the BIC penalty per contact (default 1).
init : {"auto", "convex", "svd", "none"}
    Estimator run on the smoothed shape for a second start of the search besides the
    contact-free model (default "auto": svd, else convex, else none).  Measured on the MuJoCo
    two-contact frames of experiments/fit_noise.py: the same accuracy from svd as from convex
    (12.8 % at σ = 0.5 mm), at ~16 ms instead of ~150 ms per frame (plus ~2 s for CVXPY's
    first call in a process).
initial : Estimate
    A previous fit (e.g. the last frame of a sequence): its contacts, roll and length start
    the search, which then only adds, moves or removes contacts near them.
min_separation : int
    Smallest index distance between two contact pieces (default 2).  Pieces next to a clamp
    are never contact candidates: the force transmitted through the clamp's node leaves only
    its moment about that node visible in the shape (two of four parameters), so such a load
    is not identifiable; it shows as the clamp's couple or moves to the next piece.
max_moves : int
    Largest shift of a contact from its start piece during the local search (default 8).
max_nfev : int
    Evaluations per least-squares fit (default 60).
max_fits : int
    Budget of least-squares fits for the whole search (default 40).
smoothing : {"bending", "energy", "none"}
    Smoother of :func:`ds2f_opt.io.smooth` for the start shape (default "bending").
max_force : float
    Bound of each force component (N); default ``1000 EI / L²`` (``L`` the rod length).
clamp_frames : ndarray (k, 3, 3) or dict {piece: (3, 3)}
    Known orientations of the clamp pieces (world from piece, column 0 along the piece), e.g.
    a gripper's pose: the twist between the clamps is then known and not fitted.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from ..elastic import elastic_torques
from ..mechanics import balance_residual, folded_rhs, section_moment
from ..problem import Problem
from ..results import Contact, Estimate, Status
from ..rod import FloatArray, Rod, zero_twist_frames
from ..so3 import exp_so3
from ..statics import ClampPose, LoadArrays, StaticRod, consecutive_runs
from .common import (
    check_options,
    observability_status,
    run_conditioning,
    runs_from_mask,
    unobservable_runs,
)

__all__ = ["OPTIONS", "TANGENTIAL_STD_RATIO", "solve"]

OPTIONS = (
    "max_contacts",
    "pieces",
    "fraction",
    "lengths",
    "penalty",
    "init",
    "initial",
    "min_separation",
    "max_moves",
    "max_nfev",
    "max_fits",
    "smoothing",
    "clamp_frames",
    "max_force",
)

#: A force whose tangential standard error is this many times its smallest normal one is
#: flagged ``tangential_weak`` (nearly straight neighbourhood or a force along the wire).
TANGENTIAL_STD_RATIO = 10.0
#: Modes of the free pieces' lengths (option ``lengths``).
_LENGTH_MODES = ("auto", "fit", "clamps", "uniform", "data")
#: ``lengths="auto"`` takes the clamp pieces' length when the smoothed free pieces agree with
#: it to this fraction (smoothing shortens them by ~0.2-0.6 % at σ = 0.5-2 mm).
_CLAMP_LENGTH_AGREEMENT = 0.02
#: Typical contact force (N): the unit of the force variables inside the least squares.
_FORCE_TYPICAL = 0.1
#: Least-squares evaluations of a screening fit (candidate moves and additions).
_QUICK_NFEV = 5
#: Start-twist offsets (rad) tried when a fit with an unknown twist cannot explain the data.
_ROLL_OFFSETS = (math.pi / 2, -math.pi / 2, math.pi)
#: A model is fitted again from a start whose twist differs by more than this (rad).
_ROLL_RESTART = 0.3
#: A fitted fraction this close to 0 or 1 sits on its bound (the contact slides on).
_FRACTION_EDGE = 1e-6
#: A screened move is fitted fully when its χ² is within this fraction of the current one.
_SCREEN_MARGIN = 0.1
#: Default bound of each force component: this many times ``EI / L²`` (L the rod length),
#: about ten times the force that bends a clamped rod by its own length.
_MAX_FORCE_FACTOR = 1000.0
#: Relative floor of σ (times the mean piece length) for noise-free input.
_SIGMA_FLOOR = 1e-7
#: Free pieces whose smoothed lengths differ from their mean by more than this fraction are
#: rejected with ``lengths="fit"`` or ``"uniform"`` (one shared length cannot describe them).
_UNEQUAL_LENGTHS = 0.25
#: χ²/dof above this (with a given σ) marks the fit "inaccurate" (model or noise mismatch).
_CHI2_INACCURATE = 4.0


# --------------------------------------------------------------------------------------------
# Options
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Options:
    max_contacts: int = 4
    pieces: tuple[int, ...] | None = None
    fraction: str | float = "fit"
    lengths: str = "auto"
    penalty: float = 1.0
    init: str = "auto"
    initial: Estimate | None = None
    min_separation: int = 2
    max_moves: int = 8
    max_nfev: int = 60
    max_fits: int = 40
    smoothing: str = "bending"
    clamp_frames: dict[int, FloatArray] | None = None
    max_force: float | None = None


def _parse_options(problem: Problem, options: dict[str, Any]) -> _Options:
    check_options("fit", options, OPTIONS)
    n = problem.n
    o = dict(options)
    mc = o.get("max_contacts", 4)
    if isinstance(mc, bool) or not isinstance(mc, int | np.integer) or mc < 0:
        raise ValueError(f"max_contacts must be an integer >= 0, got {mc!r}")
    pieces = o.get("pieces")
    if pieces is not None:
        try:
            pieces = tuple(sorted(int(p) for p in np.atleast_1d(np.asarray(pieces))))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"pieces must be piece indices, got {pieces!r}") from exc
        for p in pieces:
            if not 0 <= p < n or p in problem.clamps:
                raise ValueError(f"pieces must be unclamped piece indices in [0, {n - 1}], got {p}")
            if p - 1 in problem.clamps or p + 1 in problem.clamps:
                raise ValueError(
                    f"pieces: piece {p} is next to a clamp; only the moment of a force there "
                    "about the clamp's node shapes the rod, its force is not identifiable"
                )
        if len(set(pieces)) != len(pieces):
            raise ValueError(f"pieces must be distinct, got {pieces}")
    frac = o.get("fraction", "fit")
    if isinstance(frac, str):
        if frac not in ("fit", "midpoint"):
            raise ValueError(
                f"fraction must be 'fit', 'midpoint' or a number in [0, 1], got {frac!r}"
            )
        frac = "fit" if frac == "fit" else 0.5
    else:
        try:
            frac = float(frac)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"fraction must be 'fit' or a number in [0, 1], got {frac!r}") from exc
        if not 0.0 <= frac <= 1.0:
            raise ValueError(f"fraction must be in [0, 1], got {frac}")
    lengths = o.get("lengths", "auto")
    if lengths not in _LENGTH_MODES:
        raise ValueError(f"lengths must be one of {_LENGTH_MODES}, got {lengths!r}")
    penalty = o.get("penalty", 1.0)
    try:
        penalty = float(penalty)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"penalty must be a number >= 0, got {penalty!r}") from exc
    if not math.isfinite(penalty) or penalty < 0:
        raise ValueError(f"penalty must be a finite number >= 0, got {penalty}")
    init = o.get("init", "auto")
    if init not in ("auto", "convex", "svd", "none"):
        raise ValueError(f"init must be 'auto', 'convex', 'svd' or 'none', got {init!r}")
    initial = o.get("initial")
    if initial is not None and not isinstance(initial, Estimate):
        raise ValueError(f"initial must be an Estimate, got {type(initial).__name__}")
    if initial is not None and initial.disturbed.shape != (n,):
        raise ValueError(
            f"initial must be an estimate of a rod with {n} pieces, "
            f"got {initial.disturbed.shape[0]}"
        )
    ints = {}
    for name, default, lo in (
        ("min_separation", 2, 1),
        ("max_moves", 8, 0),
        ("max_nfev", 60, 2),
        ("max_fits", 40, 1),
    ):
        v = o.get(name, default)
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < lo:
            raise ValueError(f"{name} must be an integer >= {lo}, got {v!r}")
        ints[name] = int(v)
    smoothing = o.get("smoothing", "bending")
    if smoothing not in ("bending", "energy", "none"):
        raise ValueError(f"smoothing must be 'bending', 'energy' or 'none', got {smoothing!r}")
    clamp_frames = _parse_clamp_frames(problem, o.get("clamp_frames"))
    max_force = o.get("max_force")
    if max_force is not None:
        try:
            max_force = float(max_force)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"max_force must be a number > 0 (N), got {max_force!r}") from exc
        if not math.isfinite(max_force) or max_force <= 0:
            raise ValueError(f"max_force must be a finite number > 0 (N), got {max_force}")
    return _Options(
        max_force=max_force,
        clamp_frames=clamp_frames,
        max_contacts=int(mc),
        pieces=pieces,
        fraction=frac,
        lengths=lengths,
        penalty=penalty,
        init=init,
        initial=initial,
        smoothing=smoothing,
        **ints,
    )


def _parse_clamp_frames(problem: Problem, value: Any) -> dict[int, FloatArray] | None:
    """Validate ``clamp_frames=``: (k, 3, 3) in the order of ``clamps``, or {piece: (3, 3)}.

    Column 0 of each frame must be within 0.05 rad of the clamp piece's tangent (from its two
    exact nodes); it is then turned onto the tangent by the minimal rotation.
    """
    if value is None:
        return None
    from ..rod import minimal_rotations

    clamps = problem.clamps
    if not clamps:
        raise ValueError("clamp_frames= needs clamps=")
    if isinstance(value, dict):
        items = {int(k): np.asarray(v, dtype=np.float64) for k, v in value.items()}
        if sorted(items) != list(clamps):
            raise ValueError(
                f"clamp_frames keys must be the clamp pieces {clamps}, got {sorted(items)}"
            )
    else:
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != (len(clamps), 3, 3):
            raise ValueError(
                f"clamp_frames must have shape ({len(clamps)}, 3, 3) (one frame per clamp piece), "
                f"got {arr.shape}"
            )
        items = {c: arr[i] for i, c in enumerate(clamps)}
    tangents = problem.rod.tangents
    out = {}
    for c, f in items.items():
        if f.shape != (3, 3) or not np.all(np.isfinite(f)):
            raise ValueError(f"clamp frame of piece {c} must be a finite (3, 3) rotation")
        if np.abs(f.T @ f - np.eye(3)).max() > 1e-5 or np.linalg.det(f) < 0:
            raise ValueError(f"clamp frame of piece {c} must be a rotation matrix")
        u, _, vt = np.linalg.svd(f)
        f = u @ vt
        ang = float(np.arccos(np.clip(f[:, 0] @ tangents[c], -1.0, 1.0)))
        if ang > 0.05:
            raise ValueError(
                f"clamp frame of piece {c}: column 0 must lie along the piece ({ang:.3g} rad off)"
            )
        out[c] = minimal_rotations(f[:, 0][None], tangents[c][None])[0] @ f
    return out


# --------------------------------------------------------------------------------------------
# The fitting machinery
# --------------------------------------------------------------------------------------------
@dataclass
class _State:
    frames: FloatArray
    run_forces: FloatArray
    loads: LoadArrays
    rod: StaticRod
    rolls: FloatArray
    scale: float
    solver: Any = None  # factorised forward Jacobian at this state, once computed
    params: FloatArray | None = None  # fit parameters of this state ...
    pieces: tuple[int, ...] | None = None  # ... for these contact pieces
    dz_dp: FloatArray | None = None  # sensitivity of the Newton unknowns to the parameters


@dataclass
class _FitResult:
    pieces: tuple[int, ...]
    params: FloatArray
    chi2: float
    residual: FloatArray
    jac: FloatArray
    state: _State
    success: bool
    nfev: int
    message: str = ""
    crit: float = math.inf
    extra: dict[str, Any] = field(default_factory=dict)


class _Fitter:
    """Residuals, Jacobians and fits of the equilibrium model against one measured shape."""

    def __init__(
        self,
        problem: Problem,
        sigma: float,
        smoothed: FloatArray,
        opts: _Options,
        roll0: FloatArray | None = None,
        scale0: float = 1.0,
    ) -> None:
        rod = problem.rod
        n = rod.n
        self.problem = problem
        self.n = n
        self.opts = opts
        self.sigma = sigma
        self.y = rod.nodes
        clamps = problem.clamps
        data_len = rod.lengths
        is_clamp = np.zeros(n, dtype=bool)
        is_clamp[list(clamps)] = True
        if opts.lengths == "data":
            base = data_len.copy()
        elif opts.lengths == "clamps":
            base = np.full(n, float(data_len[is_clamp].mean()))
        else:
            sm_len = np.linalg.norm(np.diff(smoothed, axis=0), axis=1)
            free_mean = float(sm_len[~is_clamp].mean())
            # One shared length (and the smoother) assume near-equal pieces; strongly unequal
            # ones would bend the fitted shape wrongly and invent forces.
            spread = float(np.abs(sm_len[~is_clamp] / free_mean - 1.0).max())
            if spread > _UNEQUAL_LENGTHS:
                raise ValueError(
                    f"method='fit' with lengths={opts.lengths!r} needs near-equal pieces "
                    f"(within {_UNEQUAL_LENGTHS:.0%} of their mean), got a spread of {spread:.0%}"
                    "; resample the shape (ds2f_opt.io.resample) or pass lengths='data'"
                )
            base = np.where(is_clamp, data_len, free_mean)
        base[is_clamp] = data_len[is_clamp]
        self.base_lengths = base
        self.fit_scale = opts.lengths == "fit"
        # Force components are bounded (a weakly determined component must not run away).
        total = float(data_len.sum())
        self.max_force = (
            float(opts.max_force)
            if opts.max_force is not None
            else _MAX_FORCE_FACTOR * problem.material.bend_stiffness / total**2
        )
        self.fit_fraction = opts.fraction == "fit"
        self.fixed_fraction = 0.5 if self.fit_fraction else float(opts.fraction)
        # Reference clamp frames: given frames, or the zero-twist frames of the smoothed shape
        # (then every clamp run after the first gets a roll parameter), or clamp_frames=.
        if rod.frames_given:
            ref = rod.frames
        else:
            ref = zero_twist_frames(smoothed)
        self.frames_known = rod.frames_given or opts.clamp_frames is not None
        if opts.clamp_frames is not None:
            ref = ref.copy()
            for c, f in opts.clamp_frames.items():
                ref[c] = f
        self.ref_frames = ref
        self.clamp_pieces = tuple(clamps)
        template = StaticRod(
            base,
            problem.material,
            [ClampPose(c, self.y[c], ref[c]) for c in clamps],
            problem.gravity,
        )
        self.template = template
        # twist="zero" (the paper's literal mode): the clamps' frames are the zero-twist ones.
        fixed_roll = self.frames_known or problem.twist == "zero"
        self.n_roll = 0 if fixed_roll else len(template.clamp_runs) - 1
        self.roll0 = np.zeros(self.n_roll) if roll0 is None else np.asarray(roll0, float)
        self.scale0 = float(scale0)
        free_nodes = np.flatnonzero(~template.fixed_nodes)
        self.free_nodes = free_nodes
        self.rows = (3 * free_nodes[:, None] + np.arange(3)[None]).ravel()
        self.m = self.rows.size
        self.smoothed = smoothed
        # Forward tolerance (scaled residual ~ rotation error, rad): node errors ~ tol · L stay
        # three orders below σ, between 1e-12 and 1e-8.
        self.tol = float(np.clip(1e-3 * sigma / total, 1e-12, 1e-8))
        self._cache: dict[bytes, tuple[_State, bool]] = {}
        self.homotopy_steps = 0
        self.evaluations = 0
        self.newton_iterations = 0
        self.predicted = 0
        self.anchor: _State | None = None
        self.last = self._initial_state()
        self.start_state = self.last

    def _initial_state(self) -> _State:
        """An equilibrium without contacts to start from: Newton from the smoothed shape,
        else from a guessed shape with gravity continuation (:meth:`StaticRod.solve`)."""
        model = self.rod_for(self.roll0, self.scale0)
        zero = model.load_arrays(())
        frames0 = model.initial_frames(self.smoothed)
        frames, rf, ok, it, _ = model.newton(zero, frames0, None, tol=self.tol, max_iter=25)
        self.newton_iterations += it
        if not ok:
            frames, rf, ok, it, _ = model.solve(zero, model.initial_frames(), tol=self.tol)
            self.newton_iterations += it
        self.start_ok = ok
        return _State(frames, rf, zero, model, self.roll0.copy(), self.scale0)

    # ---------------------------------------------------------------- parameters
    def n_params(self, k: int) -> int:
        return 3 * k + (k if self.fit_fraction else 0) + self.n_roll + (1 if self.fit_scale else 0)

    def per_contact(self) -> int:
        return 4 if self.fit_fraction else 3

    def unpack(self, p: FloatArray, k: int) -> tuple[FloatArray, FloatArray, FloatArray, float]:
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
        self, forces: FloatArray, fractions: FloatArray, rolls: FloatArray, scale: float
    ) -> FloatArray:
        parts = [np.asarray(forces, float).reshape(-1)]
        if self.fit_fraction:
            parts.append(np.asarray(fractions, float).reshape(-1))
        parts.append(np.asarray(rolls, float).reshape(-1))
        if self.fit_scale:
            parts.append(np.array([scale]))
        return np.concatenate(parts)

    def bounds(self, k: int) -> tuple[FloatArray, FloatArray]:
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

    def rod_for(self, rolls: FloatArray, scale: float) -> StaticRod:
        t = self.template
        lengths = np.where(t.is_clamp, self.base_lengths, scale * self.base_lengths)
        frames = None
        if self.n_roll:
            frames = self.template.clamp_frames.copy()
            k = 0
            for r, (s, e) in enumerate(t.clamp_runs):
                for _c in range(s, e + 1):
                    if r > 0:
                        frames[k] = frames[k] @ exp_so3(np.array([rolls[r - 1], 0.0, 0.0]))[0]
                    k += 1
        return t.variant(lengths, frames)

    # ---------------------------------------------------------------- evaluation
    def evaluate(self, p: FloatArray, pieces: tuple[int, ...]) -> tuple[_State, bool]:
        key = np.asarray(p, float).tobytes() + np.asarray(pieces, np.int64).tobytes()
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        k = len(pieces)
        if not np.all(np.isfinite(p)):
            return self.last, False
        forces, fr, rolls, scale = self.unpack(np.asarray(p, float), k)
        la = LoadArrays(np.zeros((self.n, 3)), np.zeros((self.n, 3)), np.zeros((self.n, 3)))
        for j, piece in enumerate(pieces):
            la.f[piece] += forces[j]
            la.rf[piece] += fr[j] * forces[j]
        state, ok = None, False
        last = self.anchor
        if (
            last is not None
            and last.dz_dp is not None
            and last.pieces == tuple(pieces)
            and last.params is not None
        ):
            # Predictor: first-order step of the state along its parameter sensitivity.
            model = self.rod_for(np.asarray(rolls, float), scale)
            frames, rf = model._apply(last.frames, last.run_forces, last.dz_dp @ (p - last.params))
            frames, rf, ok, it, _res = model.newton(
                la, frames, rf, tol=self.tol, max_iter=12, solver=last.solver
            )
            self.newton_iterations += it
            self.evaluations += 1
            self.predicted += 1
            if ok:
                state = _State(frames, rf, la, model, np.asarray(rolls, float), scale)
        if not ok:
            state, ok = self._homotopy(self.last, la, np.asarray(rolls, float), scale)
        state.params = np.array(p, dtype=np.float64)
        state.pieces = tuple(pieces)
        if ok:
            self.last = state
        if len(self._cache) > 256:
            self._cache.clear()
        self._cache[key] = (state, ok)
        return state, ok

    def _homotopy(
        self, start: _State, la: LoadArrays, rolls: FloatArray, scale: float
    ) -> tuple[_State, bool]:
        """Equilibrium at (loads, rolls, scale) by Newton from ``start``, else by continuation
        along the straight line from the start's parameters (steps halved on failure)."""

        def at(s: float) -> tuple[StaticRod, LoadArrays, FloatArray, float]:
            r_s = start.rolls + s * (rolls - start.rolls)
            sc = start.scale + s * (scale - start.scale)
            l_s = LoadArrays(
                start.loads.f + s * (la.f - start.loads.f),
                start.loads.rf + s * (la.rf - start.loads.rf),
                start.loads.tau + s * (la.tau - start.loads.tau),
            )
            return self.rod_for(r_s, sc), l_s, r_s, sc

        cur = start
        s_done, ds = 0.0, 1.0
        while s_done < 1.0:
            s_try = min(1.0, s_done + ds)
            model, l_s, r_s, sc = at(s_try)
            frames, rf, ok, it, _res = model.newton(
                l_s, cur.frames, cur.run_forces, tol=self.tol, max_iter=25, solver=cur.solver
            )
            self.evaluations += s_try == 1.0
            self.newton_iterations += it
            if ok:
                cur = _State(frames, rf, l_s, model, r_s, sc)
                s_done = s_try
                ds = min(2.0 * ds, 1.0 - s_done) if s_done < 1.0 else ds
            else:
                ds *= 0.5
                self.homotopy_steps += 1
                if ds < 1.0 / 16.0:
                    model, l_s, r_s, sc = at(1.0)
                    return _State(frames, rf, l_s, model, r_s, sc), False
        return cur, True

    def residual(self, p: FloatArray, pieces: tuple[int, ...]) -> FloatArray:
        state, ok = self.evaluate(p, pieces)
        if not ok:
            return np.full(self.m, 1e6 / max(self.m, 1))
        x = state.rod.nodes(state.frames)
        return ((x - self.y).ravel()[self.rows]) / self.sigma

    def _param_jac_forward(
        self, state: _State, p: FloatArray, pieces: tuple[int, ...]
    ) -> tuple[FloatArray, FloatArray]:
        """∂(forward residual)/∂θ (size, q) and the direct ∂x/∂θ (3(n+1), q)."""
        model = state.rod
        k = len(pieces)
        forces, fr, _rolls, _scale = self.unpack(p, k)
        q = self.n_params(k)
        jp = np.zeros((model.size, q))
        direct = np.zeros((3 * (self.n + 1), q))
        if k:
            jp[:, : 3 * k] = model.load_jacobian(state.frames, pieces, fr)
        i = 3 * k
        if self.fit_fraction:
            if k:
                jp[:, i : i + k] = model.fraction_jacobian(state.frames, pieces, forces)
            i += k
        for r in range(self.n_roll):
            jp[:, i + r] = model.roll_jacobian(state.frames, r + 1)
        i += self.n_roll
        if self.fit_scale:
            dres, dx = model.scale_jacobian(
                state.frames, state.run_forces, state.loads, self.base_lengths
            )
            jp[:, i] = dres
            direct[:, i] = dx.ravel()
        return jp, direct

    def jacobian(self, p: FloatArray, pieces: tuple[int, ...]) -> FloatArray:
        state, ok = self.evaluate(p, pieces)
        q = self.n_params(len(pieces))
        if not ok:
            return np.zeros((self.m, q))
        lu, nj = self._factor(state)
        jp, direct = self._param_jac_forward(state, np.asarray(p, float), pieces)
        dz = -lu.solve(jp)
        state.dz_dp = dz
        self.anchor = state
        dx = nj @ dz + direct
        return dx[self.rows] / self.sigma

    def _factor(self, state: _State) -> tuple[Any, FloatArray]:
        model = state.rod
        if state.solver is None:
            state.solver = model.factor(state.frames, state.run_forces, state.loads)
        nj = model.node_jacobian(state.frames)
        return state.solver, nj

    # ---------------------------------------------------------------- fits
    def typical(self, k: int) -> FloatArray:
        """Typical size of each parameter: the least-squares variables are ``(θ - θ0) / typ``."""
        parts = [np.full(3 * k, _FORCE_TYPICAL)]
        if self.fit_fraction:
            parts.append(np.full(k, 0.25))
        parts.append(np.full(self.n_roll, 0.25))
        if self.fit_scale:
            parts.append(np.array([1e-3]))
        return np.concatenate(parts)

    def fit(
        self, pieces: tuple[int, ...], p0: FloatArray, max_nfev: int | None = None
    ) -> _FitResult:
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
                xtol=1e-8,
                ftol=1e-8,
                gtol=1e-8,
            )
            p, ok_ls, msg, nfev = to_p(sol.x), sol.status > 0, str(sol.message), int(sol.nfev)
        except (ValueError, np.linalg.LinAlgError) as exc:
            p, ok_ls, msg, nfev = p0, False, f"{type(exc).__name__}: {exc}", 0
        state, ok = self.evaluate(p, pieces)
        res = self.residual(p, pieces)
        jac_p = self.jacobian(p, pieces)
        chi2 = float(res @ res) if ok else math.inf
        return _FitResult(pieces, p, chi2, res, jac_p, state, bool(ok and ok_ls), nfev, msg)

    def penalty_per_contact(self) -> float:
        """BIC penalty of one contact: ``penalty · q · ln(m)``."""
        return self.opts.penalty * self.per_contact() * math.log(max(self.m, 2))

    def criterion(self, result: _FitResult) -> float:
        return result.chi2 + len(result.pieces) * self.penalty_per_contact()

    # ---------------------------------------------------------------- score test
    def scores(self, result: _FitResult, candidates: list[int]) -> tuple[FloatArray, FloatArray]:
        """Predicted χ² drop and linearised force for a new contact on each candidate piece."""
        if not candidates:
            return np.zeros(0), np.zeros((0, 3))
        state = result.state
        lu, nj = self._factor(state)
        lj = state.rod.load_jacobian(state.frames, candidates, 0.5)
        a = -(nj @ lu.solve(lj))[self.rows] / self.sigma  # (m, 3C)
        j = result.jac
        if j.size:
            jtj = j.T @ j
            jtj += np.eye(jtj.shape[0]) * 1e-12 * max(float(np.trace(jtj)), 1e-300)
            a = a - j @ np.linalg.solve(jtj, j.T @ a)
        a = a.reshape(self.m, len(candidates), 3)
        mtm = np.einsum("mci,mcj->cij", a, a)
        g = np.einsum("mci,m->ci", a, result.residual)
        mtm += np.eye(3)[None] * 1e-12 * np.trace(mtm, axis1=1, axis2=2)[:, None, None]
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

    # ---------------------------------------------------------------- start vectors
    def start_params(
        self,
        base: _FitResult | None,
        pieces: tuple[int, ...],
        forces: dict[int, FloatArray],
        fractions: dict[int, float] | None = None,
    ) -> FloatArray:
        """Parameters for ``pieces``: forces from ``forces`` (else zero), the rest from ``base``."""
        k = len(pieces)
        f = np.array([forces.get(p, np.zeros(3)) for p in pieces]).reshape(k, 3)
        fr = np.array([(fractions or {}).get(p, 0.5) for p in pieces])
        if base is not None:
            _, _, rolls, scale = self.unpack(base.params, len(base.pieces))
            if not base.pieces and np.any(np.abs(rolls - self.roll0) > math.pi - 1e-6):
                # The contact-free fit's roll is unconstrained (here it sits on a bound).
                rolls = self.roll0
        else:
            rolls, scale = self.roll0, self.scale0
        return self.pack(f, fr, rolls, scale)


# --------------------------------------------------------------------------------------------
# Search over contact pieces
# --------------------------------------------------------------------------------------------
def _result_forces(
    fitter: _Fitter, r: _FitResult
) -> tuple[dict[int, FloatArray], dict[int, float]]:
    forces, fr, _, _ = fitter.unpack(r.params, len(r.pieces))
    return (
        {p: forces[i] for i, p in enumerate(r.pieces)},
        {p: float(fr[i]) for i, p in enumerate(r.pieces)},
    )


class _Search:
    def __init__(self, fitter: _Fitter, opts: _Options) -> None:
        self.fitter = fitter
        self.opts = opts
        self.results: dict[tuple[int, ...], _FitResult] = {}
        self.partial: dict[tuple[int, ...], _FitResult] = {}
        self.n_fits = 0
        self.n_quick = 0

    def fit(
        self,
        pieces: tuple[int, ...],
        base: _FitResult | None,
        forces: dict[int, FloatArray],
        fractions: dict[int, float] | None = None,
        *,
        quick: bool = False,
    ) -> _FitResult:
        """Fit a contact set (cached).  ``quick``: only a few least-squares evaluations
        (:data:`_QUICK_NFEV`), to screen candidates; :meth:`complete` finishes it."""
        pieces = tuple(sorted(pieces))
        fitter = self.fitter
        cached = self.results.get(pieces)
        p0 = fitter.start_params(base, pieces, forces, fractions)
        start_roll = fitter.unpack(p0, len(pieces))[2]
        if cached is not None and (cached.success or not math.isinf(cached.chi2) or quick):
            # The twist is the one strongly non-convex parameter: a start with another twist
            # is fitted again (the better fit is kept); otherwise the cached fit answers.
            tried = cached.extra.get("start_rolls", [])
            if (
                quick
                or not tried
                or any(np.all(np.abs(t - start_roll) <= _ROLL_RESTART) for t in tried)
            ):
                return cached
        if quick and pieces in self.partial:
            return self.partial[pieces]
        fitter.last = base.state if base is not None else fitter.start_state
        r = fitter.fit(pieces, p0, max_nfev=_QUICK_NFEV if quick else None)
        if not quick and not r.success and math.isfinite(r.chi2):
            # Out of evaluations (or a failed trial step): continue once from where it stopped.
            fitter.last = r.state
            r2 = fitter.fit(pieces, r.params)
            if r2.chi2 <= r.chi2:
                r = r2
        r.crit = fitter.criterion(r)
        if quick:
            r.extra["partial"] = True
            self.partial[pieces] = r
            self.n_quick += 1
        else:
            tried = [] if cached is None else list(cached.extra.get("start_rolls", []))
            if cached is not None and not r.chi2 < cached.chi2:
                r = cached  # a retry from another start did no better
            r.extra["start_rolls"] = [*tried, start_roll]
            self.results[pieces] = r
            self.n_fits += 1
        return r

    def complete(self, r: _FitResult) -> _FitResult:
        """The full fit of a screened contact set, continued from its parameters."""
        if not r.extra.get("partial"):
            return r
        if r.pieces in self.results:
            return self.results[r.pieces]
        self.fitter.last = r.state
        full = self.fitter.fit(r.pieces, r.params)
        full.crit = self.fitter.criterion(full)
        if full.chi2 > r.chi2:  # never worse than the screening fit
            full = r
            full.extra = {}
        self.results[r.pieces] = full
        self.n_fits += 1
        return full

    def valid(self, pieces: tuple[int, ...]) -> bool:
        n = self.fitter.n
        clamps = set(self.fitter.clamp_pieces)
        s = sorted(pieces)
        if any(p < 0 or p >= n or p in clamps or p - 1 in clamps or p + 1 in clamps for p in s):
            return False
        return all(b - a >= self.opts.min_separation for a, b in itertools.pairwise(s))

    def candidates(self, pieces: tuple[int, ...]) -> list[int]:
        return [j for j in range(self.fitter.n) if self.valid((*pieces, j))]

    def refine(self, r: _FitResult) -> _FitResult:
        """Move contacts along the rod while χ² drops.

        With fitted fractions the point of a contact is continuous along the rod: a force at
        the end node of piece ``k`` (fraction 1) acts the same as at the start node of piece
        ``k + 1`` (fraction 0).  A contact whose fraction ends on a bound is moved to the
        neighbouring piece at the opposite end (the same equilibrium) and the fit continues
        (:meth:`slide`).  With a fixed fraction, neighbouring pieces are tried instead.
        """
        if self.fitter.fit_fraction:
            return self.slide(r)
        return self.hop(r)

    def slide(self, r: _FitResult) -> _FitResult:
        """Slide contacts whose fraction sits on a bound to the next piece; intermediate
        positions are screening fits, the final one is completed (and slides on if it lands
        on a bound again)."""
        cur = r
        origin = {p: p for p in r.pieces}
        while self.budget_left():
            forces, fracs = _result_forces(self.fitter, cur)
            moved = None
            for idx, p in enumerate(cur.pieces):
                step = (
                    -1 if fracs[p] <= _FRACTION_EDGE else 1 if fracs[p] >= 1 - _FRACTION_EDGE else 0
                )
                if step == 0:
                    continue
                q = p + step
                new = tuple(q if i == idx else x for i, x in enumerate(cur.pieces))
                start = origin.get(p, p)
                if not self.valid(new) or abs(q - start) > self.opts.max_moves:
                    continue
                f2 = {(q if x == p else x): v for x, v in forces.items()}
                r2 = {(q if x == p else x): v for x, v in fracs.items()}
                r2[q] = 1.0 if step < 0 else 0.0
                cand = self.fit(new, cur, f2, r2, quick=True)
                if cand.chi2 < cur.chi2 - 1e-9 * max(cur.chi2, 1.0):
                    origin[q] = start
                    moved = cand
                    break
            if moved is None:
                if not cur.extra.get("partial"):
                    return cur
                cur = self.complete(cur)
                continue
            cur = moved
        return self.complete(cur)

    def relocate(self, r: _FitResult) -> _FitResult:
        """Re-place each contact where the score test puts it given the others.

        A contact placed early (e.g. the single contact that first explained two loads) can
        sit pieces away from any load once another contact joins it; sliding would take one
        fit per piece.  For each contact: the fit without it, the score test there, and a fit
        with it on the best piece if that is elsewhere (kept when χ² drops).
        """
        best = r
        for idx in range(len(r.pieces)):
            if not self.budget_left() or idx >= len(best.pieces):
                break
            rest = tuple(p for i, p in enumerate(best.pieces) if i != idx)
            forces, fracs = _result_forces(self.fitter, best)
            reduced = self.fit(rest, best, forces, fracs)
            cands = self.candidates(rest)
            if not cands:
                continue
            sc, fl = self.scores(reduced, cands)
            j = int(np.argmax(sc))
            q = cands[j]
            if q == best.pieces[idx]:
                continue
            f2, r2 = _result_forces(self.fitter, reduced)
            f2[q] = self.damped_start(reduced, q, fl[j])
            cand = self.fit((*rest, q), reduced, f2, r2)
            if cand.chi2 < best.chi2:
                best = cand
        return best

    def hop(self, r: _FitResult) -> _FitResult:
        best = r
        origin = {p: p for p in r.pieces}
        improved = True
        while improved:
            improved = False
            for idx in range(len(best.pieces)):
                for step in (-1, 1):
                    cur = best
                    while True:
                        p_old = cur.pieces[idx]
                        p_new = p_old + step
                        start = origin.get(p_old, p_old)
                        if abs(p_new - start) > self.opts.max_moves:
                            break
                        new = tuple(p_new if i == idx else q for i, q in enumerate(cur.pieces))
                        if not self.valid(new) or tuple(sorted(new)) != new:
                            break
                        if not self.budget_left():
                            break
                        forces, fracs = _result_forces(self.fitter, cur)
                        forces = {(p_new if q == p_old else q): v for q, v in forces.items()}
                        fracs = {(p_new if q == p_old else q): v for q, v in fracs.items()}
                        cand = self.fit(new, cur, forces, fracs, quick=True)
                        if cand.chi2 < cur.chi2 + _SCREEN_MARGIN * max(cur.chi2, 1.0):
                            cand = self.complete(cand)
                        if cand.chi2 < cur.chi2 - 1e-9 * max(cur.chi2, 1.0):
                            origin[p_new] = start
                            cur = cand
                        else:
                            break
                    if cur is not best:
                        best = cur
                        improved = True
        return best

    def scores(self, r: _FitResult, cands: list[int]) -> tuple[FloatArray, FloatArray]:
        self.fitter.last = r.state
        return self.fitter.scores(r, cands)

    def budget_left(self) -> bool:
        return self.n_fits < self.opts.max_fits

    def add_best(self, r: _FitResult) -> _FitResult | None:
        """Fit the model with one more contact at the most promising pieces; the best one.

        Candidates are the local maxima of the score profile whose predicted χ² drop reaches
        half the penalty of a contact (a gate: a contact far below its penalty is not fitted),
        at most ``n_try`` of them (three from the contact-free model, whose linearisation is
        poorest, else two).
        """
        if len(r.pieces) >= self.opts.max_contacts:
            return None
        cands = self.candidates(r.pieces)
        if not cands:
            return None
        if not r.pieces and self.fitter.n_roll and self.roll_on_bound(r):
            r = self.empty_base()
        s, f = self.scores(r, cands)
        gate = 0.5 * self.fitter.penalty_per_contact()
        order = np.argsort(-s)
        peaks: list[int] = []
        for j in order:
            if s[j] < gate:
                break
            left = s[j - 1] if j > 0 and cands[j - 1] == cands[j] - 1 else -np.inf
            right = s[j + 1] if j + 1 < len(cands) and cands[j + 1] == cands[j] + 1 else -np.inf
            if s[j] >= left and s[j] >= right:
                peaks.append(int(j))
        n_try = 3 if not r.pieces else 2
        best: _FitResult | None = None
        for j in peaks[:n_try]:
            if not self.budget_left():
                break
            forces, fracs = _result_forces(self.fitter, r)
            forces[cands[j]] = self.damped_start(r, cands[j], f[j])
            new = self.fit((*r.pieces, cands[j]), r, forces, fracs, quick=len(peaks) > 1)
            if best is None or new.crit < best.crit:
                best = new
        return None if best is None else self.complete(best)

    def roll_on_bound(self, r: _FitResult) -> bool:
        """Whether a fit's roll ended on its bound (unconstrained, e.g. without contacts)."""
        _, _, rolls, _ = self.fitter.unpack(r.params, len(r.pieces))
        off = np.abs(np.asarray(rolls) - self.fitter.roll0)
        return bool(np.any(off > math.pi - 1e-6))

    def empty_base(self) -> _FitResult:
        """The contact-free model at the start twist (no fit): where contacts are added first.

        The contact-free fit's roll is unconstrained by any load (it may run to a bound); the
        score test and the new contact's fit start from the initial twist instead.
        """
        fitter = self.fitter
        fitter.last = fitter.start_state
        p = fitter.start_params(None, (), {})
        res = fitter.residual(p, ())
        jac = fitter.jacobian(p, ())
        state, ok = fitter.evaluate(p, ())
        r = _FitResult((), p, float(res @ res), res, jac, state, ok, 0)
        r.crit = fitter.criterion(r)
        return r

    def damped_start(self, r: _FitResult, piece: int, f_lin: FloatArray) -> FloatArray:
        """Start force of a new contact: the score test's linearised force ``f_lin`` scaled by
        the best of α = 1/4, 1/2, 1 (increasing, each warm-started from the previous; the
        linearisation from a far model overshoots), 0 if none lowers χ²."""
        fitter = self.fitter
        pieces = tuple(sorted((*r.pieces, piece)))
        forces, fracs = _result_forces(fitter, r)
        best_a, best_chi2 = 0.0, r.chi2
        fitter.last = r.state
        for a in (0.25, 0.5, 1.0):
            forces[piece] = a * np.asarray(f_lin)
            p = fitter.start_params(r, pieces, forces, fracs)
            res = fitter.residual(p, pieces)
            chi2 = float(res @ res)
            if not chi2 < best_chi2:
                break
            best_a, best_chi2 = a, chi2
        fitter.last = r.state
        return best_a * np.asarray(f_lin)

    def prune(self, r: _FitResult) -> _FitResult:
        """Drop contacts while that lowers the criterion (a contact placed early from a poor
        linearisation can become superfluous once a better one is found)."""
        while len(r.pieces) > 1 and self.budget_left():
            new = self.remove_one(r)
            if new is None or new.crit >= r.crit:
                break
            r = new
        return r

    def remove_one(self, r: _FitResult) -> _FitResult | None:
        best = None
        for idx in range(len(r.pieces)):
            pieces = tuple(p for i, p in enumerate(r.pieces) if i != idx)
            forces, fracs = _result_forces(self.fitter, r)
            cand = self.fit(pieces, r, forces, fracs)
            if best is None or cand.crit < best.crit:
                best = cand
        return best

    def run(
        self,
        start: list[tuple[tuple[int, ...], dict[int, FloatArray], dict[int, float]]],
        from_empty: bool = True,
    ) -> _FitResult:
        """Best model by the criterion over two searches: forward selection from the start
        contacts (the initial estimate or a previous frame), and from no contact at all
        (``from_empty``; a warm start from a previous frame skips it)."""
        empty = self.fit((), None, {})
        finals = []
        for pieces, forces, fracs in start:
            kept: list[int] = []
            order = sorted(set(pieces), key=lambda p: -float(np.linalg.norm(forces.get(p, 0.0))))
            for p in order:
                if len(kept) < self.opts.max_contacts and self.valid((*kept, p)):
                    kept.append(p)
            if not kept:
                continue
            # From the initial estimate's own twist and length (not the contact-free fit's,
            # whose roll is unconstrained).
            r = self.prune(self.fit(tuple(kept), None, forces, fracs))
            finals.append(self.forward(self.refine(r) if r.crit < empty.crit else empty))
        if from_empty or not finals:
            finals.append(self.forward(empty))
        ok = [r for r in finals if r.success] or finals
        return min(ok, key=lambda r: r.crit)

    def forward(self, best: _FitResult) -> _FitResult:
        """Forward selection from ``best``, each step followed by pruning and local moves."""
        while self.budget_left():
            new = self.add_best(best)
            if new is None:
                break
            new = self.prune(new)
            if len(new.pieces) > 1:
                new = self.relocate(new)
            if new.crit >= best.crit:
                break
            best = self.refine(new)
        return best


# --------------------------------------------------------------------------------------------
# Estimate assembly
# --------------------------------------------------------------------------------------------
def _initial_guess(
    problem: Problem, smoothed: FloatArray, sigma: float, opts: _Options
) -> tuple[list[tuple[tuple[int, ...], dict[int, FloatArray], dict[int, float]]], float, str]:
    """Contacts of a noise-free estimator run on the smoothed shape, and its twist."""
    if opts.init == "none":
        return [], 0.0, "none"
    from ..estimate import METHODS, estimate

    order = ["svd", "convex"] if opts.init == "auto" else [opts.init]
    for method in order:
        if method not in METHODS:
            continue
        try:
            est = estimate(
                Rod(smoothed, problem.rod.frames if problem.rod.frames_given else None),
                problem.material,
                method=method,
                gravity=problem.gravity,
                model=problem.model,
                twist="solve" if not problem.rod.frames_given else None,
                noise=sigma,
                clamps=problem.clamps,
            )
        except (ImportError, ModuleNotFoundError):
            continue
        except (ValueError, RuntimeError, ArithmeticError, np.linalg.LinAlgError):
            continue
        forces: dict[int, FloatArray] = {}
        for c in est.external_contacts:
            piece = int(np.clip(round(0.5 * (c.first_piece + c.last_piece)), 0, problem.n - 1))
            forces[piece] = forces.get(piece, np.zeros(3)) + c.force
        twist = 0.0
        if est.twist_angles is not None and len(problem.clamps) >= 2:
            a, b = problem.clamps[0], problem.clamps[-1]
            twist = float(np.sum(est.twist_angles[a:b]))
        return [(tuple(forces), forces, {})], twist, method
    return [], 0.0, "none"


def _from_initial(
    est: Estimate, clamps: tuple[int, ...]
) -> tuple[
    tuple[tuple[int, ...], dict[int, FloatArray], dict[int, float]], FloatArray | None, float
]:
    """Start contacts, twist and length scale from a previous estimate (``initial=``).

    A fit's own estimate carries its fractions, rolls and length scale in its diagnostics;
    another method's gives the middle piece of each section and its solved twist.
    """
    forces: dict[int, FloatArray] = {}
    fracs: dict[int, float] = {}
    frac_list = est.diagnostics.get("fit_fractions")
    for i, c in enumerate(est.external_contacts):
        piece = (c.first_piece + c.last_piece) // 2
        forces[piece] = forces.get(piece, np.zeros(3)) + np.asarray(c.force)
        if frac_list is not None and i < len(frac_list) and c.first_piece == c.last_piece:
            fracs[piece] = float(frac_list[i])
    rolls = est.diagnostics.get("fit_rolls")
    if rolls is None and est.twist_angles is not None and len(clamps) >= 2:
        rolls = [float(np.sum(est.twist_angles[clamps[0] : clamps[-1]]))]
    scale = float(est.diagnostics.get("fit_length_scale", 1.0))
    return (
        (tuple(forces), forces, fracs),
        (None if rolls is None else np.asarray(rolls, float)),
        scale,
    )


def _misfit(fitter: _Fitter, r: _FitResult, noise_given: bool) -> bool:
    """Whether a fit leaves χ²/dof above :data:`_CHI2_INACCURATE` (with a given σ)."""
    dof = max(fitter.m - fitter.n_params(len(r.pieces)), 1)
    return noise_given and r.chi2 / dof > _CHI2_INACCURATE


def _auto_lengths(problem: Problem, smoothed: FloatArray) -> str:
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
    close = abs(sm / float(lc.mean()) - 1.0) <= _CLAMP_LENGTH_AGREEMENT
    return "clamps" if agree and close else "fit"


def _twist_angles(frames: FloatArray) -> FloatArray:
    """Twist angle at each joint: frame j against the parallel transport of frame j-1."""
    from ..rod import minimal_rotations

    t = frames[:, :, 0]
    trans = minimal_rotations(t[:-1], t[1:]) @ frames[:-1]
    d1_ref, d1 = trans[:, :, 1], frames[1:, :, 1]
    return np.arctan2(
        np.einsum("ij,ij->i", np.cross(d1_ref, d1), t[1:]), np.einsum("ij,ij->i", d1_ref, d1)
    )


def _build(
    problem: Problem, fitter: _Fitter, r: _FitResult, diag: dict[str, Any], status: Status
) -> Estimate:
    n = problem.n
    state = r.state
    model = state.rod
    nodes = model.nodes(state.frames)
    mrod = Rod(nodes, state.frames)
    eq = model.equilibrium_result(state.frames, state.run_forces, state.loads, True, 0, 0.0)
    couples = elastic_torques(mrod, problem.material, "cable")
    weights = model.weights
    # Balance of the fitted shape's undisturbed pieces (DESIGN.md section 4), relative to the
    # largest |g^i|: the forward model's solve accuracy (the fit's misfit is in chi2_dof).
    rhs = folded_rhs(mrod, couples, weights)
    und = np.ones(n, dtype=bool)
    und[list(r.pieces)] = False
    und[list(problem.clamps)] = False
    bal = balance_residual(mrod, eq.internal_forces, rhs)[und]
    balance_rel = float(
        np.linalg.norm(bal, axis=1).max(initial=0.0)
        / max(float(np.linalg.norm(rhs, axis=1).max()), 1e-300)
    )
    k = len(r.pieces)
    forces, fr, _rolls, _scale = fitter.unpack(r.params, k)
    dof = max(fitter.m - fitter.n_params(k), 1)
    chi2_dof = r.chi2 / dof
    # Covariance of the parameters.
    j = r.jac
    try:
        cov = np.linalg.pinv(j.T @ j, rcond=1e-12, hermitian=True)
    except np.linalg.LinAlgError:
        cov = np.full((j.shape[1], j.shape[1]), np.nan)
    if problem.noise is None:
        cov = cov * max(chi2_dof, 1e-300)
    # Clamp force sensitivities: affine in run forces, contact forces and the length scale.
    clamp_std = _clamp_force_std(fitter, r, cov)
    tangents = mrod.tangents
    disturbed = np.zeros(n, dtype=bool)
    disturbed[list(r.pieces)] = True
    disturbed[list(problem.clamps)] = True
    runs = runs_from_mask(~disturbed)
    edges = mrod.edges
    # Straight runs between disturbances hide the force along them (common.unobservable_runs).
    # (A single free piece between two loads is pinned by the forward model, not by its own
    # balance alone, so only stretches of two or more pieces count here.)
    long_runs = [(a, b) for a, b in runs if b > a]
    run_cond = [run_conditioning(edges, a, b) for a, b in long_runs]
    straight = unobservable_runs(long_runs, run_cond, n)
    status = observability_status(status, straight)
    diag["min_run_conditioning"] = min(run_cond, default=1.0)
    diag["unobservable_runs"] = straight

    def bounding_conditioning(first: int, last: int, direction: FloatArray) -> tuple[float, float]:
        conds, tconds = [], []
        for a, b in runs:
            if b == first - 1 or a == last + 1:
                conds.append(run_conditioning(edges, a, b))
                tconds.append(run_conditioning(edges, a, b, direction))
        if not conds:
            return 1.0, 1.0
        return min(conds), min(tconds)

    contacts: list[Contact] = []
    items: list[tuple[int, Contact]] = []
    tstd: list[float] = []
    nstd: list[float] = []
    for i, p in enumerate(r.pieces):
        t = tangents[p]
        c_f = cov[3 * i : 3 * i + 3, 3 * i : 3 * i + 3]
        std = np.sqrt(np.clip(np.diag(c_f), 0.0, None))
        std_t = float(np.sqrt(max(t @ c_f @ t, 0.0)))
        w, _ = np.linalg.eigh(
            c_f - np.outer(c_f @ t, t) - np.outer(t, t @ c_f) + (t @ c_f @ t) * np.outer(t, t)
        )
        std_n = float(np.sqrt(max(np.sort(w)[-1], 0.0)))  # largest normal std
        fmag = float(np.linalg.norm(forces[i]))
        weak = std_t > 0.25 * max(fmag, 1e-300) or std_t > TANGENTIAL_STD_RATIO * max(std_n, 1e-300)
        tstd.append(std_t)
        nstd.append(std_n)
        cond, _tcond = bounding_conditioning(p, p, t)
        items.append(
            (
                p,
                Contact(
                    first_piece=p,
                    last_piece=p,
                    point=nodes[p] + fr[i] * edges[p],
                    force=forces[i],
                    torque=np.zeros(3),
                    at_end=p == 0 or p == n - 1,
                    clamp=False,
                    at_node=False,
                    residual=balance_rel,
                    conditioning=cond,
                    tangential_weak=weak,
                    tangent=t,
                    force_std=std,
                ),
            )
        )
    for ci, (s, e) in enumerate(model.clamp_runs):
        f = eq.clamp_forces[ci]
        g_after = eq.internal_forces[e]
        h = section_moment(mrod, couples, weights, s, e, g_after)
        pts = nodes[s : e + 2]
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        half = 0.5 * cum[-1]
        kk = int(np.clip(np.searchsorted(cum, half) - 1, 0, len(seg) - 1))
        point = pts[kk] + (half - cum[kk]) / seg[kk] * (pts[kk + 1] - pts[kk])
        torque = h - np.cross(point - nodes[s], f)
        tan = tangents[s : e + 1].sum(axis=0)
        tan = tan / np.linalg.norm(tan)
        cond, _ = bounding_conditioning(s, e, tan)
        items.append(
            (
                s,
                Contact(
                    first_piece=s,
                    last_piece=e,
                    point=point,
                    force=f,
                    torque=torque,
                    at_end=s == 0 or e == n - 1,
                    clamp=True,
                    at_node=False,
                    residual=balance_rel,
                    conditioning=cond,
                    tangential_weak=False,
                    tangent=tan,
                    force_std=clamp_std[ci],
                ),
            )
        )
    contacts = [c for _, c in sorted(items, key=lambda it: it[0])]
    # Internal forces: model G^i (disturbed pieces carry the following run's value).
    internal = eq.internal_forces.copy()
    _, _, rolls, scale = fitter.unpack(r.params, k)
    diag.update(
        {
            "chi2": r.chi2,
            "chi2_dof": chi2_dof,
            "dof": dof,
            "noise": fitter.sigma,
            "noise_given": problem.noise is not None,
            "n_contacts": k,
            "criterion": r.crit,
            "fit_pieces": list(r.pieces),
            "fit_fractions": [float(v) for v in fr],
            "fit_rolls": [float(v) for v in rolls],
            "fit_tangential_std": tstd,
            "fit_normal_std": nstd,
            "fit_length_scale": float(scale),
            "piece_length": float(scale * fitter.base_lengths[~model.is_clamp].mean())
            if model.n_free
            else float(fitter.base_lengths.mean()),
            "rms_node_residual": float(np.sqrt(r.chi2 / max(fitter.m, 1)) * fitter.sigma),
            "forward_residual": balance_rel,
        }
    )
    twist = problem.twist
    angles = None if problem.rod.frames_given else _twist_angles(state.frames)
    return Estimate(
        contacts=tuple(contacts),
        disturbed=disturbed,
        internal_forces=internal,
        status=status,
        method="fit",
        twist=twist,
        twist_angles=angles,
        diagnostics=diag,
    )


def _clamp_force_std(fitter: _Fitter, r: _FitResult, cov: FloatArray) -> list[FloatArray]:
    """Standard errors of the clamp reactions by the chain rule through the forward state."""
    state = r.state
    model = state.rod
    k = len(r.pieces)
    p = r.params
    lu, _ = fitter._factor(state)
    jp, _ = fitter._param_jac_forward(state, p, r.pieces)
    dz = -lu.solve(jp)  # (size, q)
    d_run = dz[3 * model.n_free :].reshape(model.n_inner, 3, dz.shape[1]) * model.force_scale
    base_cf = model.equilibrium_result(
        state.frames, state.run_forces, state.loads, True, 0, 0.0
    ).clamp_forces
    q = p.size
    grad = np.zeros((len(model.clamp_runs), 3, q))
    # Through the run forces (affine): unit perturbations.
    for kk in range(model.n_inner):
        for d in range(3):
            rf = state.run_forces.copy()
            rf[kk, d] += 1.0
            cf = model.equilibrium_result(state.frames, rf, state.loads, True, 0, 0.0).clamp_forces
            grad += (cf - base_cf)[:, :, None] * d_run[kk, d][None, None, :]
    # Direct dependence on the contact forces.
    forces, fr, _, _ = fitter.unpack(p, k)
    for i, piece in enumerate(r.pieces):
        for d in range(3):
            la = LoadArrays(state.loads.f.copy(), state.loads.rf.copy(), state.loads.tau.copy())
            la.f[piece, d] += 1.0
            la.rf[piece, d] += fr[i]
            cf = model.equilibrium_result(
                state.frames, state.run_forces, la, True, 0, 0.0
            ).clamp_forces
            grad[:, :, 3 * i + d] += cf - base_cf
    del forces
    out = []
    for ci in range(len(model.clamp_runs)):
        g = grad[ci]
        out.append(np.sqrt(np.clip(np.einsum("iq,qr,ir->i", g, cov, g), 0.0, None)))
    return out


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------
def solve(problem: Problem, **options: Any) -> Estimate:
    """Fit the static equilibrium shape of the rod to the measured nodes (module docstring).

    Parameters
    ----------
    problem : Problem
        ``problem.rod`` holds the measured nodes (m); ``problem.clamps`` the pieces whose
        poses are known (required); ``problem.noise`` the node noise σ (m), estimated if None.
    **options
        See the module docstring.

    Returns
    -------
    Estimate
        Contacts (clamps included) with ``force_std``; diagnostics ``chi2``, ``chi2_dof``,
        ``noise``, ``n_contacts``, ``fit_pieces``, ``fit_fractions``, ``fit_rolls``,
        ``fit_length_scale``, ``n_fits``, ``evaluations``, ``time_s`` ...
    """
    t0 = time.perf_counter()
    opts = _parse_options(problem, options)
    if problem.model != "cable":
        raise ValueError(
            f"method='fit' models the cable rod (model='cable'), got model={problem.model!r}"
        )
    if problem.torques_given:
        raise ValueError(
            "method='fit' computes the couples from its own model; do not pass torques="
        )
    if not problem.clamps:
        raise ValueError(
            "method='fit' needs clamps= (pieces whose poses are known: the fitted rod is "
            "held there)"
        )
    from .. import io

    rod = problem.rod
    ell = float(rod.lengths.mean())
    if problem.noise is not None:
        sigma_data = float(problem.noise)
    else:
        sigma_data = float(io.estimate_noise(rod.nodes))
    sigma = max(sigma_data, _SIGMA_FLOOR * ell)
    if sigma_data > 0 and opts.smoothing != "none":
        smoothed = io.smooth(rod.nodes, opts.smoothing, noise=sigma_data, clamps=problem.clamps)
    else:
        smoothed = np.array(rod.nodes)
    diag: dict[str, Any] = {}
    roll0, scale0 = None, 1.0
    if opts.initial is not None:
        start_item, roll0, scale0 = _from_initial(opts.initial, problem.clamps)
        starts = [start_item] if start_item[0] else []
        diag["init"] = "initial"
    else:
        starts, twist0, init_used = _initial_guess(problem, smoothed, sigma_data, opts)
        diag["init"] = init_used
        if not rod.frames_given and len(problem.clamps) >= 2:
            roll0 = None if twist0 == 0.0 else np.array([twist0])
    known = rod.frames_given or opts.clamp_frames is not None or problem.twist == "zero"
    n_roll = 0 if known else max(len(consecutive_runs(problem.clamps)) - 1, 0)
    if roll0 is not None and roll0.size != n_roll:
        roll0 = None
    if opts.lengths == "auto":
        mode = "data" if problem.noise == 0 else _auto_lengths(problem, smoothed)
        opts = dataclasses.replace(opts, lengths=mode)
    diag["lengths"] = opts.lengths
    fitter = _Fitter(problem, sigma, smoothed, opts, roll0=roll0, scale0=scale0)
    search = _Search(fitter, opts)
    if opts.pieces is not None:
        forces = starts[0][1] if starts else {}
        best = search.fit(opts.pieces, None, {p: forces.get(p, np.zeros(3)) for p in opts.pieces})
    else:
        best = search.run(starts, from_empty=opts.initial is None)
        # A fit that cannot explain the data with an unknown twist may sit in a wrong twist
        # basin: search again from other start twists, keep the best by the criterion.
        if fitter.n_roll and _misfit(fitter, best, problem.noise is not None):
            for offset in _ROLL_OFFSETS:
                alt_f = _Fitter(problem, sigma, smoothed, opts, roll0=fitter.roll0 + offset)
                alt_s = _Search(alt_f, opts)
                alt = alt_s.run(starts, from_empty=True)
                search.n_fits += alt_s.n_fits
                search.n_quick += alt_s.n_quick
                diag["twist_restarts"] = diag.get("twist_restarts", 0) + 1
                if alt.success and alt.crit < best.crit:
                    fitter, best = alt_f, alt
                if not _misfit(fitter, best, problem.noise is not None):
                    break
    ok = best.success
    k = len(best.pieces)
    chi2_dof = best.chi2 / max(fitter.m - fitter.n_params(k), 1)
    if not ok:
        status = Status(
            False, "not_converged", f"least squares or forward solve failed: {best.message}"
        )
    elif problem.noise is not None and problem.noise > 0 and chi2_dof > _CHI2_INACCURATE:
        status = Status(
            True, "inaccurate", f"chi2/dof = {chi2_dof:.3g} > {_CHI2_INACCURATE} at the given noise"
        )
    else:
        status = Status(True, "ok", "")
    diag.update(
        {
            "n_fits": search.n_fits,
            "n_screening_fits": search.n_quick,
            "evaluations": fitter.evaluations,
            "newton_iterations": fitter.newton_iterations,
            "predicted_starts": fitter.predicted,
            "homotopy_halvings": fitter.homotopy_steps,
        }
    )
    diag["time_s"] = time.perf_counter() - t0
    return _build(problem, fitter, best, diag, status)
