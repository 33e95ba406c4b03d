"""``ds2f-opt live --headless``: offscreen frames with the paper's arrow colours."""

from __future__ import annotations

import ctypes.util
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ds2f_opt import live
from ds2f_opt.results import Contact, Estimate, Status, StatusCode

pytest.importorskip("mujoco")


def _colour_masks(path: Path) -> dict[str, np.ndarray]:
    """Pixels of the arrow colours.  Shading scales a colour, so test channel ratios: the
    wire is orange (0.8, 0.3, 0.1) — green/red 0.375 — and must not count as red."""
    from matplotlib.image import imread

    im = imread(path)[..., :3].astype(np.float64)
    if im.max() > 1.0:
        im /= 255.0
    r, g, b = im[..., 0], im[..., 1], im[..., 2]
    return {
        "green": (g > 0.35) & (r < 0.25 * g) & (b < 0.25 * g),
        "red": (r > 0.35) & (g < 0.15 * r) & (b < 0.15 * r),
        "black": im.sum(axis=-1) < 0.15,
        "white": im.min(axis=-1) > 0.98,
    }


def test_arrows_from_estimate_colours() -> None:
    z = np.zeros(3)
    contacts = (
        Contact(0, 0, z, np.array([0.0, 0.0, 1.0]), z, at_end=True, clamp=True),
        Contact(10, 11, z, np.array([0.5, 0.0, 0.0]), z),
        Contact(20, 20, z, np.array([1e-6, 0.0, 0.0]), z),  # below min_force
    )
    est = Estimate(contacts, np.zeros(30, bool), np.zeros((30, 3)), Status(), "svd")
    arrows = live.arrows_from_estimate(est)
    assert [a.rgba for a in arrows] == [live.CLAMP_RGBA, live.EXTERNAL_RGBA]
    failed = Estimate(
        contacts, np.zeros(30, bool), np.zeros((30, 3)), Status(StatusCode.SOLVER_FAILED), "svd"
    )
    assert live.arrows_from_estimate(failed) == []


