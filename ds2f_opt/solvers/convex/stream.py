"""The convex method for a stream of shapes of one rod: one program, many solves.

:class:`ConvexStream` is the method's :class:`~ds2f_opt.registry.Stream` (what
``ds2f_opt.Estimator(method="convex")`` runs); :class:`ConvexEstimator` the same for callers
that hold their own rods and options.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from ...elastic import ElasticModel
from ...problem import FrameTemplate, Problem, make_problem
from ...registry import Options
from ...results import Estimate
from ...rod import Material, Rod
from .method import METHOD
from .pipeline import ProgramCache, Settled, run

__all__ = ["DPP_MAX_N", "ConvexEstimator", "ConvexStream"]

#: Largest ``n`` whose CVXPY program is fully parametrised (``cp.Parameter`` data, DPP) in a
#: stream; larger ones take constants (the first DPP compile grows as n², DESIGN.md §7).
DPP_MAX_N = 100


class ConvexStream:
    """The convex method's stream: the programs built on the first frame of each structure
    (``n``, the pieces without axial couples) and re-solved with each frame's numbers, and
    the reweighting started from the previous frame's.

    Clarabel is an interior-point solver without a warm start: the program's construction
    (and, with the CVXPY backend, its canonicalisation) is saved, and ``warm_start``: on
    clean data (:func:`~.pipeline.run`), a frame first solves with the weights of the
    previous frame's last pass (per twist stage, when that frame's reweighting settled: its
    last pass kept the support).  When that pass keeps the previous frame's support it is
    the frame's last pass (one solve instead of two or three); otherwise the frame is solved
    as one estimate is (:func:`~.pipeline.convex_support`).  The estimate's forces are the
    refit's on the support, so a frame whose support is the one-shot estimate's has the
    one-shot forces; on noisy data every frame is solved as one estimate (there the one-shot
    support changes with the noise from frame to frame, and the warm start would keep the
    previous frame's).

    Parameters
    ----------
    options : Options
        The convex method's validated options.
    dpp_max_n : int
        Largest ``n`` whose CVXPY program takes its data as parameters.
    warm_start : bool
        Start the reweighting from the previous frame (``False``: every frame as one
        estimate, only the programs kept).
    """

    def __init__(
        self, options: Options, dpp_max_n: int = DPP_MAX_N, warm_start: bool = True
    ) -> None:
        self._programs = ProgramCache(options, dpp_max_n)
        self._warm: dict[int, Settled] | None = {} if warm_start else None

    @property
    def programs(self) -> int:
        """Number of programs built so far."""
        return len(self._programs)

    def update(self, problem: Problem, started: float | None = None) -> Estimate:
        """The whole method on one frame's problem, with the cached programs (and the
        previous frame's reweighting); ``started`` as for :func:`~.pipeline.run`."""
        return run(problem, self._programs, started=started, warm=self._warm)


class ConvexEstimator:
    """The convex method for a stream of shapes of one rod (one program, many solves).

    The program is built once per rod structure (``n``, the pieces without axial couples)
    and re-solved per frame: with the direct Clarabel backend (the default here) only the
    numeric data are refilled; with the CVXPY backend the data are ``cp.Parameter`` s (DPP)
    for ``n <= dpp_max_n`` and constants otherwise, with only the penalty weights as
    parameters (the first DPP compile grows as n² with SOC terms, DESIGN.md §7).  Clarabel is
    an interior-point solver (no warm start); CVXPY passes ``warm_start=True`` to the others.
    The reweighting starts from the previous frame's (``warm_start``, as
    :class:`ConvexStream`).

    Parameters
    ----------
    n : int
        Pieces per rod (a rod of another size builds another program).
    material : Material
    gravity, model, twist, noise, clamps
        As for :func:`ds2f_opt.estimate`.
    dpp_max_n : int
        Largest ``n`` whose CVXPY program is fully parametrised.
    warm_start : bool
        Start each frame's reweighting from the previous frame's (:class:`ConvexStream`).
    **options
        The convex method's options (``ds2f_opt.methods()["convex"]``); ``backend``
        defaults to ``"auto"`` here.

    Raises
    ------
    TypeError
        ``n`` not an integer, ``material`` not a Material, an unknown option or one of the
        wrong type.
    ValueError
        ``n < 3`` or an inadmissible option value.

    Examples
    --------
    >>> est = ConvexEstimator(32, material, clamps=(0, 31))
    >>> for nodes in frames:
    ...     result = est.estimate(ds.Rod(nodes))
    """

    def __init__(
        self,
        n: int,
        material: Material,
        *,
        gravity: ArrayLike = (0.0, 0.0, -9.81),
        model: ElasticModel = "cable",
        twist: str | None = None,
        noise: float | None = None,
        clamps: Iterable[int] | None = None,
        dpp_max_n: int = DPP_MAX_N,
        warm_start: bool = True,
        **options: Any,
    ) -> None:
        if isinstance(n, bool) or not isinstance(n, int | np.integer):
            raise TypeError(f"n must be an integer (pieces), got {type(n).__name__} {n!r}")
        if n < 3:
            raise ValueError(f"n must be an integer >= 3 (pieces), got {n!r}")
        if not isinstance(material, Material):
            raise TypeError(f"material must be a ds2f_opt.Material, got {type(material).__name__}")
        self.n = int(n)
        self.material = material
        #: The validated options (what every frame's problem carries), with the method's
        #: stream defaults (``backend="auto"``).
        self.options = METHOD.parse_stream_options(options)
        self._common: dict[str, Any] = {
            "gravity": gravity,
            "model": model,
            "twist": twist,
            "noise": noise,
            "clamps": clamps,
        }
        self.dpp_max_n = int(dpp_max_n)
        self._stream = ConvexStream(self.options, self.dpp_max_n, warm_start)
        # The first frame's inputs, validated once (the later frames of its pieces).
        self._template: FrameTemplate | None = None

    @property
    def programs(self) -> int:
        """Number of programs built so far (one per rod structure)."""
        return self._stream.programs

    def estimate(self, rod: Rod, torques: ArrayLike | None = None) -> Estimate:
        """Estimate the contacts of one frame.

        Parameters
        ----------
        rod : Rod
            The frame's shape (nodes (n+1, 3), frames if known).
        torques : array_like, shape (n, 3), optional
            Elastic couples overriding the model (N·m).

        Returns
        -------
        Estimate
            ``diagnostics["time_s"]`` is the wall time of the whole call.
        """
        t0 = time.perf_counter()
        template = self._template
        if template is not None and isinstance(rod, Rod) and rod.n == template.n:
            problem = template.problem(rod, torques, self._common["noise"])
        else:
            # The first frame (or a rod of other pieces): every input checked.
            problem = make_problem(
                rod,
                self.material,
                torques=torques,
                method=METHOD,
                options=self.options,
                **self._common,
            )
            self._template = FrameTemplate(problem, METHOD, self._common["twist"])
        return self._stream.update(problem, started=t0)
