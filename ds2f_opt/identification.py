"""Identification of a wire's stiffness and rest shape from observed equilibrium shapes.

:func:`identify` (DESIGN.md section 6b, issue 14 item 2) fits the forward static equilibrium
of the discrete cable rod (:class:`ds2f_opt.statics.StaticRod`, DESIGN.md sections 3-4) to the
observed nodes of one or more shapes of one wire with known loads (gravity, optionally known
point loads) and clamps, by weighted least squares::

    min_θ  Σ_k |x_k(θ) - y_k|² / σ_k²  +  |prior residuals|²

over the free nodes of every rod ``k`` (the clamp pieces' nodes are held where observed).

Parameters ``θ``
----------------
- ``log EI`` (``"bend_stiffness"``): under gravity alone the shape depends on ``μ g / EI``
  only, so ``mass_per_length`` must be known; a known point load fixes the scale by itself.
- ``log GJ`` (``"twist_stiffness"``): determined only by shapes whose bending is coupled to
  twist (3D shapes between two clamps); a planar loop does not show it.  The standard error
  says so (``inf`` or large), with a :class:`~ds2f_opt.WeakEstimateWarning`.
- ``"rest"``: a smooth rest curvature shared by all rods, ``ω^rest_j = (0, (B c_y)_j,
  (B c_z)_j)`` in the material frame of piece ``j-1``, ``B`` the clamped cubic B-splines of
  :func:`ds2f_opt.elastic.rest_curvature_basis` (``rest_basis`` per component, in 1/m) with a
  Gaussian prior of scale ``rest_prior`` (default :data:`REST_PRIOR`, 3 1/m: the rest
  curvature fitted to real photos is 1-4 1/m RMS and the curved-rest MuJoCo scenes use
  1-3 1/m, ``shared/notes/real_wires_facts.md``).  Added to ``rest=`` when that is given.
- Per rod, the clamps' angle: the observed end pieces' directions are noisy (holding them
  leaves 5-28 mm misfit on the photos, freeing two clamp angles with a 0.05 rad prior 3.5-12
  mm).  Modelled as a rest kink (both bending components) at the joint next to each clamp on
  its free side, with the Gaussian prior :data:`CLAMP_ANGLE_PRIOR` (0.05 rad): bending the
  wire where it leaves the holder is what a misread holder direction does.  The clamp nodes
  themselves stay where observed.
- Per rod, positions only (no frames given): the roll of each clamp run after the first
  about its tangent (the relative roll of the clamps is not seen;
  ``ds2f_opt.solvers.fit.model`` does the same), bounded within π of the zero-twist start.
  With a curved rest shape the uniform roll is no symmetry any more: the first clamp's roll
  is then a parameter too, except when the rest shape itself is unknown: on the first rod
  it is the gauge of the rest curvature's direction, and with ``same_setup`` (default) the
  other rods share it (the wire sits in the first clamp the same way in every shape).  The
  first clamp's reference frame is built from the gravity direction (column 2 along
  ``t^0 × g``), the same in every photo of one set-up, so that one rest curvature describes
  them all.

Exact derivatives
-----------------
At an equilibrium ``r(z, θ) = 0`` of the forward model (``z``: free pieces' rotations and
run forces), ``dz/dθ = -J⁻¹ ∂r/∂θ`` (implicit function theorem; :meth:`StaticRod.factor`)
and ``dx/dθ = (∂x/∂z) dz/dθ`` (:meth:`StaticRod.node_jacobian`).  ``∂r/∂θ``: the
rest-rotation columns from :meth:`StaticRod.rest_jacobian`, the clamp rolls from
:meth:`StaticRod.roll_jacobian`, and ``∂r/∂ log EI`` = the bending part of the joint couples
(the moments are linear in the stiffness at fixed rotations; the run forces are held in N).
scipy's ``least_squares`` (trust region reflective) gets these Jacobians.

Noise and standard errors
-------------------------
The node noise ``σ_k`` of each rod is estimated from its fit's residual
(``σ_k² = SSR_k / dof_k``, dof from the trace of the data's hat matrix) and the fit is
repeated with the new weights until ``σ`` settles (a few passes).  On real photos the residual
is model error correlated along the wire, not independent noise: the covariance is the
sandwich ``H⁻¹ (J_dᵀ C J_d + J_pᵀ J_p) H⁻¹`` with ``H = J_dᵀ J_d + J_pᵀ J_p`` (data and prior
rows, weighted), ``C`` the residual's correlation along the wire modelled as AR(1),
``C_ij = ρ_k^{|i-j|}`` per rod and coordinate, ``ρ_k`` the lag-one autocorrelation of rod
``k``'s residuals (clipped to [0, :data:`MAX_CORRELATION`]).  For a parameter whose
sensitivity varies slowly along the wire (the stiffness) this inflates the variance by about
the inverse effective-sample-size factor ``(1 + ρ) / (1 - ρ)``; for independent noise
(``ρ ≈ 0``) it is the usual ``σ² (JᵀJ)⁻¹``.  Standard errors of ``EI`` and ``GJ`` are those of
their logarithms times the value (delta method).
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares

from .elastic import (
    add_joint_couples,
    cable_joint_moments,
    rest_curvature_basis,
    rest_from_rotations,
    rest_shape,
)
from .results import Status, StatusCode, WeakEstimateWarning, _frozen_array, _jsonable
from .rod import FloatArray, Material, Rod, zero_twist_frames
from .so3 import exp_so3
from .statics import ClampPose, PointLoad, StaticRod

__all__ = [
    "CLAMP_ANGLE_PRIOR",
    "MAX_CORRELATION",
    "REST_BASIS",
    "REST_PRIOR",
    "UNKNOWNS",
    "Identification",
    "identify",
    "lag_one_correlation",
]

#: The names ``unknowns=`` accepts.
UNKNOWNS = ("bend_stiffness", "twist_stiffness", "rest")
#: Prior scale (rad) of the rest kink next to each clamp (the holder's misread direction).
CLAMP_ANGLE_PRIOR = 0.05
#: Prior scale (1/m) of the rest-curvature coefficients.
REST_PRIOR = 3.0
#: B-splines per bending component of the rest curvature.
REST_BASIS = 8
#: Largest lag-one residual correlation used for the standard errors (variance factor ≤ 39).
MAX_CORRELATION = 0.95
#: A log-stiffness standard error above this (a factor e) means "not determined".
UNDETERMINED_LOG_STD = 1.0
#: Bound of the log stiffnesses around their guesses (a factor e⁷ ≈ 1100 either way).
LOG_BOUND = 7.0
#: Typical size of a roll parameter (rad), the least squares' scale.
ROLL_TYPICAL = 0.25


# --------------------------------------------------------------------------------------------
# Result
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Identification:
    """Identified material and rest shape of a wire (:func:`identify`).

    Attributes
    ----------
    material : Material
        The given material with the identified values (N·m², kg/m).
    std : Mapping[str, float]
        Standard error of each identified value by name (``"bend_stiffness"``,
        ``"twist_stiffness"``: N·m²; ``inf`` when the data do not determine it).
    rest : ndarray, shape (n+1, 3) or None
        The identified rest shape's nodes (m), placed at the first rod's first clamp; ``None``
        unless ``"rest"`` was identified.
    status : Status
    unknowns : tuple of str
    fitted : tuple of ndarray, shape (n+1, 3)
        The fitted equilibrium nodes of each rod (m).
    rms : ndarray, shape (k,)
        RMS node misfit of each rod's free nodes (m).
    noise : ndarray, shape (k,)
        Estimated noise σ of each rod (m, per coordinate).
    correlation : ndarray, shape (k,)
        Lag-one autocorrelation of each rod's residual along the wire (used for ``std``).
    diagnostics : Mapping
        Solver details: iterations, evaluations, time, rest-curvature coefficients (1/m) and
        their covariance (``"rest_covariance"``, (1/m)², y-components then z-components),
        clamp kinks (rad), rolls (rad), log-stiffness standard errors.
    rest_curvature : ndarray, shape (n-1, 2) or None
        The identified rest curvature at the joints (1/m): ``ω^rest_j / ℓ_{j-1}``, its two
        bending components in the material frame of piece ``j-1`` (the first clamp's
        reference frame, module docstring); ``None`` unless ``"rest"`` was identified.
    rest_curvature_std : ndarray, shape (n-1, 2) or None
        Its standard errors (1/m), prior included (at most about the prior scale where the
        data say nothing).
    """

    material: Material
    std: Mapping[str, float]
    rest: NDArray[np.float64] | None
    status: Status
    unknowns: tuple[str, ...]
    fitted: tuple[NDArray[np.float64], ...]
    rms: NDArray[np.float64]
    noise: NDArray[np.float64]
    correlation: NDArray[np.float64]
    diagnostics: Mapping[str, Any] = field(default_factory=dict)
    rest_curvature: NDArray[np.float64] | None = None
    rest_curvature_std: NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "std", dict(self.std))
        for name in ("rest", "rest_curvature", "rest_curvature_std"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, _frozen_array(getattr(self, name)))
        object.__setattr__(self, "fitted", tuple(_frozen_array(f) for f in self.fitted))
        for name in ("rms", "noise", "correlation"):
            object.__setattr__(self, name, _frozen_array(getattr(self, name)))
        object.__setattr__(self, "unknowns", tuple(self.unknowns))
        object.__setattr__(self, "diagnostics", dict(self.diagnostics))

    @property
    def success(self) -> bool:
        """Whether the identification can be used (``status.success``)."""
        return self.status.success

    def __repr__(self) -> str:
        status = self.status.code.value
        if not self.success and self.status.message:
            status += f": {self.status.message[:60]}"
        vals = ", ".join(
            f"{k}={getattr(self.material, k):.4g}±{self.std.get(k, math.nan):.2g}"
            for k in self.unknowns
            if k != "rest"
        )
        rest = ", rest identified" if self.rest is not None else ""
        return (
            f"Identification({vals}{rest}, rods={len(self.fitted)}, "
            f"rms={1e3 * float(np.max(self.rms, initial=0.0)):.2f} mm, status={status!r})"
        )

    def summary(self) -> str:
        """A readable table: status, identified values with standard errors, misfit per rod."""
        status = "yes" if self.success else f"NO ({self.status.code.value}: {self.status.message})"
        head = f"identify   rods {len(self.fitted)}   unknowns {', '.join(self.unknowns)}"
        head += f"   success {status}"
        t = self.diagnostics.get("time_s")
        if isinstance(t, float):
            head += f"   time {t:.2f} s"
        lines = [head]
        if self.success and self.status.message:
            lines.append(f"  note: {self.status.message}")
        for k in ("bend_stiffness", "twist_stiffness"):
            if k in self.unknowns:
                v, s = getattr(self.material, k), self.std[k]
                rel = f"({100 * s / v:.1f}%)" if math.isfinite(s) else "(not determined)"
                lines.append(f"  {k:<16} {v:.5g} N·m²  ± {s:.3g} {rel}")
        if self.rest is not None:
            coef = np.asarray(self.diagnostics.get("rest_curvature", []), dtype=float)
            rms_k = float(np.sqrt(np.mean(coef**2))) if coef.size else math.nan
            lines.append(
                f"  rest shape       identified (RMS curvature coefficient {rms_k:.2f} 1/m)"
            )
        lines.append(f"  {'rod':>4}  {'rms (mm)':>9}  {'σ (mm)':>7}  {'ρ':>5}")
        for i, (r, s, c) in enumerate(zip(self.rms, self.noise, self.correlation, strict=True)):
            lines.append(f"  {i:>4}  {1e3 * r:9.3f}  {1e3 * s:7.3f}  {c:5.2f}")
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dictionary (SI units, stated under ``"units"``)."""
        m = self.material
        return {
            "success": self.success,
            "status": self.status.to_dict(),
            "unknowns": list(self.unknowns),
            "material": {
                "bend_stiffness": m.bend_stiffness,
                "twist_stiffness": m.twist_stiffness,
                "mass_per_length": m.mass_per_length,
            },
            "std": _jsonable({k: (v if math.isfinite(v) else None) for k, v in self.std.items()}),
            "rest": _jsonable(self.rest),
            "fitted": [_jsonable(f) for f in self.fitted],
            "rms": _jsonable(self.rms),
            "noise": _jsonable(self.noise),
            "correlation": _jsonable(self.correlation),
            "diagnostics": _jsonable(self.diagnostics),
            "units": {
                "bend_stiffness": "N·m²",
                "twist_stiffness": "N·m²",
                "mass_per_length": "kg/m",
                "rest": "m",
                "fitted": "m",
                "rms": "m",
                "noise": "m",
            },
        }


