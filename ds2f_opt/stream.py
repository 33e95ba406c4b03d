"""Streaming estimation: one wire seen frame after frame (a camera at 15-40 fps).

:class:`Estimator` is built once per wire and set of options (the method's options are
validated once, through the registry) and estimates each frame with ``update(rod)``.  What
carries over between frames is the method's rule (its :meth:`~ds2f_opt.registry.Method.
open_stream`): the fit starts from the previous frame's fit (:mod:`ds2f_opt.solvers.fit.
stream`), the convex method re-solves the program it built on the first frame
(:class:`~ds2f_opt.solvers.convex.stream.ConvexStream`), svd solves every frame alone.  A
frame of another number of pieces starts a new stream.  The first frame of a wire is
validated by :func:`~ds2f_opt.problem.make_problem` as one estimate is; later frames check
only what a frame brings (its rod, given torques and noise) and share the rest
(:class:`~ds2f_opt.problem.FrameTemplate`: the same problems, the same errors).

Temporal fusion (``fuse=``) is the entry's own and works for every method: while the wire
does not move, consecutive frames are averaged (:class:`Fusion`), so the node noise the
method sees shrinks as ``σ/√k`` after ``k`` frames; a frame that differs from the running
mean more than the noise explains (a χ² test, :func:`moved`) starts a new window.

:func:`estimate_sequence` runs an :class:`Estimator` over a sequence of rods.
"""

from __future__ import annotations

import inspect
import math
import time
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from . import registry
from .elastic import ElasticModel
from .estimate import warn_if_weak
from .problem import FrameTemplate, check_capabilities, make_problem
from .registry import Options, Stream
from .results import Estimate
from .rod import FloatArray, Material, Rod, minimal_rotations

__all__ = [
    "FUSE_LEVEL",
    "FUSE_MAX_FRAMES",
    "ROUNDING",
    "Estimator",
    "FusedFrame",
    "Fusion",
    "chi2_quantile",
    "estimate_sequence",
    "moved",
]

#: ``fuse=True``: the most frames averaged (a sliding window beyond).
FUSE_MAX_FRAMES = 64
#: Default false-alarm probability of the motion test per frame (a static wire restarts its
#: window once in this many frames on average).
FUSE_LEVEL = 1e-3

#: Node differences below this fraction of the largest coordinate are rounding (none).
ROUNDING = 1e-12

#: Keywords of :func:`ds2f_opt.problem.make_problem` that are not per frame: the problem's
#: inputs besides the method's options (gravity, model, twist, noise, clamps and whatever
#: estimate() learns later); every other keyword is a method option.
_PER_FRAME = frozenset({"rod", "material", "torques", "method", "options"})
_PROBLEM_KEYWORDS = frozenset(inspect.signature(make_problem).parameters) - _PER_FRAME


def chi2_quantile(dof: int, level: float) -> float:
    """Upper ``level`` quantile of the χ² distribution with ``dof`` degrees of freedom.

    The Wilson-Hilferty approximation, ``dof (1 - 2/(9 dof) + z √(2/(9 dof)))³`` with ``z``
    the standard normal quantile: above the exact quantile by less than 0.6 % from
    ``dof = 10`` at ``level >= 1e-3`` (2.4 % at ``1e-6``, 0.4 % from ``dof = 50``); exact
    enough for a motion test, and no SciPy import.
    """
    if dof <= 0:
        return 0.0
    z = NormalDist().inv_cdf(1.0 - level)
    a = 2.0 / (9.0 * dof)
    return float(dof * max(1.0 - a + z * math.sqrt(a), 0.0) ** 3)


def moved(
    nodes: FloatArray, mean: FloatArray, frames: int, sigma: float, level: float = FUSE_LEVEL
) -> tuple[bool, float]:
    """Whether a frame differs from the running mean of ``frames`` earlier frames by more than
    independent node noise explains.

    Under no motion ``d = x - x̄_k`` has variance ``σ² (1 + 1/k)`` per coordinate, so
    ``χ² = Σ d² / (σ² (1 + 1/k))`` follows a χ² distribution with one degree of freedom per
    coordinate that differs beyond rounding (:data:`ROUNDING`; exact nodes, e.g. those of
    known clamps, do not count);
    the wire moved when ``χ²`` exceeds its upper ``level`` quantile.

    Parameters
    ----------
    nodes, mean : ndarray, shape (n+1, 3)
        The frame and the running mean (m).
    frames : int
        Frames ``k`` in the running mean.
    sigma : float
        Node noise σ (m).  With ``σ = 0`` any difference is a motion.
    level : float
        False-alarm probability.

    Returns
    -------
    moved : bool
    statistic : float
        ``χ² / dof`` (0 when nothing differs, inf for a difference at σ = 0).
    """
    x = np.asarray(nodes, dtype=np.float64)
    d = x - mean
    # Differences at the rounding of a mean of equal numbers are none.
    tol = ROUNDING * float(np.abs(x).max(initial=0.0))
    dof = int(np.count_nonzero(np.abs(d) > tol))
    if dof == 0:
        return False, 0.0
    if sigma <= 0.0:
        return True, math.inf
    chi2 = float(np.sum(d * d)) / (sigma * sigma * (1.0 + 1.0 / frames))
    return chi2 > chi2_quantile(dof, level), chi2 / dof


