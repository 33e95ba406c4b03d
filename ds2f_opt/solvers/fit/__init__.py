"""``method="fit"``: contact forces from noisy measured shapes by fitting a static rod.

Smooth-then-differentiate estimators take second differences of the measured nodes (the
couples), which amplifies node noise by ``~1/ℓ²`` (DESIGN.md section 7).  This method never
differentiates the data: it fits the static equilibrium shape of the discrete cable rod
(:mod:`ds2f_opt.statics`) to the measured nodes, with the contact forces as parameters
(DESIGN.md section 5, ``fit``; beyond the paper, docs/method.md section 7: the paper's balance
of each piece, its section "Formulation" and DESIGN.md section 4, is solved for the shape
instead of evaluated on the measured one).

Model (:mod:`.model`)
    The clamp pieces (``clamps=``, required) are held at their known poses (their nodes are
    exact); contact ``k`` is a dead point force ``f_k`` on piece ``p_k`` at fraction ``r_k``
    along it; for positions-only input without ``clamp_frames=`` one roll per clamp run after
    the first (the twist between the clamps; with a given curved rest shape the first clamp's
    roll too); optionally one length of the free pieces, a rest-curvature nuisance
    (``rest_curvature``) and kinks next to the clamps (``clamp_angle``), each with a Gaussian
    prior.
Fit (:mod:`.model`)
    Weighted least squares of the free nodes, ``χ²(θ) = Σ_k |x_k(θ) - y_k|² / σ²``, ``σ`` from
    ``noise=`` or estimated from third differences (:func:`ds2f_opt.io.estimate_noise`), with
    exact derivatives through the forward model.  The measured shape is smoothed only to start
    Newton and the initial estimate (:mod:`.start`).
Criterion (:mod:`.search`)
    Contacts are placed by a score test and forward selection with pruning and local moves,
    from the initial estimate (``init=``, ``initial=``) and from the contact-free model; their
    number minimises ``BIC = χ² + penalty · K · q · ln(m)``.
Straight or curved at rest (``rest_curvature="auto"``, default; docs/method.md section 10)
    When the shape fits an exact model within its noise, :func:`rest_gate` tests at the
    straight-rest fit whether a rest-curvature nuisance may explain the data better; if so,
    the search with the nuisance runs and the fit of the smallest Laplace ``-2 ln`` evidence
    (:meth:`.model.Fitter.log_evidence`) of the two searches is kept (:func:`_choose_rest`).
Model error (noise not given; docs/method.md section 10)
    When even the best model leaves ``χ²/dof`` above :data:`CHI2_INACCURATE` at the
    third-difference σ, σ becomes the contact-free model's residual σ, the search runs again,
    and contacts whose look-elsewhere corrected Wald p-value (covariance inflated by the
    residual's lag-one correlation, :func:`error_inflation`) exceeds
    :data:`SIGNIFICANCE_LEVEL` are removed (:func:`_prune_insignificant`).
Uncertainty (:mod:`.result`)
    ``Cov(θ) = (Jᵀ J)^{-1}``: ``Contact.force_std`` of contacts and clamp reactions,
    ``Contact.significance``, ``tangential_weak`` flags, ``chi2_dof`` (goodness of fit) in the
    diagnostics.  Not a success (status ``inaccurate``): a force on its bound, a search that
    stopped at ``max_contacts`` while the score test asks for more, a χ² that does not fit a
    given σ (``χ²/dof`` above :data:`CHI2_INACCURATE`, or ``χ²`` more than
    :data:`CHI2_EXCESS_INACCURATE` standard deviations ``√(2 dof)`` above ``dof``).
Frames (:mod:`.stream`)
    Over the frames of one wire (``ds2f_opt.Estimator``) each fit starts from the previous
    frame's (``initial=``: its contacts, equilibrium and rolls, within the bounds of the cold
    frame that started the stream) unless that one failed or the wire jumped.

Options (declared and documented in :mod:`.options`; ``ds2f_opt.methods()["fit"].describe()``)
    ``max_contacts``, ``pieces``, ``fraction``, ``lengths``, ``penalty``, ``init``,
    ``initial`` (a previous fit, read from its ``Estimate.warm_start``), ``min_separation``,
    ``max_moves``, ``max_nfev``, ``max_fits``, ``smooth`` (the start shape's smoother;
    ``"auto"`` = ``"bending"``), ``clamp_frames``, ``max_force``, ``rest_curvature``,
    ``force_prior``, ``rest_length`` and ``clamp_angle``.

The measurements behind the defaults: docs/method.md, "Implementation history: fit method".
"""

from __future__ import annotations

import itertools
import math
import time
from typing import Any

import numpy as np

