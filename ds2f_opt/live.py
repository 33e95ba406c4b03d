"""The paper's interactive simulation: a MuJoCo wire with live force arrows.

``run_viewer`` opens MuJoCo's passive viewer (``mujoco.viewer.launch_passive``) on a cable
scene.  Pull the wire with the mouse (double-click a piece to select it, then Ctrl + right
drag applies a force): every few steps the forces are estimated from the wire's shape and
drawn as arrows — estimated external forces green, clamp forces red, the applied forces
black — as in the paper's simulation experiments (Fig. "Simulation experiments", P1/P2).

``run_headless`` runs a scripted push offscreen (``MUJOCO_GL=egl``, ``mujoco.Renderer``) and
writes PNG frames with the same arrows.

The applied forces (``xfrc_applied``: the loads and the mouse's perturbation) are written in
every simulation step (:func:`advance`): the viewer's ``sync`` clears ``xfrc_applied``, and the
loads act at points that move with the wire.  An OpenGL backend that cannot render (e.g.
``MUJOCO_GL=osmesa`` without the OSMesa library, ``glfw`` without a display) is a
:class:`GLBackendError` with one line of explanation.

MuJoCo is imported only inside the functions (through :mod:`ds2f_opt.sim`), so importing this
module is cheap.  Arrows are user geoms (``mujoco.mjv_initGeom`` + ``mujoco.mjv_connector``)
appended to the viewer's ``user_scn`` or to the renderer's scene.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .estimate import estimate
from .results import Estimate
from .rod import FloatArray, Rod

__all__ = [
    "ACTUAL_RGBA",
    "CLAMP_RGBA",
    "EXTERNAL_RGBA",
    "Arrow",
    "GLBackendError",
    "LiveEstimator",
    "NoDisplayError",
    "add_arrows",
    "advance",
    "arrows_from_estimate",
    "run_headless",
    "run_viewer",
]

#: Arrow colours (RGBA), the paper's: black actual, green estimated external, red clamp.
ACTUAL_RGBA = (0.0, 0.0, 0.0, 1.0)
EXTERNAL_RGBA = (0.0, 0.85, 0.0, 1.0)
CLAMP_RGBA = (0.9, 0.0, 0.0, 1.0)
#: Default arrow length per newton (m/N) and shaft width (m).
ARROW_SCALE = 0.15
ARROW_WIDTH = 0.004


class NoDisplayError(OSError):
    """The interactive viewer cannot open a window (no display)."""


class GLBackendError(OSError):
    """The OpenGL backend (``MUJOCO_GL``) cannot create a rendering context."""


@dataclass(frozen=True)
class Arrow:
    """A force arrow at ``start`` along ``force * scale`` (m), coloured ``rgba``.

    Outgoing arrows start at the point, incoming ones (``incoming=True``) end there.
    """

    start: FloatArray
    force: FloatArray
    rgba: tuple[float, float, float, float]
    incoming: bool = False


def arrows_from_estimate(est: Estimate | None, *, min_force: float = 1e-3) -> list[Arrow]:
    """Arrows of an estimate: external contacts green, clamps and rod-end sections red.

    Contacts weaker than ``min_force`` (N) are skipped.  A failed estimate gives no arrows.
    """
    if est is None or not est.success:
        return []
    out = []
    for c in est.contacts:
        if c.magnitude < min_force:
            continue
        rgba = CLAMP_RGBA if (c.clamp or c.at_end) else EXTERNAL_RGBA
        out.append(Arrow(np.array(c.point), np.array(c.force), rgba))
    return out


def add_arrows(
    scene: Any, arrows: Sequence[Arrow], *, scale: float = ARROW_SCALE, width: float = ARROW_WIDTH
) -> int:
    """Append arrows to an ``mujoco.MjvScene`` as user geoms; returns how many were added.

    Arrows beyond the scene's ``maxgeom`` are dropped.
    """
    import mujoco

    added = 0
    for a in arrows:
        v = np.asarray(a.force, dtype=np.float64) * scale
        if not np.all(np.isfinite(v)) or float(np.linalg.norm(v)) < 1e-6:
            continue
        if scene.ngeom >= scene.maxgeom:
            break
        geom = scene.geoms[scene.ngeom]
        mujoco.mjv_initGeom(
            geom,
            mujoco.mjtGeom.mjGEOM_ARROW,
            np.zeros(3),
            np.zeros(3),
            np.eye(3).ravel(),
            np.asarray(a.rgba, dtype=np.float32),
        )
        start = np.asarray(a.start, dtype=np.float64)
        # Incoming arrows (the actual loads) end at the point, outgoing ones (estimates) start
        # there: an exact estimate continues the black arrow in green, same length.
        a0 = start - v if a.incoming else start
        # MuJoCo draws an arrow geom over half its size[2] (shaft to size[2]/3, head to
        # size[2]/2), and mjv_connector sets size[2] = |to - from|: ask for twice the length.
        mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_ARROW, width, a0, a0 + 2.0 * v)
        geom.emission = 0.3
        scene.ngeom += 1
        added += 1
    return added


class LiveEstimator:
    """Estimates the forces of a running :class:`ds2f_opt.sim.CableSim` from its shape.

    Parameters
    ----------
    sim : ds2f_opt.sim.CableSim
    method : str
        Estimation method (``"svd"`` is fast enough for every frame).
    frames_given : bool
        Use the simulator's frames (twist known); otherwise positions only (twist solved).
    **options
        Passed to :func:`ds2f_opt.estimate`.
    """

    def __init__(
        self, sim: Any, method: str = "svd", frames_given: bool = False, **options: Any
    ) -> None:
        self.sim = sim
        self.method = method
        self.frames_given = frames_given
        self.material = sim.spec.material
        self.gravity = np.asarray(sim.spec.gravity, dtype=np.float64)
        self.clamps = tuple(int(c) for c in sim.spec.clamp_pieces)
        self.options = options
        self.last: Estimate | None = None
        self.errors = 0

    def update(self) -> Estimate | None:
        """Estimate from the current shape; keeps the last estimate if this one raises."""
        nodes = self.sim.nodes()
        try:
            rod = Rod(nodes, self.sim.frames() if self.frames_given else None)
            self.last = estimate(
                rod,
                self.material,
                self.method,
                gravity=self.gravity,
                clamps=self.clamps,
                **self.options,
            )
        except (ValueError, np.linalg.LinAlgError, RuntimeError):
            self.errors += 1
        return self.last


def _applied_arrows(sim: Any) -> list[Arrow]:
    """Black arrows of the forces in ``xfrc_applied`` (loads and mouse), at the body centres."""
    d = sim.data
    out = []
    for b in sim.bodies:
        f = np.array(d.xfrc_applied[b, :3])
        if float(np.linalg.norm(f)) > 1e-6:
            out.append(Arrow(np.array(d.xipos[b]), f, ACTUAL_RGBA, incoming=True))
    return out


def _render(renderer: Any, sim: Any, cam: Any, est: Estimate | None, scale: float) -> np.ndarray:
    """One RGB frame (H, W, 3) uint8 with arrows, on a white background.

    The scene has no skybox, so the background would be black and hide the black arrows of
    the actual forces; pixels at the far plane (from a depth pass) are painted white.
    """
    arrows = _applied_arrows(sim) + arrows_from_estimate(est)
    renderer.update_scene(sim.data, camera=cam)
    add_arrows(renderer.scene, arrows, scale=scale)
    rgb = renderer.render().copy()
    renderer.enable_depth_rendering()
    try:
        renderer.update_scene(sim.data, camera=cam)
        add_arrows(renderer.scene, arrows, scale=scale)
        depth = renderer.render()
    finally:
        renderer.disable_depth_rendering()
    far = depth >= 0.999 * float(depth.max())
    rgb[far] = 255
    return rgb


def _ensure_egl() -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")


@contextlib.contextmanager
def _quiet_gl_failure() -> Iterator[None]:
    """Silence what a failing GL backend prints besides its exception.

    GLFW warns on stderr, and a half-built context object reports a second error from its
    ``__del__`` when it is collected; both would follow the one-line error of the CLI.
    """
    hook = sys.unraisablehook
    sys.unraisablehook = lambda _unraisable: None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
            gc.collect()
    finally:
        sys.unraisablehook = hook


def _gl_message(exc: BaseException) -> str:
    """One line on a GL backend failure (and no reference to its traceback's frames)."""
    backend = os.environ.get("MUJOCO_GL") or "default (glfw)"
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return (
        f"MUJOCO_GL={backend} cannot create an OpenGL context ({type(exc).__name__}: "
        f"{first[:200]}); use MUJOCO_GL=egl, or install the backend's library (osmesa: "
        f"libosmesa6; glfw: a display)"
    )


def _renderer(model: Any, height: int, width: int) -> Any:
    """``mujoco.Renderer(model, height, width)``; a backend failure is a GLBackendError."""
    import mujoco

    with _quiet_gl_failure():  # the failed context is collected in here, silently
        try:
            return mujoco.Renderer(model, height=height, width=width)
        except Exception as exc:  # the backends raise their own types (NullFunctionError ...)
            message = _gl_message(exc)
    raise GLBackendError(message)


def advance(sim: Any, k: int, perturb: Callable[[], None] | None = None) -> None:
    """Advance ``sim`` by ``k`` steps, writing ``xfrc_applied`` in every one of them.

    Each step sets ``xfrc_applied`` to the sim's loads at the points where the pieces are now
    (:meth:`ds2f_opt.sim.CableSim.apply_loads`, which clears it first) and then calls
    ``perturb()`` to add any other applied force (the viewer's mouse perturbation), so that
    whatever cleared ``xfrc_applied`` between calls (the passive viewer's ``sync``) does not
    drop a load.
    """
    import mujoco

    m, d = sim.model, sim.data
    for _ in range(int(k)):
        if sim.aids.integrator == "RK4":  # one call: the loads of this step's start
            sim.apply_loads()
            if perturb is not None:
                perturb()
            mujoco.mj_step(m, d)
        else:  # the loads from this step's kinematics (what CableSim.step does)
            mujoco.mj_step1(m, d)
            sim.apply_loads()
            if perturb is not None:
                perturb()
            mujoco.mj_step2(m, d)
    sim.steps_taken += int(k)


def _scripted_force(step: int, steps: int, peak: Sequence[float]) -> FloatArray:
    """The scripted push: ramps up smoothly over the first 40% of the steps, then holds."""
    ramp = min(1.0, step / max(1.0, 0.4 * steps))
    return np.asarray(peak, dtype=np.float64) * 0.5 * (1.0 - math.cos(math.pi * ramp))


def _camera(model: Any, azimuth: float, elevation: float) -> Any:
    import mujoco

    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(model, cam)
    cam.azimuth, cam.elevation = float(azimuth), float(elevation)
    cam.distance *= 1.1
    return cam


def run_headless(
    *,
    scene: str = "clamped",
    n_pieces: int = 32,
    method: str = "svd",
    frames_given: bool = False,
    steps: int = 600,
    every: int = 10,
    frame_every: int = 100,
    frames_dir: str | Path = "frames",
    size: tuple[int, int] = (640, 480),
    piece: int | None = None,
    force: Sequence[float] = (0.4, 0.2, -0.3),
    loads: Sequence[Any] | None = None,
    scale: float = ARROW_SCALE,
    azimuth: float = 250.0,
    elevation: float = -25.0,
) -> list[Path]:
    """Scripted push rendered offscreen: write PNG frames with the force arrows.

    Loads ramping up to their forces push the wire: ``loads`` (:class:`ds2f_opt.sim.Load`),
    default ``force`` (N) at the middle of ``piece`` (default the middle piece).  Every
    ``every`` steps the forces are estimated from the shape, every ``frame_every`` steps (and
    at the last step) a frame is rendered.

    Returns
    -------
    list of Path
        The PNG files written (``frame_00000.png`` ...).

    Raises
    ------
    GLBackendError
        The OpenGL backend cannot render offscreen.
    """
    _ensure_egl()
    from matplotlib.image import imsave

    from .sim import CableSim, Load, SceneSpec

    if steps < 1 or every < 1 or frame_every < 1:
        raise ValueError(
            f"steps, every and frame_every must be >= 1, got {steps}, {every}, {frame_every}"
        )
    width, height = int(size[0]), int(size[1])
    sim = CableSim(SceneSpec(kind=scene, n_pieces=n_pieces))
    if loads is None:
        k = n_pieces // 2 if piece is None else int(piece)
        loads = [Load(piece=k, force=tuple(float(x) for x in force))]
    live = LiveEstimator(sim, method, frames_given)
    out_dir = Path(frames_dir)
    model = sim.model
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    cam = _camera(model, azimuth, elevation)
    written: list[Path] = []
    with _renderer(model, height, width) as renderer:
        out_dir.mkdir(parents=True, exist_ok=True)
        for s in range(1, steps + 1):
            sim.set_loads(
                [
                    Load(ld.piece, tuple(_scripted_force(s, steps, ld.force)), ld.fraction)
                    for ld in loads
                ]
            )
            advance(sim, 1)
            if s % every == 0 or s == steps:
                live.update()
            if s % frame_every == 0 or s == steps:
                path = out_dir / f"frame_{s:05d}.png"
                imsave(path, _render(renderer, sim, cam, live.last, scale))
                written.append(path)
    return written


def _check_display() -> None:
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise NoDisplayError(
            "the interactive viewer needs a display (DISPLAY is not set); "
            "use 'ds2f-opt live --headless --frames DIR' to render frames offscreen"
        )


def _launch_viewer(model: Any, data: Any) -> Any:
    """``mujoco.viewer.launch_passive``; a backend failure is a GLBackendError."""
    with _quiet_gl_failure():
        try:
            import mujoco.viewer

            return mujoco.viewer.launch_passive(model, data)
        except Exception as exc:
            message = _gl_message(exc)
    raise GLBackendError(message)


def run_viewer(
    *,
    scene: str = "clamped",
    n_pieces: int = 32,
    method: str = "svd",
    frames_given: bool = False,
    every: int = 10,
    loads: Sequence[Any] = (),
    scale: float = ARROW_SCALE,
    realtime: bool = True,
) -> None:
    """Open the interactive viewer; returns when the window is closed.

    Pull the wire: double-click a piece, then Ctrl + right drag (MuJoCo's perturbation).
    ``loads`` (:class:`ds2f_opt.sim.Load`) push the wire all the while.  The simulation runs
    with the scene's settling aids (heavy damping), so the wire moves quasi-statically and the
    estimates are meaningful while it moves slowly.

    Raises
    ------
    NoDisplayError, GLBackendError
        No display, or the OpenGL backend cannot open the viewer.
    """
    _check_display()
    import mujoco

    from .sim import CableSim, SceneSpec

    sim = CableSim(SceneSpec(kind=scene, n_pieces=n_pieces), loads=loads)
    live = LiveEstimator(sim, method, frames_given)
    dt = float(sim.model.opt.timestep)
    with _launch_viewer(sim.model, sim.data) as viewer:

        def mouse() -> None:  # the perturbation at the wire's current pose, every step
            mujoco.mjv_applyPerturbForce(sim.model, sim.data, viewer.perturb)

        while viewer.is_running():
            t0 = time.perf_counter()
            with viewer.lock():
                advance(sim, every, mouse)
            live.update()
            with viewer.lock():
                viewer.user_scn.ngeom = 0
                add_arrows(
                    viewer.user_scn,
                    _applied_arrows(sim) + arrows_from_estimate(live.last),
                    scale=scale,
                )
            viewer.sync()
            if realtime:
                time.sleep(max(0.0, every * dt - (time.perf_counter() - t0)))