# --------------------------------------------------------------------------------------------
# Input checks
# --------------------------------------------------------------------------------------------
def _as_rods(rods: Rod | Sequence[Rod]) -> list[Rod]:
    if isinstance(rods, Rod):
        return [rods]
    if isinstance(rods, str | bytes) or not isinstance(rods, Sequence):
        raise ValueError(
            f"rods must be a ds2f_opt.Rod or a sequence of Rods, got {type(rods).__name__}"
        )
    out = list(rods)
    if not out:
        raise ValueError("rods must hold at least one Rod, got an empty sequence")
    bad = [i for i, r in enumerate(out) if not isinstance(r, Rod)]
    if bad:
        raise ValueError(
            f"rods must be ds2f_opt.Rod objects, got {type(out[bad[0]]).__name__} at index {bad[0]}"
        )
    n = out[0].n
    other = [i for i, r in enumerate(out) if r.n != n]
    if other:
        raise ValueError(
            f"every rod must have the same pieces (one wire): rod 0 has {n} pieces, "
            f"rod {other[0]} has {out[other[0]].n}"
        )
    if n < 3:
        raise ValueError(f"identification needs rods of at least 3 pieces, got {n}")
    return out


def _check_unknowns(unknowns: Any) -> tuple[str, ...]:
    if isinstance(unknowns, str):
        unknowns = (unknowns,)
    try:
        names = tuple(unknowns)
    except TypeError:
        raise ValueError(
            f"unknowns must be a sequence of names from {UNKNOWNS}, got {unknowns!r}"
        ) from None
    bad = [u for u in names if u not in UNKNOWNS]
    if bad:
        raise ValueError(f"unknowns must be among {UNKNOWNS}, got {bad[0]!r}")
    if not names:
        raise ValueError(f"unknowns must name at least one of {UNKNOWNS}, got none")
    if len(set(names)) != len(names):
        raise ValueError(f"unknowns must be distinct, got {names}")
    return tuple(u for u in UNKNOWNS if u in names)


