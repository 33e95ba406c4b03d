"""The documentation's examples run as written.

Every ```python block of README.md and docs/*.md runs, in order, in one namespace per file, in
an empty temporary folder (blocks marked ```text are reference listings, not run).  The shell
session of docs/cli.md runs line by line (``$ ds2f-opt ...``) with the exit codes it shows.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.M | re.S)


def blocks(path: Path, language: str) -> list[str]:
    return [body for lang, body in FENCE.findall(path.read_text()) if lang == language]


PYTHON_DOCS = [p for p in DOCS if blocks(p, "python")]


@pytest.mark.parametrize("path", PYTHON_DOCS, ids=[p.name for p in PYTHON_DOCS])
def test_python_blocks_run(path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("matplotlib")
    monkeypatch.chdir(tmp_path)
    namespace: dict = {"__name__": "__docs__"}
    for k, code in enumerate(blocks(path, "python")):
        try:
            exec(compile(code, f"{path.name}[block {k}]", "exec"), namespace)
        except Exception as exc:  # pragma: no cover - the message is the point
            raise AssertionError(f"{path.name}, python block {k} failed: {exc!r}") from exc


def session(path: Path) -> list[tuple[str, int | None]]:
    """``(command, expected exit code or None)`` of the ``$`` lines of a path's console blocks."""
    out: list[tuple[str, int | None]] = []
    for body in blocks(path, "console"):
        lines = body.splitlines()
        for k, line in enumerate(lines):
            if not line.startswith("$ ") or line.startswith("$ echo $?"):
                continue
            expected = None
            if k + 2 < len(lines) and lines[k + 1].startswith(("ds2f-opt: error", "$ echo $?")):
                follow = lines[k + 1 :]
                idx = next(i for i, s in enumerate(follow) if s.startswith("$ echo $?"))
                expected = int(follow[idx + 1])
            out.append((line[2:], expected))
    return out


@pytest.mark.slow
def test_cli_session_runs(tmp_path: Path) -> None:
    pytest.importorskip("mujoco")
    commands = session(ROOT / "docs" / "cli.md")
    assert len(commands) >= 4
    env = {**os.environ, "MPLBACKEND": "Agg"}
    exe = Path(sys.executable).with_name("ds2f-opt")
    for command, expected in commands:
        argv = shlex.split(command)
        assert argv[0] == "ds2f-opt", command
        done = subprocess.run(
            [str(exe), *argv[1:]], cwd=tmp_path, env=env, capture_output=True, text=True
        )
        if expected is None:
            assert done.returncode in (0, 1), f"{command}: {done.stderr}"
        else:
            assert done.returncode == expected, f"{command}: {done.stderr}"
