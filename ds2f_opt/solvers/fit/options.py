"""The options of ``method="fit"``: their declarations and the checks that need the problem.

Every option is declared once in :data:`OPTIONS` (name, type, default, one-line doc; validated
by :meth:`ds2f_opt.registry.Method.parse_options`).  What depends on the problem — contact
pieces on the rod, off and not next to a clamp; the clamp frames' shapes and orientations; a
warm start of the same number of pieces — is checked by :func:`check_problem` when the method
runs.

Options
-------
max_contacts : int
    Most contacts besides the clamps (default 4).
pieces : sequence of int
    Fix the contact pieces (no search); forces start from zero or ``init``.
fraction : "fit", "midpoint" or float
    Fit the point of each force along its piece (default) or fix it (``"midpoint"`` = 0.5).
lengths : {"auto", "fit", "clamps", "uniform", "data"}
    Free-piece lengths: ``"clamps"``: the clamp pieces' length (their nodes are exact; right
    when all pieces are equal, as MuJoCo's and :func:`ds2f_opt.io.resample`'s are); ``"fit"``:
    one fitted length; ``"uniform"``: one length from the smoothed shape; ``"data"``: the input
    rod's own lengths (noise-free input).  ``"auto"`` (default): ``"data"`` with ``noise=0``;
    else ``"clamps"`` when the clamp pieces agree with each other (0.01 %) and the smoothed free
    pieces agree with them (2 %); else ``"fit"``.  A fitted length is correlated with the
    forces along the wire.
penalty : float
    Multiplier of the BIC penalty per contact (default 1).
init : {"auto", "svd", "convex", "none"}
    Method run on the smoothed shape (through the registry, its own smoothing off) for a
    second start of the search besides the contact-free model (default ``"auto"``: svd, else
    convex, else none; when the search from svd's estimate ends outside the noise (σ not
    given: shows model error), it searches again from convex's and keeps the better fit (σ
    not given: only one without model error): diagnostics ``init`` ``"svd+convex"``).
initial : Estimate
    A previous fit of the same wire (e.g. the last frame of a sequence): its
    ``warm_start`` (:class:`~ds2f_opt.solvers.fit.start.FitState`: contacts, fractions, roll
    and length) starts the search, which then only adds, moves or removes contacts near them.
min_separation : int
    Smallest index distance between two contact pieces (default 2).
max_moves : int
    Largest shift of a contact from its start piece during the local search (default 8).
max_nfev : int
    Evaluations per least-squares fit (default 60).
max_fits : int
    Budget of least-squares fits for the whole search (default 40).
smooth : {"auto", "bending", "energy", "none"}
    Smoother of :func:`ds2f_opt.io.smooth` for the start shape, clamp nodes held (default
    ``"auto"`` = ``"bending"``).  The fit itself is always against the raw nodes.
clamp_frames : ndarray (k, 3, 3) or mapping {piece: (3, 3)}
    Known orientations of the clamp pieces (world from piece, column 0 along the piece), e.g.
    a gripper's pose: the twist between the clamps is then known and not fitted.
max_force : float
    Bound of each force component (N); default ``1000 EI / L²`` (``L`` the rod length).
rest_curvature : "auto" or float
    Prior standard deviation (1/m) of an unknown smooth rest curvature, fitted as a nuisance
    on top of the given (or straight) rest shape (:mod:`.model`); 0 = the rest shape is
    known (straight when ``rest=`` is not given).  ``"auto"`` (default; 0 with ``rest=`` or
    ``pieces``): when the shape fits an exact model within its noise, a straight rest, a
    nuisance of :data:`REST_CURVATURE_PRIOR` (3 1/m, coiled wires), kinks next to the clamps
    of :data:`CLAMP_ANGLE_PRIOR` (clamp pieces seen as noisily as the rest; not with the
    clamps' orientations given) or both, whichever model has the largest Laplace evidence
    (:meth:`.model.Fitter.log_evidence`); the search of a model runs only when the
    straight-rest fit, linearised, says it may win (``diagnostics["rest_gates"]`` < 0;
    ``diagnostics["rest_model"]`` the choice; docs/method.md section 10).  With model error
    (noise not given, real photos) the straight-rest model and the model-error rule decide.
force_prior : "auto" or float
    Prior scale ``F0`` (N) of each contact force component in the Laplace evidence of
    ``rest_curvature="auto"``; ``"auto"``: ``50 EI / ℓ²`` (:func:`~.model.force_prior`;
    ``ℓ`` the span between the outermost clamps, the wire's length with one clamp).
rest_length : "auto" or float
    Correlation length (m) of that prior, a squared-exponential Gaussian process in arc
    length (:func:`ds2f_opt.elastic.rest_curvature_modes`); ``"auto"``:
    :data:`REST_LENGTH_FRACTION` of the wire length.
clamp_angle : float
    Prior standard deviation (rad) of a kink at the joint next to each clamp (the clamp's
    orientation is not exactly that of its observed piece); 0 (default) = none;
    :data:`CLAMP_ANGLE_PRIOR` (0.05 rad) suits clamp pieces seen as noisily as the rest.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np

from ...identification import CLAMP_ANGLE_PRIOR
from ...problem import SMOOTH, Problem
from ...registry import Option, Options, choice, integer, number, value
from ...results import Estimate
from ...rod import FloatArray, minimal_rotations
from .start import INIT_METHODS, FitState

__all__ = [
    "CLAMP_ANGLE_PRIOR",
    "CLAMP_FRAME_TOLERANCE",
    "LENGTH_MODES",
    "OPTIONS",
    "REST_CURVATURE_PRIOR",
    "REST_LENGTH_FRACTION",
    "check_problem",
]

#: Modes of the free pieces' lengths (option ``lengths``).
LENGTH_MODES = ("auto", "fit", "clamps", "uniform", "data")
#: Largest angle (rad) between a given clamp frame's first column and the clamp piece.
CLAMP_FRAME_TOLERANCE = 0.05
#: A prior standard deviation (1/m) of the rest-curvature nuisance for coiled wires.
REST_CURVATURE_PRIOR = 3.0
#: Default correlation length of the rest-curvature prior, as a fraction of the wire length.
REST_LENGTH_FRACTION = 0.2


def _pieces(v: Any) -> tuple[int, ...]:
    try:
        pieces = tuple(sorted(int(p) for p in np.atleast_1d(np.asarray(v))))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"fit: option 'pieces' must be piece indices, got {v!r}") from exc
    if len(set(pieces)) != len(pieces):
        raise ValueError(f"fit: option 'pieces' must be distinct, got {pieces}")
    return pieces


def _fraction(v: str | float) -> str | float:
    return 0.5 if v == "midpoint" else v


def _initial(v: Any) -> Estimate:
    if not isinstance(v, Estimate):
        raise TypeError(
            f"fit: option 'initial' must be an Estimate of method='fit', got {type(v).__name__}"
        )
    if not isinstance(v.warm_start, FitState):
        raise ValueError(
            "fit: option 'initial' must be an estimate of method='fit' (its warm_start a "
            f"FitState); this {v.method!r} estimate carries none"
        )
    return v


#: The declared options of ``method="fit"``.
OPTIONS: tuple[Option, ...] = (
    integer("max_contacts", 4, "most contacts besides the clamps", low=0),
    value(
        "pieces",
        None,
        "fixed contact pieces (no search); forces start from zero or init",
        kinds=("int", "sequence"),
        convert=_pieces,
    ),
    Option(
        "fraction",
        "fit",
        "point of each force along its piece: fitted, 'midpoint' or a number in [0, 1]",
        ("str", "float"),
        choices=("fit", "midpoint"),
        low=0.0,
        high=1.0,
        convert=_fraction,
    ),
    choice(
        "lengths",
        "auto",
        LENGTH_MODES,
        "free-piece lengths: fitted, the clamps', uniform from the smoothed shape, the data's",
    ),
    number("penalty", 1.0, "multiplier of the BIC penalty per contact", low=0.0),
    choice(
        "init",
        "auto",
        ("auto", *INIT_METHODS, "none"),
        "method run on the smoothed shape for a start of the search (auto: svd, else convex)",
    ),
    value(
        "initial",
        None,
        "a previous fit of the same wire (its warm_start) to start from",
        convert=_initial,
    ),
    integer("min_separation", 2, "smallest index distance between two contact pieces", low=1),
    integer("max_moves", 8, "largest shift of a contact from its start piece", low=0),
    integer("max_nfev", 60, "evaluations per least-squares fit", low=2),
    integer("max_fits", 40, "budget of least-squares fits of the whole search", low=1),
    dataclasses.replace(
        SMOOTH,
        doc="smoother of the start shape (io.smooth, clamp nodes held); auto: bending",
    ),
    value(
        "clamp_frames",
        None,
        "known clamp orientations, (k, 3, 3) in the order of clamps or {piece: (3, 3)}",
        kinds=("array", "mapping"),
    ),
    number(
        "max_force",
        None,
        "bound of each force component (N); default 1000 EI / L²",
        low=0.0,
        low_open=True,
    ),
    Option(
        "rest_curvature",
        "auto",
        "prior std (1/m) of an unknown smooth rest curvature (a nuisance); 0: rest known; "
        "auto: straight, REST_CURVATURE_PRIOR, clamp kinks or both, chosen by the evidence",
        ("str", "float"),
        choices=("auto",),
        low=0.0,
    ),
    Option(
        "force_prior",
        "auto",
        "prior scale (N) of a contact force component in the evidence of rest_curvature=auto; "
        "auto: 50 EI / span²",
        ("str", "float"),
        choices=("auto",),
        low=0.0,
        low_open=True,
    ),
    Option(
        "rest_length",
        "auto",
        "correlation length (m) of the rest-curvature prior; auto: the wire length / 5",
        ("str", "float"),
        choices=("auto",),
        low=0.0,
        low_open=True,
    ),
    number(
        "clamp_angle",
        0.0,
        "prior std (rad) of a kink next to each clamp (clamp orientation off its piece)",
        low=0.0,
    ),
)


def check_problem(problem: Problem) -> Options:
    """The checks of the options that need the problem; the options with ``clamp_frames``
    normalised to ``{piece: (3, 3) rotation}`` (first column along the piece).

    Raises
    ------
    ValueError
        A contact piece off the rod, clamped or next to a clamp; clamp frames of the wrong
        shape, not rotations or not along their pieces; a warm start of another rod.
    """
    o = problem.options
    n = problem.n
    clamps = problem.clamps
    for p in o.pieces or ():
        if not 0 <= p < n or p in clamps:
            raise ValueError(f"pieces must be unclamped piece indices in [0, {n - 1}], got {p}")
        if p - 1 in clamps or p + 1 in clamps:
            raise ValueError(
                f"pieces: piece {p} is next to a clamp; only the moment of a force there "
                "about the clamp's node shapes the rod, its force is not identifiable"
            )
    if o.initial is not None and o.initial.n != n:
        raise ValueError(f"initial must be an estimate of a rod with {n} pieces, got {o.initial.n}")
    rest_length = o.rest_length
    if rest_length == "auto":
        rest_length = REST_LENGTH_FRACTION * float(problem.rod.lengths.sum())
    rest_curvature = o.rest_curvature
    if rest_curvature == "auto" and (problem.rest is not None or o.pieces is not None):
        rest_curvature = 0.0  # the rest shape is given / the contact set is fixed
    return o.replace(
        clamp_frames=_clamp_frames(problem, o.clamp_frames),
        rest_length=float(rest_length),
        rest_curvature=rest_curvature if rest_curvature == "auto" else float(rest_curvature),
    )


def _clamp_frames(problem: Problem, given: Any) -> dict[int, FloatArray] | None:
    """``clamp_frames=`` as ``{piece: frame}``: (k, 3, 3) in the order of ``clamps``, or a
    mapping; each frame's first column within :data:`CLAMP_FRAME_TOLERANCE` of its clamp
    piece's tangent (from its two exact nodes), then turned onto it by the minimal rotation."""
    if given is None:
        return None
    clamps = problem.clamps
    if isinstance(given, Mapping):
        items = {int(k): np.asarray(v, dtype=np.float64) for k, v in given.items()}
        if sorted(items) != list(clamps):
            raise ValueError(
                f"clamp_frames keys must be the clamp pieces {clamps}, got {sorted(items)}"
            )
    else:
        arr = np.asarray(given, dtype=np.float64)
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
        if ang > CLAMP_FRAME_TOLERANCE:
            raise ValueError(
                f"clamp frame of piece {c}: column 0 must lie along the piece ({ang:.3g} rad off)"
            )
        out[c] = minimal_rotations(f[:, 0][None], tangents[c][None])[0] @ f
    return out