def _check_clamps(clamps: Any, n: int) -> tuple[int, ...]:
    try:
        items = [clamps] if isinstance(clamps, int | np.integer) else list(clamps)
    except TypeError:
        raise ValueError(f"clamps must be piece indices, got {clamps!r}") from None
    out: set[int] = set()
    for c in items:
        if isinstance(c, bool) or not isinstance(c, int | np.integer):
            raise ValueError(f"clamps must be integer piece indices, got {c!r}")
        if not -n <= int(c) < n:
            raise ValueError(f"clamp piece {int(c)} is outside the rods' {n} pieces [0, {n - 1}]")
        out.add(int(c) % n)
    if not out:
        raise ValueError("identification needs at least one clamped piece, got clamps=()")
    return tuple(sorted(out))


def _check_loads(loads: Any, k: int, n: int) -> list[list[PointLoad]]:
    if loads is None:
        return [[] for _ in range(k)]
    if isinstance(loads, str | bytes) or not isinstance(loads, Sequence):
        raise ValueError(f"loads must be None or a sequence with one entry per rod, got {loads!r}")
    if len(loads) != k:
        raise ValueError(f"loads must have one entry per rod ({k}), got {len(loads)}")
    out: list[list[PointLoad]] = []
    for i, per in enumerate(loads):
        if per is None:
            out.append([])
            continue
        rod_loads: list[PointLoad] = []
        for item in per:
            try:
                piece, fraction, force = item
            except (TypeError, ValueError):
                raise ValueError(
                    f"loads[{i}]: each load must be (piece, fraction, force(3,)), got {item!r}"
                ) from None
            if isinstance(piece, bool) or not isinstance(piece, int | np.integer):
                raise ValueError(f"loads[{i}]: load piece must be an integer, got {piece!r}")
            if not 0 <= int(piece) < n:
                raise ValueError(f"loads[{i}]: load piece must be in [0, {n - 1}], got {piece}")
            fr = float(fraction)
            if not 0.0 <= fr <= 1.0:
                raise ValueError(f"loads[{i}]: load fraction must be in [0, 1], got {fraction}")
            f = np.asarray(force, dtype=np.float64)
            if f.shape != (3,) or not np.all(np.isfinite(f)):
                raise ValueError(
                    f"loads[{i}]: load force must be a finite 3-vector (N), got shape {f.shape}"
                )
            rod_loads.append(PointLoad(int(piece), f, fr))
        out.append(rod_loads)
    return out


# --------------------------------------------------------------------------------------------
# The model of one rod
# --------------------------------------------------------------------------------------------
def _first_frame(t0: FloatArray, t1: FloatArray, normal: FloatArray | None) -> FloatArray:
    """Reference frame of piece 0 for positions-only input: column 2 along ``normal`` made
    perpendicular to ``t^0`` (the same in every photo of one set-up), else MuJoCo's zero-twist
    choice."""
    if normal is not None:
        b = normal - np.dot(normal, t0) * t0
        nb = float(np.linalg.norm(b))
        if nb > 1e-3:
            b = b / nb
            return np.column_stack([t0, np.cross(b, t0), b])
    return zero_twist_frames(np.stack([np.zeros(3), t0, t0 + t1]))[0]


def _reference_normal(rod: Rod, gravity: FloatArray) -> FloatArray | None:
    """The first rod's reference normal: ``unit(t^0 × g)``, else its first frame's column 2."""
    t = rod.tangents
    if rod.frames_given:
        return np.asarray(rod.frames[0][:, 2])
    g = float(np.linalg.norm(gravity))
    if g > 0:
        b = np.cross(t[0], gravity / g)
        if float(np.linalg.norm(b)) > 1e-3:
            return b / np.linalg.norm(b)
    return _first_frame(t[0], t[1], None)[:, 2]