from ...identification import lag_one_correlation
from ...problem import Problem
from ...registry import Capabilities, Method, Options
from ...results import Estimate, Status, StatusCode
from ...rod import FloatArray
from ...sections import build_estimate
from .model import (
    FitResult,
    Fitter,
    parameter_covariance,
    placement_prior,
    rest_nuisance,
    wald_statistics,
)
from .options import CLAMP_ANGLE_PRIOR, OPTIONS, REST_CURVATURE_PRIOR, check_problem
from .result import TANGENTIAL_STD_RATIO, candidate_sites, fit_estimate, significance
from .search import Search, Start
from .start import INIT_METHODS, FitState, auto_lengths, initial_guess, warm_start
from .stream import FitStream

__all__ = [
    "CHI2_EXCESS_INACCURATE",
    "CHI2_INACCURATE",
    "METHOD",
    "TANGENTIAL_STD_RATIO",
    "FitState",
    "FitStream",
    "solve",
]

#: Start-twist offsets (rad) tried when a fit with an unknown twist cannot explain the data.
ROLL_OFFSETS = (math.pi / 2, -math.pi / 2, math.pi)
#: Relative floor of σ (times the mean piece length) for noise-free input.
SIGMA_FLOOR = 1e-7
#: χ²/dof above this (with a given σ) marks the fit "inaccurate" (model or noise mismatch).
CHI2_INACCURATE = 4.0
#: χ² more than this many of its standard deviations ``√(2 dof)`` above ``dof`` (with a
#: given σ) also marks the fit "inaccurate": for many nodes a χ²/dof well below 4 is already
#: far outside the noise (dof = 170: χ²/dof above 1.54).
CHI2_EXCESS_INACCURATE = 5.0
#: With ``noise=0`` (exact nodes), an RMS node residual above this times the mean piece
#: length marks the fit "inaccurate": far above the forward model's round-off, far below
#: any measurement error.
NOISE_FREE_RMS = 1e-4
#: Largest lag-one residual correlation used to inflate the covariance (factor 19 at most).
MAX_CORRELATION = 0.9
#: A residual lag-one correlation above this is model error, not node noise.
WHITE_CORRELATION = 0.5
#: A contact whose look-elsewhere corrected p-value exceeds this is removed.
SIGNIFICANCE_LEVEL = 0.01
#: ``rest_curvature="auto"`` runs the search with a rest-curvature nuisance when
#: :func:`rest_gate` (a predicted ``-2 ln`` evidence difference) is below this.
REST_GATE = 0.0
#: ``-2 ln`` of the prior odds of the models with kinks next to the clamps against those
#: without (:func:`_choose_rest`): 1 to 20, a kink is taken on strong evidence only (the clamp
#: pieces of a camera frame are often exact: replaced by the known clamp poses).
KINK_PRIOR = 6.0
#: A straight-or-curved rest choice whose two ``-2 ln`` evidences differ by less than this (a
#: Bayes factor below 20) is reported as ambiguous in the status message.
REST_AMBIGUOUS = 6.0


