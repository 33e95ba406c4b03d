"""Static equilibrium shape of the discrete rod (the forward model of ``method="fit"``).

The rod is the chain of rigid pieces of MuJoCo's cable (DESIGN.md sections 2-3): piece ``i``
has the frame ``R_i`` (world from piece, column 0 the tangent), its start node ``x_i`` and the
fixed length ``l_i``, so ``x_{i+1} = x_i + l_i R_i e_x``.  Joint ``j`` (between pieces ``j-1``
and ``j``) carries the cable moment ``m_j = R_{j-1} diag(GJ, EI, EI) Log(R_{j-1}^T R_j) / l_{j-1}``
and the elastic couple on piece ``i`` is ``c^i = m_{i+1} - m_i`` (:func:`ds2f_opt.elastic_torques`
with ``model="cable"``).  Clamp pieces have known poses.  Every other (free) piece satisfies the
moment balance of DESIGN.md section 4 about its start node::

    e^i × F^i + (p_i - x_i) × f_i + τ_i + (e^i / 2) × w_i + c^i = 0,   F^{i-1} = F^i + f_i + w_i,

with dead loads ``f_i`` at ``p_i = x_i + r_i e^i`` (``r_i`` the fraction along the piece) and
the weights ``w_i = μ l_i g``.

Collocation, not shooting: the unknowns are the rotations of all free pieces and, for each run
of free pieces between two clamps, the force ``F^b`` on its last piece from the clamp beyond;
the residuals are the moment balances of all free pieces and, per run between two clamps, the
closure ``x_{b+1}(chain) - x_{b+1}(clamp) = 0``.  A run before the first clamp or after the last
one ends free (``F = 0`` beyond a free end), so its forces follow from the loads alone.  The
Jacobian is analytic (SO(3) right Jacobians of the joint rotation vectors) and banded apart from
the run forces and closures; Newton's method with a backtracking line search solves the square
system, with load continuation as a fallback.  The same Jacobian gives the sensitivities of the
equilibrium nodes to the loads, the clamps' roll and the piece length that the fit needs
(implicit function theorem), see :meth:`StaticRod.sensitivities`.

The uniform roll of every frame about its own tangent is a symmetry of the model (the bending
stiffness is isotropic), so a positions-only fit needs only the relative roll of the clamps.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation

from .mechanics import skew
from .rod import FloatArray, Material, Rod

__all__ = [
    "ClampPose",
    "Equilibrium",
    "PointLoad",
    "StaticRod",
    "equilibrium",
    "exp_so3",
    "log_so3",
]

_EX = np.array([1.0, 0.0, 0.0])
_SKEW_EX = skew(_EX)


# --------------------------------------------------------------------------------------------
# SO(3) helpers
# --------------------------------------------------------------------------------------------
def exp_so3(v: FloatArray) -> FloatArray:
    """Rotation matrices ``Exp(v)`` of rotation vectors, shape (m, 3) -> (m, 3, 3) (Rodrigues)."""
    v = np.asarray(v, dtype=np.float64).reshape(-1, 3)
    th = np.linalg.norm(v, axis=1)
    small = th < 1e-8
    ths = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th**2 / 6.0, np.sin(ths) / ths)
    b = np.where(small, 0.5 - th**2 / 24.0, (1.0 - np.cos(ths)) / ths**2)
    k = skew(v)
    return np.eye(3)[None] + a[:, None, None] * k + b[:, None, None] * (k @ k)


def log_so3(r: FloatArray) -> FloatArray:
    """Rotation vectors ``Log(R)`` (angle in ``[0, π]``), shape (m, 3, 3) -> (m, 3)."""
    return Rotation.from_matrix(np.asarray(r).reshape(-1, 3, 3)).as_rotvec()


def _jr_inv(w: FloatArray) -> FloatArray:
    """Inverse right Jacobians of SO(3): ``Log(Exp(w) Exp(d)) ≈ w + J_r^{-1}(w) d``, (m, 3, 3)."""
    th = np.linalg.norm(w, axis=1)
    small = th < 1e-4
    ths = np.where(small, 1.0, th)
    coef = np.where(
        small,
        1.0 / 12.0 + th**2 / 720.0,
        1.0 / ths**2 - (1.0 + np.cos(ths)) / (2.0 * ths * np.sin(np.where(small, 1.0, ths))),
    )
    k = skew(w)
    return np.eye(3)[None] + 0.5 * k + coef[:, None, None] * (k @ k)


# --------------------------------------------------------------------------------------------
# Inputs and outputs
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ClampPose:
    """Known pose of a clamped piece.

    Attributes
    ----------
    piece : int
    origin : ndarray, shape (3,)
        Start node ``x_piece`` (m).
    frame : ndarray, shape (3, 3)
        World-from-piece rotation, column 0 the piece tangent.
    """

    piece: int
    origin: FloatArray
    frame: FloatArray

    def __post_init__(self) -> None:
        o = np.array(self.origin, dtype=np.float64)
        f = np.array(self.frame, dtype=np.float64)
        if o.shape != (3,) or f.shape != (3, 3):
            raise ValueError(
                f"a clamp pose needs origin (3,) and frame (3, 3), got {o.shape} and {f.shape}"
            )
        if not (np.all(np.isfinite(o)) and np.all(np.isfinite(f))):
            raise ValueError("clamp pose must be finite")
        if np.abs(f.T @ f - np.eye(3)).max() > 1e-6 or np.linalg.det(f) < 0:
            raise ValueError("clamp frame must be a rotation matrix")
        u, _, vt = np.linalg.svd(f)
        object.__setattr__(self, "piece", int(self.piece))
        object.__setattr__(self, "origin", o)
        object.__setattr__(self, "frame", u @ vt)


@dataclass(frozen=True, eq=False)
class PointLoad:
    """A dead load on one piece.

    Attributes
    ----------
    piece : int
    force : ndarray, shape (3,)
        N, world frame.
    fraction : float
        Point of application ``x_i + fraction · e^i`` (0 = start node, 1 = end node).
    torque : ndarray, shape (3,)
        External couple on the piece, N·m.
    """

    piece: int
    force: FloatArray
    fraction: float = 0.5
    torque: FloatArray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        f = np.array(self.force, dtype=np.float64)
        t = np.array(self.torque, dtype=np.float64)
        if f.shape != (3,) or t.shape != (3,):
            raise ValueError(f"a load needs force (3,) and torque (3,), got {f.shape}, {t.shape}")
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(t)) and np.isfinite(self.fraction)):
            raise ValueError("load must be finite")
        object.__setattr__(self, "piece", int(self.piece))
        object.__setattr__(self, "force", f)
        object.__setattr__(self, "torque", t)
        object.__setattr__(self, "fraction", float(self.fraction))


@dataclass(frozen=True, eq=False)
class Equilibrium:
    """A static equilibrium of the rod.

    Attributes
    ----------
    nodes : ndarray, shape (n+1, 3)
        m.
    frames : ndarray, shape (n, 3, 3)
    forces : ndarray, shape (n, 3)
        Unfolded ``F^i``: force ON piece ``i`` from beyond node ``x_{i+1}`` (N).  On clamp
        pieces the value of the free run that follows (a clamp takes what it must).
    internal_forces : ndarray, shape (n, 3)
        Folded ``G^i = F^i - Σ_{j>i} w_j`` (N), as :attr:`ds2f_opt.Estimate.internal_forces`.
    clamp_forces : ndarray, shape (k, 3)
        Force each clamp run applies to the rod (N), in the order of the clamp runs.
    converged : bool
    iterations : int
    residual : float
        Largest moment-balance residual over ``EI / l`` (dimensionless) or closure over ``l``.
    """

    nodes: FloatArray
    frames: FloatArray
    forces: FloatArray
    internal_forces: FloatArray
    clamp_forces: FloatArray
    converged: bool
    iterations: int
    residual: float

    @property
    def rod(self) -> Rod:
        """The equilibrium shape as a :class:`~ds2f_opt.Rod` with its frames."""
        return Rod(self.nodes, self.frames)


# --------------------------------------------------------------------------------------------
# The model
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Segment:
    kind: str  # "start" (free end before the first clamp), "inner" or "end"
    first: int
    last: int


@dataclass
class _Joints:
    omega: FloatArray  # (n-1, 3)
    mloc: FloatArray  # (n-1, 3) local moments
    m: FloatArray  # (n-1, 3) world moments of joints 1..n-1
    left: FloatArray  # (n-1, 3, 3) ∂m_j/∂δ_{j-1}
    right: FloatArray  # (n-1, 3, 3) ∂m_j/∂δ_j


@dataclass
class _Loads:
    f: FloatArray  # (n, 3) force per piece
    rf: FloatArray  # (n, 3) Σ fraction · force per piece
    tau: FloatArray  # (n, 3)


class StaticRod:
    """The discrete cable rod with known clamp poses: residuals, Jacobians, Newton solve.

    Parameters
    ----------
    lengths : array_like, shape (n,)
        Piece lengths ``l_i`` (m); the lengths of clamp pieces fix their end nodes.
    material : Material
    clamps : sequence of ClampPose
        At least one clamped piece.
    gravity : array_like, shape (3,)
        m/s².

    Notes
    -----
    State: ``frames`` (n, 3, 3) (clamp frames fixed) and ``run_forces`` (k, 3), the unfolded
    ``F^b`` on the last piece ``b`` of each run between two clamps (N).  The Newton unknowns are
    right-multiplied rotation increments ``R_i <- R_i Exp(δ_i)`` of the free pieces and the run
    forces in units of ``EI / l²``.  Residual rows are moment balances in units of ``EI / l``
    and closures in units of ``l`` (``l`` the mean piece length).
    """

    def __init__(
        self,
        lengths: ArrayLike,
        material: Material,
        clamps: Sequence[ClampPose],
        gravity: ArrayLike = (0.0, 0.0, -9.81),
    ) -> None:
        ell = np.array(lengths, dtype=np.float64)
        if ell.ndim != 1 or ell.size < 3 or np.any(~np.isfinite(ell)) or np.any(ell <= 0):
            raise ValueError(f"lengths must be positive with shape (n,), n >= 3, got {ell.shape}")
        if not isinstance(material, Material):
            raise ValueError(f"material must be a ds2f_opt.Material, got {type(material).__name__}")
        g = np.array(gravity, dtype=np.float64)
        if g.shape != (3,) or not np.all(np.isfinite(g)):
            raise ValueError(f"gravity must be a finite 3-vector, got {g!r}")
        n = ell.size
        clamps = sorted(clamps, key=lambda c: c.piece)
        if not clamps:
            raise ValueError("the forward model needs at least one clamped piece with a known pose")
        pieces = [c.piece for c in clamps]
        if len(set(pieces)) != len(pieces) or pieces[0] < 0 or pieces[-1] >= n:
            raise ValueError(f"clamp pieces must be distinct indices in [0, {n - 1}], got {pieces}")
        self.n = n
        self.lengths = ell
        self.material = material
        self.gravity = g
        self.clamps = tuple(clamps)
        self.clamp_pieces = tuple(pieces)
        self.stiffness = np.array(
            [material.twist_stiffness, material.bend_stiffness, material.bend_stiffness]
        )
        self.length_scale = float(ell.mean())
        self.moment_scale = material.bend_stiffness / self.length_scale
        self.force_scale = material.bend_stiffness / self.length_scale**2
        is_clamp = np.zeros(n, dtype=bool)
        is_clamp[pieces] = True
        self.is_clamp = is_clamp
        self.free = np.flatnonzero(~is_clamp)
        self.free_index = np.full(n, -1)
        self.free_index[self.free] = np.arange(self.free.size)
        # Clamp runs (maximal consecutive clamp pieces) and free segments.
        runs: list[tuple[int, int]] = []
        for p in pieces:
            if runs and p == runs[-1][1] + 1:
                runs[-1] = (runs[-1][0], p)
            else:
                runs.append((p, p))
        self.clamp_runs = tuple(runs)
        segs: list[_Segment] = []
        if runs[0][0] > 0:
            segs.append(_Segment("start", 0, runs[0][0] - 1))
        for (_, e0), (s1, _) in itertools.pairwise(runs):
            if s1 > e0 + 1:
                segs.append(_Segment("inner", e0 + 1, s1 - 1))
        if runs[-1][1] < n - 1:
            segs.append(_Segment("end", runs[-1][1] + 1, n - 1))
        self.segments = tuple(segs)
        self.inner = tuple(s for s in segs if s.kind == "inner")
        self.segment_of = np.full(n, -1)
        for k, s in enumerate(segs):
            self.segment_of[s.first : s.last + 1] = k
        self.inner_index = {id(s): k for k, s in enumerate(self.inner)}
        self.n_free = int(self.free.size)
        self.n_inner = len(self.inner)
        self.size = 3 * (self.n_free + self.n_inner)
        # Fixed nodes: both nodes of every clamp piece.
        fixed = np.zeros(n + 1, dtype=bool)
        fixed[pieces] = True
        fixed[np.array(pieces) + 1] = True
        self.fixed_nodes = fixed
        self.clamp_frames = np.stack([c.frame for c in clamps])
        self.clamp_origins = np.stack([c.origin for c in clamps])

    # ---------------------------------------------------------------- construction helpers
    def with_lengths(self, lengths: ArrayLike) -> StaticRod:
        """The same rod with other piece lengths."""
        return StaticRod(lengths, self.material, self.clamps, self.gravity)

    def with_clamps(self, clamps: Sequence[ClampPose]) -> StaticRod:
        """The same rod with other clamp poses (same clamp pieces)."""
        if sorted(c.piece for c in clamps) != list(self.clamp_pieces):
            raise ValueError("with_clamps must keep the clamp pieces")
        return StaticRod(self.lengths, self.material, clamps, self.gravity)

    def load_arrays(self, loads: Iterable[PointLoad]) -> _Loads:
        """Per-piece load arrays of a load list."""
        f = np.zeros((self.n, 3))
        rf = np.zeros((self.n, 3))
        tau = np.zeros((self.n, 3))
        for ld in loads:
            if not 0 <= ld.piece < self.n:
                raise ValueError(f"load piece must be in [0, {self.n - 1}], got {ld.piece}")
            f[ld.piece] += ld.force
            rf[ld.piece] += ld.fraction * ld.force
            tau[ld.piece] += ld.torque
        return _Loads(f, rf, tau)

    @property
    def weights(self) -> FloatArray:
        """Piece weights ``μ l_i g`` (n, 3), N."""
        return self.material.mass_per_length * self.lengths[:, None] * self.gravity[None]

    def initial_frames(self, nodes: ArrayLike | None = None) -> FloatArray:
        """Frames to start Newton from: clamp frames, free pieces from ``nodes``.

        Free pieces take the tangents of ``nodes`` (default :meth:`guess_nodes`) and a roll
        parallel-transported from the nearest clamp, with the roll mismatch at the far clamp
        of a run spread evenly over its joints.
        """
        from .rod import minimal_rotations

        n = self.n
        if nodes is None:
            nodes = self.guess_nodes()
        x = np.asarray(nodes, dtype=np.float64)
        if x.shape != (n + 1, 3):
            raise ValueError(f"nodes must have shape ({n + 1}, 3), got {x.shape}")
        e = np.diff(x, axis=0)
        t = e / np.linalg.norm(e, axis=1, keepdims=True)
        frames = np.empty((n, 3, 3))
        frames[list(self.clamp_pieces)] = self.clamp_frames
        t[list(self.clamp_pieces)] = self.clamp_frames[:, :, 0]
        for seg in self.segments:
            if seg.kind == "start":
                order = range(seg.last, seg.first - 1, -1)
                prev = seg.last + 1
            else:
                order = range(seg.first, seg.last + 1)
                prev = seg.first - 1
            for i in order:
                frames[i] = (
                    minimal_rotations(frames[prev][:, 0][None], t[i][None])[0] @ frames[prev]
                )
                prev = i
            if seg.kind == "inner":
                # Roll mismatch to the next clamp, spread over the run's joints.
                b = seg.last
                nxt = frames[b + 1]
                trans = minimal_rotations(frames[b][:, 0][None], nxt[:, 0][None])[0] @ frames[b]
                rel = trans.T @ nxt
                psi = float(np.arctan2(rel[2, 1], rel[1, 1]))
                count = seg.last - seg.first + 2
                for k, i in enumerate(range(seg.first, seg.last + 1)):
                    frames[i] = frames[i] @ exp_so3(np.array([psi * (k + 1) / count, 0, 0]))[0]
        return frames

    def guess_nodes(self) -> FloatArray:
        """A plausible unloaded shape (n+1, 3): free ends continue their clamp straight, runs
        between clamps follow a cubic Hermite curve with the clamps' tangents and their length.
        """
        n = self.n
        ell = self.lengths
        x = np.zeros((n + 1, 3))
        for c in self.clamps:
            x[c.piece] = c.origin
            x[c.piece + 1] = c.origin + ell[c.piece] * c.frame[:, 0]
        tan = {c.piece: c.frame[:, 0] for c in self.clamps}
        for seg in self.segments:
            if seg.kind == "start":
                a = seg.last + 1
                back = np.cumsum(ell[seg.first : a][::-1])[::-1]
                x[seg.first : a] = x[a] - back[:, None] * tan[a][None]
            elif seg.kind == "end":
                a = seg.first
                fwd = np.cumsum(ell[a:])
                x[a + 1 :] = x[a] + fwd[:, None] * tan[a - 1][None]
            else:
                x[seg.first : seg.last + 2] = _hermite_run(
                    x[seg.first],
                    tan[seg.first - 1],
                    x[seg.last + 1],
                    tan[seg.last + 1],
                    ell[seg.first : seg.last + 1],
                )
        return x

    # ---------------------------------------------------------------- kinematics
    def nodes(self, frames: FloatArray) -> FloatArray:
        """Node positions of a state, (n+1, 3), m: chained from the clamps, clamp nodes exact."""
        x = self.nodes_chained(frames)
        e = self.lengths[:, None] * frames[:, :, 0]
        for c in self.clamps:
            x[c.piece] = c.origin
            x[c.piece + 1] = c.origin + e[c.piece]
        return x

    def _joints(self, frames: FloatArray) -> _Joints:
        rel = np.einsum("nki,nkj->nij", frames[:-1], frames[1:])
        omega = log_so3(rel)
        kl = self.stiffness[None, :] / self.lengths[:-1, None]  # (n-1, 3)
        mloc = kl * omega
        m = np.einsum("nij,nj->ni", frames[:-1], mloc)
        jr = _jr_inv(omega)
        jl = np.transpose(jr, (0, 2, 1))
        rk_jr = frames[:-1] @ (kl[:, :, None] * jr)
        rk_jl = frames[:-1] @ (kl[:, :, None] * jl)
        left = -frames[:-1] @ skew(mloc) - rk_jl
        return _Joints(omega, mloc, m, left, rk_jr)

    def piece_forces(self, run_forces: FloatArray, loads: _Loads) -> FloatArray:
        """Unfolded ``F^i`` of every piece (n, 3), N (clamp pieces: the following run's)."""
        n = self.n
        q = loads.f + self.weights
        beyond = np.cumsum(q[::-1], axis=0)[::-1] - q  # Σ_{j>i} q_j
        upto = np.cumsum(q, axis=0)  # Σ_{j<=i} q_j
        forces = np.zeros((n, 3))
        for seg in self.segments:
            sl = slice(seg.first, seg.last + 1)
            if seg.kind == "start":
                forces[sl] = -upto[sl]
            elif seg.kind == "end":
                forces[sl] = beyond[sl]
            else:
                kk = self.inner_index[id(seg)]
                forces[sl] = run_forces[kk] + beyond[sl] - beyond[seg.last]
        # Clamp pieces: the force from beyond the last piece of a clamp run is that of the next
        # (free) piece plus its loads; inside a run it is indeterminate (same value).
        for s, e in self.clamp_runs:
            forces[s : e + 1] = forces[e + 1] + q[e + 1] if e + 1 < n else 0.0
        return forces

    # ---------------------------------------------------------------- residual and Jacobian
    def _moment_vectors(self, forces: FloatArray, loads: _Loads) -> FloatArray:
        """``V_i = F^i + w_i / 2 + r_i f_i`` so that the load moments are ``e^i × V_i``."""
        return forces + 0.5 * self.weights + loads.rf

    def residual(self, frames: FloatArray, run_forces: FloatArray, loads: _Loads) -> FloatArray:
        """Scaled residual vector, shape (size,)."""
        return self._residual(frames, run_forces, loads, self._joints(frames))

    def _residual(
        self, frames: FloatArray, run_forces: FloatArray, loads: _Loads, jt: _Joints
    ) -> FloatArray:
        n = self.n
        e = self.lengths[:, None] * frames[:, :, 0]
        forces = self.piece_forces(run_forces, loads)
        v = self._moment_vectors(forces, loads)
        c = np.zeros((n, 3))
        c[:-1] += jt.m
        c[1:] -= jt.m
        r = np.cross(e, v) + loads.tau + c
        out = [r[self.free].ravel() / self.moment_scale]
        if self.inner:
            x = self.nodes_chained(frames)
            for seg in self.inner:
                nxt = self.clamps[self.clamp_pieces.index(seg.last + 1)].origin
                out.append((x[seg.last + 1] - nxt) / self.length_scale)
        return np.concatenate(out)

    def nodes_chained(self, frames: FloatArray) -> FloatArray:
        """Nodes chained forward through inner runs (no closure snapping), (n+1, 3)."""
        n = self.n
        e = self.lengths[:, None] * frames[:, :, 0]
        x = np.empty((n + 1, 3))
        for c in self.clamps:
            x[c.piece] = c.origin
            x[c.piece + 1] = c.origin + e[c.piece]
        for seg in self.segments:
            if seg.kind == "start":
                a = seg.last + 1
                x[seg.first : a] = x[a] - np.cumsum(e[seg.first : a][::-1], axis=0)[::-1]
            else:
                a = seg.first
                x[a + 1 : seg.last + 2] = x[a] + np.cumsum(e[a : seg.last + 1], axis=0)
        return x

    def jacobian(
        self, frames: FloatArray, run_forces: FloatArray, loads: _Loads, jt: _Joints | None = None
    ) -> FloatArray:
        """Jacobian of :meth:`residual` w.r.t. the scaled unknowns, shape (size, size)."""
        n, nf = self.n, self.n_free
        jt = self._joints(frames) if jt is None else jt
        nb = nf + self.n_inner
        blocks = np.zeros((nb, nb, 3, 3))
        ell = self.lengths
        forces = self.piece_forces(run_forces, loads)
        v = self._moment_vectors(forces, loads)
        free = self.free
        fi = self.free_index
        rs = frames[free] @ _SKEW_EX  # R_i [e_x]×
        # ∂(e^i × V_i)/∂δ_i = l_i [V_i]× R_i [e_x]×
        diag = ell[free, None, None] * (skew(v[free]) @ rs)
        # couples: c^i = m_{i+1} - m_i
        has_next = free < n - 1
        has_prev = free > 0
        diag[has_next] += jt.left[free[has_next]]  # joint i+1, left piece i
        diag[has_prev] -= jt.right[free[has_prev] - 1]  # joint i, right piece i
        blocks[np.arange(nf), np.arange(nf)] = diag
        # off-diagonal: (i, i+1) = ∂m_{i+1}/∂δ_{i+1} = right[i];  (i, i-1) = -∂m_i/∂δ_{i-1}
        ip = free[has_next]
        ok = ~self.is_clamp[ip + 1]
        ip = ip[ok]
        blocks[fi[ip], fi[ip + 1]] = jt.right[ip]
        im = free[has_prev]
        ok = ~self.is_clamp[im - 1]
        im = im[ok]
        blocks[fi[im], fi[im - 1]] = -jt.left[im - 1]
        fs = self.force_scale
        e = ell[:, None] * frames[:, :, 0]
        for kk, seg in enumerate(self.inner):
            idx = np.arange(seg.first, seg.last + 1)
            col = nf + kk
            blocks[fi[idx], col] = skew(e[idx]) * fs
            # closure row: ∂x_{b+1}/∂δ_i = -l_i R_i [e_x]×
            blocks[col, fi[idx]] = -(ell[idx, None, None] * (frames[idx] @ _SKEW_EX))
        jac = blocks.transpose(0, 2, 1, 3).reshape(3 * nb, 3 * nb)
        # Row scaling (moment rows / M, closure rows / l); the column scaling of run forces
        # (units EI/l²) is already in the blocks above.
        jac[: 3 * nf] /= self.moment_scale
        jac[3 * nf :] /= self.length_scale
        return jac

    # ---------------------------------------------------------------- state updates
    def _apply(
        self, frames: FloatArray, run_forces: FloatArray, step: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        nf = self.n_free
        out = frames.copy()
        out[self.free] = frames[self.free] @ exp_so3(step[: 3 * nf].reshape(nf, 3))
        rf = run_forces + step[3 * nf :].reshape(self.n_inner, 3) * self.force_scale
        return out, rf

    def initial_run_forces(self, frames: FloatArray, loads: _Loads) -> FloatArray:
        """Run forces minimising the moment residuals of the given frames (linear LSQ)."""
        if not self.inner:
            return np.zeros((0, 3))
        zero = np.zeros((self.n_inner, 3))
        jt = self._joints(frames)
        r0 = self._residual(frames, zero, loads, jt)[: 3 * self.n_free]
        jac = self.jacobian(frames, zero, loads, jt)[: 3 * self.n_free, 3 * self.n_free :]
        sol, *_ = np.linalg.lstsq(jac, -r0, rcond=None)
        return sol.reshape(self.n_inner, 3) * self.force_scale

    def newton(
        self,
        loads: _Loads,
        frames: FloatArray,
        run_forces: FloatArray | None = None,
        *,
        tol: float = 1e-11,
        max_iter: int = 40,
    ) -> tuple[FloatArray, FloatArray, bool, int, float]:
        """Newton's method with backtracking from a given state.

        Returns
        -------
        frames, run_forces, converged, iterations, residual (max-norm, scaled)
        """
        frames = np.array(frames, dtype=np.float64)
        frames[list(self.clamp_pieces)] = self.clamp_frames
        if run_forces is None:
            run_forces = self.initial_run_forces(frames, loads)
        run_forces = np.array(run_forces, dtype=np.float64).reshape(self.n_inner, 3)
        jt = self._joints(frames)
        r = self._residual(frames, run_forces, loads, jt)
        phi = float(r @ r)
        it = 0
        for it in range(1, max_iter + 1):
            if np.abs(r).max() < tol:
                return frames, run_forces, True, it - 1, float(np.abs(r).max())
            jac = self.jacobian(frames, run_forces, loads, jt)
            try:
                step = -sla.solve(jac, r, check_finite=False)
            except (sla.LinAlgError, ValueError):
                step = -np.linalg.lstsq(jac, r, rcond=None)[0]
            # Limit rotation steps to keep Log maps well inside (-π, π).
            big = np.abs(step[: 3 * self.n_free]).max() if self.n_free else 0.0
            alpha = min(1.0, 0.5 / big) if big > 0 else 1.0
            accepted = False
            for _ in range(30):
                f_new, rf_new = self._apply(frames, run_forces, alpha * step)
                jt_new = self._joints(f_new)
                r_new = self._residual(f_new, rf_new, loads, jt_new)
                phi_new = float(r_new @ r_new)
                if np.isfinite(phi_new) and phi_new <= (1.0 - 1e-4 * alpha) * phi:
                    accepted = True
                    break
                alpha *= 0.5
            if not accepted:
                break
            frames, run_forces, jt, r, phi = f_new, rf_new, jt_new, r_new, phi_new
            if np.abs(alpha * step).max() < 1e-15:
                break
        res = float(np.abs(r).max())
        return frames, run_forces, res < tol, it, res

    def solve(
        self,
        loads: Iterable[PointLoad] | _Loads,
        frames: FloatArray | None = None,
        run_forces: FloatArray | None = None,
        *,
        tol: float = 1e-11,
        max_iter: int = 40,
        from_loads: _Loads | None = None,
        max_halvings: int = 8,
    ) -> tuple[FloatArray, FloatArray, bool, int, float]:
        """Equilibrium for ``loads`` from a start state, with load continuation on failure.

        ``from_loads`` are the loads at which the start state is an equilibrium (default: no
        contact loads, gravity only); continuation moves from them to ``loads`` in steps,
        halving a step that fails.
        """
        la = loads if isinstance(loads, _Loads) else self.load_arrays(loads)
        if frames is None:
            frames = self.initial_frames()
        out = self.newton(la, frames, run_forces, tol=tol, max_iter=max_iter)
        if out[2]:
            return out
        total_it = out[3]
        # Continuation from ``from_loads`` (solve that first if needed).
        base = (
            from_loads
            if from_loads is not None
            else _Loads(np.zeros_like(la.f), np.zeros_like(la.rf), np.zeros_like(la.tau))
        )
        f0, rf0, ok, it, res = self.newton(base, frames, run_forces, tol=tol, max_iter=max_iter)
        total_it += it
        if not ok:
            return f0, rf0, False, total_it, res
        s, ds = 0.0, 0.25
        halvings = 0
        while s < 1.0:
            s_try = min(1.0, s + ds)
            mix = _Loads(
                base.f + s_try * (la.f - base.f),
                base.rf + s_try * (la.rf - base.rf),
                base.tau + s_try * (la.tau - base.tau),
            )
            f1, rf1, ok, it, res = self.newton(mix, f0, rf0, tol=tol, max_iter=max_iter)
            total_it += it
            if ok:
                f0, rf0, s = f1, rf1, s_try
                ds = min(2 * ds, 1.0)
            else:
                halvings += 1
                ds *= 0.5
                if halvings > max_halvings:
                    return f0, rf0, False, total_it, res
        return f0, rf0, True, total_it, res

    # ---------------------------------------------------------------- outputs
    def equilibrium_result(
        self,
        frames: FloatArray,
        run_forces: FloatArray,
        loads: _Loads,
        converged: bool,
        iterations: int,
        residual: float,
    ) -> Equilibrium:
        """Package a state as an :class:`Equilibrium`."""
        forces = self.piece_forces(run_forces, loads)
        w = self.weights
        beyond_w = np.cumsum(w[::-1], axis=0)[::-1] - w
        folded = forces - beyond_w
        q = loads.f + w
        clamp_forces = []
        for s, e in self.clamp_runs:
            f_before = forces[s - 1] if s > 0 else np.zeros(3)
            f_after = forces[e]
            # Force balance of the clamp run: F^{s-1} = F^e + Σ (f + w) + f_clamp.
            clamp_forces.append(f_before - f_after - q[s : e + 1].sum(axis=0))
        return Equilibrium(
            nodes=self.nodes(frames),
            frames=frames.copy(),
            forces=forces,
            internal_forces=folded,
            clamp_forces=np.array(clamp_forces),
            converged=bool(converged),
            iterations=int(iterations),
            residual=float(residual),
        )

    # ---------------------------------------------------------------- sensitivities
    def node_jacobian(self, frames: FloatArray) -> FloatArray:
        """``∂x / ∂z`` of the chained nodes w.r.t. the Newton unknowns, (3(n+1), size).

        Rows of nodes fixed by clamps are zero; run forces do not move nodes.
        """
        n, nf = self.n, self.n_free
        blocks = np.zeros((n + 1, nf, 3, 3))
        d = -(self.lengths[:, None, None] * (frames @ _SKEW_EX))  # ∂e^i/∂δ_i
        fi = self.free_index
        for seg in self.segments:
            idx = np.arange(seg.first, seg.last + 1)
            if seg.kind == "start":
                # x_k = x_a - Σ_{i=k}^{a-1} e^i
                for k in range(seg.first, seg.last + 1):
                    ii = idx[idx >= k]
                    blocks[k, fi[ii]] = -d[ii]
            else:
                # x_k = x_a + Σ_{i=a}^{k-1} e^i, k = a+1 .. b (+1 for an end run)
                top = seg.last + 1 if seg.kind == "end" else seg.last
                for k in range(seg.first + 1, top + 1):
                    ii = idx[idx < k]
                    blocks[k, fi[ii]] = d[ii]
        out = np.zeros((3 * (n + 1), self.size))
        out[:, : 3 * nf] = blocks.transpose(0, 2, 1, 3).reshape(3 * (n + 1), 3 * nf)
        return out

    def load_jacobian(
        self, frames: FloatArray, pieces: Sequence[int], fractions: ArrayLike
    ) -> FloatArray:
        """``∂ residual / ∂ f_k`` for a force on each listed piece, (size, 3 · len(pieces)).

        Forces on clamp pieces give zero columns (the clamp takes them).
        """
        fr = np.broadcast_to(np.asarray(fractions, dtype=np.float64), (len(pieces),))
        e = self.lengths[:, None] * frames[:, :, 0]
        se = skew(e) / self.moment_scale  # (n, 3, 3)
        out = np.zeros((self.size, 3 * len(pieces)))
        for col, (k, r) in enumerate(zip(pieces, fr, strict=True)):
            sk = self.segment_of[k]
            if self.is_clamp[k] or sk < 0:
                continue
            seg = self.segments[sk]
            idx = np.arange(seg.first, seg.last + 1)
            coef = np.zeros(idx.size)
            if seg.kind == "start":
                coef[idx >= k] = -1.0
            else:
                coef[idx < k] = 1.0
            coef[idx == k] += r
            rows = self.free_index[idx]
            blk = coef[:, None, None] * se[idx]  # (m, 3, 3)
            for b, rr in enumerate(rows):
                out[3 * rr : 3 * rr + 3, 3 * col : 3 * col + 3] = blk[b]
        return out

    def fraction_jacobian(
        self, frames: FloatArray, pieces: Sequence[int], forces: ArrayLike
    ) -> FloatArray:
        """``∂ residual / ∂ r_k`` for the fraction of each listed load, (size, len(pieces))."""
        f = np.asarray(forces, dtype=np.float64).reshape(-1, 3)
        e = self.lengths[:, None] * frames[:, :, 0]
        out = np.zeros((self.size, len(pieces)))
        for col, k in enumerate(pieces):
            if self.is_clamp[k]:
                continue
            rr = self.free_index[k]
            out[3 * rr : 3 * rr + 3, col] = np.cross(e[k], f[col]) / self.moment_scale
        return out

    def roll_jacobian(self, frames: FloatArray, run: int) -> FloatArray:
        """``∂ residual / ∂ψ`` for a roll ``R_c <- R_c Exp(ψ e_x)`` of every piece of a clamp run.

        Returns shape (size,).
        """
        jt = self._joints(frames)
        s, e = self.clamp_runs[run]
        out = np.zeros(self.size)
        if s > 0 and not self.is_clamp[s - 1]:
            rr = self.free_index[s - 1]
            out[3 * rr : 3 * rr + 3] += jt.right[s - 1] @ _EX  # +m_s on piece s-1, right piece s
        if e + 1 < self.n and not self.is_clamp[e + 1]:
            rr = self.free_index[e + 1]
            out[3 * rr : 3 * rr + 3] -= jt.left[e] @ _EX  # -m_{e+1} on piece e+1, left piece e
        return out / self.moment_scale

    def scale_jacobian(
        self, frames: FloatArray, run_forces: FloatArray, loads: _Loads, base: ArrayLike
    ) -> tuple[FloatArray, FloatArray]:
        """Derivatives w.r.t. a scale ``s`` of the free pieces' lengths ``l_i = s · base_i``.

        Returns
        -------
        dres : ndarray, shape (size,)
            ``∂ residual / ∂s`` at fixed unknowns (run forces held).
        dnodes : ndarray, shape (n+1, 3)
            ``∂ x / ∂s`` of the chained nodes at fixed frames.
        """
        n = self.n
        b = np.where(self.is_clamp, 0.0, np.asarray(base, dtype=np.float64))
        t = frames[:, :, 0]
        jt = self._joints(frames)
        forces = self.piece_forces(run_forces, loads)
        v = self._moment_vectors(forces, loads)
        mg = self.material.mass_per_length * self.gravity
        dw = b[:, None] * mg[None]  # ∂w_i/∂s
        beyond = np.cumsum(dw[::-1], axis=0)[::-1] - dw
        upto = np.cumsum(dw, axis=0)
        dforce = np.zeros((n, 3))
        for seg in self.segments:
            sl = slice(seg.first, seg.last + 1)
            if seg.kind == "start":
                dforce[sl] = -upto[sl]
            elif seg.kind == "end":
                dforce[sl] = beyond[sl]
            else:
                dforce[sl] = beyond[sl] - beyond[seg.last]
        e = self.lengths[:, None] * t
        dres = np.cross(b[:, None] * t, v) + np.cross(e, dforce + 0.5 * dw)
        # ∂m_j/∂s = -m_j b_{j-1} / l_{j-1}
        dm = -jt.m * (b[:-1] / self.lengths[:-1])[:, None]
        dres[:-1] += dm
        dres[1:] -= dm
        out = [dres[self.free].ravel() / self.moment_scale]
        de = b[:, None] * t
        dx = np.zeros((n + 1, 3))
        for seg in self.segments:
            if seg.kind == "start":
                a = seg.last + 1
                dx[seg.first : a] = -np.cumsum(de[seg.first : a][::-1], axis=0)[::-1]
            else:
                a = seg.first
                dx[a + 1 : seg.last + 2] = np.cumsum(de[a : seg.last + 1], axis=0)
        for seg in self.inner:
            out.append(dx[seg.last + 1] / self.length_scale)
            dx[seg.last + 1] = 0.0
        dx[self.fixed_nodes] = 0.0
        return np.concatenate(out), dx

    def factor(self, frames: FloatArray, run_forces: FloatArray, loads: _Loads) -> tuple:
        """LU factors of the Jacobian at a state (for :meth:`sensitivities`)."""
        return sla.lu_factor(self.jacobian(frames, run_forces, loads), check_finite=False)


def _hermite_run(
    p0: FloatArray, t0: FloatArray, p1: FloatArray, t1: FloatArray, lengths: FloatArray
) -> FloatArray:
    """Nodes from ``p0`` to ``p1`` on a cubic Hermite curve of the run's arc length.

    The tangent scale ``k`` is chosen so that the curve is as long as the run; nodes are
    placed at the cumulative piece lengths along it (``p1`` kept exactly).
    """
    s = np.linspace(0.0, 1.0, 801)[:, None]
    h00, h10 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s
    h01, h11 = -2 * s**3 + 3 * s**2, s**3 - s**2
    total = float(lengths.sum())

    def curve(k: float) -> FloatArray:
        return h00 * p0 + h10 * k * t0 + h01 * p1 + h11 * k * t1

    def arc(k: float) -> float:
        return float(np.linalg.norm(np.diff(curve(k), axis=0), axis=1).sum())

    lo, hi = 0.0, max(total, 1e-9)
    while arc(hi) < total and hi < 1e3 * total:
        hi *= 2.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if arc(mid) < total else (lo, mid)
    pts = curve(0.5 * (lo + hi))
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    targets = np.concatenate([[0.0], np.cumsum(lengths)]) * cum[-1] / total
    out = np.stack([np.interp(targets, cum, pts[:, d]) for d in range(3)], axis=1)
    out[-1] = p1
    return out


def equilibrium(
    lengths: ArrayLike,
    material: Material,
    clamps: Sequence[ClampPose],
    loads: Iterable[PointLoad] = (),
    gravity: ArrayLike = (0.0, 0.0, -9.81),
    *,
    initial: Rod | FloatArray | None = None,
    tol: float = 1e-11,
    max_iter: int = 40,
) -> Equilibrium:
    """Static equilibrium shape of the discrete cable rod for given clamps and loads.

    Parameters
    ----------
    lengths : array_like, shape (n,)
        Piece lengths (m).
    material : Material
    clamps : sequence of ClampPose
        Known poses of the clamped pieces (at least one).
    loads : iterable of PointLoad
        Dead loads (N) at a fraction along their piece, with optional couples (N·m).
    gravity : array_like, shape (3,)
        m/s².
    initial : Rod or ndarray, optional
        Start shape: a Rod (its frames, e.g. a previous equilibrium), frames (n, 3, 3) or
        nodes (n+1, 3).  Default: straight continuation of the first clamp, then load
        continuation.
    tol : float
        Max-norm of the scaled residual (moments over ``EI/l``, closures over ``l``).
    max_iter : int
        Newton iterations per solve.

    Returns
    -------
    Equilibrium
    """
    model = StaticRod(lengths, material, clamps, gravity)
    la = model.load_arrays(loads)
    if initial is None:
        frames = model.initial_frames()
    elif isinstance(initial, Rod):
        frames = initial.frames if initial.frames_given else model.initial_frames(initial.nodes)
    else:
        arr = np.asarray(initial, dtype=np.float64)
        if arr.shape == (model.n, 3, 3):
            frames = arr
        elif arr.shape == (model.n + 1, 3):
            frames = model.initial_frames(arr)
        else:
            raise ValueError(
                f"initial must be a Rod, frames ({model.n}, 3, 3) or nodes ({model.n + 1}, 3), "
                f"got {arr.shape}"
            )
    fr, rf, ok, it, res = model.solve(la, frames, tol=tol, max_iter=max_iter)
    return model.equilibrium_result(fr, rf, la, ok, it, res)