@dataclass
class _RodState:
    """A converged forward equilibrium of one rod and its parameter sensitivity."""

    model: StaticRod
    frames: FloatArray
    run_forces: FloatArray
    theta: FloatArray  # the rod's parameters at this state
    dz: FloatArray | None = None  # dz/dθ_rod (size, q_rod)


class _RodModel:
    """One observed rod: its reference clamps, nuisance parameters and forward solves."""

    def __init__(
        self,
        rod: Rod,
        clamps: tuple[int, ...],
        gravity: FloatArray,
        loads: list[PointLoad],
        roll_first: bool,
        normal: FloatArray | None,
    ) -> None:
        self.rod = rod
        self.n = n = rod.n
        self.y = rod.nodes
        self.lengths = rod.lengths
        self.gravity = gravity
        if rod.frames_given:
            ref = rod.frames
        else:
            t = rod.tangents
            ref = zero_twist_frames(self.y, _first_frame(t[0], t[1], normal))
        self.ref_frames = ref
        self.clamp_pieces = clamps
        self.loads = loads
        # Placeholder material: every forward model is built with the current stiffness.
        probe = StaticRod(
            self.lengths,
            Material(1.0, 1.0, 0.0),
            [ClampPose(c, self.y[c], ref[c]) for c in clamps],
            gravity,
        )
        self.clamp_runs = probe.clamp_runs
        self.fixed_nodes = probe.fixed_nodes
        free_nodes = np.flatnonzero(~probe.fixed_nodes)
        self.free_nodes = free_nodes
        self.rows = (3 * free_nodes[:, None] + np.arange(3)[None]).ravel()
        # Joints next to a clamp on its free side (1-based joint j between pieces j-1, j).
        kinks: list[int] = []
        for s, e in self.clamp_runs:
            if s > 0 and not probe.is_clamp[s - 1]:
                kinks.append(s)
            if e + 1 < n and not probe.is_clamp[e + 1]:
                kinks.append(e + 1)
        self.kink_joints = tuple(sorted(set(kinks)))
        # Roll parameters: runs after the first (positions only), and the first with roll_first.
        if rod.frames_given:
            self.roll_runs: tuple[int, ...] = ()
        else:
            start = 0 if roll_first else 1
            self.roll_runs = tuple(range(start, len(self.clamp_runs)))
        self.n_local = 2 * len(self.kink_joints) + len(self.roll_runs)
        self.state: _RodState | None = None

    def clamp_poses(self, rolls: FloatArray) -> list[ClampPose]:
        """Clamp poses with the rolls of :attr:`roll_runs` applied (rad)."""
        roll_of = dict(zip(self.roll_runs, rolls, strict=True))
        poses = []
        for r, (s, e) in enumerate(self.clamp_runs):
            turn = exp_so3(np.array([roll_of.get(r, 0.0), 0.0, 0.0]))[0]
            for c in range(s, e + 1):
                poses.append(ClampPose(c, self.y[c], self.ref_frames[c] @ turn))
        return poses

    def rest_rotations(self, shared: FloatArray, kinks: FloatArray) -> FloatArray:
        """Rest joint rotations (n-1, 3): the shared ones plus this rod's clamp kinks."""
        out = shared.copy()
        for i, j in enumerate(self.kink_joints):
            out[j - 1, 1:] += kinks[2 * i : 2 * i + 2]
        return out

    def forward(
        self, material: Material, shared: FloatArray, local: FloatArray, theta: FloatArray
    ) -> tuple[_RodState, bool]:
        """The equilibrium for these parameters (warm-started from the last state)."""
        nk = 2 * len(self.kink_joints)
        kinks, rolls = local[:nk], local[nk:]
        model = StaticRod(self.lengths, material, self.clamp_poses(rolls), self.gravity)
        model = model.with_rest_rotations(self.rest_rotations(shared, kinks))
        la = model.load_arrays(self.loads)
        tol = 1e-10
        last = self.state
        starts: list[tuple[FloatArray, FloatArray | None]] = []
        if last is not None:
            if last.dz is not None and last.theta.shape == theta.shape:
                fr, rf = last.model.apply_step(
                    last.frames, last.run_forces, last.dz @ (theta - last.theta)
                )
                starts.append((fr, rf))
            starts.append((last.frames, last.run_forces))
        starts.append((model.initial_frames(self.y), None))
        for frames0, rf0 in starts:
            fr, rf, ok, _it, _res = model.newton(la, frames0, rf0, tol=tol, max_iter=30)
            if ok:
                break
        if not ok:
            fr, rf, ok, _it, _res = model.solve(la, model.initial_frames(self.y), tol=tol)
        state = _RodState(model, fr, rf, theta.copy())
        if ok:
            self.state = state
        return state, ok


