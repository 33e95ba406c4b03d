"""The warm-up the background compilation runs (:mod:`ds2f_opt._jit`): one small case of each
estimator path, so that every compiled kernel is compiled, with the argument types the
estimators pass, into numba's disk cache.

``python -c "from ds2f_opt._warmup import run; run()"`` (what the background process runs,
with ``DS2F_OPT_BACKGROUND_COMPILE=0``) fills the cache of the installed package by hand.
"""

from __future__ import annotations

import numpy as np

#: Pieces of the warm-up wire (the kernels' argument types do not depend on it).
PIECES = 12


def run() -> None:
    """Estimates by every method and input kind on a 12-piece wire with two loads, streams,
    the DER couples and the point-cloud functions (results discarded); nothing when every
    kernel is on disk already (a background process that waited for another one)."""
    from . import _jit, io, statics
    from .elastic import elastic_torques
    from .estimate import estimate
    from .rod import Material, Rod
    from .solvers import svd  # noqa: F401  (the kernels' modules: the check below sees all)
    from .solvers.convex import noise, pipeline, refit, system  # noqa: F401
    from .stream import Estimator

    if not any(_jit._cache_is_cold(k._dispatcher()) for k in _jit._KERNELS):
        return

    n = PIECES
    mat = Material.round(radius=3e-3, youngs_modulus=3e7, shear_modulus=1e7, density=2000)
    th = np.radians(30.0)
    frame = np.array([[np.cos(th), 0, -np.sin(th)], [0, 1, 0], [np.sin(th), 0, np.cos(th)]])
    loads = [
        statics.PointLoad(4, np.array([0.03, 0.05, -0.03]), 0.5),
        statics.PointLoad(7, np.array([-0.02, -0.04, 0.05]), 0.3),
    ]
    lengths = np.full(n, 0.5 / n)
    eq = statics.equilibrium(lengths, mat, [statics.ClampPose(0, np.zeros(3), frame)], loads)
    frames, positions = Rod(eq.nodes, eq.frames), Rod(eq.nodes)
    noisy = Rod(eq.nodes + 1e-4 * np.random.default_rng(0).normal(size=eq.nodes.shape))
    one, both = (0,), (0, n - 1)

    for rod in (frames, positions):
        for method in ("svd", "convex"):
            estimate(rod, mat, method=method, clamps=one)
            estimate(rod, mat, method=method, clamps=both)
        estimate(rod, mat, clamps=one, pooling="average")
        elastic_torques(rod, mat, model="der")
        tracker = Estimator(mat, clamps=one)
        tracker.update(rod)
        tracker.update(rod)
    estimate(positions, mat, clamps=one, twist_method="linear")
    estimate(positions, mat, twist="zero", clamps=one)
    estimate(noisy, mat, clamps=one, noise=1e-4)
    for clamps in (one, both):
        estimate(noisy, mat, method="fit", clamps=clamps, noise=1e-4)
    fitter = Estimator(mat, method="fit", clamps=one, noise=1e-4)
    fitter.update(noisy)
    fitter.update(noisy)
    dense = io.resample(eq.nodes, 4 * n)
    io.order_points(dense[::-1])
    io.resample(dense, n)