def solve(problem: Problem) -> Estimate:
    """Fit the static equilibrium shape of the rod to the measured nodes (module docstring).

    Parameters
    ----------
    problem : Problem
        ``problem.rod`` holds the measured nodes (m); ``problem.clamps`` the pieces whose
        poses are known (required); ``problem.noise`` the node noise σ (m), estimated if None;
        ``problem.options`` the method's options.

    Returns
    -------
    Estimate
        Contacts (clamps included) with ``force_std``; ``warm_start`` a :class:`FitState`;
        diagnostics ``chi2``, ``chi2_dof``, ``noise``, ``n_contacts``, ``fit_pieces``,
        ``fit_fractions``, ``fit_rolls``, ``fit_length_scale``, ``n_fits``, ``evaluations``,
        ``time_s`` ...

    Raises
    ------
    ValueError
        Options that do not fit the problem (:func:`.options.check_problem`), or strongly
        unequal pieces with a shared length.
    """
    t0 = time.perf_counter()
    opts = check_problem(problem)
    warm = opts.initial.warm_start if opts.initial is not None else None
    sigma_data, sigma, smoothed = _noise_and_start_shape(problem, opts.smooth, warm)
    diag: dict[str, Any] = {}
    starts, roll0, scale0, diag["init"] = _starts(problem, opts, smoothed, sigma_data)
    if opts.lengths == "auto":
        mode = "data" if problem.noise == 0 else auto_lengths(problem, smoothed)
        opts = opts.replace(lengths=mode)
    diag["lengths"] = opts.lengths
    auto_rest = opts.rest_curvature == "auto"
    if auto_rest:
        # A frame of a stream keeps the previous frame's choice (rest curvature and kinks).
        initial = opts.initial
        prior = None if initial is None else initial.diagnostics.get("rest_curvature_prior")
        opts = opts.replace(rest_curvature=float(prior) if prior is not None else 0.0)
        if prior is not None and opts.clamp_angle == 0:
            opts = opts.replace(clamp_angle=float(initial.diagnostics["clamp_angle_prior"]))
        auto_rest = prior is None
    fitter, search, best = _fit_model(problem, opts, sigma, smoothed, starts, roll0, scale0, diag)
    if opts.init == "auto" and diag["init"] == "svd":
        fitter, search, best = _second_init(
            problem, opts, sigma, sigma_data, smoothed, scale0, diag, (fitter, search, best)
        )
    if problem.noise is None and opts.pieces is None and _model_error(fitter, best):
        # Even the best model leaves far more than the data's own (third-difference) noise,
        # or a residual correlated along the wire: model error (rest shape, stiffness,
        # correlated measurement error).  Contacts are then judged against the contact-free
        # model's residual instead.
        sigma = _contact_free_noise(
            problem, opts, sigma, smoothed, roll0, scale0, fitter.kept_reference
        )
        diag["model_error"] = True
        n_fits, n_quick = search.n_fits, search.n_quick
        fitter, search, best = _fit_model(
            problem, opts, sigma, smoothed, starts, roll0, scale0, diag
        )
        search.n_fits += n_fits
        search.n_quick += n_quick
    elif auto_rest:
        # The data are those of an exact model and white noise (σ given, or no model error
        # at the data's own σ): the rest shape may still be curved.
        fitter, search, best = _choose_rest(
            problem, opts, sigma, smoothed, starts, roll0, scale0, diag, (fitter, search, best)
        )
    if diag.get("model_error"):
        best = _prune_insignificant(problem, fitter, search, best, diag)
    if opts.pieces is None and opts.max_contacts and len(best.pieces) >= opts.max_contacts:
        _check_cap(fitter, search, best, diag)
    else:
        diag["error_inflation"] = error_inflation(fitter, best)[0]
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
    try:
        return fit_estimate(problem, fitter, best, diag, _status(problem, fitter, best, diag))
    except ValueError as exc:  # the best fit's shape is no rod (a diverged fit): a failure
        status = Status(StatusCode.NOT_CONVERGED, f"the fitted shape is not a valid rod: {exc}")
        return build_estimate(problem, [], method="fit", diagnostics=diag, status=status)


def _fit_model(
    problem: Problem,
    opts: Options,
    sigma: float,
    smoothed: FloatArray,
    starts: list[Start],
    roll0: FloatArray | None,
    scale0: float,
    diag: dict[str, Any],
) -> tuple[Fitter, Search, FitResult]:
    """The model search at node noise ``sigma`` (m): fitter, search and best fit."""
    warm = opts.initial.warm_start if opts.initial is not None else None
    fitter = Fitter(problem, sigma, smoothed, opts, roll0=roll0, scale0=scale0, warm=warm)
    if fitter.roll_first:
        fitter = _first_roll_start(problem, fitter, diag)
    search = _search(fitter, opts)
    if opts.pieces is not None:
        forces = starts[0].forces if starts else {}
        best = search.fit(opts.pieces, None, {p: forces.get(p, np.zeros(3)) for p in opts.pieces})
    else:
        best = search.run(starts, from_empty=opts.initial is None)
        failed = not math.isfinite(best.chi2)
        if fitter.n_roll and (failed or _misfit(fitter, best, problem.noise is not None)):
            fitter, best = _twist_restarts(problem, fitter, search, best, starts, diag)
    return fitter, search, best


def _placements(search: Search) -> int:
    """Number of pieces a contact may go on (the prior of a contact's piece)."""
    return len(search.candidates(()))