def test_headless_run_writes_frames_with_arrow_colours(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("ds2f-opt")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "ds2f_opt.cli"]
    frames = tmp_path / "frames"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    r = subprocess.run(
        [*cmd, "live", "--headless", "--steps", "300", "--frame-every", "150", "--frames",
         str(frames), "--size", "320", "240"],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    pngs = sorted(frames.glob("frame_*.png"))
    assert [p.name for p in pngs] == ["frame_00150.png", "frame_00300.png"]
    masks = _colour_masks(pngs[-1])
    # 320x240 frame: each arrow (8 cm on a 0.3 m wide scene) covers 100+ pixels; the wire
    # alone gives no green and no red pixels (its orange fails the ratio tests).
    assert masks["green"].sum() > 40, "no estimated external force (green) drawn"
    assert masks["red"].sum() > 40, "no clamp force (red) drawn"
    assert masks["black"].sum() > 20, "no actual force (black) drawn"
    assert masks["white"].mean() > 0.5  # background painted white


@pytest.mark.skipif(os.environ.get("MUJOCO_GL") != "egl", reason="needs MUJOCO_GL=egl")
def test_frame_without_arrows_has_no_arrow_colours(tmp_path: Path) -> None:
    """Control for the colour test: the bare wire renders neither green nor red."""
    import mujoco
    from matplotlib.image import imsave

    from ds2f_opt.sim import CableSim, SceneSpec

    sim = CableSim(SceneSpec(kind="clamped", n_pieces=16))
    sim.step(10)
    cam = mujoco.MjvCamera()
    mujoco.mjv_defaultFreeCamera(sim.model, cam)
    cam.azimuth, cam.elevation = 250.0, -25.0
    with mujoco.Renderer(sim.model, height=240, width=320) as renderer:
        img = live._render(renderer, sim, cam, None, live.ARROW_SCALE)
    imsave(tmp_path / "bare.png", img)
    masks = _colour_masks(tmp_path / "bare.png")
    assert masks["green"].sum() == 0
    assert masks["red"].sum() == 0
    assert (~masks["white"]).sum() > 200  # the wire is there


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="display detection is Linux")
def test_viewer_without_display_is_a_clear_error(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    from ds2f_opt import cli

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli.main(["live"]) == cli.EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--headless" in err[0]
    assert cli.main(["live", "--headless"]) == cli.EXIT_BAD_INPUT  # needs --frames
    assert "--frames" in capsys.readouterr().err


def _clamped(n: int = 8):
    from ds2f_opt.sim import CableSim, Load, SceneSpec

    loads = [Load(piece=n // 2, force=(0.0, 0.3, -0.2))]
    return CableSim(SceneSpec(kind="clamped", n_pieces=n), loads=loads)


def test_advance_applies_the_loads_in_every_step_even_when_cleared() -> None:
    """The passive viewer's sync() zeroes xfrc_applied: the loads must be written again in
    every step, at the points where the pieces are then (as CableSim.step does)."""
    ref, sim = _clamped(), _clamped()
    calls = []
    for _ in range(5):
        ref.step(10)
        sim.data.xfrc_applied[:] = 0.0  # what viewer.sync() does between batches
        live.advance(sim, 10, perturb=lambda: calls.append(1))
    np.testing.assert_array_equal(sim.data.qpos, ref.data.qpos)
    assert sim.steps_taken == ref.steps_taken == 50
    assert len(calls) == 50  # the mouse perturbation, too, is re-applied in every step
    assert np.abs(sim.data.xfrc_applied).max() > 0.1


class _FakeViewer:
    """mujoco.viewer's passive handle as far as run_viewer uses it; sync() clears
    xfrc_applied and applies the (empty) mouse perturbation, like the real one."""

    def __init__(self, model, data, batches: int) -> None:
        import mujoco

        self.model, self.data, self.left = model, data, batches
        self.perturb = mujoco.MjvPerturb()
        self.user_scn = mujoco.MjvScene(model, maxgeom=100)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        return None

    def is_running(self) -> bool:
        self.left -= 1
        return self.left >= 0

    def lock(self):
        import contextlib

        return contextlib.nullcontext()

    def sync(self) -> None:
        self.data.xfrc_applied[:] = 0.0


def test_viewer_loop_keeps_its_loads_through_sync(monkeypatch: pytest.MonkeyPatch) -> None:
    import mujoco.viewer

    from ds2f_opt.sim import Load

    seen = {}

    def launch_passive(model, data):
        seen["viewer"] = _FakeViewer(model, data, batches=4)
        return seen["viewer"]

    monkeypatch.setenv("DISPLAY", ":99")  # the display check passes; no window is opened
    monkeypatch.setattr(mujoco.viewer, "launch_passive", launch_passive)
    loads = [Load(piece=4, force=(0.0, 0.3, -0.2))]
    live.run_viewer(n_pieces=8, every=10, loads=loads, realtime=False)
    ref = _clamped()
    ref.step(40)
    np.testing.assert_array_equal(seen["viewer"].data.qpos, ref.data.qpos)
    assert seen["viewer"].user_scn.ngeom > 0  # arrows drawn


_NO_OSMESA = not ctypes.util.find_library("OSMesa")


@pytest.mark.parametrize(
    "backend",
    [
        pytest.param(
            "osmesa", marks=pytest.mark.skipif(not _NO_OSMESA, reason="OSMesa is installed")
        ),
        "glfw",
    ],
)
def test_unusable_gl_backend_is_one_line_and_exit_2(tmp_path: Path, backend: str) -> None:
    exe = Path(sys.executable).with_name("ds2f-opt")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "ds2f_opt.cli"]
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = backend
    r = subprocess.run(
        [*cmd, "live", "--headless", "--steps", "2", "--frames", str(tmp_path / "f"),
         "--pieces", "8"],
        capture_output=True, text=True, timeout=300, env=env,
    )  # fmt: skip
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2, r.stderr
    assert len(lines) == 1 and lines[0].startswith("ds2f-opt: error:"), r.stderr
    assert f"MUJOCO_GL={backend}" in lines[0] and "egl" in lines[0]
    assert not (tmp_path / "f").exists()