@dataclass(frozen=True, eq=False)
class FusedFrame:
    """What :meth:`Fusion.add` gives the method for one frame.

    Attributes
    ----------
    nodes : ndarray, shape (n+1, 3)
        Mean nodes of the window (m), read-only.
    torques : ndarray, shape (n, 3) or None
        Mean given couples of the window (N·m), when every frame gave them.
    frames : int
        Frames ``k`` in the window, this one included.
    sigma : float
        Node noise σ of one frame (m): given, or estimated from the window's frames.
    statistic : float
        ``χ²/dof`` of this frame's motion test against the previous window (NaN for the
        first frame).
    restarted : bool
        This frame started a new window (the wire moved, or the first frame).
    """

    nodes: FloatArray
    torques: FloatArray | None
    frames: int
    sigma: float
    statistic: float
    restarted: bool


class Fusion:
    """Running mean of the nodes of a static wire over consecutive frames (module docstring).

    Parameters
    ----------
    max_frames : int
        Most frames in the window (a sliding window beyond).
    level : float
        False-alarm probability of the motion test (:func:`moved`).
    noise : float, optional
        Node noise σ (m); default: estimated from each frame (:func:`ds2f_opt.io.
        estimate_noise`), the window's root mean square.
    """

    def __init__(self, max_frames: int, level: float = FUSE_LEVEL, noise: float | None = None):
        self.max_frames = int(max_frames)
        self.level = float(level)
        self.noise = noise
        self._nodes: deque[FloatArray] = deque(maxlen=self.max_frames)
        self._torques: deque[FloatArray | None] = deque(maxlen=self.max_frames)
        self._var: deque[float] = deque(maxlen=self.max_frames)

    @property
    def frames(self) -> int:
        """Frames in the current window."""
        return len(self._nodes)

    def reset(self) -> None:
        """Empty the window."""
        self._nodes.clear()
        self._torques.clear()
        self._var.clear()

    def _frame_variance(self, nodes: FloatArray) -> float:
        if self.noise is not None:
            return float(self.noise) ** 2
        if nodes.shape[0] < 5:
            return 0.0
        from . import io

        return io.estimate_noise(nodes) ** 2

    def add(self, nodes: FloatArray, torques: FloatArray | None = None) -> FusedFrame:
        """Add one frame; the window's mean (restarted first if the wire moved).

        Parameters
        ----------
        nodes : ndarray, shape (n+1, 3)
            The frame's nodes (m); a frame of another shape restarts the window.
        torques : ndarray, shape (n, 3), optional
            The frame's given couples (N·m), averaged with the nodes.
        """
        x = np.array(nodes, dtype=np.float64)
        var = self._frame_variance(x)
        statistic = math.nan
        restart = not self._nodes or self._nodes[0].shape != x.shape
        if not restart:
            mean = np.mean(np.stack(self._nodes), axis=0)
            sigma = math.sqrt(float(np.mean([*self._var, var])))
            restart, statistic = moved(x, mean, len(self._nodes), sigma, self.level)
        if restart:
            self.reset()
        self._nodes.append(x)
        self._torques.append(None if torques is None else np.array(torques, dtype=np.float64))
        self._var.append(var)
        k = len(self._nodes)
        fused = x if k == 1 else np.mean(np.stack(self._nodes), axis=0)
        fused.setflags(write=False)
        tq = None
        if all(t is not None for t in self._torques):
            tq = self._torques[-1] if k == 1 else np.mean(np.stack(self._torques), axis=0)
        return FusedFrame(
            nodes=fused,
            torques=tq,
            frames=k,
            sigma=math.sqrt(float(np.mean(self._var))),
            statistic=statistic,
            restarted=restart,
        )