# --------------------------------------------------------------------------------------------
# The joint problem
# --------------------------------------------------------------------------------------------
class _Problem:
    """Parameters, residuals and Jacobians of the joint fit of all rods."""

    def __init__(
        self,
        rods: list[Rod],
        material: Material,
        clamps: tuple[int, ...],
        gravity: FloatArray,
        loads: list[list[PointLoad]],
        rest_rot: FloatArray | None,
        unknowns: tuple[str, ...],
        rest_basis: int,
        rest_prior: float,
        clamp_prior: float,
        same_setup: bool = True,
    ) -> None:
        self.material = material
        self.unknowns = unknowns
        self.n = n = rods[0].n
        self.fit_ei = "bend_stiffness" in unknowns
        self.fit_gj = "twist_stiffness" in unknowns
        self.fit_rest = "rest" in unknowns
        self.base_rest = np.zeros((n - 1, 3)) if rest_rot is None else np.array(rest_rot)
        curved = self.fit_rest or rest_rot is not None
        self.mean_lengths = np.mean([r.lengths for r in rods], axis=0)
        self.basis = rest_curvature_basis(self.mean_lengths, rest_basis) if self.fit_rest else None
        self.nb = rest_basis if self.fit_rest else 0
        self.rest_prior = rest_prior
        self.clamp_prior = clamp_prior
        normal = _reference_normal(rods[0], gravity)
        self.rods = [
            _RodModel(
                r,
                clamps,
                gravity,
                loads[k],
                roll_first=curved
                and not (self.fit_rest and rest_rot is None and (k == 0 or same_setup)),
                normal=normal,
            )
            for k, r in enumerate(rods)
        ]
        self.n_global = int(self.fit_ei) + int(self.fit_gj) + 2 * self.nb
        offsets = [self.n_global]
        for rm in self.rods:
            offsets.append(offsets[-1] + rm.n_local)
        self.offsets = offsets
        self.q = offsets[-1]
        self.theta0 = np.zeros(self.q)
        self.log_ei0 = math.log(material.bend_stiffness)
        self.log_gj0 = math.log(material.twist_stiffness)
        i = 0
        if self.fit_ei:
            self.theta0[i] = self.log_ei0
            i += 1
        if self.fit_gj:
            self.theta0[i] = self.log_gj0
            i += 1
        self.sigma = np.ones(len(rods))
        self.cache: dict[bytes, list[tuple[_RodState, bool]]] = {}
        self.evaluations = 0
        # Prior rows: (parameter index, scale).
        prior: list[tuple[int, float]] = []
        g0 = int(self.fit_ei) + int(self.fit_gj)
        prior += [(g0 + b, rest_prior) for b in range(2 * self.nb)]
        for k, rm in enumerate(self.rods):
            prior += [(offsets[k] + a, clamp_prior) for a in range(2 * len(rm.kink_joints))]
        self.prior_index = np.array([p for p, _ in prior], dtype=int)
        self.prior_scale = np.array([s for _, s in prior], dtype=float)
        self.m_data = [rm.rows.size for rm in self.rods]

    # ---------------------------------------------------------------- parameters
    def unpack(self, theta: FloatArray) -> tuple[Material, FloatArray]:
        """The material and the shared rest rotations (n-1, 3) of ``theta``."""
        i = 0
        ei, gj = self.material.bend_stiffness, self.material.twist_stiffness
        if self.fit_ei:
            ei = math.exp(theta[i])
            i += 1
        if self.fit_gj:
            gj = math.exp(theta[i])
            i += 1
        shared = self.base_rest.copy()
        if self.fit_rest:
            assert self.basis is not None
            c = theta[i : i + 2 * self.nb]
            shared[:, 1] += self.basis @ c[: self.nb]
            shared[:, 2] += self.basis @ c[self.nb :]
        mat = Material(ei, gj, self.material.mass_per_length)
        return mat, shared

    def rod_theta(self, theta: FloatArray, k: int) -> FloatArray:
        return np.concatenate(
            [theta[: self.n_global], theta[self.offsets[k] : self.offsets[k + 1]]]
        )

    def typical(self) -> FloatArray:
        typ = np.ones(self.q)
        i = int(self.fit_ei) + int(self.fit_gj)
        typ[i : i + 2 * self.nb] = self.rest_prior
        for k, rm in enumerate(self.rods):
            o = self.offsets[k]
            nk = 2 * len(rm.kink_joints)
            typ[o : o + nk] = self.clamp_prior
            typ[o + nk : o + rm.n_local] = ROLL_TYPICAL
        return typ

    def bounds(self) -> tuple[FloatArray, FloatArray]:
        lo, hi = np.full(self.q, -np.inf), np.full(self.q, np.inf)
        i = 0
        for on, v in ((self.fit_ei, self.log_ei0), (self.fit_gj, self.log_gj0)):
            if on:
                lo[i], hi[i] = v - LOG_BOUND, v + LOG_BOUND
                i += 1
        for k, rm in enumerate(self.rods):
            o = self.offsets[k] + 2 * len(rm.kink_joints)
            lo[o : o + len(rm.roll_runs)] = -math.pi
            hi[o : o + len(rm.roll_runs)] = math.pi
        return lo, hi

    # ---------------------------------------------------------------- evaluation
    def evaluate(self, theta: FloatArray) -> list[tuple[_RodState, bool]]:
        key = theta.tobytes()
        hit = self.cache.get(key)
        if hit is not None:
            return hit
        mat, shared = self.unpack(theta)
        out = []
        for k, rm in enumerate(self.rods):
            local = theta[self.offsets[k] : self.offsets[k + 1]]
            out.append(rm.forward(mat, shared, local, self.rod_theta(theta, k)))
        self.evaluations += 1
        if len(self.cache) > 64:
            self.cache.clear()
        self.cache[key] = out
        return out

    def data_residuals(self, theta: FloatArray) -> list[FloatArray]:
        """Unweighted node misfits ``x - y`` (m) of each rod's free nodes."""
        out = []
        for rm, (st, _ok) in zip(self.rods, self.evaluate(theta), strict=True):
            x = st.model.nodes(st.frames)
            out.append((x - rm.y).ravel()[rm.rows])
        return out

    def residual(self, theta: FloatArray) -> FloatArray:
        states = self.evaluate(theta)
        parts = []
        for k, (rm, (st, ok)) in enumerate(zip(self.rods, states, strict=True)):
            if not ok:
                parts.append(np.full(rm.rows.size, 1e3))
                continue
            x = st.model.nodes(st.frames)
            parts.append((x - rm.y).ravel()[rm.rows] / self.sigma[k])
        parts.append(theta[self.prior_index] / self.prior_scale)
        return np.concatenate(parts)

    def jacobian(self, theta: FloatArray) -> FloatArray:
        states = self.evaluate(theta)
        rows = []
        for k, (rm, (st, ok)) in enumerate(zip(self.rods, states, strict=True)):
            block = np.zeros((rm.rows.size, self.q))
            if ok:
                dx = self._rod_jacobian(k, rm, st)
                cols = np.r_[
                    np.arange(self.n_global), np.arange(self.offsets[k], self.offsets[k + 1])
                ]
                block[:, cols] = dx[rm.rows] / self.sigma[k]
            rows.append(block)
        prior = np.zeros((self.prior_index.size, self.q))
        prior[np.arange(self.prior_index.size), self.prior_index] = 1.0 / self.prior_scale
        rows.append(prior)
        return np.vstack(rows)

    def _rod_jacobian(self, k: int, rm: _RodModel, st: _RodState) -> FloatArray:
        """``∂x/∂θ_rod`` (3(n+1), q_rod) by the implicit function theorem; stores dz/dθ."""
        model, frames = st.model, st.frames
        q_rod = self.n_global + rm.n_local
        jp = np.zeros((model.size, q_rod))
        nf3 = 3 * model.n_free
        i = 0
        for on, twist, bend in ((self.fit_ei, 0.0, 1.0), (self.fit_gj, 1.0, 0.0)):
            if not on:
                continue
            mat = model.material
            _, _, m = cable_joint_moments(
                frames,
                model.lengths,
                twist * mat.twist_stiffness,
                bend * mat.bend_stiffness,
                model.rest_rotations,
            )
            r = np.zeros((model.n, 3))
            add_joint_couples(r, m, -m)
            jp[:nf3, i] = r[model.free].ravel() / model.moment_scale
            i += 1
        need_rest = self.fit_rest or rm.kink_joints
        rj = model.rest_jacobian(frames) if need_rest else None
        if self.fit_rest:
            assert self.basis is not None and rj is not None
            jp[:, i : i + self.nb] = rj[:, 1::3] @ self.basis
            jp[:, i + self.nb : i + 2 * self.nb] = rj[:, 2::3] @ self.basis
            i += 2 * self.nb
        for j in rm.kink_joints:
            assert rj is not None
            jp[:, i] = rj[:, 3 * (j - 1) + 1]
            jp[:, i + 1] = rj[:, 3 * (j - 1) + 2]
            i += 2
        for run in rm.roll_runs:
            jp[:, i] = model.roll_jacobian(frames, run)
            i += 1
        solver = model.factor(frames, st.run_forces, model.load_arrays(rm.loads))
        dz = -solver.solve(jp)
        st.dz = dz
        return model.node_jacobian(frames) @ dz

    # ---------------------------------------------------------------- statistics
    def data_rows(self) -> list[slice]:
        out, start = [], 0
        for m in self.m_data:
            out.append(slice(start, start + m))
            start += m
        return out