def rest_gate(
    fitter: Fitter, r: FitResult, placements: int, rest_map: FloatArray, rest_prior: FloatArray
) -> float:
    """How much an extra rest nuisance (``rest_map`` @ c rest joint rotations, ``c`` of prior
    standard deviations ``rest_prior``: :func:`~.model.rest_nuisance`) may gain over the fit
    ``r``, linearised at ``r``: the smallest predicted
    :meth:`~.model.Fitter.log_evidence` of the nuisance with any subset of ``r``'s contacts
    (each dropped contact's force set to zero along the fit's Jacobian, the rest refitted by
    linear least squares with the priors as rows) minus ``r``'s own (``placements``: the
    candidate pieces of a contact).  Negative: the nuisance model may explain the data
    better (a rest curvature taken for contacts), and :func:`_choose_rest` runs its search;
    ``inf`` for a fit without a finite χ²."""
    e_straight = fitter.log_evidence(r, placements)
    if not math.isfinite(e_straight):
        return math.inf
    k = len(r.pieces)
    q = r.jac.shape[1]
    n_z = rest_map.shape[1]
    extra = np.zeros((r.jac.shape[0], n_z))  # no entry in a given nuisance's prior rows
    extra[: fitter.m] = fitter.nuisance_columns(r, rest_map)
    jac = np.hstack([r.jac, extra])
    scales = np.concatenate([fitter.prior_scales(k), rest_prior])
    params = np.concatenate([r.params, np.zeros(n_z)])
    per = fitter.per_contact()
    best = math.inf
    for keep in itertools.product((True, False), repeat=k):
        kept = [i for i in range(k) if keep[i]]
        cols = [3 * i + a for i in kept for a in range(3)]
        if per == 4:
            cols += [3 * k + i for i in kept]
        cols += list(range(per * k, q + n_z))
        dropped = [3 * i + a for i in range(k) if not keep[i] for a in range(3)]
        res = r.residual - jac[:, dropped] @ params[dropped]
        # Prior rows: the kept forces' N(0, F0²) and the new nuisance's.
        prior_cols = [c for c in cols if c < 3 * k or c >= q]
        prior = np.zeros((len(prior_cols), len(cols)))
        prior[np.arange(len(prior_cols)), [cols.index(c) for c in prior_cols]] = 1.0
        prior /= scales[prior_cols][:, None]
        a = np.vstack([jac[:, cols], prior])
        b = np.concatenate([res, params[prior_cols] / scales[prior_cols]])
        step = np.linalg.lstsq(a, -b, rcond=None)[0]
        chi2 = float(np.sum((b + a @ step) ** 2))
        s = scales[cols]
        sign, logdet = np.linalg.slogdet(s[:, None] * (a.T @ a) * s[None, :])
        if sign <= 0:
            continue
        best = min(best, chi2 + logdet + placement_prior(placements, len(kept)))
    return best - e_straight


def _rest_models(opts: Options, frames_known: bool) -> dict[str, tuple[float, float]]:
    """The models ``rest_curvature="auto"`` weighs against the straight rest: label ->
    (rest-curvature prior, 1/m; clamp-kink prior, rad).  A ``clamp_angle`` given by the user
    is kept in every model; with the clamps' orientations known (``frames_known``: frames or
    ``clamp_frames`` given) there are no kinks to weigh."""
    curvature, kink = REST_CURVATURE_PRIOR, CLAMP_ANGLE_PRIOR
    if opts.clamp_angle > 0 or frames_known:
        return {"curved": (curvature, float(opts.clamp_angle))}
    return {"curved": (curvature, 0.0), "kinks": (0.0, kink), "curved+kinks": (curvature, kink)}


def _choose_rest(
    problem: Problem,
    opts: Options,
    sigma: float,
    smoothed: FloatArray,
    starts: list[Start],
    roll0: FloatArray | None,
    scale0: float,
    diag: dict[str, Any],
    straight: tuple[Fitter, Search, FitResult],
) -> tuple[Fitter, Search, FitResult]:
    """Option ``rest_curvature="auto"``: which model explains the data: a straight rest, a
    smooth rest curvature of :data:`~.options.REST_CURVATURE_PRIOR`, kinks next to the clamps
    of :data:`~.options.CLAMP_ANGLE_PRIOR` (clamp pieces seen as noisily as the rest), or
    both (:func:`_rest_models`).

    ``straight`` is the straight-rest model search (fitter, search, best).  For each other
    model whose :func:`rest_gate` plus its prior odds is negative, its search runs, started
    also from the straight search's contacts; of every full fit of the searches run, the one of the
    smallest :meth:`~.model.Fitter.log_evidence` (plus :data:`KINK_PRIOR` for a model with
    kinks) is returned, continued once if it ran out of evaluations.  ``diag["rest_model"]``:
    the chosen model's label (``"straight"`` when no gate opened); ``diag["rest_nuisance"]``:
    whether it has the rest curvature; ``diag["rest_evidence"]``: ``{label: smallest -2 ln
    evidence}`` of the models searched (with the prior odds);
    ``diag["rest_gate"]``: the smallest gate (``diag["rest_gates"]`` by model)."""
    fitter, search, best = straight
    gates = {}
    models_of = _rest_models(opts, fitter.frames_known)
    placements = _placements(search)

    def added_kink(label: str) -> float:
        """The kink prior a model adds to the straight fit's (0: the user's, or none)."""
        kink = models_of[label][1]
        return 0.0 if kink == opts.clamp_angle else kink

    def odds(label: str) -> float:
        """``-2 ln`` prior odds of a model against the straight rest."""
        return KINK_PRIOR if label in models_of and added_kink(label) > 0 else 0.0

    for label, (curvature, _) in models_of.items():
        extra = rest_nuisance(
            problem, fitter.base_lengths, curvature, opts.rest_length, added_kink(label)
        )
        gates[label] = rest_gate(fitter, best, placements, *extra)
    diag["rest_gates"] = gates
    diag["rest_gate"] = min(gates.values())
    diag["rest_model"] = "straight"
    diag["rest_nuisance"] = False
    opened = [label for label, g in gates.items() if g + odds(label) < REST_GATE]
    if not opened:
        return straight

    def smallest(f: Fitter, s: Search) -> tuple[float, FitResult | None]:
        """The fit of the smallest evidence; one that ran out of evaluations is continued
        once from where it stopped (kept if its χ² is no worse)."""
        scored = [(f.log_evidence(r, placements), r) for r in s.results.values()]
        scored = [(e, r) for e, r in scored if math.isfinite(e)]
        if not scored:
            return math.inf, None
        e, r = min(scored, key=lambda t: t[0])
        if not r.success:
            f.last = r.state
            more = f.fit(r.pieces, r.params)
            more.crit = f.criterion(more)
            s.n_fits += 1
            if more.chi2 <= r.chi2:
                s.results[r.pieces] = more
                e, r = f.log_evidence(more, placements), more
        return e, r

    seeded = [*starts, _as_start(fitter, best)] if best.pieces else list(starts)
    models = {"straight": (fitter, search)}
    for label in opened:
        curvature, kink = models_of[label]
        other = opts.replace(rest_curvature=curvature, clamp_angle=kink)
        f, s, _ = _fit_model(problem, other, sigma, smoothed, seeded, roll0, scale0, diag)
        models[label] = (f, s)
    chosen = {label: smallest(f, s) for label, (f, s) in models.items()}
    chosen = {label: (e + odds(label), r) for label, (e, r) in chosen.items()}
    diag["rest_evidence"] = {label: e for label, (e, _) in chosen.items()}
    diag["rest_pieces"] = {
        label: None if r is None else list(r.pieces) for label, (_, r) in chosen.items()
    }
    label = min(chosen, key=lambda name: chosen[name][0])
    r = chosen[label][1]
    n_fits = sum(s.n_fits for _, s in models.values())
    n_quick = sum(s.n_quick for _, s in models.values())
    if r is None:
        return straight
    f, s = models[label]
    s.n_fits, s.n_quick = n_fits, n_quick
    diag["rest_model"] = label
    diag["rest_nuisance"] = label in models_of and models_of[label][0] > 0
    return f, s, r


