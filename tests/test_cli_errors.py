"""Bad usage and bad input: exit code 2 and one clear line on stderr, no traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ds2f_opt import cli, io

MATERIAL = ["--bend-stiffness", "2e-3", "--twist-stiffness", "1.3e-3"]


def _arc_mm(n: int = 20) -> np.ndarray:
    t = np.linspace(0.0, 2.0, n)
    return np.c_[200 * np.sin(t), np.zeros(n), 200 * (1 - np.cos(t))]


def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def _good_csv(tmp_path: Path) -> Path:
    return io.save_points(tmp_path / "good.csv", _arc_mm())


def _check_one_line(capsys: pytest.CaptureFixture[str], code: int, fragment: str) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == cli.EXIT_BAD_INPUT, err
    assert len(lines) == 1, err
    assert lines[0].startswith("ds2f-opt: error:"), err
    assert "Traceback" not in err
    assert fragment in lines[0], err
    return lines[0]


@pytest.mark.parametrize(
    ("content", "fragment"),
    [
        ("x,y\n0,0\n1,0\n2,1\n3,1\n", "expected 3 columns"),
        ("0,0,0\n1,0,0\nnan,0,0\n3,0,1\n4,1,1\n", "NaN"),
        ("0,0,0\n1,0,0\n", "too few points"),
        ("0,0,0\n1,0,0\n1,0,0\n2,0,1\n3,1,1\n", "duplicated"),
        ("0,0,0\n1e6,0,0\n2e6,0,1\n3e6,1,1\n", "absurd"),
        ("0,0,0\n1,0,abc\n", "non-numeric"),
        ("", "no data rows"),
    ],
)
def test_bad_point_files(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, fragment: str
) -> None:
    # --order given: the rows are trusted as the wire's order, so they must be a valid list
    # (--order auto would merge a repeated row while ordering the points).
    path = _write(tmp_path / "p.csv", content)
    code = cli.main(["estimate", str(path), "--units", "mm", "--order", "given", *MATERIAL])
    _check_one_line(capsys, code, fragment)


def test_missing_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["estimate", str(tmp_path / "nope.csv"), *MATERIAL])
    _check_one_line(capsys, code, "no such file")


def test_wrong_unit_flag(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["estimate", str(_good_csv(tmp_path)), "--units", "inch", *MATERIAL])
    _check_one_line(capsys, code, "--units")


def test_mm_file_read_as_metres_is_absurd(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = io.save_points(tmp_path / "big.csv", _arc_mm() * 2.0)  # 0.4 m radius, in mm
    code = cli.main(["estimate", str(path), *MATERIAL])
    _check_one_line(capsys, code, "--units mm")


@pytest.mark.parametrize(
    ("flags", "fragment"),
    [
        (["--bend-stiffness", "-1", "--twist-stiffness", "1e-3"], "bend_stiffness"),
        (["--bend-stiffness", "1e-3", "--twist-stiffness", "-2"], "twist_stiffness"),
        (["--radius", "-0.003", "--youngs-modulus", "5e7", "--shear-modulus", "2e7"], "radius"),
        (["--bend-stiffness", "nan"], "finite"),
        ([], "no material"),
        (["--bend-stiffness", "1e-3", "--radius", "0.003"], "not both"),
    ],
)
def test_bad_material(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], fragment: str
) -> None:
    code = cli.main(["estimate", str(_good_csv(tmp_path)), "--units", "mm", *flags])
    _check_one_line(capsys, code, fragment)


@pytest.mark.parametrize(
    ("flags", "fragment"),
    [
        (["--method", "magic"], "--method"),
        (["--clamps", "99"], "outside"),
        (["--clamps", "first"], "'ends'"),
        (["--pieces", "0"], "--pieces"),
        (["--pieces", "2"], "n_pieces"),
        (["--noise", "-1"], "noise"),
        (["--gravity", "0", "0"], "--gravity"),
        (["--plot", "out.jpg"], ".png"),
        (["--option", "tol"], "KEY=VALUE"),
        (["--smooth", "gcv"], "--smooth"),
    ],
)
def test_bad_estimator_flags(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], fragment: str
) -> None:
    code = cli.main(["estimate", str(_good_csv(tmp_path)), "--units", "mm", *MATERIAL, *flags])
    _check_one_line(capsys, code, fragment)


def test_bad_simulate_flags(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    for flags, fragment in [
        (["--force", "40", "0", "0", "1"], "PIECE"),
        (["--force", "1.5", "0", "0", "1"], "PIECE"),
        (["--scene", "loose"], "--scene"),
        (["--out", str(tmp_path / "gt.csv")], ".npz"),
        (["--noise", "-0.1"], "noise"),
        (["--fraction", "2"], "fraction"),
    ]:
        code = cli.main(["simulate", *flags])
        _check_one_line(capsys, code, fragment)


def test_no_command_and_unknown_command(capsys: pytest.CaptureFixture[str]) -> None:
    _check_one_line(capsys, cli.main([]), "COMMAND")
    _check_one_line(capsys, cli.main(["frobnicate"]), "invalid choice")


def test_help_exits_zero(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["--help"]) == 0
    assert "estimate" in capsys.readouterr().out
    assert cli.main(["estimate", "--help"]) == 0
    assert "--bend-stiffness" in capsys.readouterr().out


def test_subprocess_bad_input_one_line(tmp_path: Path) -> None:
    """The installed entry point behaves the same as main() (exit 2, one line, no traceback)."""
    bad = _write(tmp_path / "p.csv", "0,0,0\n1,0,0\n")
    exe = Path(sys.executable).with_name("ds2f-opt")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "ds2f_opt.cli"]
    r = subprocess.run(
        [*cmd, "estimate", str(bad), *MATERIAL], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "too few points" in lines[0], r.stderr
    assert r.stdout == ""


@pytest.mark.parametrize("suffix", [".npy", ".npz", ".csv", ".json"])
def test_garbage_files(tmp_path: Path, capsys: pytest.CaptureFixture[str], suffix: str) -> None:
    path = tmp_path / f"garbage{suffix}"
    path.write_bytes(np.random.default_rng(0).bytes(300))
    code = cli.main(["estimate", str(path), *MATERIAL])
    _check_one_line(capsys, code, "cannot read")
