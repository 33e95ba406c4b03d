"""ds2f_opt: where, how hard and in which direction the world pushes on a wire, from its shape.

The public API (DESIGN.md section 6)::

    import ds2f_opt as ds
    mat = ds.Material(bend_stiffness=EI, twist_stiffness=GJ, mass_per_length=mu)
    rod = ds.Rod(nodes, frames=None)
    c = ds.elastic_torques(rod, mat, model="cable")
    est = ds.estimate(rod, mat, method="svd", gravity=(0, 0, -9.81))
    ds.methods()      # the registered methods: capabilities and options
    tracker = ds.Estimator(mat, method="fit", clamps=(0, 31))   # one wire, frame by frame
    est = tracker.update(rod)                                   # warm-started
    ests = ds.estimate_sequence(rods, mat, method="fit", clamps=(0, 31))
    ident = ds.identify(rods, mat, gravity=g, clamps=(0, n - 1), unknowns=("bend_stiffness",))

``import ds2f_opt`` is light: MuJoCo is imported only by :mod:`ds2f_opt.sim`, CVXPY only when
the convex method runs, and the identification (:func:`identify`, with the forward model
:mod:`ds2f_opt.statics`) on first use of ``ds.identify`` / ``ds.Identification``.
"""

from typing import Any

from .elastic import elastic_torques
from .estimate import estimate
from .mechanics import folded_rhs, piece_weights
from .registry import methods
from .results import (
    Contact,
    Estimate,
    EstimationWarning,
    Status,
    StatusCode,
    WeakEstimateWarning,
)
from .rod import Material, Rod, frames_from_quaternions, zero_twist_frames
from .stream import Estimator, estimate_sequence
from .version import __version__

__all__ = [
    "Contact",
    "Estimate",
    "EstimationWarning",
    "Estimator",
    "Identification",
    "Material",
    "Rod",
    "Status",
    "StatusCode",
    "WeakEstimateWarning",
    "__version__",
    "elastic_torques",
    "estimate",
    "estimate_sequence",
    "folded_rhs",
    "frames_from_quaternions",
    "identify",
    "methods",
    "piece_weights",
    "zero_twist_frames",
]


#: Names loaded on first use (module, attribute): they pull in heavier modules.
_LAZY = {"identify": "ds2f_opt.identification", "Identification": "ds2f_opt.identification"}


def __getattr__(name: str) -> Any:
    """Lazy attributes (:data:`_LAZY`): imported on first access, then cached."""
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name]), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'ds2f_opt' has no attribute {name!r}")