def _as_start(fitter: Fitter, r: FitResult) -> Start:
    """A fit's contacts as a search start: pieces, forces (N) and fractions by piece."""
    forces, fractions = fitter.unpack(r.params, len(r.pieces))[:2]
    return Start(
        r.pieces,
        {p: forces[i] for i, p in enumerate(r.pieces)},
        {p: float(fractions[i]) for i, p in enumerate(r.pieces)},
    )


def _check_cap(fitter: Fitter, search: Search, best: FitResult, diag: dict[str, Any]) -> None:
    """Record in ``diag["cap_binding"]`` the piece where one more contact would still lower
    the criterion (its score-test χ² drop above a contact's BIC penalty) when the search
    stopped at ``max_contacts``."""
    cands = search.candidates(best.pieces)
    if not cands or not best.success:
        return
    s, _ = search.scores(best, cands)
    j = int(np.argmax(s))
    if s[j] > fitter.penalty_per_contact():
        diag["cap_binding"] = int(cands[j])


def _first_roll_start(problem: Problem, fitter: Fitter, diag: dict[str, Any]) -> Fitter:
    """With a given curved rest shape and positions only, the first clamp's roll against the
    rest shape is strongly non-convex: the contact-free model is fitted from the start roll
    turned by each of 0 and :data:`ROLL_OFFSETS`, and the search starts from the best."""
    best_f, best_chi2 = fitter, math.inf
    for offset in (0.0, *ROLL_OFFSETS):
        roll0 = fitter.roll0.copy()
        roll0[0] += offset
        ref = fitter.kept_reference
        f = Fitter(problem, fitter.sigma, fitter.smoothed, fitter.opts, roll0=roll0, reference=ref)
        r = _search(f, fitter.opts).fit((), None, {})
        if r.chi2 < best_chi2:
            _, _, rolls, _ = f.unpack(r.params, 0)
            best_chi2 = r.chi2
            best_f = Fitter(
                problem, fitter.sigma, fitter.smoothed, fitter.opts, roll0=rolls, reference=ref
            )
    diag["first_roll_start"] = float(best_f.roll0[0])
    return best_f


def _contact_free_noise(
    problem: Problem,
    opts: Options,
    sigma: float,
    smoothed: FloatArray,
    roll0: FloatArray | None,
    scale0: float,
    reference: FloatArray | None,
) -> float:
    """σ (m) of the search after model error was detected: the white-noise σ of the
    contact-free model's residual (its correlation enters the contacts' significance, not σ:
    a real contact's own residual is smooth too and must still be found), never below the
    third-difference estimate ``sigma``; ``reference``: the clamp reference frames kept from
    a previous fit (:class:`~.model.Fitter`)."""
    fitter = Fitter(problem, sigma, smoothed, opts, roll0=roll0, scale0=scale0, reference=reference)
    r = _search(fitter, opts).fit((), None, {})
    white, _ = residual_noise(fitter, r)
    return max(sigma, white) if math.isfinite(white) else sigma


