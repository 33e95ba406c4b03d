"""The command line end to end: simulate -> points in mm -> estimate, JSON, sequences, plots."""

from __future__ import annotations

import io as pyio
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ds2f_opt import cli
from ds2f_opt import io as dio

pytest.importorskip("mujoco")

FORCE = (0.0, 0.5, -0.3)
SIGMA = 5e-4  # m, node noise of the written points


def _run(argv: list[str]) -> tuple[int, str]:
    buf = pyio.StringIO()
    code = cli.main(argv, stdout=buf)
    return code, buf.getvalue()


def _command() -> list[str]:
    exe = Path(sys.executable).with_name("ds2f-opt")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "ds2f_opt.cli"]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """``ds2f-opt simulate --noise 0.0005`` once, as a subprocess: the ground truth, exact
    points in mm (written here from the truth) and the noisy points in mm it wrote."""
    d = tmp_path_factory.mktemp("sim")
    gt, pts, noisy = d / "gt.npz", d / "pts.csv", d / "noisy.csv"
    r = subprocess.run(
        [*_command(), "simulate", "--force", "15", *map(str, FORCE), "--out", str(gt),
         "--points", str(noisy), "--units", "mm", "--noise", str(SIGMA), "--tol", "1e-6"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "converged" in r.stdout and "estimate with:" in r.stdout
    from ds2f_opt.sim import GroundTruth

    dio.save_points(pts, GroundTruth.load(gt).nodes, units="mm")
    return gt, pts, noisy


def _contact_near(est: dict, piece: int) -> dict:
    ext = [c for c in est["contacts"] if not c["clamp"]]
    near = [c for c in ext if c["first_piece"] - 1 <= piece <= c["last_piece"] + 1]
    assert near, est["contacts"]
    return max(near, key=lambda c: c["magnitude"])


def test_simulate_writes_truth_and_noisy_points_in_mm(simulated: tuple[Path, Path, Path]) -> None:
    gt, _, noisy = simulated
    from ds2f_opt.sim import GroundTruth

    truth = GroundTruth.load(gt)
    np.testing.assert_allclose(truth.load_forces[0], FORCE)
    pts = dio.load_points(noisy, units="mm")
    err = pts - truth.nodes
    # Clamp pieces' nodes exact (known poses); the other 29 nodes carry σ = 0.5 mm noise: the
    # sample std of 87 normal values is within 25% of σ with probability > 0.99.
    np.testing.assert_allclose(err[[0, 1, 31, 32]], 0.0, atol=1e-15)
    assert float(np.std(err[2:31])) == pytest.approx(SIGMA, rel=0.25)


def test_noisy_points_in_mm_recover_the_force_with_fit(
    simulated: tuple[Path, Path, Path],
) -> None:
    """The acceptance run: simulate -> noisy points in mm -> estimate recovers the force."""
    gt, _, noisy = simulated
    code, out = _run(
        ["estimate", str(noisy), "--units", "mm", "--truth", str(gt), "--method", "fit",
         "--noise", str(SIGMA), "--json"]
    )  # fmt: skip
    assert code == 0, out
    c = _contact_near(json.loads(out), 15)
    rel = np.linalg.norm(np.subtract(c["force"], FORCE)) / np.linalg.norm(FORCE)
    # Measured 8.5% at σ = 0.5 mm (DESIGN.md section 7: 4-8% for the fit at 0.5-1 mm).
    assert rel < 0.25


def test_estimate_recovers_the_simulated_force(simulated: tuple[Path, Path, Path]) -> None:
    gt, pts, _ = simulated
    code, out = _run(["estimate", str(pts), "--units", "mm", "--truth", str(gt), "--json"])
    assert code == 0, out
    est = json.loads(out)
    assert est["success"]
    c = _contact_near(est, 15)
    # Exact shape, positions only with the twist solved: the force to 1e-6 N.
    np.testing.assert_allclose(c["force"], FORCE, atol=1e-6)
    clamps = [c for c in est["contacts"] if c["clamp"]]
    assert [c["first_piece"] for c in clamps] == [0, 31]


def test_explicit_material_flags_match_truth(simulated: tuple[Path, Path, Path]) -> None:
    gt, pts, _ = simulated
    from ds2f_opt.sim import GroundTruth

    m = GroundTruth.load(gt).material
    code, out = _run(
        ["estimate", str(pts), "--units", "mm", "--json", "--clamps", "ends",
         "--bend-stiffness", repr(m.bend_stiffness), "--twist-stiffness", repr(m.twist_stiffness),
         "--mass-per-length", repr(m.mass_per_length)]
    )  # fmt: skip
    assert code == 0
    np.testing.assert_allclose(_contact_near(json.loads(out), 15)["force"], FORCE, atol=1e-6)


def test_table_output_compares_with_truth(simulated: tuple[Path, Path, Path]) -> None:
    gt, pts, _ = simulated
    code, out = _run(["estimate", str(pts), "--units", "mm", "--truth", str(gt)])
    assert code == 0
    assert "success yes" in out
    assert "true loads:" in out and "error 0.00%" in out


def test_resample_and_smooth_pipeline_runs(simulated: tuple[Path, Path, Path]) -> None:
    gt, _, noisy = simulated
    code, out = _run(
        ["estimate", str(noisy), "--units", "mm", "--truth", str(gt), "--pieces", "24",
         "--smooth", "bending", "--noise", str(SIGMA), "--json"]
    )  # fmt: skip
    assert code in (0, 1)
    est = json.loads(out)
    assert len(est["disturbed"]) == 24  # resampled
    # The truth's clamps (0 and 31 of 32) mapped onto the resampled rod: pieces 0 and 23.
    for c in est["contacts"]:
        if c["clamp"]:
            assert {0, 23} & set(range(c["first_piece"], c["last_piece"] + 1)), c


@pytest.mark.parametrize("method", ["svd", "convex", "fit"])
def test_noise_and_smoothing_go_to_the_method_unchanged(
    simulated: tuple[Path, Path, Path], monkeypatch: pytest.MonkeyPatch, method: str
) -> None:
    """The CLI encodes no method rule: the raw nodes, σ and --smooth reach every method as
    given, and the method decides (svd and convex smooth noisy nodes themselves)."""
    gt, _, noisy = simulated
    seen: dict = {}
    real = cli.estimate

    def spy(rod, material, **kw):  # type: ignore[no-untyped-def]
        seen.update(kw)
        return real(rod, material, **kw)

    monkeypatch.setattr(cli, "estimate", spy)
    code, out = _run(
        ["estimate", str(noisy), "--units", "mm", "--truth", str(gt), "--method", method,
         "--noise", str(SIGMA), "--json"]
    )  # fmt: skip
    assert code in (0, 1)
    assert seen["method"] == method and seen["noise"] == SIGMA and "smooth" not in seen
    if method != "fit":
        assert json.loads(out)["diagnostics"]["smooth"] == "bending"
    seen.clear()
    code, out = _run(
        ["estimate", str(noisy), "--units", "mm", "--truth", str(gt), "--method", method,
         "--noise", str(SIGMA), "--smooth", "none", "--json"]
    )  # fmt: skip
    assert seen["smooth"] == "none" and seen["noise"] == SIGMA
    assert "smooth" not in json.loads(out)["diagnostics"] or method == "fit"


def test_sequence_json_lines_and_plot(tmp_path: Path, simulated: tuple[Path, Path, Path]) -> None:
    gt, pts, _ = simulated
    nodes = dio.load_points(pts, units="mm")
    shift = np.array([0.0, 0.0, 0.01])
    seq = dio.save_points(tmp_path / "seq.npy", np.stack([nodes, nodes + shift, nodes]))
    out_file, png = tmp_path / "est.jsonl", tmp_path / "last.png"
    code, _ = _run(
        ["estimate", str(seq), "--truth", str(gt), "--output", str(out_file), "--plot", str(png),
         "--quiet"]
    )  # fmt: skip
    assert code == 0
    lines = out_file.read_text().splitlines()
    assert len(lines) == 3
    frames = [json.loads(line) for line in lines]
    assert [f["frame"] for f in frames] == [0, 1, 2]
    # A rigid translation changes nothing: the same force in every frame.
    for f in frames:
        np.testing.assert_allclose(_contact_near(f, 15)["force"], FORCE, atol=1e-6)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_sequence_fuse_averages_static_frames(
    tmp_path: Path, simulated: tuple[Path, Path, Path]
) -> None:
    """--fuse: frames of a static wire are averaged (diagnostics fused_frames), a moved wire
    restarts the window; the per-frame JSON lines stay."""
    gt, pts, _ = simulated
    rng = np.random.default_rng(0)
    exact = dio.load_points(pts, units="mm")
    frames = [exact + rng.normal(0.0, SIGMA, exact.shape) for _ in range(3)]
    frames.append(exact + np.array([0.0, 0.0, 0.01]))  # the wire moved by 10 mm
    seq = dio.save_points(tmp_path / "seq.npy", np.stack(frames))
    out_file = tmp_path / "fused.jsonl"
    code, _ = _run(
        ["estimate", str(seq), "--truth", str(gt), "--output", str(out_file), "--quiet",
         "--noise", str(SIGMA), "--fuse"]
    )  # fmt: skip
    assert code in (0, 1)
    lines = [json.loads(line) for line in out_file.read_text().splitlines()]
    assert [f["frame"] for f in lines] == [0, 1, 2, 3]
    assert [f["diagnostics"]["fused_frames"] for f in lines] == [1, 2, 3, 1]
    assert lines[2]["diagnostics"]["fused_noise"] == pytest.approx(SIGMA / np.sqrt(3), rel=0.01)


def test_unobservable_straight_wire_exits_1(tmp_path: Path) -> None:
    line = np.c_[np.linspace(0.0, 0.5, 33), np.zeros(33), np.zeros(33)]
    path = dio.save_points(tmp_path / "line.csv", line)
    code, out = _run(
        ["estimate", str(path), "--bend-stiffness", "2e-3", "--twist-stiffness", "1e-3",
         "--mass-per-length", "0.05", "--twist", "zero"]
    )  # fmt: skip
    # A straight wire does not determine the forces (the paper's non-parallel assumption):
    # the estimate is not successful (status unobservable or no undisturbed section).
    assert code == cli.EXIT_NOT_SUCCESSFUL
    assert "success NO" in out


def test_subprocess_estimate(simulated: tuple[Path, Path, Path]) -> None:
    """A new user's second command, through the installed entry point."""
    gt, pts, _ = simulated
    r = subprocess.run(
        [*_command(), "estimate", str(pts), "--units", "mm", "--truth", str(gt), "--json"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    np.testing.assert_allclose(_contact_near(json.loads(r.stdout), 15)["force"], FORCE, atol=1e-6)


def test_simulate_in_process_unloaded_wire(tmp_path: Path) -> None:
    """``main(["simulate", ...])`` in-process: an unloaded wire settles and is written."""
    gt = tmp_path / "free.npz"
    code, out = _run(["simulate", "--pieces", "8", "--out", str(gt), "--tol", "1e-5"])
    assert code == 0, out
    from ds2f_opt.sim import GroundTruth

    truth = GroundTruth.load(gt)
    assert truth.nodes.shape == (9, 3) and truth.load_forces.shape == (0, 3)