def _fused_rod(rod: Rod, nodes: FloatArray) -> Rod:
    """The rod of the fused nodes: given frames turned onto the mean tangents (their twist
    about the tangent kept), else zero twist."""
    if not rod.frames_given:
        return Rod(nodes)
    e = np.diff(nodes, axis=0)
    t = e / np.linalg.norm(e, axis=1, keepdims=True)
    return Rod(nodes, minimal_rotations(rod.frames[:, :, 0], t) @ rod.frames)


def _check_fuse(fuse: bool | int) -> int:
    """Frames of the fusion window: 1 (off) for False, :data:`FUSE_MAX_FRAMES` for True."""
    if isinstance(fuse, bool | np.bool_):
        return FUSE_MAX_FRAMES if fuse else 1
    if isinstance(fuse, int | np.integer) and fuse >= 1:
        return int(fuse)
    raise ValueError(f"fuse must be True, False or a number of frames >= 1, got {fuse!r}")


class Estimator:
    """Estimates the forces on one wire frame after frame (module docstring).

    Parameters
    ----------
    material : Material
    method : {"svd", "convex", "fit"}
        As for :func:`ds2f_opt.estimate`.
    gravity : array_like, shape (3,)
        m/s².
    model, twist, noise, clamps
        As for :func:`ds2f_opt.estimate` (``clamps`` index the pieces of every frame).
    fuse : bool or int
        Temporal fusion for a static or slowly moving scene: ``True`` averages up to
        :data:`FUSE_MAX_FRAMES` consecutive frames in which the wire did not move, an integer
        at most that many, ``False`` (default) none.  The method then sees the window's mean
        nodes and ``noise=σ/√k`` (with a given ``noise``; without one it estimates the noise
        of the mean nodes itself).
    fuse_level : float
        False-alarm probability of the motion test per frame (default :data:`FUSE_LEVEL`).
    **options
        The method's options (validated here, once), and any other keyword of
        :func:`ds2f_opt.estimate` but the rod and ``torques`` (given per frame).  A method
        may default some options otherwise in a stream (``ds.methods()[name].
        stream_options``): the convex method's ``backend`` is ``"auto"``, so the direct
        Clarabel backend for the default solver; a ``backend=`` given here is honoured.

    Raises
    ------
    TypeError
        ``material`` not a Material, an option the method does not declare or of the wrong
        type.
    ValueError
        An unknown method, an inadmissible option, an input the method cannot use (e.g. no
        ``clamps=`` for the fit).  The per-frame inputs (gravity, twist, clamps against the
        rod's pieces) are checked by the first :meth:`update`.

    Examples
    --------
    >>> tracker = ds.Estimator(mat, method="fit", gravity=(0, 0, -9.81), clamps=(0, 31), noise=5e-4)
    >>> for nodes in frames:
    ...     est = tracker.update(ds.Rod(nodes))
    """

    def __init__(
        self,
        material: Material,
        method: str = "svd",
        gravity: ArrayLike = (0.0, 0.0, -9.81),
        *,
        model: ElasticModel = "cable",
        twist: str | None = None,
        noise: float | None = None,
        clamps: Iterable[int] | None = None,
        fuse: bool | int = False,
        fuse_level: float = FUSE_LEVEL,
        **options: Any,
    ) -> None:
        if not isinstance(material, Material):
            raise TypeError(f"material must be a ds2f_opt.Material, got {type(material).__name__}")
        self._method = registry.get(method)
        if clamps is not None:
            clamps = tuple(np.atleast_1d(np.asarray(clamps)).tolist())  # checked per frame
        given = {k: v for k, v in options.items() if k not in _PROBLEM_KEYWORDS}
        extra = {k: v for k, v in options.items() if k in _PROBLEM_KEYWORDS}
        check_capabilities(self._method, model, False, clamps)
        #: The method's validated options (what every frame's problem carries), with the
        #: method's stream defaults (:attr:`~ds2f_opt.registry.Method.stream_options`).
        self.options: Options = self._method.parse_stream_options(given)
        if noise is not None:
            noise = float(noise)
            if not math.isfinite(noise) or noise < 0:
                raise ValueError(f"noise must be a finite non-negative number (m), got {noise}")
        if not (isinstance(fuse_level, int | float) and 0.0 < float(fuse_level) < 1.0):
            raise ValueError(f"fuse_level must be a probability in (0, 1), got {fuse_level!r}")
        self.material = material
        self.noise = noise
        self.clamps = clamps
        self._common: dict[str, Any] = {
            "gravity": gravity,
            "model": model,
            "twist": twist,
            "clamps": clamps,
            **extra,
        }
        window = _check_fuse(fuse)
        self.fusion: Fusion | None = (
            Fusion(window, float(fuse_level), noise) if window > 1 else None
        )
        self._stream: Stream | None = None
        self._template: FrameTemplate | None = None
        self._n: int | None = None
        #: Frames estimated so far.
        self.frames = 0

    @property
    def method(self) -> str:
        """The estimation method's name."""
        return self._method.name

    def reset(self) -> None:
        """Forget the previous frames (warm start and fusion window)."""
        self._stream = None
        self._template = None
        self._n = None
        if self.fusion is not None:
            self.fusion.reset()

    def update(self, rod: Rod, torques: ArrayLike | None = None) -> Estimate:
        """Estimate the forces of the next frame.

        Parameters
        ----------
        rod : Rod
            The frame's shape: nodes ``(n+1, 3)`` in m, frames if the twist is known.
        torques : array_like, shape (n, 3), optional
            Elastic couples ``c^i`` (N·m) overriding the model, for methods that take them.

        Returns
        -------
        Estimate
            As :func:`ds2f_opt.estimate` gives, warm-started by the method's rule;
            ``diagnostics["time_s"]`` the wall time of the call; with ``fuse=``
            ``diagnostics["fused_frames"]`` (``k``), ``"fused_noise"`` (``σ/√k``, m) and
            ``"fusion_statistic"`` (the motion test's ``χ²/dof``).

        Warns
        -----
        EstimationWarning, WeakEstimateWarning
            As :func:`ds2f_opt.estimate`.

        Raises
        ------
        TypeError, ValueError
            As :func:`ds2f_opt.estimate` for the frame's inputs.
        """
        t0 = time.perf_counter()
        if not isinstance(rod, Rod):
            raise TypeError(f"rod must be a ds2f_opt.Rod, got {type(rod).__name__}")
        if rod.n != self._n:
            self.reset()
            self._n = rod.n
        noise = self.noise
        fused: FusedFrame | None = None
        if self.fusion is not None:
            tq = None if torques is None else np.asarray(torques, dtype=np.float64)
            fused = self.fusion.add(rod.nodes, tq)
            if fused.frames > 1:
                rod = _fused_rod(rod, fused.nodes)
                torques = fused.torques
                if noise is not None:
                    noise = noise / math.sqrt(fused.frames)
        template = self._template
        if template is None:
            # The first frame of the wire: every input checked (the one-shot path); later
            # frames check what a frame brings and share the rest (FrameTemplate).
            problem = make_problem(
                rod,
                self.material,
                torques=torques,
                noise=noise,
                method=self._method,
                options=self.options,
                **self._common,
            )
            self._template = FrameTemplate(problem, self._method, self._common["twist"])
        else:
            problem = template.problem(rod, torques, noise)
        if self._stream is None:
            self._stream = self._method.open_stream(self.options)
        result = self._stream.update(problem)
        self.frames += 1
        # The method's estimate is new and owns its diagnostics dict (as in estimate()).
        diag: dict[str, Any] = result.diagnostics  # type: ignore[assignment]
        if fused is not None:
            diag["fused_frames"] = fused.frames
            diag["fused_noise"] = fused.sigma / math.sqrt(fused.frames)
            diag["fusion_statistic"] = fused.statistic
        diag["time_s"] = time.perf_counter() - t0
        warn_if_weak(result, stacklevel=3)
        return result