def error_inflation(fitter: Fitter, r: FitResult) -> tuple[float, float]:
    """Variance factor ``(1 + ρ) / (1 - ρ)`` of a fit's residual correlation along the wire
    (:func:`residual_noise`) and ``ρ``."""
    _, rho = residual_noise(fitter, r)
    rc = min(max(rho, 0.0), MAX_CORRELATION)
    return (1.0 + rc) / (1.0 - rc), rho


def _prune_insignificant(
    problem: Problem, fitter: Fitter, search: Search, best: FitResult, diag: dict[str, Any]
) -> FitResult:
    """Remove, one at a time and refitting, the least significant contact while its
    look-elsewhere corrected p-value (:func:`.result.significance`, the covariance inflated
    by :func:`error_inflation`) exceeds :data:`SIGNIFICANCE_LEVEL`: a contact must stand out
    of the error the residual shows, correlated along the wire or not."""
    sites = candidate_sites(problem.n, problem.clamps)
    while True:
        inflation, rho = error_inflation(fitter, best)
        diag["error_inflation"] = inflation
        diag["residual_correlation"] = rho
        if not best.pieces:
            return best
        k = len(best.pieces)
        forces, _, _, _ = fitter.unpack(best.params, k)
        scale = fitter.data_chi2(best) / fitter.dof(k) if problem.noise is None else 1.0
        p = significance(
            wald_statistics(forces, parameter_covariance(best.jac, scale * inflation)), sites
        )
        worst = int(np.argmax(p))
        if not p[worst] > SIGNIFICANCE_LEVEL or not best.success:
            return best
        keep = tuple(q for q in best.pieces if q != best.pieces[worst])
        f_by, fr_by = fitter.contact_forces(best)
        reduced = search.fit(keep, best, f_by, fr_by)
        diag["pruned"] = [*diag.get("pruned", []), int(best.pieces[worst])]
        best = reduced


def residual_noise(fitter: Fitter, r: FitResult) -> tuple[float, float]:
    """Node noise σ (m) implied by a fit's data residual, and the residual's correlation.

    ``σ̂² = σ² χ²_data / dof`` (the white-noise estimate) and the lag-one correlation ``ρ`` of
    the residual along the wire (:func:`ds2f_opt.identification.lag_one_correlation`).

    Returns
    -------
    sigma : float
        m.
    rho : float
        The lag-one correlation.
    """
    k = len(r.pieces)
    res = r.residual[: fitter.m].reshape(-1, 3)
    chi2 = float(np.sum(res**2))
    if not math.isfinite(chi2) or res.shape[0] < 3:
        return fitter.sigma, 0.0
    white = fitter.sigma * math.sqrt(chi2 / fitter.dof(k))
    return white, lag_one_correlation(res, fitter.free_nodes)


def _noise_and_start_shape(
    problem: Problem, smooth: str, warm: FitState | None = None
) -> tuple[float, float, FloatArray]:
    """The data's noise σ (given or estimated, m), the σ weighting the fit (floored) and the
    start shape: a previous fit's equilibrium nodes (``warm``), else the nodes smoothed by
    ``smooth`` (``"auto"`` = ``"bending"``) when noisy."""
    from ... import io

    rod = problem.rod
    ell = float(rod.lengths.mean())
    if problem.noise is not None:
        sigma_data = float(problem.noise)
    else:
        sigma_data = float(io.estimate_noise(rod.nodes))
    sigma = max(sigma_data, SIGMA_FLOOR * ell)
    how = "bending" if smooth == "auto" else smooth
    if warm is not None and warm.nodes is not None and warm.nodes.shape == rod.nodes.shape:
        smoothed = np.array(warm.nodes)
    elif sigma_data > 0 and how != "none":
        smoothed = io.smooth(rod.nodes, how, noise=sigma_data, clamps=problem.clamps)
    else:
        smoothed = np.array(rod.nodes)
    return sigma_data, sigma, smoothed


def _starts(
    problem: Problem, opts: Options, smoothed: FloatArray, sigma_data: float
) -> tuple[list[Start], FloatArray | None, float, str]:
    """Starts of the search, the centre of the rolls' bounds (rad; None: zero; the start
    rolls too, but a previous fit's own start from its rolls), length scale and their
    source: a previous fit's state (``initial=``) or another method's estimate (``init=``)."""
    if opts.initial is not None:
        start, centre, scale = warm_start(opts.initial.warm_start)
        return ([start] if start.pieces else []), centre, scale, "initial"
    starts, twist0, used = initial_guess(problem, smoothed, sigma_data, opts.init)
    return starts, _start_roll(problem, twist0), 1.0, used


