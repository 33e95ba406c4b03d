"""The estimate of a shape fit: contacts, clamp reactions, standard errors and diagnostics.

``Cov(θ) = (Jᵀ J)^{-1}`` of the weighted residual Jacobian at the optimum (times ``χ²/dof``
when σ was estimated).  Each contact's per-component standard errors go into
``Contact.force_std``; the clamp reactions get theirs by the chain rule through the forward
state.  ``tangential_weak`` is set when the standard error of the force along the local tangent
exceeds a quarter of the force magnitude (the rule of
:func:`~ds2f_opt.sections.build_estimate`), or when that component is at least
:data:`TANGENTIAL_STD_RATIO` times worse determined than the normal ones.  Straight runs
between disturbances are reported as unobservable (:func:`~ds2f_opt.sections.
unobservable_runs`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from ...elastic import elastic_torques, rest_from_rotations
from ...mechanics import balance_residual, folded_rhs, section_moment
from ...problem import Problem
from ...results import Contact, Estimate, Status
from ...rod import FloatArray, Rod, minimal_rotations
from ...sections import (
    observability_status,
    run_conditioning,
    runs_from_mask,
    unobservable_runs,
)
from ...statics import Equilibrium, LoadArrays
from .model import FitResult, Fitter, parameter_covariance, wald_statistics
from .start import FitState

__all__ = [
    "TANGENTIAL_STD_RATIO",
    "candidate_sites",
    "clamp_force_std",
    "fit_estimate",
    "significance",
    "twist_angles",
]

#: A force whose tangential standard error is this many times its smallest normal one is
#: flagged ``tangential_weak`` (nearly straight neighbourhood or a force along the wire).
TANGENTIAL_STD_RATIO = 10.0


def fit_estimate(
    problem: Problem, fitter: Fitter, r: FitResult, diag: dict[str, Any], status: Status
) -> Estimate:
    """The :class:`~ds2f_opt.results.Estimate` of the fit ``r`` (its ``warm_start`` a
    :class:`FitState`); ``diag`` is completed in place."""
    n = problem.n
    state = r.state
    model = state.rod
    disturbed = np.zeros(n, dtype=bool)
    disturbed[list(r.pieces)] = True
    disturbed[list(problem.clamps)] = True
    shape = _FittedShape.of(r, problem, disturbed)
    k = len(r.pieces)
    forces, fr, rolls, scale = fitter.unpack(r.params, k)
    dof = fitter.dof(k)
    chi2_dof = fitter.data_chi2(r) / dof
    cov = parameter_covariance(r.jac, chi2_dof if problem.noise is None else 1.0)
    # Significance against the error the residual shows, its correlation included.
    sig = significance(
        wald_statistics(forces, cov * float(diag.get("error_inflation", 1.0))),
        candidate_sites(problem.n, problem.clamps),
    )
    # Straight runs between disturbances hide the force along them (common.unobservable_runs).
    # (A single free piece between two loads is pinned by the forward model, not by its own
    # balance alone, so only stretches of two or more pieces count here.)
    edges = shape.rod.edges
    long_runs = [(a, b) for a, b in shape.runs if b > a]
    run_cond = [run_conditioning(edges, a, b) for a, b in long_runs]
    straight = unobservable_runs(long_runs, run_cond, n)
    status = observability_status(status, straight)
    diag["min_run_conditioning"] = min(run_cond, default=1.0)
    diag["unobservable_runs"] = straight
    items: list[tuple[int, Contact]] = []
    tstd: list[float] = []
    nstd: list[float] = []
    for i, p in enumerate(r.pieces):
        cov_f = cov[3 * i : 3 * i + 3, 3 * i : 3 * i + 3]
        contact, std_t, std_n = shape.point_contact(p, forces[i], float(fr[i]), cov_f, sig[i])
        items.append((p, contact))
        tstd.append(std_t)
        nstd.append(std_n)
    clamp_std = clamp_force_std(fitter, r, cov)
    for ci, (s, e) in enumerate(model.clamp_runs):
        items.append((s, shape.clamp_contact(ci, s, e, clamp_std[ci])))
    diag.update(_fit_diagnostics(problem, fitter, r, shape.residual, tstd, nstd))
    return Estimate(
        contacts=tuple(c for _, c in sorted(items, key=lambda it: it[0])),
        disturbed=disturbed,
        # Model G^i (disturbed pieces carry the following run's value).
        internal_forces=shape.equilibrium.internal_forces.copy(),
        status=status,
        method="fit",
        twist=problem.twist,
        twist_angles=None if problem.rod.frames_given else twist_angles(state.frames),
        diagnostics=diag,
        warm_start=FitState(
            r.pieces,
            tuple(float(v) for v in fr),
            forces,
            rolls,
            scale,
            frames=state.frames,
            run_forces=state.run_forces,
            nodes=shape.rod.nodes,
            reference=fitter.ref_frames[list(problem.clamps)] if fitter.n_roll else None,
            roll_centre=fitter.roll0 if fitter.n_roll else None,
        ),
    )


def _fit_diagnostics(
    problem: Problem,
    fitter: Fitter,
    r: FitResult,
    residual: float,
    tangential_std: list[float],
    normal_std: list[float],
) -> dict[str, Any]:
    """The fit's goodness of fit and parameters for ``Estimate.diagnostics``."""
    k = len(r.pieces)
    _, fr, rolls, scale = fitter.unpack(r.params, k)
    model = r.state.rod
    dof = fitter.dof(k)
    free_length = fitter.base_lengths[~model.is_clamp].mean() if model.n_free else None
    chi2 = fitter.data_chi2(r)
    return {
        "chi2": chi2,
        "chi2_dof": chi2 / dof,
        "chi2_prior": r.chi2 - chi2,
        "dof": dof,
        "noise": fitter.sigma,
        "noise_given": problem.noise is not None,
        "n_contacts": k,
        "criterion": r.crit,
        "fit_pieces": list(r.pieces),
        "fit_fractions": [float(v) for v in fr],
        "fit_rolls": [float(v) for v in rolls],
        "fit_tangential_std": tangential_std,
        "fit_normal_std": normal_std,
        "fit_length_scale": float(scale),
        "piece_length": float(scale * free_length)
        if free_length is not None
        else float(fitter.base_lengths.mean()),
        "rms_node_residual": fitter.rms_node_residual(r),
        "rest_curvature_prior": fitter.opts.rest_curvature,
        "clamp_angle_prior": fitter.opts.clamp_angle,
        "forward_residual": residual,
    }