def lag_one_correlation(residual: FloatArray, nodes: ArrayLike) -> float:
    """Lag-one autocorrelation of a node residual along the wire, per coordinate, pooled.

    Parameters
    ----------
    residual : ndarray, shape (3 m,)
        The residual of ``m`` nodes, three coordinates each, in the order of ``nodes``.
    nodes : array_like of int, shape (m,)
        Their node indices (increasing): only neighbouring nodes form pairs, so that a gap
        (a clamp's exact nodes left out) is not bridged.

    Returns
    -------
    float
        ``Σ r_j · r_{j+1} / Σ |r_j|²`` over neighbouring pairs (0 for a zero residual); white
        noise gives ``|ρ| ≲ 2/√m``.
    """
    r = np.asarray(residual, dtype=np.float64).reshape(-1, 3)
    adjacent = np.flatnonzero(np.diff(np.asarray(nodes)) == 1)
    num = float(np.sum(r[adjacent] * r[adjacent + 1]))
    den = float(np.sum(r**2))
    return 0.0 if den <= 0 else num / den


def _lag_one(res: FloatArray, rm: _RodModel) -> float:
    """:func:`lag_one_correlation` of a rod's residual, clipped to [0, MAX_CORRELATION]."""
    return float(np.clip(lag_one_correlation(res, rm.free_nodes), 0.0, MAX_CORRELATION))


def _correlation_meat(jd: FloatArray, rm: _RodModel, rho: float) -> FloatArray:
    """``J_dᵀ C J_d`` for one rod's weighted data rows (AR(1) correlation along the wire)."""
    nodes = rm.free_nodes
    c = rho ** np.abs(nodes[:, None] - nodes[None, :]).astype(float)
    out = np.zeros((jd.shape[1], jd.shape[1]))
    for a in range(3):
        ja = jd[a::3]
        out += ja.T @ c @ ja
    return out


