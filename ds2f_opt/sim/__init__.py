"""MuJoCo ground truth: cable scenes, loads, settling to static equilibrium, datasets.

The only subpackage of ds2f_opt that imports :mod:`mujoco`, and only when the simulation
parts are used: :class:`SceneSpec`, :class:`Load`, :class:`SettleAids` and
:class:`GroundTruth` (incl. reading saved ``.npz`` files) work without it; :class:`CableSim`,
:func:`simulate` and :func:`simulator_couples` import it on first access.

Example::

    from ds2f_opt.sim import SceneSpec, Load, simulate
    spec = SceneSpec(kind="clamped", n_pieces=32)
    gt = simulate(spec, [Load(piece=15, force=(0, 0.5, -0.3))], tol=1e-6)
    rod, mat = gt.rod(), gt.material
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .groundtruth import GroundTruth
from .scene import Load, SceneSpec, SettleAids, initial_nodes, scene_xml

if TYPE_CHECKING:
    from .engine import CableSim, SettleError, simulate, simulator_couples

__all__ = [
    "CableSim",
    "GroundTruth",
    "Load",
    "SceneSpec",
    "SettleAids",
    "SettleError",
    "initial_nodes",
    "scene_xml",
    "simulate",
    "simulator_couples",
]

_ENGINE = ("CableSim", "SettleError", "simulate", "simulator_couples")


def __getattr__(name: str) -> Any:
    if name in _ENGINE:
        from . import engine

        return getattr(engine, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