@dataclass(frozen=True, eq=False)
class _FittedShape:
    """The fitted equilibrium as a rod: what the contacts of the estimate are built from.

    ``residual`` is the balance of the undisturbed pieces (DESIGN.md section 4) relative to
    the largest ``|g^i|``: the forward model's solve accuracy (the fit's misfit is in
    ``chi2_dof``).
    """

    rod: Rod
    couples: FloatArray
    weights: FloatArray
    equilibrium: Equilibrium
    runs: list[tuple[int, int]]
    residual: float

    @classmethod
    def of(cls, r: FitResult, problem: Problem, disturbed: FloatArray) -> _FittedShape:
        state = r.state
        model = state.rod
        mrod = Rod(model.nodes(state.frames), state.frames)
        eq = model.equilibrium_result(state.frames, state.run_forces, state.loads, True, 0, 0.0)
        rest = model.rest
        if rest is None and model.rest_rotations is not None:  # a fitted rest nuisance
            rest = rest_from_rotations(model.rest_rotations, model.lengths)
        couples = elastic_torques(mrod, problem.material, "cable", rest=rest)
        rhs = folded_rhs(mrod, couples, model.weights)
        bal = balance_residual(mrod, eq.internal_forces, rhs)[~disturbed]
        residual = float(
            np.linalg.norm(bal, axis=1).max(initial=0.0)
            / max(float(np.linalg.norm(rhs, axis=1).max()), 1e-300)
        )
        return cls(mrod, couples, model.weights, eq, runs_from_mask(~disturbed), residual)

    def bounding_conditioning(self, first: int, last: int) -> float:
        """Smallest conditioning of the undisturbed runs next to the section
        ``first .. last`` (1 when none)."""
        edges = self.rod.edges
        conds = [
            run_conditioning(edges, a, b) for a, b in self.runs if b == first - 1 or a == last + 1
        ]
        return min(conds, default=1.0)

    def point_contact(
        self,
        piece: int,
        force: FloatArray,
        fraction: float,
        cov_f: FloatArray,
        p_value: float | None = None,
    ) -> tuple[Contact, float, float]:
        """A fitted contact (force in N, covariance ``cov_f`` (3, 3) in N², its
        ``significance``); also its standard error along the tangent and the largest normal
        one (N)."""
        rod = self.rod
        t = rod.tangents[piece]
        std = np.sqrt(np.clip(np.diag(cov_f), 0.0, None))
        std_t = float(np.sqrt(max(t @ cov_f @ t, 0.0)))
        w = scipy.linalg.eigh(
            cov_f
            - np.outer(cov_f @ t, t)
            - np.outer(t, t @ cov_f)
            + (t @ cov_f @ t) * np.outer(t, t),
            eigvals_only=True,
        )
        std_n = float(np.sqrt(max(np.sort(w)[-1], 0.0)))  # largest normal std
        fmag = float(np.linalg.norm(force))
        weak = std_t > 0.25 * max(fmag, 1e-300) or std_t > TANGENTIAL_STD_RATIO * max(std_n, 1e-300)
        contact = self.section(
            piece,
            piece,
            point=rod.nodes[piece] + fraction * rod.edges[piece],
            force=force,
            torque=np.zeros(3),
            tangent=t,
            clamp=False,
            weak=weak,
            force_std=std,
            significance=p_value,
        )
        return contact, std_t, std_n

    def clamp_contact(self, index: int, first: int, last: int, force_std: FloatArray) -> Contact:
        """The reaction of clamp run ``index`` (pieces ``first .. last``) at the run's
        arc-length midpoint, with the couple that balances it."""
        rod = self.rod
        nodes = rod.nodes
        f = self.equilibrium.clamp_forces[index]
        g_after = self.equilibrium.internal_forces[last]
        h = section_moment(rod, self.couples, self.weights, first, last, g_after)
        pts = nodes[first : last + 2]
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        half = 0.5 * cum[-1]
        kk = int(np.clip(np.searchsorted(cum, half) - 1, 0, len(seg) - 1))
        point = pts[kk] + (half - cum[kk]) / seg[kk] * (pts[kk + 1] - pts[kk])
        tan = rod.tangents[first : last + 1].sum(axis=0)
        return self.section(
            first,
            last,
            point=point,
            force=f,
            torque=h - np.cross(point - nodes[first], f),
            tangent=tan / np.linalg.norm(tan),
            clamp=True,
            weak=False,
            force_std=force_std,
        )

    def section(
        self,
        first: int,
        last: int,
        *,
        point: FloatArray,
        force: FloatArray,
        torque: FloatArray,
        tangent: FloatArray,
        clamp: bool,
        weak: bool,
        force_std: FloatArray,
        significance: float | None = None,
    ) -> Contact:
        """The contact of section ``first .. last`` (point in m, force in N, torque in N·m)
        with the shape's balance residual and the conditioning of the runs beside it."""
        return Contact(
            first_piece=first,
            last_piece=last,
            point=point,
            force=force,
            torque=torque,
            at_end=first == 0 or last == self.rod.n - 1,
            clamp=clamp,
            at_node=False,
            residual=self.residual,
            conditioning=self.bounding_conditioning(first, last),
            tangential_weak=weak,
            tangent=tangent,
            force_std=force_std,
            significance=significance,
        )


