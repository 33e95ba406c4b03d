"""Ground truth of one settled MuJoCo scene, and its ``.npz`` file format (no MuJoCo import).

A :class:`GroundTruth` holds everything a force estimator is tested against: the shape (nodes
and frames), the simulator's own elastic couples and internal forces, the applied loads and the
clamp reactions, the material and the settling statistics.  ``save``/``load`` use a plain
``.npz`` (``allow_pickle=False``); the round trip is exact.
"""

from __future__ import annotations

import os
from dataclasses import MISSING, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from ..rod import FloatArray, Material, Rod
from .scene import SceneSpec, SettleAids

__all__ = ["FORMAT_VERSION", "GroundTruth"]

#: Version of the ``.npz`` layout written by :meth:`GroundTruth.save`.
FORMAT_VERSION = 1

_ARRAY_FIELDS = (
    "nodes",
    "frames",
    "couples",
    "internal_forces",
    "load_pieces",
    "load_fractions",
    "load_points",
    "load_forces",
    "load_couples",
    "clamp_pieces",
    "clamp_forces",
    "clamp_couples",
    "gravity",
)


@dataclass(frozen=True, eq=False)
class GroundTruth:
    """A settled (static) MuJoCo cable and the loads that hold it.

    Attributes
    ----------
    nodes : ndarray, shape (n+1, 3)
        Node positions, m (``data.xpos`` of the pieces plus the tip of the last one).
    frames : ndarray, shape (n, 3, 3)
        World-from-piece rotations (``data.xquat``), column 0 along the piece.
    couples : ndarray, shape (n, 3)
        The cable plugin's elastic couple ON each piece, N·m, world.
    internal_forces : ndarray, shape (n, 3)
        ``F^i``, force ON piece ``i`` from piece ``i+1`` (``-cfrc_int`` of the next body),
        N, world; ``F^{n-1} = 0``.
    load_pieces : ndarray of int, shape (K,)
    load_fractions : ndarray, shape (K,)
        ``r`` of each load (point ``x_i + r e^i``).
    load_points : ndarray, shape (K, 3)
        Application points at equilibrium, m.
    load_forces : ndarray, shape (K, 3)
        N, world.
    load_couples : ndarray, shape (K, 3)
        External couples, N·m, world.
    clamp_pieces : ndarray of int, shape (C,)
    clamp_forces : ndarray, shape (C, 3)
        Force of each clamp ON its piece, N, world.
    clamp_couples : ndarray, shape (C, 3)
        Couple of each clamp ON its piece about the piece's first node ``x_i``, N·m, world.
    bend_stiffness, twist_stiffness, mass_per_length : float
        The material (N·m², N·m², kg/m).
    gravity : ndarray, shape (3,)
        m/s².
    kind : str
        Scene kind.
    n : int
        Number of pieces.
    steps : int
        Simulation steps taken to settle.
    wall_time_s : float
        Wall-clock time of the settling, s.
    max_qvel : float
        ``max |qvel|`` at the end (rad/s or m/s).
    converged : bool
        Whether ``max_qvel`` fell below ``tol`` within ``max_steps``.
    balance_residual : float
        ``max |e^i × G^i - g^i| / max |c|`` over unloaded, unclamped pieces (DESIGN.md §4),
        with the simulator's couples and internal forces.
    tol : float
        The settling tolerance on ``max |qvel|``.
    spec_json, aids_json : str
        The :class:`SceneSpec` and :class:`SettleAids` used (JSON), see :attr:`spec`.
    clamp_position_error, clamp_angle_error : float
        Largest distance (m) of a clamp piece's first node from its start position, and
        largest rotation (rad) of a clamp piece from its start orientation.
    rest_nodes : ndarray, shape (n+1, 3), or None
        Curved rest shape: the nodes of the compiled (stress-free) configuration, m; ``None``
        when straight at rest.
    rest_frames : ndarray, shape (n, 3, 3), or None
        Curved rest shape: its frames (the material frames at rest, zero rest twist).
    """

    nodes: FloatArray
    frames: FloatArray
    couples: FloatArray
    internal_forces: FloatArray
    load_pieces: np.ndarray
    load_fractions: FloatArray
    load_points: FloatArray
    load_forces: FloatArray
    load_couples: FloatArray
    clamp_pieces: np.ndarray
    clamp_forces: FloatArray
    clamp_couples: FloatArray
    bend_stiffness: float
    twist_stiffness: float
    mass_per_length: float
    gravity: FloatArray
    kind: str
    n: int
    steps: int
    wall_time_s: float
    max_qvel: float
    converged: bool
    balance_residual: float
    tol: float
    spec_json: str
    aids_json: str
    clamp_position_error: float = 0.0
    clamp_angle_error: float = 0.0
    rest_nodes: FloatArray | None = None
    rest_frames: FloatArray | None = None

    def __post_init__(self) -> None:
        n = int(self.n)
        expected = {
            "nodes": (n + 1, 3),
            "frames": (n, 3, 3),
            "couples": (n, 3),
            "internal_forces": (n, 3),
            "gravity": (3,),
        }
        k = np.asarray(self.load_pieces).shape[0] if np.ndim(self.load_pieces) else -1
        c = np.asarray(self.clamp_pieces).shape[0] if np.ndim(self.clamp_pieces) else -1
        expected |= {
            "load_pieces": (k,),
            "load_fractions": (k,),
            "load_points": (k, 3),
            "load_forces": (k, 3),
            "load_couples": (k, 3),
            "clamp_pieces": (c,),
            "clamp_forces": (c, 3),
            "clamp_couples": (c, 3),
        }
        for name in _ARRAY_FIELDS:
            dtype = np.int64 if name in ("load_pieces", "clamp_pieces") else np.float64
            arr = np.array(getattr(self, name), dtype=dtype, copy=True)
            if arr.shape != expected[name]:
                raise ValueError(f"{name} must have shape {expected[name]}, got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        for name, shape in (("rest_nodes", (n + 1, 3)), ("rest_frames", (n, 3, 3))):
            value = getattr(self, name)
            if value is None:
                continue
            arr = np.array(value, dtype=np.float64, copy=True)
            if arr.shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if (self.rest_nodes is None) != (self.rest_frames is None):
            raise ValueError("rest_nodes and rest_frames must be given together")
        object.__setattr__(self, "n", n)
        for name in ("bend_stiffness", "twist_stiffness", "mass_per_length", "wall_time_s"):
            object.__setattr__(self, name, float(getattr(self, name)))
        for name in (
            "max_qvel",
            "balance_residual",
            "tol",
            "clamp_position_error",
            "clamp_angle_error",
        ):
            object.__setattr__(self, name, float(getattr(self, name)))
        object.__setattr__(self, "steps", int(self.steps))
        object.__setattr__(self, "converged", bool(self.converged))
        object.__setattr__(self, "kind", str(self.kind))
        object.__setattr__(self, "spec_json", str(self.spec_json))
        object.__setattr__(self, "aids_json", str(self.aids_json))

    # --- views ----------------------------------------------------------------------
    @property
    def material(self) -> Material:
        """The simulated :class:`ds2f_opt.Material`."""
        return Material(self.bend_stiffness, self.twist_stiffness, self.mass_per_length)

    @property
    def spec(self) -> SceneSpec:
        """The :class:`SceneSpec` of the scene."""
        return SceneSpec.from_json(self.spec_json)

    @property
    def aids(self) -> SettleAids:
        """The :class:`SettleAids` used to settle."""
        return SettleAids.from_json(self.aids_json)

    def rod(self, frames: bool = True) -> Rod:
        """The settled wire as a :class:`ds2f_opt.Rod` (``frames=False``: positions only)."""
        return Rod(self.nodes, self.frames if frames else None)

    def rest(self) -> Rod | None:
        """The rest shape as a :class:`ds2f_opt.Rod` with its material frames (``rest=`` of
        :func:`ds2f_opt.estimate`), or ``None`` when straight at rest."""
        if self.rest_nodes is None:
            return None
        return Rod(self.rest_nodes, self.rest_frames)

    @property
    def unloaded_pieces(self) -> np.ndarray:
        """Boolean mask (n,) of pieces with neither a load nor a clamp."""
        mask = np.ones(self.n, dtype=bool)
        mask[self.load_pieces] = False
        mask[self.clamp_pieces] = False
        return mask

    # --- file format ----------------------------------------------------------------
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the ground truth to a ``.npz`` file (no pickle); returns the path written.

        ``numpy.savez`` appends ``.npz`` when the name lacks it.
        """
        p = Path(path)
        if p.suffix != ".npz":
            p = p.with_name(p.name + ".npz")
        data: dict[str, Any] = {"format_version": np.array(FORMAT_VERSION)}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue  # an optional field left out (read back as its default)
            data[f.name] = np.asarray(value) if not isinstance(value, str) else np.array(value)
        np.savez(p, **data)
        return p

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> GroundTruth:
        """Read a file written by :meth:`save` (``allow_pickle=False``)."""
        with np.load(Path(path), allow_pickle=False) as z:
            version = int(z["format_version"])
            if version != FORMAT_VERSION:
                raise ValueError(
                    f"unsupported ground-truth format version {version} (expected {FORMAT_VERSION})"
                )
            kwargs: dict[str, Any] = {}
            for f in fields(cls):
                if f.name not in z:
                    if f.default is not MISSING:
                        continue  # a field added later, with a default
                    raise ValueError(f"{path}: missing field {f.name!r}")
                arr = z[f.name]
                kwargs[f.name] = arr.item() if arr.ndim == 0 else arr
        return cls(**kwargs)

    # --- comparison -----------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        if not isinstance(other, GroundTruth):
            return NotImplemented
        for f in fields(self):
            a, b = getattr(self, f.name), getattr(other, f.name)
            if (a is None) != (b is None):
                return False
            if isinstance(a, np.ndarray):
                if a.shape != b.shape or a.dtype != b.dtype or not np.array_equal(a, b):
                    return False
            elif isinstance(a, float):
                if not (a == b or (np.isnan(a) and np.isnan(b))):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return (
            f"GroundTruth(kind={self.kind!r}, n={self.n}, loads={self.load_pieces.tolist()}, "
            f"clamps={self.clamp_pieces.tolist()}, converged={self.converged}, "
            f"steps={self.steps}, balance_residual={self.balance_residual:.2g})"
        )
