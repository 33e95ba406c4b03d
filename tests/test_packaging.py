"""The wheel as users install it: estimators only by default, the extras for the rest.

Slow: builds the wheel and installs it into fresh venvs from PyPI (network; pip's cache makes
reruns faster).  One venv without extras (no MuJoCo, matplotlib, Dask or tqdm): ``import
ds2f_opt`` and ``ds.estimate`` on a saved shape work, and ``ds2f-opt simulate`` fails with one
line naming the ``sim`` extra.  One venv with ``[all]``: ``ds2f-opt experiment p1 --quick`` in
an empty folder outside the checkout (the packaged config, output under ``./results`` by
default, no checkout paths).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
SHAPE = ROOT / "tests" / "data" / "mujoco" / "dangling_2_between_clamps.npz"


def _run(cmd: list[str], **kw) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, **kw)


def _size_mb(path: Path) -> float:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) / 1e6


def _clean_env(**extra: str) -> dict[str, str]:
    """The environment without this checkout on the path (the installed package is used)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return {**env, **extra}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> Path:
    # built from a copy of what the wheel holds: the build writes build/ and *.egg-info next to
    # the sources, and an egg-info on PYTHONPATH would look like an installed ds2f-opt to pip
    src = tmp_path_factory.mktemp("src")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    skip = shutil.ignore_patterns("__pycache__")
    shutil.copytree(ROOT / "ds2f_opt", src / "ds2f_opt", ignore=skip)
    out = tmp_path_factory.mktemp("wheel")
    r = _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(src)],
        env=_clean_env(),
        timeout=900,
    )
    assert r.returncode == 0, r.stderr
    (path,) = out.glob("ds2f_opt-*.whl")
    names = zipfile.ZipFile(path).namelist()
    studies = {Path(n).stem for n in names if n.startswith("ds2f_opt/lab/studies/")}
    assert {"p1", "p2", "multicontact", "scale"} <= studies, names
    return path


def _venv(where: Path, requirement: str) -> tuple[Path, float]:
    """A fresh venv with ``requirement`` installed; its bin directory and the install time (s)."""
    t0 = time.perf_counter()
    r = _run([sys.executable, "-m", "venv", str(where)], env=_clean_env(), timeout=300)
    assert r.returncode == 0, r.stderr
    pip = [str(where / "bin" / "python"), "-m", "pip", "install", "-q"]
    r = _run([*pip, "--disable-pip-version-check", requirement], env=_clean_env(), timeout=1800)
    assert r.returncode == 0, r.stderr
    return where / "bin", time.perf_counter() - t0


_ESTIMATE = r"""
import importlib.util, json, sys
import numpy as np
import ds2f_opt as ds
assert importlib.util.find_spec("mujoco") is None
d = np.load(sys.argv[1])
mat = ds.Material(float(d["bend_stiffness"]), float(d["twist_stiffness"]),
                  float(d["mass_per_length"]))
est = ds.estimate(ds.Rod(d["nodes"], d["frames"]), mat, method="svd", gravity=d["gravity"],
                  clamps=tuple(int(c) for c in d["clamp_pieces"]))
found = sorted((c.force.tolist() for c in est.external_contacts), key=lambda f: f[0])
true = sorted(d["load_forces"].tolist(), key=lambda f: f[0])
print(json.dumps({"success": est.success, "found": found, "true": true, "file": ds.__file__,
                  "optional": [m for m in ("mujoco", "matplotlib", "dask", "tqdm")
                               if importlib.util.find_spec(m) is not None]}))
"""


def test_wheel_without_extras_estimates_and_names_the_sim_extra(wheel: Path, tmp_path: Path):
    bin_dir, seconds = _venv(tmp_path / "venv", str(wheel))
    print(f"install without extras: {seconds:.0f} s, {_size_mb(tmp_path / 'venv'):.0f} MB")
    r = _run(
        [str(bin_dir / "python"), "-c", _ESTIMATE, str(SHAPE)],
        cwd=tmp_path,
        env=_clean_env(),
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["optional"] == [] and str(tmp_path) in out["file"]
    assert out["success"]
    for f, t in zip(out["found"], out["true"], strict=True):
        assert max(abs(a - b) for a, b in zip(f, t, strict=True)) < 1e-6
    r = _run(
        [str(bin_dir / "ds2f-opt"), "simulate", "--out", str(tmp_path / "gt.npz")],
        cwd=tmp_path,
        env=_clean_env(),
        timeout=300,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'ds2f-opt[sim]'" in lines[0], r.stderr


def test_wheel_with_all_extras_runs_a_quick_study_outside_the_checkout(wheel: Path, tmp_path: Path):
    bin_dir, seconds = _venv(tmp_path / "venv", f"{wheel}[all]")
    print(f"install with [all]: {seconds:.0f} s, {_size_mb(tmp_path / 'venv'):.0f} MB")
    work = tmp_path / "empty"
    work.mkdir()
    r = _run(
        [str(bin_dir / "ds2f-opt"), "experiment", "p1", "--quick", "--out", "p1-out"],
        cwd=work,
        env=_clean_env(DS2F_OPT_CACHE=str(tmp_path / "cache"), MPLBACKEND="Agg"),
        timeout=1800,
    )
    assert r.returncode == 0, r.stderr
    out = work / "p1-out"
    run = json.loads((out / "run.json").read_text())
    assert run["config"] == "ds2f_opt/lab/studies/p1.toml" and run["quick"]
    assert run["git_commit"] is None  # an installed package: no checkout
    assert (out / "summary.csv").is_file() and len(list(out.glob("p1_*.png"))) == 3
    assert (tmp_path / "cache" / "equilibria").is_dir()
    r = _run(
        [str(bin_dir / "ds2f-opt"), "experiment", "p1", "--update-docs"],
        cwd=work,
        env=_clean_env(DS2F_OPT_CACHE=str(tmp_path / "cache")),
        timeout=600,
    )
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "source checkout" in lines[0], r.stderr
