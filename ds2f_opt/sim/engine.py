"""MuJoCo cable simulation: build a scene, apply loads, settle, read the statics.

The only module of ds2f_opt that imports :mod:`mujoco` (DESIGN.md section 1).  Facts it relies
on (DESIGN.md section 7, checked in ``tests/test_sim.py``):

- the composite cable's bodies ``B_first, B_1, .., B_last`` form one parent→child chain; body
  origin = node ``x_i`` (``data.xpos``, not the centre of mass ``xipos``), local x along the
  piece;
- the cable plugin adds pure couples to ``qfrc_passive``; its share is ``qfrc_passive -
  qfrc_spring - qfrc_damper - qfrc_gravcomp - qfrc_fluid``;
- after ``mj_rnePostConstraint`` the force on piece ``i`` from piece ``i+1`` is
  ``-cfrc_int[i+1]`` (force rows); ``cfrc_ext`` holds the clamp (weld) and applied wrenches;
- ``xfrc_applied`` acts at the body's centre of mass ``xipos``;
- with ``flat="false"`` the plugin's rest joint rotation vectors are those of the compiled
  configuration (``qpos0``: the vertex list), and the welds' references are compiled at
  ``qpos0`` too (``mj_setConst`` recomputes them there): a curved-rest scene writes the
  references of the clamp configuration into ``eq_data`` itself and never calls it.
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Sequence
from typing import Literal

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation

from ..mechanics import folded_rhs, piece_weights, weight_beyond
from ..rod import FloatArray, Rod, frames_from_quaternions, zero_twist_frames
from .groundtruth import GroundTruth
from .scene import Load, SceneSpec, SettleAids, initial_nodes, piece_body_name, scene_xml

__all__ = ["CableSim", "SettleError", "simulate", "simulator_couples"]


#: First-stage velocity tolerance before the first weld refinement (see CableSim.settle).
_COARSE_TOL = 1e-5
#: Steps run after a weld refinement before the velocity test (the refinement's jolt is too
#: small to lift max|qvel| above the tolerance, but it must decay before the next check).
_POST_REFINE_STEPS = 100


class SettleError(RuntimeError):
    """The scene did not reach static equilibrium within ``max_steps``."""


def _chain(model: mujoco.MjModel) -> tuple[np.ndarray, FloatArray]:
    """Body ids of the cable pieces (in order) and the piece lengths (m)."""
    first = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "B_first")
    if first < 0:
        raise ValueError("model has no cable composite body 'B_first'")
    ids = [first]
    children = {int(p): b for b, p in enumerate(model.body_parentid) if b > 0}
    while ids[-1] in children:
        ids.append(children[ids[-1]])
    ids_arr = np.array(ids, dtype=np.int64)
    lengths = np.empty(len(ids))
    lengths[:-1] = model.body_pos[ids_arr[1:], 0]
    tip = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "S_last")
    lengths[-1] = model.site_pos[tip, 0]
    return ids_arr, lengths


def simulator_couples(
    model: mujoco.MjModel, data: mujoco.MjData, bodies: np.ndarray | None = None
) -> FloatArray:
    """The cable plugin's elastic couple ON each piece, world frame, shape (n, 3), N·m.

    The plugin applies pure couples ``c^i`` to the bodies, so its share of
    ``qfrc_passive`` at the 3 rotational dofs of body ``j`` (ball joint, or the rotational
    part of the first body's free joint; both in the body frame) is ``R_j^T Σ_{k>=j} c^k``.
    Requires ``mj_forward`` (or at least the passive stage) on ``data``.

    Parameters
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
    bodies : ndarray of int, shape (n,), optional
        Body ids of the pieces in order (default: the ``B_first`` chain).
    """
    if bodies is None:
        bodies, _ = _chain(model)
    plugin = (
        data.qfrc_passive
        - data.qfrc_spring
        - data.qfrc_damper
        - data.qfrc_gravcomp
        - data.qfrc_fluid
    )
    n = len(bodies)
    suffix = np.empty((n, 3))
    for k, b in enumerate(bodies):
        jnt = model.body_jntadr[b]
        if model.body_jntnum[b] != 1:
            raise ValueError(f"body {b} must have exactly one joint, has {model.body_jntnum[b]}")
        adr = model.jnt_dofadr[jnt]
        jtype = model.jnt_type[jnt]
        if jtype == mujoco.mjtJoint.mjJNT_FREE:
            adr += 3
        elif jtype != mujoco.mjtJoint.mjJNT_BALL:
            raise ValueError(f"body {b} must have a ball or free joint, has type {jtype}")
        rot = data.xmat[b].reshape(3, 3)
        suffix[k] = rot @ plugin[adr : adr + 3]
    c = suffix.copy()
    c[:-1] -= suffix[1:]
    return c


class CableSim:
    """A MuJoCo cable scene with loads, stepped towards static equilibrium.

    Parameters
    ----------
    spec : SceneSpec
    aids : SettleAids, optional
    loads : sequence of Load, optional
    vertices : array_like, shape (n+1, 3), optional
        Start shape (default: the spec's, :func:`ds2f_opt.sim.scene.initial_nodes`).  With a
        curved rest shape (``spec.rest_curvature > 0``) the model is compiled at the rest
        shape (:func:`ds2f_opt.sim.scene.rest_nodes`) and then posed at the start shape with
        zero-twist frames; the clamps hold the start shape's clamp poses.

    Attributes
    ----------
    spec : SceneSpec
    aids : SettleAids
    xml : str
        The MJCF string.
    model : mujoco.MjModel
    data : mujoco.MjData
    bodies : ndarray of int, shape (n,)
        MuJoCo body id of each piece.
    lengths : ndarray, shape (n,)
        Piece lengths, m.
    steps_taken : int
        Steps since construction.
    rest_nodes : ndarray, shape (n+1, 3), or None
        Curved rest shape: the compiled configuration's nodes (m).
    rest_frames : ndarray, shape (n, 3, 3), or None
        Curved rest shape: the compiled configuration's frames (the material frames at rest).
    """

    def __init__(
        self,
        spec: SceneSpec,
        aids: SettleAids | None = None,
        loads: Sequence[Load] = (),
        vertices: FloatArray | None = None,
    ) -> None:
        if not isinstance(spec, SceneSpec):
            raise ValueError(f"spec must be a SceneSpec, got {type(spec).__name__}")
        self.spec = spec
        self.aids = SettleAids() if aids is None else aids
        if not isinstance(self.aids, SettleAids):
            raise ValueError(f"aids must be a SettleAids, got {type(self.aids).__name__}")
        self.xml = scene_xml(spec, self.aids, None if spec.curved_rest else vertices)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.bodies, self.lengths = _chain(self.model)
        if len(self.bodies) != spec.n_pieces:
            raise RuntimeError(f"composite has {len(self.bodies)} pieces, expected {spec.n_pieces}")
        self._piece_of_body = {int(b): i for i, b in enumerate(self.bodies)}
        self._tip_site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "S_last")
        self._clamp_eq = np.array(
            [
                mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_EQUALITY, f"clamp{k}")
                for k in range(len(spec.clamp_pieces))
            ],
            dtype=np.int64,
        )
        self.steps_taken = 0
        #: Weld refinements done by the last :meth:`settle`.
        self.refinements = 0
        self._loads: tuple[Load, ...] = ()
        self.set_loads(loads)
        mujoco.mj_forward(self.model, self.data)
        self.rest_nodes: FloatArray | None = None
        self.rest_frames: FloatArray | None = None
        if spec.curved_rest:
            self.rest_nodes, self.rest_frames = self.nodes(), self.frames()
            start = initial_nodes(spec) if vertices is None else np.asarray(vertices, float)
            self._pose(start)
            mujoco.mj_forward(self.model, self.data)
            # The compiled weld references hold the rest pose: hold the clamp poses instead.
            for k, piece in enumerate(spec.clamp_pieces):
                b = self.bodies[piece]
                self._write_weld(k, self.data.xmat[b].reshape(3, 3), self.data.xpos[b])
        # Clamp targets: the clamp pieces' start poses (the welds' reference at qpos0).
        cb = self.bodies[list(spec.clamp_pieces)]
        self._clamp_target_pos = self.data.xpos[cb].copy()
        self._clamp_target_rot = self.data.xmat[cb].reshape(-1, 3, 3).copy()
        self._weld_pos = self._clamp_target_pos.copy()
        self._weld_rot = self._clamp_target_rot.copy()

    def _pose(self, nodes: FloatArray) -> None:
        """Set ``qpos`` to the pose of ``nodes`` (n+1, 3) with zero-twist frames (the piece
        lengths stay the model's)."""
        m, d = self.model, self.data
        if nodes.shape != (self.n + 1, 3):
            raise ValueError(f"vertices must have shape ({self.n + 1}, 3), got {nodes.shape}")
        frames = zero_twist_frames(nodes)
        quat = np.empty(4)
        for i, b in enumerate(self.bodies):
            adr = m.jnt_qposadr[m.body_jntadr[b]]
            if i == 0:
                d.qpos[adr : adr + 3] = nodes[0]
                mujoco.mju_mat2Quat(quat, frames[0].ravel())
                d.qpos[adr + 3 : adr + 7] = quat
                continue
            rel = np.empty(4)
            mujoco.mju_mat2Quat(rel, (frames[i - 1].T @ frames[i]).ravel())
            inv = np.empty(4)
            mujoco.mju_negQuat(inv, m.body_quat[b])
            mujoco.mju_mulQuat(quat, inv, rel)
            d.qpos[adr : adr + 4] = quat / np.linalg.norm(quat)
        d.qvel[:] = 0.0

    def _write_weld(self, k: int, rot: FloatArray, pos: FloatArray) -> None:
        """Set weld ``k``'s reference: its piece's pose ``(rot, pos)`` (world) at rest."""
        # Weld data: [anchor(3), relpose pos(3), relpose quat(4), torquescale, ...]; the
        # relpose is the pose of body2 (the world) in the frame of body1 at the reference.
        eq = self._clamp_eq[k]
        self.model.eq_data[eq, 3:6] = -rot.T @ pos
        quat = np.empty(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot.T).ravel())
        self.model.eq_data[eq, 6:10] = quat

    # --- bookkeeping ----------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of pieces."""
        return int(self.spec.n_pieces)

    @property
    def loads(self) -> tuple[Load, ...]:
        """The loads currently applied."""
        return self._loads

    def piece_of_body(self, body_id: int) -> int | None:
        """Piece index of a MuJoCo body id, or ``None`` if the body is not a cable piece."""
        return self._piece_of_body.get(int(body_id))

    def body_of_piece(self, piece: int) -> int:
        """MuJoCo body id of piece ``piece``."""
        if not 0 <= int(piece) < self.n:
            raise ValueError(f"piece must be in [0, {self.n}), got {piece}")
        return int(self.bodies[int(piece)])

    def body_name(self, piece: int) -> str:
        """MuJoCo body name of piece ``piece``."""
        self.body_of_piece(piece)
        return piece_body_name(int(piece), self.n)

    def set_loads(self, loads: Iterable[Load]) -> None:
        """Replace the applied loads (validated against the scene)."""
        loads = tuple(loads)
        for load in loads:
            if not isinstance(load, Load):
                raise ValueError(f"loads must be Load instances, got {type(load).__name__}")
            if not 0 <= load.piece < self.n:
                raise ValueError(
                    f"load piece must be in [0, {self.n}) for a {self.n}-piece wire, "
                    f"got {load.piece}"
                )
        self._loads = loads
        self._pack_loads()
        self.apply_loads()

    # --- loads and stepping ---------------------------------------------------------
    def load_points(self) -> FloatArray:
        """Current application points ``x_i + r e^i`` of the loads, shape (K, 3), m."""
        b = self._load_bodies
        axis = self.data.xmat[b][:, [0, 3, 6]]  # column 0 of each body's rotation
        return self.data.xpos[b] + self._load_offsets[:, None] * axis

    def _pack_loads(self) -> None:
        loads = self._loads
        self._load_bodies = np.array([self.bodies[ld.piece] for ld in loads], dtype=np.int64)
        self._load_offsets = np.array(
            [ld.fraction * self.lengths[ld.piece] for ld in loads], dtype=np.float64
        )
        self._load_forces = np.array([ld.force for ld in loads], dtype=np.float64).reshape(-1, 3)
        self._load_couples = np.array([ld.couple for ld in loads], dtype=np.float64).reshape(-1, 3)

    def apply_loads(self) -> None:
        """Write ``xfrc_applied`` from the loads and the current kinematics (``xpos``, ``xmat``).

        :meth:`step` calls it every step; call it yourself before ``mj_step2`` (or
        ``mj_step``) when stepping the model directly, e.g. from an interactive viewer loop.

        ``xfrc_applied`` acts at the body's centre of mass, so a force ``f`` at ``p`` comes
        with the couple ``(p - xipos) × f``, plus the load's own couple.
        """
        xfrc = self.data.xfrc_applied
        xfrc[:] = 0.0
        if not self._loads:
            return
        b = self._load_bodies
        arm = self.load_points() - self.data.xipos[b]
        wrench = np.concatenate(
            [self._load_forces, np.cross(arm, self._load_forces) + self._load_couples], axis=1
        )
        np.add.at(xfrc, b, wrench)

    def step(self, k: int = 1) -> None:
        """Advance ``k`` steps, re-applying the loads at the moved points in every step.

        Each step runs ``mj_step1`` (kinematics and passive forces at the current state), then
        writes the loads from those kinematics, then ``mj_step2`` (constraints and
        integration), so the loads act at the points where the pieces are (``mj_step`` for
        RK4, with the loads of the previous step's kinematics).
        """
        if k < 0:
            raise ValueError(f"k must be >= 0, got {k}")
        m, d = self.model, self.data
        if not self._loads:
            if k:
                mujoco.mj_step(m, d, nstep=int(k))
            self.steps_taken += int(k)
            return
        if self.aids.integrator == "RK4":
            for _ in range(int(k)):
                self.apply_loads()
                mujoco.mj_step(m, d)
        else:
            for _ in range(int(k)):
                mujoco.mj_step1(m, d)
                self.apply_loads()
                mujoco.mj_step2(m, d)
        self.steps_taken += int(k)

    def max_qvel(self) -> float:
        """``max |qvel|`` (rad/s for the ball joints, m/s and rad/s for the free joint)."""
        return float(np.abs(self.data.qvel).max())

    def clamp_errors(self) -> tuple[FloatArray, FloatArray]:
        """Pose errors of the clamp pieces against their targets (start poses).

        Returns
        -------
        position : ndarray, shape (C,)
            Distance of each clamp piece's first node from its target, m.
        angle : ndarray, shape (C,)
            Rotation angle between each clamp piece's frame and its target, rad.
        """
        cb = self.bodies[list(self.spec.clamp_pieces)]
        pos = np.linalg.norm(self.data.xpos[cb] - self._clamp_target_pos, axis=1)
        rel = np.einsum(
            "nki,nkj->nij", self._clamp_target_rot, self.data.xmat[cb].reshape(-1, 3, 3)
        )
        return pos, Rotation.from_matrix(rel).magnitude()

    def _refine_welds(self) -> None:
        """Shift each weld's reference so that the clamp's compliance offset is cancelled.

        A weld is a stiff spring: under its reaction the piece sits at ``P = W Δ`` instead of
        the weld reference ``W``.  Setting ``W' = T P⁻¹ W`` (``T`` the target pose) puts the
        piece on ``T`` for the same reaction; repeated after re-settling, the remaining error
        shrinks by the (small) change of the reaction.
        """
        d = self.data
        for k, piece in enumerate(self.spec.clamp_pieces):
            b = self.bodies[piece]
            r_p = d.xmat[b].reshape(3, 3)
            x_p = d.xpos[b]
            r_t, x_t = self._clamp_target_rot[k], self._clamp_target_pos[k]
            r_w, x_w = self._weld_rot[k], self._weld_pos[k]
            shift = r_t @ r_p.T
            new_rot = shift @ r_w
            new_pos = shift @ (x_w - x_p) + x_t
            # Re-orthonormalise (polar factor) against drift over iterations.
            u, _, vt = np.linalg.svd(new_rot)
            new_rot = u @ vt
            self._weld_rot[k], self._weld_pos[k] = new_rot, new_pos
            self._write_weld(k, new_rot, new_pos)

    def settle(
        self,
        tol: float = 1e-8,
        max_steps: int = 20000,
        check_every: int = 10,
        clamp_tol: float | None = 1e-9,
        max_refinements: int = 8,
    ) -> tuple[int, bool]:
        """Step until ``max |qvel| < tol`` (and the clamps hold), or ``max_steps``.

        Parameters
        ----------
        tol : float
            Settled when ``max |qvel| < tol``.
        max_steps : int
            Step budget for this call.
        check_every : int
            Steps between convergence checks.
        clamp_tol : float or None
            Exact clamps: after settling, while a clamp piece is more than
            ``max(clamp_tol, 0.05 * tol)`` (m, and rad) from its start pose, shift the weld
            references to cancel the welds' compliance (:meth:`_refine_welds`) and settle
            again.  Without it the clamps give by ~1e-5 m / 1e-4 rad, and by an amount that
            depends on the settling aids (armature, timestep).  ``None`` keeps the plain
            welds.
        max_refinements : int
            Maximum number of weld refinements (the remaining clamp error is then reported
            by :meth:`clamp_errors` and in the ground truth, not as non-convergence).

        Returns
        -------
        steps : int
            Steps taken in this call.
        converged : bool
            ``max |qvel| < tol`` at the end.
        """
        if not tol > 0:
            raise ValueError(f"tol must be > 0, got {tol}")
        if max_steps < 0:
            raise ValueError(f"max_steps must be >= 0, got {max_steps}")
        if clamp_tol is not None and not clamp_tol > 0:
            raise ValueError(f"clamp_tol must be > 0 or None, got {clamp_tol}")
        exact = clamp_tol is not None and bool(self.spec.clamp_pieces)
        self.refinements = 0
        budget = [max_steps]

        def run(stage_tol: float, at_least: int = 0) -> bool:
            """Step until max|qvel| < stage_tol (after at least ``at_least`` steps)."""
            first = min(at_least, budget[0])
            if first:
                self.step(first)
                budget[0] -= first
            settled = self.max_qvel() < stage_tol and self.steps_taken > 0
            while not settled and budget[0] > 0:
                k = min(check_every, budget[0])
                self.step(k)
                budget[0] -= k
                settled = self.max_qvel() < stage_tol
            return settled

        if not exact:
            ok = run(tol)
            return max_steps - budget[0], ok
        assert clamp_tol is not None
        # The weld offsets follow the reactions, which are nearly final long before the
        # velocities are: refine first at a coarse tolerance, then at tol.  The clamp poses
        # cannot be known better than the settled state itself (~0.025 s * tol).
        ctol = max(clamp_tol, 0.05 * tol)
        if not run(max(tol, _COARSE_TOL)):
            return max_steps - budget[0], False
        final = tol >= _COARSE_TOL
        while True:
            pos, ang = self.clamp_errors()
            err = max(float(pos.max()), float(ang.max()))
            if err <= ctol or self.refinements >= max_refinements:
                if final:
                    return max_steps - budget[0], True
            else:
                self._refine_welds()
                self.refinements += 1
            # Let the response to the new reference decay before judging it.
            if not run(tol, at_least=_POST_REFINE_STEPS if err > ctol else 0):
                return max_steps - budget[0], False
            final = True

    def forward(self) -> None:
        """Recompute all derived quantities (kinematics, forces, constraint and body wrenches)
        at the current state, with the loads re-applied at the current points."""
        m, d = self.model, self.data
        mujoco.mj_forward(m, d)
        if self._loads:
            self.apply_loads()
            mujoco.mj_forward(m, d)
        mujoco.mj_rnePostConstraint(m, d)

    # --- readings ---------------------------------------------------------------------
    # All readings come from the last kinematics MuJoCo computed: after step() that is the
    # state at the start of the last step (mutually consistent); forward() brings them to the
    # current qpos.
    def nodes(self) -> FloatArray:
        """Node positions, shape (n+1, 3), m: body origins plus the last piece's tip."""
        x = np.empty((self.n + 1, 3))
        x[:-1] = self.data.xpos[self.bodies]
        x[-1] = self.data.site_xpos[self._tip_site]
        return x

    def frames(self) -> FloatArray:
        """World-from-piece rotations, shape (n, 3, 3), from ``xquat``."""
        return frames_from_quaternions(self.data.xquat[self.bodies])

    def couples(self) -> FloatArray:
        """The plugin's elastic couple ON each piece, shape (n, 3), N·m.

        See :func:`simulator_couples`.
        """
        return simulator_couples(self.model, self.data, self.bodies)

    def internal_forces(self) -> FloatArray:
        """``F^i``, force ON piece ``i`` from piece ``i+1``, shape (n, 3), N; ``F^{n-1} = 0``.

        Runs ``mj_rnePostConstraint`` on the current data first.
        """
        mujoco.mj_rnePostConstraint(self.model, self.data)
        f = np.zeros((self.n, 3))
        f[:-1] = -self.data.cfrc_int[self.bodies[1:], 3:]
        return f

    def clamp_reactions(self) -> tuple[FloatArray, FloatArray]:
        """Force and couple of each clamp ON its piece, shapes (C, 3) and (C, 3).

        The couple is about the piece's first node ``x_i``.  Taken from ``cfrc_ext`` (after
        ``mj_rnePostConstraint``, run here) minus the ``xfrc_applied`` of loads on that piece.
        """
        mujoco.mj_rnePostConstraint(self.model, self.data)
        d = self.data
        forces = np.empty((len(self.spec.clamp_pieces), 3))
        couples = np.empty_like(forces)
        for k, piece in enumerate(self.spec.clamp_pieces):
            b = self.bodies[piece]
            root = self.model.body_rootid[b]
            com = d.subtree_com[root]
            ext = d.cfrc_ext[b]
            f = ext[3:] - d.xfrc_applied[b, :3]
            # cfrc_ext is a spatial force about the subtree centre of mass of the root body;
            # xfrc_applied is about the body's centre of mass xipos.
            tau_com = ext[:3] - (
                d.xfrc_applied[b, 3:] + np.cross(d.xipos[b] - com, d.xfrc_applied[b, :3])
            )
            forces[k] = f
            couples[k] = tau_com + np.cross(com - d.xpos[b], f)
        return forces, couples

    def balance_residual(self) -> float:
        """``max |e^i × G^i - g^i| / max |c|`` over unloaded, unclamped pieces (DESIGN.md §4)."""
        rod = Rod(self.nodes(), self.frames())
        mat = self.spec.material
        c = self.couples()
        w = piece_weights(rod, mat, self.spec.gravity)
        g = folded_rhs(rod, c, w)
        big_g = self.internal_forces() - weight_beyond(w)
        res = np.cross(rod.edges, big_g) - g
        mask = np.ones(self.n, dtype=bool)
        mask[[ld.piece for ld in self._loads]] = False
        mask[list(self.spec.clamp_pieces)] = False
        if not mask.any():
            return 0.0
        scale = float(np.abs(c).max())
        return float(np.abs(res[mask]).max() / scale) if scale > 0 else float("inf")

    def snapshot(
        self,
        steps: int | None = None,
        wall_time_s: float = 0.0,
        tol: float = float("nan"),
        converged: bool | None = None,
    ) -> GroundTruth:
        """The current state as a :class:`GroundTruth` (calls :meth:`forward` first).

        ``converged`` defaults to ``max |qvel| < tol``.
        """
        self.forward()
        pos_err, ang_err = self.clamp_errors()
        mat = self.spec.material
        cf, cc = self.clamp_reactions()
        k = len(self._loads)
        max_qvel = self.max_qvel()
        return GroundTruth(
            nodes=self.nodes(),
            frames=self.frames(),
            couples=self.couples(),
            internal_forces=self.internal_forces(),
            load_pieces=np.array([ld.piece for ld in self._loads], dtype=np.int64),
            load_fractions=np.array([ld.fraction for ld in self._loads], dtype=np.float64),
            load_points=self.load_points().reshape(k, 3),
            load_forces=np.array([ld.force for ld in self._loads], dtype=np.float64).reshape(k, 3),
            load_couples=np.array([ld.couple for ld in self._loads], dtype=np.float64).reshape(
                k, 3
            ),
            clamp_pieces=np.array(self.spec.clamp_pieces, dtype=np.int64),
            clamp_forces=cf,
            clamp_couples=cc,
            bend_stiffness=mat.bend_stiffness,
            twist_stiffness=mat.twist_stiffness,
            mass_per_length=mat.mass_per_length,
            gravity=np.array(self.spec.gravity),
            kind=self.spec.kind,
            n=self.n,
            steps=self.steps_taken if steps is None else steps,
            wall_time_s=wall_time_s,
            max_qvel=max_qvel,
            converged=bool(max_qvel < tol) if converged is None else bool(converged),
            balance_residual=self.balance_residual(),
            tol=tol,
            spec_json=self.spec.to_json(),
            aids_json=self.aids.to_json(),
            clamp_position_error=float(pos_err.max()) if pos_err.size else 0.0,
            clamp_angle_error=float(ang_err.max()) if ang_err.size else 0.0,
            rest_nodes=self.rest_nodes,
            rest_frames=self.rest_frames,
        )


def simulate(
    spec: SceneSpec,
    loads: Sequence[Load] = (),
    tol: float = 1e-8,
    max_steps: int = 20000,
    aids: SettleAids | None = None,
    *,
    on_failure: Literal["record", "raise"] = "record",
    exact_clamps: bool = True,
) -> GroundTruth:
    """Build a scene, apply the loads and settle it to static equilibrium.

    Parameters
    ----------
    spec : SceneSpec
    loads : sequence of Load
    tol : float
        Settled when ``max |qvel| < tol`` (rad/s).  The unloaded-piece balance then holds to
        about ``0.1 * tol`` relative to ``max |c|`` (measured: 9e-8 at 1e-6, 1e-9 at 1e-8);
        each factor 10 costs ~230 more steps.
    max_steps : int
        Step budget.
    aids : SettleAids, optional
    on_failure : {"record", "raise"}
        When ``max_steps`` is reached unsettled: return the state with
        ``converged=False`` ("record") or raise :class:`SettleError`.
    exact_clamps : bool
        Cancel the welds' compliance so that the clamp pieces sit at their start poses to
        1e-9 m / rad (:meth:`CableSim.settle`); the equilibrium then does not depend on the
        settling aids (measured: 1e-10 m between armature 1e-6 / 1e-4 and timestep 1e-3 /
        4e-3, against 1e-4 m with plain welds).  Costs ~15–20% more steps.

    Returns
    -------
    GroundTruth
    """
    if on_failure not in ("record", "raise"):
        raise ValueError(f"on_failure must be 'record' or 'raise', got {on_failure!r}")
    sim = CableSim(spec, aids, loads)
    t0 = time.perf_counter()
    steps, ok = sim.settle(tol=tol, max_steps=max_steps, clamp_tol=1e-9 if exact_clamps else None)
    wall = time.perf_counter() - t0
    if not ok and on_failure == "raise":
        raise SettleError(
            f"{spec.kind} scene ({spec.n_pieces} pieces) did not settle to max|qvel| < {tol} "
            f"in {max_steps} steps (max|qvel| = {sim.max_qvel():.3g})"
        )
    return sim.snapshot(steps=steps, wall_time_s=wall, tol=tol, converged=ok)