def estimate_sequence(
    rods: Iterable[Rod],
    material: Material,
    method: str = "svd",
    gravity: ArrayLike = (0.0, 0.0, -9.81),
    torques: Sequence[ArrayLike | None] | None = None,
    model: ElasticModel = "cable",
    *,
    twist: str | None = None,
    noise: float | None = None,
    clamps: Iterable[int] | None = None,
    fuse: bool | int = False,
    **options: Any,
) -> list[Estimate]:
    """Estimate the forces of every frame of one wire with one :class:`Estimator`.

    Parameters
    ----------
    rods : iterable of Rod
        The frames, in time order.
    material, method, gravity, model, twist, noise, clamps, fuse, **options
        As for :class:`Estimator`.
    torques : sequence of array_like (n, 3) or None, optional
        Given couples per frame (N·m), one entry per rod (``None`` entries: the model's).

    Returns
    -------
    list of Estimate
        One per frame.
    """
    tracker = Estimator(
        material,
        method,
        gravity,
        model=model,
        twist=twist,
        noise=noise,
        clamps=clamps,
        fuse=fuse,
        **options,
    )
    rods = list(rods)
    if torques is not None and len(torques) != len(rods):
        raise ValueError(f"torques must have one entry per rod ({len(rods)}), got {len(torques)}")
    return [
        tracker.update(rod, None if torques is None else torques[t]) for t, rod in enumerate(rods)
    ]