def _inverse(h: FloatArray) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Inverse of a symmetric PSD matrix on the parameters it determines; the others get
    infinite variance (returned mask: undetermined)."""
    d = np.diag(h)
    null = d <= 1e-12 * max(float(d.max(initial=0.0)), 1e-300)
    keep = ~null
    out = np.zeros_like(h)
    sub = h[np.ix_(keep, keep)]
    try:
        inv = np.linalg.inv(sub)
    except np.linalg.LinAlgError:
        inv = np.linalg.pinv(sub)
    out[np.ix_(keep, keep)] = inv
    out[null, null] = np.inf
    return out, null


# --------------------------------------------------------------------------------------------
# Entry point
# --------------------------------------------------------------------------------------------
def identify(
    rods: Rod | Sequence[Rod],
    mat: Material,
    gravity: ArrayLike = (0.0, 0.0, -9.81),
    clamps: Sequence[int] | None = None,
    loads: Sequence[Sequence[tuple[int, float, ArrayLike]] | None] | None = None,
    rest: Rod | ArrayLike | None = None,
    unknowns: Sequence[str] = ("bend_stiffness",),
    *,
    noise: float | None = None,
    rest_basis: int = REST_BASIS,
    rest_prior: float = REST_PRIOR,
    clamp_prior: float = CLAMP_ANGLE_PRIOR,
    max_passes: int = 4,
    same_setup: bool = True,
) -> Identification:
    """Identify a wire's stiffness (and rest shape) from observed equilibrium shapes.

    A weighted least-squares fit of the forward static equilibrium
    (:class:`ds2f_opt.statics.StaticRod`) to the observed nodes of every rod, with exact
    derivatives (implicit function theorem); see the module docstring for the parameters,
    priors, noise estimate and standard errors (DESIGN.md section 6b, issue 14 item 2).

    Parameters
    ----------
    rods : Rod or sequence of Rod
        Observed shapes of one wire (same pieces), nodes (n+1, 3) in m; frames optional
        (positions only by default).
    mat : Material
        Known values and starting guesses (N·m², kg/m).  ``mass_per_length`` must be known
        (> 0) when some rod carries gravity only.
    gravity : array_like, shape (3,)
        m/s².
    clamps : sequence of int, optional
        Pieces held by clamps (their nodes are taken as observed).  Default ``(0, n-1)``.
    loads : sequence, optional
        Per rod ``None`` (gravity only) or known point loads ``[(piece, fraction, force(3,)),
        ...]`` (N, at ``x_piece + fraction · e^piece``).
    rest : Rod or array_like, shape (n+1, 3), optional
        A known rest shape (:func:`ds2f_opt.elastic.rest_shape`); with ``"rest"`` unknown, the
        identified smooth rest curvature is added to it.  ``None``: straight at rest.
    unknowns : sequence of str
        Any of ``"bend_stiffness"``, ``"twist_stiffness"``, ``"rest"``.
    noise : float, optional
        Node noise σ (m) to weight the residuals with; default: estimated from the residual.
    rest_basis : int
        B-splines per bending component of the rest curvature (≥ 4).
    rest_prior : float
        Prior scale of the rest-curvature coefficients (1/m).
    clamp_prior : float
        Prior scale of each clamp's angle (rad).
    max_passes : int
        Fits with re-estimated noise (weights) at most.
    same_setup : bool
        Positions only, rest shape unknown (``rest=None``): the wire sits in the first clamp
        with the same roll in every shape (one set-up; the clamp's reference frame is built
        from gravity), so no rod has a first-clamp roll parameter (the first rod's is the
        gauge of the rest curvature's direction).  ``False``: a free first-clamp roll per
        rod after the first (the wire re-inserted between shapes).

    Returns
    -------
    Identification

    Raises
    ------
    ValueError
        Bad rods, material, gravity, clamps, loads, rest or unknowns (the message names what
        was expected and what was given); gravity-only data without a known mass per length.
    """
    t_start = time.perf_counter()
    rod_list = _as_rods(rods)
    if not isinstance(mat, Material):
        raise ValueError(f"mat must be a ds2f_opt.Material, got {type(mat).__name__}")
    names = _check_unknowns(unknowns)
    g = np.asarray(gravity, dtype=np.float64)
    if g.shape != (3,) or not np.all(np.isfinite(g)):
        raise ValueError(f"gravity must be a finite 3-vector (m/s²), got shape {g.shape}")
    n = rod_list[0].n
    clamp_pieces = _check_clamps((0, n - 1) if clamps is None else clamps, n)
    load_list = _check_loads(loads, len(rod_list), n)
    gravity_only = [k for k, ld in enumerate(load_list) if not ld]
    if gravity_only and ("bend_stiffness" in names or "twist_stiffness" in names):
        if mat.mass_per_length <= 0 or not np.any(g):
            raise ValueError(
                "gravity-only data determine the stiffness only through the weight: "
                f"mass_per_length must be known (> 0 kg/m) and gravity non-zero, got "
                f"mass_per_length={mat.mass_per_length} and gravity={g.tolist()} "
                f"(rod {gravity_only[0]} has no known loads)"
            )
    if noise is not None and not (math.isfinite(noise) and noise > 0):
        raise ValueError(f"noise must be a positive number of metres, got {noise!r}")
    if int(rest_basis) < 4:
        raise ValueError(f"rest_basis must be at least 4, got {rest_basis}")
    for name, v in (("rest_prior", rest_prior), ("clamp_prior", clamp_prior)):
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be positive, got {v!r}")
    rest_rot = None
    if rest is not None:
        rest_rot = np.array(rest_shape(rest, rod_list[0]).rotations)

    prob = _Problem(
        rod_list,
        mat,
        clamp_pieces,
        g,
        load_list,
        rest_rot,
        names,
        int(rest_basis),
        float(rest_prior),
        float(clamp_prior),
        bool(same_setup),
    )
    total_length = float(np.mean([r.lengths.sum() for r in rod_list]))
    prob.sigma[:] = noise if noise is not None else 1e-3 * total_length
    start = prob.evaluate(prob.theta0)
    if not all(ok for _, ok in start):
        bad = [k for k, (_, ok) in enumerate(start) if not ok]
        return _failed(
            prob, names, mat, t_start, f"no forward equilibrium at the guess for rods {bad}"
        )

    theta = prob.theta0.copy()
    lo, hi = prob.bounds()
    typ = prob.typical()
    passes, nfev, njev = 0, 0, 0
    sol: Any = None
    hat_trace = 0.0
    for passes in range(1, max(1, int(max_passes)) + 1):  # noqa: B007
        sol = least_squares(
            prob.residual,
            theta,
            jac=prob.jacobian,
            bounds=(lo, hi),
            x_scale=typ,
            method="trf",
            xtol=1e-10,
            ftol=1e-10,
            gtol=1e-10,
            max_nfev=200,
        )
        theta = sol.x
        nfev += int(sol.nfev)
        njev += int(sol.njev or 0)
        if noise is not None:
            break
        jac = prob.jacobian(theta)
        m_tot = sum(prob.m_data)
        jd = jac[:m_tot]
        h = jac.T @ jac
        hinv, _ = _inverse(h)
        finite = np.isfinite(np.diag(hinv))
        hat_trace = float(
            np.trace((jd[:, finite].T @ jd[:, finite]) @ hinv[np.ix_(finite, finite)])
        )
        res = prob.data_residuals(theta)
        new_sigma = np.empty(len(res))
        for k, r in enumerate(res):
            dof = max(r.size * (1.0 - hat_trace / m_tot), 1.0)
            new_sigma[k] = max(math.sqrt(float(r @ r) / dof), 1e-12 * total_length)
        change = float(np.max(np.abs(new_sigma / prob.sigma - 1.0)))
        prob.sigma[:] = new_sigma
        if change < 0.05:
            break

    # Standard errors (sandwich with AR(1) residual correlation along the wire).
    jac = prob.jacobian(theta)
    res = prob.data_residuals(theta)
    rho = np.array([_lag_one(r, rm) for r, rm in zip(res, prob.rods, strict=True)])
    h = jac.T @ jac
    m_tot = sum(prob.m_data)
    meat = np.zeros_like(h)
    for k, sl in enumerate(prob.data_rows()):
        meat += _correlation_meat(jac[sl], prob.rods[k], float(rho[k]))
    jpr = jac[m_tot:]
    meat += jpr.T @ jpr
    hinv, null = _inverse(h)
    finite = ~null
    cov = np.full_like(h, np.inf)
    cov[np.ix_(finite, finite)] = (
        hinv[np.ix_(finite, finite)] @ meat[np.ix_(finite, finite)] @ hinv[np.ix_(finite, finite)]
    )
    mat_out, shared = prob.unpack(theta)
    std: dict[str, float] = {}
    log_std: dict[str, float] = {}
    i = 0
    notes: list[str] = []
    for name, on in (("bend_stiffness", prob.fit_ei), ("twist_stiffness", prob.fit_gj)):
        if not on:
            continue
        s_log = math.sqrt(cov[i, i]) if math.isfinite(cov[i, i]) and cov[i, i] >= 0 else math.inf
        log_std[name] = s_log
        value = getattr(mat_out, name)
        if s_log > UNDETERMINED_LOG_STD:
            std[name] = math.inf if not math.isfinite(s_log) else value * s_log
            notes.append(
                f"{name} is not determined by these shapes (standard error of its log "
                f"{s_log:.3g} > {UNDETERMINED_LOG_STD}); the value stays near the guess"
            )
        else:
            std[name] = value * s_log
        i += 1
    if prob.fit_rest and len(rod_list) == 1:
        notes.append(
            "the rest shape from one shape is set mostly by its prior (give several shapes)"
        )

    states = prob.evaluate(theta)
    all_ok = all(ok for _, ok in states)
    fitted = tuple(st.model.nodes(st.frames) for st, _ in states)
    rms = np.array([math.sqrt(float(r @ r) / max(r.size, 1)) for r in res])
    if not all_ok:
        status = Status(
            StatusCode.NOT_CONVERGED, "a forward equilibrium did not converge at the fit"
        )
    elif sol is None or sol.status <= 0:
        msg = "least squares stopped at its evaluation limit" if sol is not None else "no fit ran"
        status = Status(StatusCode.NOT_CONVERGED, msg)
    else:
        status = Status(StatusCode.OK, "; ".join(notes))
    if notes and status.success:
        warnings.warn("identify: " + "; ".join(notes), WeakEstimateWarning, stacklevel=2)

    rest_nodes = None
    kinks: list[list[float]] = []
    rolls: list[list[float]] = []
    for k, rm in enumerate(prob.rods):
        local = theta[prob.offsets[k] : prob.offsets[k + 1]]
        nk = 2 * len(rm.kink_joints)
        kinks.append(local[:nk].tolist())
        rolls.append(local[nk:].tolist())
    if prob.fit_rest:
        rm0 = prob.rods[0]
        frame0 = rm0.clamp_poses(np.asarray(rolls[0]))[0].frame
        shape = rest_from_rotations(shared, prob.mean_lengths, frame0 @ np.eye(3))
        # rest_from_rotations puts node 0 at the origin with frame0: place it at rod 0's
        # first node (the first clamp's piece is piece 0 only when clamped there).
        rest_nodes = np.array(shape.nodes) + rm0.y[0]
    g0 = int(prob.fit_ei) + int(prob.fit_gj)
    rest_kappa = rest_kappa_std = None
    rest_cov: list[list[float]] = []
    if prob.fit_rest:
        assert prob.basis is not None
        ell = prob.mean_lengths[:-1, None]
        rest_kappa = shared[:, 1:] / ell
        cc = cov[g0 : g0 + 2 * prob.nb, g0 : g0 + 2 * prob.nb]
        rest_cov = cc.tolist()
        var = np.stack(
            [
                np.einsum("jb,bc,jc->j", prob.basis, cc[sl, sl], prob.basis)
                for sl in (slice(0, prob.nb), slice(prob.nb, 2 * prob.nb))
            ],
            axis=1,
        )
        rest_kappa_std = np.sqrt(np.maximum(var, 0.0)) / ell
    diagnostics: dict[str, Any] = {
        "time_s": time.perf_counter() - t_start,
        "passes": passes,
        "nfev": nfev,
        "njev": njev,
        "forward_evaluations": prob.evaluations,
        "optimality": float(sol.optimality) if sol is not None else math.nan,
        "cost": float(sol.cost) if sol is not None else math.nan,
        "message": str(sol.message) if sol is not None else "",
        "effective_parameters": hat_trace,
        "log_std": log_std,
        "rest_curvature": theta[g0 : g0 + 2 * prob.nb].tolist(),
        "rest_covariance": rest_cov,
        "clamp_kinks": kinks,
        "rolls": rolls,
        "kink_joints": list(prob.rods[0].kink_joints),
        "variance_inflation": ((1.0 + rho) / (1.0 - rho)).tolist(),
    }
    return Identification(
        material=mat_out,
        std=std,
        rest=rest_nodes,
        status=status,
        unknowns=names,
        fitted=fitted,
        rms=rms,
        noise=prob.sigma.copy(),
        correlation=rho,
        diagnostics=diagnostics,
        rest_curvature=rest_kappa,
        rest_curvature_std=rest_kappa_std,
    )


def _failed(
    prob: _Problem, names: tuple[str, ...], mat: Material, t_start: float, message: str
) -> Identification:
    """An unsuccessful identification (no usable fit)."""
    k = len(prob.rods)
    std = {u: math.inf for u in names if u != "rest"}
    return Identification(
        material=mat,
        std=std,
        rest=None,
        status=Status(StatusCode.NOT_CONVERGED, message),
        unknowns=names,
        fitted=tuple(rm.y for rm in prob.rods),
        rms=np.full(k, math.nan),
        noise=prob.sigma.copy(),
        correlation=np.full(k, math.nan),
        diagnostics={"time_s": time.perf_counter() - t_start},
    )