def _second_init(
    problem: Problem,
    opts: Options,
    sigma: float,
    sigma_data: float,
    smoothed: FloatArray,
    scale0: float,
    diag: dict[str, Any],
    first: tuple[Fitter, Search, FitResult],
) -> tuple[Fitter, Search, FitResult]:
    """``init="auto"``: when the search started from svd's estimate ends with a fit that
    does not fit the noise (a given σ: :meth:`.search.Search.fits_noise`; σ not given: the
    misfit of :func:`_model_error`), search again from convex's (:data:`.start.INIT_METHODS`)
    and keep the better by the criterion (σ not given: only a fit without model error).  On a
    noisy shape svd's sections, and above all its solved twist, can start the search in a
    wrong basin that the convex program's group-sparse estimate avoids."""
    fitter, search, best = first
    given = problem.noise is not None
    if opts.pieces is not None:
        return first
    if search.fits_noise(best) if given else not _model_error(fitter, best):
        return first
    starts, twist0, used = initial_guess(problem, smoothed, sigma_data, INIT_METHODS[1])
    if used != INIT_METHODS[1]:
        return first
    alt_diag: dict[str, Any] = {}
    alt = _fit_model(
        problem, opts, sigma, smoothed, starts, _start_roll(problem, twist0), scale0, alt_diag
    )
    diag["second_init"] = used
    n_fits, n_quick = search.n_fits + alt[1].n_fits, search.n_quick + alt[1].n_quick
    out = first
    if alt[2].success and alt[2].crit < best.crit and (given or not _model_error(alt[0], alt[2])):
        diag.update(alt_diag)
        diag["init"] = f"{diag['init']}+{used}"
        out = alt
    out[1].n_fits, out[1].n_quick = n_fits, n_quick
    return out


def _start_roll(problem: Problem, twist0: float) -> FloatArray | None:
    """The start roll of the clamps after the first (rad) from an estimator's solved twist
    between the outer clamps; None (zero) with given frames or one clamp."""
    if not problem.rod.frames_given and len(problem.clamps) >= 2 and twist0 != 0.0:
        return np.array([twist0])
    return None


def _search(fitter: Fitter, opts: Options) -> Search:
    return Search(
        fitter,
        max_contacts=opts.max_contacts,
        min_separation=opts.min_separation,
        max_moves=opts.max_moves,
        max_fits=opts.max_fits,
    )


def _model_error(fitter: Fitter, r: FitResult) -> bool:
    """Whether a fit at the data's own σ shows model error: ``χ²/dof`` above
    :data:`CHI2_INACCURATE`, or above 1 with a residual whose lag-one correlation along the
    wire exceeds :data:`WHITE_CORRELATION` (white noise gives ``|ρ| ≲ 2/√m``; a residual
    below σ, e.g. the rounding of exact input, is no evidence either way)."""
    if _misfit(fitter, r, True):
        return True
    chi2_dof = fitter.data_chi2(r) / fitter.dof(len(r.pieces))
    return chi2_dof > 1.0 and residual_noise(fitter, r)[1] > WHITE_CORRELATION


def _misfit(fitter: Fitter, r: FitResult, noise_given: bool) -> bool:
    """Whether a fit leaves χ²/dof above :data:`CHI2_INACCURATE` (with a given σ)."""
    return noise_given and fitter.data_chi2(r) / fitter.dof(len(r.pieces)) > CHI2_INACCURATE


def _twist_restarts(
    problem: Problem,
    fitter: Fitter,
    search: Search,
    best: FitResult,
    starts: list[Start],
    diag: dict[str, Any],
) -> tuple[Fitter, FitResult]:
    """A fit that cannot explain the data with an unknown twist (or whose forward solve
    failed from the start) may sit in a wrong twist basin: search again from other start
    twists, keep the best by the criterion.  The start twists: none (the smoothed shape's own
    zero-twist frames, when the start was another method's solved twist: on a noisy shape
    that can be far off, and the contact-free equilibrium at it out of reach), then the
    start twist turned by each of :data:`ROLL_OFFSETS`.  The searches' fit counts go to
    ``search``."""
    rolls = [fitter.roll0 + offset for offset in ROLL_OFFSETS]
    if np.any(fitter.roll0 != 0.0):
        rolls.insert(0, np.zeros_like(fitter.roll0))
    for roll0 in rolls:
        alt_f = Fitter(
            problem,
            fitter.sigma,
            fitter.smoothed,
            fitter.opts,
            roll0=roll0,
            reference=fitter.kept_reference,
        )
        alt_s = _search(alt_f, fitter.opts)
        alt = alt_s.run(starts, from_empty=True)
        search.n_fits += alt_s.n_fits
        search.n_quick += alt_s.n_quick
        diag["twist_restarts"] = diag.get("twist_restarts", 0) + 1
        if alt.success and alt.crit < best.crit:
            fitter, best = alt_f, alt
        if not _misfit(fitter, best, problem.noise is not None):
            break
    return fitter, best


