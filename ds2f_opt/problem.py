"""The estimation problem every method receives: validated inputs, couples and weights."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .elastic import ElasticModel, RestShape, couples_of, rest_shape
from .mechanics import _gravity_vector, folded_rhs, weights_of
from .registry import Method, Options, choice, number
from .rod import (
    MAX_MAGNITUDE,
    FloatArray,
    Material,
    Rod,
    as_float_array,
    minimal_rotations,
)

__all__ = ["FrameTemplate", "Problem", "check_capabilities", "make_problem"]

_TWIST_MODES = ("solve", "zero")
#: The inputs named by the twist mode, for the rest= capability message.
_REST_INPUT = {
    "given": "frames given",
    "zero": "twist='zero'",
    "solve": "positions only (twist solved)",
}


@dataclass(frozen=True, eq=False)
class Problem:
    """A validated estimation problem, as every solver receives it.

    Attributes
    ----------
    rod : Rod
    material : Material
    model : {"cable", "der"}
    gravity : ndarray, shape (3,)
        m/s².
    weights : ndarray, shape (n, 3)
        Piece weights ``w_i`` (N).
    couples : ndarray, shape (n, 3)
        Elastic couples ``c^i`` (N·m): the caller's ``torques=``, else the model's from the
        given frames, else from zero-twist frames (the start of a twist solve).
    twist : {"given", "solve", "zero"}
        ``"given"`` when frames or torques were passed; otherwise the caller's choice for
        positions-only input.
    clamps : tuple of int
        Pieces held by clamps or grippers with known poses.
    noise : float or None
        Node position noise σ (m), where known.
    torques_given : bool
    method : str
        The method that solves the problem (empty before one is chosen).
    options : Options
        That method's validated options (:meth:`ds2f_opt.registry.Method.parse_options`).
    rest : RestShape or None
        The unloaded wire (:func:`ds2f_opt.elastic.rest_shape`); ``None``: straight at rest.
    """

    rod: Rod
    material: Material
    model: ElasticModel
    gravity: FloatArray
    weights: FloatArray
    couples: FloatArray
    twist: str
    clamps: tuple[int, ...]
    noise: float | None
    torques_given: bool = False
    method: str = ""
    options: Options = field(default_factory=lambda: Options({}))
    rest: RestShape | None = None

    @property
    def n(self) -> int:
        return self.rod.n

    @property
    def rhs(self) -> FloatArray:
        """Folded right-hand sides ``g^i`` for :attr:`couples`, shape (n, 3), N·m."""
        return folded_rhs(self.rod, self.couples, self.weights)

    def rhs_for(self, couples: FloatArray) -> FloatArray:
        """Folded right-hand sides for other couples (e.g. after a twist solve)."""
        return folded_rhs(self.rod, couples, self.weights)

    @classmethod
    def _of(cls, **fields: Any) -> Problem:
        """A problem of fields that :func:`make_problem` has validated (all of them, as
        their types: read-only arrays, a tuple of clamps, parsed options): the same object as
        ``Problem(**fields)`` without the generated ``__init__``, which sets each field of the
        frozen dataclass through ``object.__setattr__``."""
        out = object.__new__(cls)
        out.__dict__.update(fields)
        return out

    def with_nodes(self, nodes: FloatArray, *, noise: float | None) -> Problem:
        """The same problem for other nodes of the same pieces (e.g. smoothed ones).

        Given frames are turned onto the new tangents by the minimal rotation (their twist
        about the tangent is kept); couples and weights are recomputed.  Not for a problem
        whose couples were given (``torques=``).
        """
        if self.torques_given:
            raise ValueError("the couples were given (torques=): the nodes cannot change")
        rod = self.rod
        if rod.frames_given:
            e = np.diff(nodes, axis=0)
            t = e / np.linalg.norm(e, axis=1, keepdims=True)
            rod = Rod(nodes, minimal_rotations(rod.frames[:, :, 0], t) @ rod.frames)
        else:
            rod = Rod(nodes)
        weights = weights_of(rod, self.material, self.gravity)
        weights.setflags(write=False)
        couples = couples_of(rod, self.material, self.model, self.rest)
        couples.setflags(write=False)
        return dataclasses.replace(self, rod=rod, weights=weights, couples=couples, noise=noise)


def _validate_clamps(clamps: Iterable[int] | None, n: int) -> tuple[int, ...]:
    if clamps is None:
        return ()
    # Increasing Python ints in range (the usual tuple) are their own sorted unique tuple.
    if type(clamps) is tuple:
        prev = -1
        for c in clamps:
            if type(c) is not int or not prev < c < n:
                break
            prev = c
        else:
            return clamps
    try:
        idx = tuple(sorted({int(c) for c in np.atleast_1d(np.asarray(clamps))}))
    except (TypeError, ValueError) as exc:
        raise ValueError(f"clamps must be piece indices (integers), got {clamps!r}") from exc
    for c in idx:
        if not 0 <= c < n:
            raise ValueError(f"clamps must be piece indices in [0, {n - 1}], got {c}")
    return idx


def make_problem(
    rod: Rod,
    material: Material,
    *,
    gravity: ArrayLike = (0.0, 0.0, -9.81),
    torques: ArrayLike | None = None,
    model: ElasticModel = "cable",
    twist: str | None = None,
    noise: float | None = None,
    clamps: Iterable[int] | None = None,
    method: Method | None = None,
    options: Mapping[str, Any] | None = None,
    rest: RestShape | Rod | ArrayLike | None = None,
) -> Problem:
    """Validate the inputs of :func:`estimate` and assemble a :class:`Problem`.

    With ``method``, its capabilities are checked (``torques=``, ``model=``, ``clamps=``,
    ``rest=``) and ``options`` validated by :meth:`~ds2f_opt.registry.Method.parse_options`
    (an :class:`~ds2f_opt.registry.Options` that method returned is taken as it is).
    ``rest`` (the unloaded wire's nodes, or a Rod with rest frames) is validated by
    :func:`ds2f_opt.elastic.rest_shape` against ``rod``.

    Raises
    ------
    TypeError
        ``rod``/``material`` of the wrong type, or an option the method does not declare or
        of the wrong type.
    ValueError
        A malformed value, or an input the method cannot use.
    """
    if not isinstance(rod, Rod):
        raise TypeError(f"rod must be a ds2f_opt.Rod, got {type(rod).__name__}")
    if not isinstance(material, Material):
        raise TypeError(f"material must be a ds2f_opt.Material, got {type(material).__name__}")
    if model not in ("cable", "der"):
        raise ValueError(f"model must be 'cable' or 'der', got {model!r}")
    rs = None if rest is None else rest_shape(rest, rod)
    _check_rest_torques(rs, torques)
    if method is not None:
        check_capabilities(method, model, torques is not None, clamps)
        # Options from this method's parse_options are validated already (a stream's frames).
        parsed = options if isinstance(options, Options) else method.parse_options(options or {})
    elif options:
        raise TypeError(f"options {sorted(options)} need a method")
    else:
        parsed = Options({})
    g = _gravity_vector(gravity)  # a new float64 array, checked
    g.setflags(write=False)
    weights = weights_of(rod, material, g)
    if twist is not None and twist not in _TWIST_MODES:
        raise ValueError(f"twist must be one of {_TWIST_MODES} or None, got {twist!r}")
    noise = _checked_noise(noise)
    c, mode = _frame_couples(rod, material, model, torques, twist, rs, method)
    c.setflags(write=False)
    weights.setflags(write=False)
    return Problem._of(
        rod=rod,
        material=material,
        model=model,
        gravity=g,
        weights=weights,
        couples=c,
        twist=mode,
        clamps=_validate_clamps(clamps, rod.n),
        noise=noise,
        torques_given=torques is not None,
        method="" if method is None else method.name,
        options=parsed,
        rest=rs,
    )


def _check_rest_torques(rs: RestShape | None, torques: ArrayLike | None) -> None:
    if rs is not None and torques is not None:
        raise ValueError(
            "rest= has no effect when torques= are given (the couples are not the model's); "
            "pass one of them"
        )


def _checked_noise(noise: float | None) -> float | None:
    if noise is None:
        return None
    try:
        noise = float(noise)
    except (TypeError, ValueError, OverflowError) as exc:
        raise ValueError(f"noise must be a non-negative number (m), got {noise!r}") from exc
    if not np.isfinite(noise) or noise < 0:
        raise ValueError(f"noise must be a finite non-negative number (m), got {noise}")
    return noise


def _frame_couples(
    rod: Rod,
    material: Material,
    model: ElasticModel,
    torques: ArrayLike | None,
    twist: str | None,
    rs: RestShape | None,
    method: Method | None,
) -> tuple[FloatArray, str]:
    """The couples of one frame and its twist mode: the given ``torques`` checked, else the
    model's; then whether the method honours ``rest=`` for that mode."""
    if torques is not None:
        c = as_float_array(torques, "torques")  # a float64 copy; NaN, inf, complex rejected
        if c.shape != (rod.n, 3):
            raise ValueError(f"torques must have shape ({rod.n}, 3), got {c.shape}")
        if c.size and float(np.abs(c).max()) > MAX_MAGNITUDE:
            raise ValueError(
                f"torques must be at most {MAX_MAGNITUDE:g} N·m, got {float(np.abs(c).max()):.3g}"
            )
        mode = "given"
    else:
        c = couples_of(rod, material, model, rs)
        mode = "given" if rod.frames_given else (twist or "solve")
    if rs is not None and method is not None and mode not in method.capabilities.rest:
        raise ValueError(
            f"method {method.name!r} honours rest= only with "
            f"{' or '.join(_REST_INPUT[m] for m in method.capabilities.rest) or 'no input'}; "
            f"got {_REST_INPUT[mode]}"
        )
    return c, mode


class FrameTemplate:
    """The inputs of :func:`make_problem` that one wire's frames share, validated once.

    A stream (:class:`ds2f_opt.Estimator`) validates its first frame with
    :func:`make_problem` and keeps that problem here; each later frame of the same pieces
    checks only what a frame brings: the rod (its nodes and frames are validated by
    :class:`~ds2f_opt.Rod` itself), the given ``torques=`` (and whether the method and
    ``rest=`` allow them), the noise, and the method's ``rest=`` capability for the frame's
    twist mode; the material, model, gravity, clamps, method, options and rest shape are
    the first frame's.  :meth:`problem` returns the :class:`Problem` :func:`make_problem`
    would build from the same inputs (the same couples and weights to the bit), and raises
    the same errors for a bad frame.

    Parameters
    ----------
    first : Problem
        :func:`make_problem`'s problem of the first frame.
    method : Method or None
        The method given to :func:`make_problem`.
    twist : {"solve", "zero"} or None
        The ``twist=`` given to it (the mode of a positions-only frame).
    """

    __slots__ = ("_first", "_method", "_shared", "_twist")

    def __init__(self, first: Problem, method: Method | None, twist: str | None) -> None:
        self._first = first
        self._method = method
        self._twist = twist
        #: The fields every frame's problem shares with the first one.
        self._shared = {
            f.name: getattr(first, f.name)
            for f in dataclasses.fields(Problem)
            if f.name not in _FRAME_FIELDS
        }

    @property
    def n(self) -> int:
        """The pieces of the wire's frames."""
        return self._first.n

    def problem(
        self, rod: Rod, torques: ArrayLike | None = None, noise: float | None = None
    ) -> Problem:
        """The problem of one frame (:func:`make_problem` with the template's other inputs).

        Raises
        ------
        TypeError
            ``rod`` is no :class:`~ds2f_opt.Rod`.
        ValueError
            Another number of pieces than the template's (a new wire: :func:`make_problem`),
            or a bad frame input, as :func:`make_problem` raises it.
        """
        if not isinstance(rod, Rod):
            raise TypeError(f"rod must be a ds2f_opt.Rod, got {type(rod).__name__}")
        first, method = self._first, self._method
        if rod.n != first.n:
            raise ValueError(
                f"the frame has {rod.n} pieces, the template's wire {first.n} "
                "(another wire: make_problem)"
            )
        rs = first.rest
        if torques is not None:
            _check_rest_torques(rs, torques)
            if method is not None:
                check_capabilities(method, first.model, True, first.clamps)
        if noise is not None:
            noise = _checked_noise(noise)
        c, mode = _frame_couples(rod, first.material, first.model, torques, self._twist, rs, method)
        c.setflags(write=False)
        weights = weights_of(rod, first.material, first.gravity)
        weights.setflags(write=False)
        return Problem._of(
            **self._shared,
            rod=rod,
            weights=weights,
            couples=c,
            twist=mode,
            noise=noise,
            torques_given=torques is not None,
        )


#: The fields of a :class:`Problem` that :meth:`FrameTemplate.problem` sets per frame.
_FRAME_FIELDS = frozenset({"rod", "weights", "couples", "twist", "noise", "torques_given"})


def check_capabilities(
    method: Method, model: str, torques_given: bool, clamps: Iterable[int] | None
) -> None:
    """Raise ``ValueError`` for inputs the method cannot use: another elastic model,
    ``torques=`` to a method that computes its own couples, no ``clamps=`` for one that
    needs them."""
    caps = method.capabilities
    if model not in caps.models:
        raise ValueError(
            f"method {method.name!r} supports model {' or '.join(map(repr, caps.models))}, "
            f"got model={model!r}"
        )
    if torques_given and not caps.torques:
        raise ValueError(
            f"method {method.name!r} computes the couples from its own model; do not pass "
            "torques= (methods that take them: svd, convex)"
        )
    if caps.needs_clamps and (clamps is None or len(np.atleast_1d(np.asarray(clamps))) == 0):
        raise ValueError(
            f"method {method.name!r} needs clamps= (pieces whose poses are known: the fitted "
            "rod is held there)"
        )


#: The ``smooth`` option of the methods that differentiate the shape (:func:`smooth_input`).
SMOOTH = choice(
    "smooth",
    "auto",
    ("auto", "bending", "energy", "none"),
    "smoothing of measured nodes first (auto: the bending fit when noise= is given)",
)
#: The positions-only twist solve of the balance-equation methods (:mod:`ds2f_opt.solvers.twist`).
TWIST_METHOD = choice(
    "twist_method",
    "exact",
    ("exact", "linear"),
    "positions-only twist solve: exact joint angles or one linear twist moment per run",
)
#: The smoother's weight (``λ`` for bending, ``m_p`` in N for energy); default its own rule.
SMOOTH_WEIGHT = number(
    "smooth_weight",
    None,
    "the smoother's weight (bending λ, energy m_p in N)",
    low=0,
    low_open=True,
)


def smooth_input(
    problem: Problem, how: str, weight: float | None = None
) -> tuple[Problem, str, float]:
    """Smooth the problem's nodes for a method that differentiates the shape.

    ``how="auto"`` smooths by the bending fit when the node noise is known and positive
    (``noise=σ``, :func:`ds2f_opt.io.smooth_bending` with the discrepancy rule) and the
    couples are not given; ``"bending"``/``"energy"`` smooth whenever the couples are not
    given (noise estimated from the nodes when unknown); ``"none"`` never.  The nodes of
    ``problem.clamps`` are held.

    Parameters
    ----------
    problem : Problem
    how : {"auto", "bending", "energy", "none"}
    weight : float, optional
        The smoother's weight (``λ`` for bending, ``m_p`` in N for energy); default: its
        own rule.

    Returns
    -------
    problem : Problem
        The problem of the smoothed nodes (``noise`` unchanged), or ``problem`` itself.
    smoother : str
        The smoother used (``"none"`` when the nodes were kept).
    seconds : float
        Time spent smoothing.
    """
    if how == "auto":
        noisy = problem.noise is not None and problem.noise > 0
        how = "bending" if noisy and not problem.torques_given else "none"
    if how == "none" or problem.torques_given:
        return problem, "none", 0.0
    from . import io

    t0 = time.perf_counter()
    opts = {} if weight is None else {"weight": weight}
    nodes = io.smooth(problem.rod.nodes, how, noise=problem.noise, clamps=problem.clamps, **opts)
    return problem.with_nodes(nodes, noise=problem.noise), how, time.perf_counter() - t0