def candidate_sites(n: int, clamps: tuple[int, ...]) -> int:
    """Pieces where the search may put a contact: off and not next to a clamp."""
    cl = set(clamps)
    return sum(1 for j in range(n) if not ({j - 1, j, j + 1} & cl))


def significance(wald: FloatArray, sites: int) -> list[float]:
    """Look-elsewhere corrected p-values of contacts against "no contact here".

    Each Wald statistic ``W = fᵀ Cov(f)⁺ f`` (:func:`~.model.wald_statistics`) follows χ²
    with 3 degrees of freedom when the force is zero; its tail probability ``Q(3/2, W/2)``
    (regularised upper incomplete gamma function) times the number of candidate ``sites``
    (Bonferroni), capped at 1 (1 where ``W`` is not finite).
    """
    from scipy.special import gammaincc

    return [
        float(min(1.0, max(sites, 1) * gammaincc(1.5, 0.5 * w))) if np.isfinite(w) else 1.0
        for w in np.asarray(wald, dtype=np.float64)
    ]


def clamp_force_std(fitter: Fitter, r: FitResult, cov: FloatArray) -> list[FloatArray]:
    """Standard errors (N) of the clamp reactions by the chain rule through the forward state:
    the reactions are affine in the run forces and the contact forces."""
    state = r.state
    model = state.rod
    p = r.params
    dz = state.dz_dp  # (size, q), from the fit's Jacobian at this state
    if (
        dz is None
        or state.pieces != tuple(r.pieces)
        or state.params is None
        or not np.array_equal(state.params, p)
    ):
        lu, _ = fitter.factor(state)
        jp, _ = fitter.forward_parameter_jacobian(state, p, r.pieces)
        dz = -lu.solve(jp)
    d_run = dz[3 * model.n_free :].reshape(model.n_inner, 3, dz.shape[1]) * model.force_scale

    def reactions(run_forces: FloatArray, loads: LoadArrays) -> FloatArray:
        return model.clamp_forces(run_forces, loads)

    base_cf = reactions(state.run_forces, state.loads)
    grad = np.zeros((len(model.clamp_runs), 3, p.size))
    # Through the run forces (affine): unit perturbations.
    for kk in range(model.n_inner):
        for d in range(3):
            rf = state.run_forces.copy()
            rf[kk, d] += 1.0
            grad += (reactions(rf, state.loads) - base_cf)[:, :, None] * d_run[kk, d][None, None, :]
    # Direct dependence on the contact forces.
    _, fr, _, _ = fitter.unpack(p, len(r.pieces))
    for i, piece in enumerate(r.pieces):
        for d in range(3):
            la = LoadArrays(state.loads.f.copy(), state.loads.rf.copy(), state.loads.tau.copy())
            la.f[piece, d] += 1.0
            la.rf[piece, d] += fr[i]
            grad[:, :, 3 * i + d] += reactions(state.run_forces, la) - base_cf
    return [np.sqrt(np.clip(np.einsum("iq,qr,ir->i", g, cov, g), 0.0, None)) for g in grad]


def twist_angles(frames: FloatArray) -> FloatArray:
    """Twist angle at each joint (rad), shape (n-1,): frame ``j`` against the parallel
    transport of frame ``j-1``."""
    t = frames[:, :, 0]
    trans = minimal_rotations(t[:-1], t[1:]) @ frames[:-1]
    d1_ref, d1 = trans[:, :, 1], frames[1:, :, 1]
    return np.arctan2(
        np.einsum("ij,ij->i", np.cross(d1_ref, d1), t[1:]), np.einsum("ij,ij->i", d1_ref, d1)
    )