def _same_contacts(a: list[int] | None, b: list[int] | None) -> bool:
    """Whether two fits' contact pieces are the same contacts (as many, each within a piece)."""
    if a is None or b is None or len(a) != len(b):
        return False
    return all(abs(p - q) <= 1 for p, q in zip(sorted(a), sorted(b), strict=True))


def _status(problem: Problem, fitter: Fitter, best: FitResult, diag: dict[str, Any]) -> Status:
    """Not converged, inaccurate (χ² outside a given σ > 0: ``χ²/dof`` above
    :data:`CHI2_INACCURATE` or :data:`CHI2_EXCESS_INACCURATE` standard deviations above; an
    RMS node residual above :data:`NOISE_FREE_RMS` piece lengths with ``noise=0``), or ok."""
    dof = fitter.dof(len(best.pieces))
    chi2_dof = fitter.data_chi2(best) / dof
    if not best.success:
        return Status(
            StatusCode.NOT_CONVERGED, f"least squares or forward solve failed: {best.message}"
        )
    k = len(best.pieces)
    if k:
        forces, _, _, _ = fitter.unpack(best.params, k)
        on_bound = [
            p
            for p, f in zip(best.pieces, forces, strict=True)
            if np.abs(f).max() >= (1.0 - 1e-6) * fitter.max_force
        ]
        if on_bound:
            return Status(
                StatusCode.INACCURATE,
                f"force(s) on piece(s) {on_bound} at the bound of {fitter.max_force:.3g} N per "
                "component (option max_force): not determined by the data",
            )
    if diag.get("cap_binding") is not None:
        return Status(
            StatusCode.INACCURATE,
            f"the search stopped at max_contacts = {k} while the score test still asks for "
            f"another contact on piece {diag['cap_binding']}: raise max_contacts",
        )
    if problem.noise is not None and problem.noise > 0:
        excess = fitter.chi2_excess(best)
        if chi2_dof > CHI2_INACCURATE or excess > CHI2_EXCESS_INACCURATE:
            return Status(
                StatusCode.INACCURATE,
                f"chi2/dof = {chi2_dof:.3g} for {dof} degrees of freedom ({excess:.1f} "
                "standard deviations of chi2 above its expectation) at the given noise: the "
                "model does not explain the shape",
            )
    if problem.noise == 0:
        rms = fitter.rms_node_residual(best)
        tol = NOISE_FREE_RMS * float(problem.rod.lengths.mean())
        if not rms <= tol:
            return Status(
                StatusCode.INACCURATE,
                f"RMS node residual {rms:.3g} m > {tol:.3g} m with noise=0 (exact nodes "
                "declared): the best fit does not reproduce the shape",
            )
    evidence = sorted((e, label) for label, e in diag.get("rest_evidence", {}).items())
    pieces = diag.get("rest_pieces", {})
    if (
        len(evidence) > 1
        and evidence[1][0] - evidence[0][0] < REST_AMBIGUOUS
        and not _same_contacts(pieces.get(evidence[0][1]), pieces.get(evidence[1][1]))
    ):
        (e0, first), (e1, second) = evidence[:2]
        return Status(
            StatusCode.OK,
            f"rest shape ambiguous: the {first} model was chosen, but the {second} one explains "
            f"the shape nearly as well with other contacts (-2 ln evidence {e0:.1f} and "
            f"{e1:.1f}, contacts on pieces {pieces.get(first)} and {pieces.get(second)}): they "
            "depend on the rest shape: give rest= (ds.identify) or rest_curvature=0 for a wire "
            "known to be straight",
        )
    if diag.get("model_error"):
        return Status(
            StatusCode.OK,
            "model error: even the best model leaves more than the data's own noise; "
            f"contacts judged against the contact-free residual (σ = {1e3 * fitter.sigma:.3g} "
            f"mm, correlation {diag.get('residual_correlation', 0.0):.2f} along the wire)",
        )
    return Status()


def _stream(options: Options) -> FitStream:
    """The fit's stream (:mod:`.stream`): each frame starts from the previous frame's fit."""
    return FitStream(options, solve)


METHOD = Method(
    name="fit",
    summary="fit of the static equilibrium shape to noisy nodes, contacts chosen by BIC",
    options=OPTIONS,
    capabilities=Capabilities(
        torques=False,
        frames=True,
        needs_clamps=True,
        models=("cable",),
        noisy_input="models",
        multiple_contacts=True,
        uncertainty=True,
        rest=("given", "solve"),
    ),
    solve=solve,
    stream=_stream,
)
