"""Without the optional dependencies: the estimators work, the rest fails naming its extra.

A child process blocks the optional modules (``sys.modules[name] = None`` makes ``import name``
fail as if it were not installed), so this runs in the normal, fully installed test venv.
tests/test_packaging.py checks the same with a real wheel in a fresh venv (slow).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from ds2f_opt.extras import EXTRAS, MissingExtraError, as_missing_extra, require

ROOT = Path(__file__).resolve().parents[1]
SHAPE = ROOT / "tests" / "data" / "mujoco" / "dangling_2_between_clamps.npz"

_CHILD = r"""
import json, sys
for m in {blocked!r}:
    sys.modules[m] = None
import numpy as np
import ds2f_opt as ds
from ds2f_opt import cli, io, lab, live, metrics, plot
from ds2f_opt.lab import config, experiment, figures, reports, runner
from ds2f_opt.sim import GroundTruth

gt = GroundTruth.load({shape!r})
est = ds.estimate(gt.rod(frames=True), gt.material, method="svd", gravity=gt.gravity,
                  clamps=tuple(int(c) for c in gt.clamp_pieces))
found = sorted((c.force.tolist() for c in est.external_contacts), key=lambda f: f[0])
codes = {{}}
for name, argv in {commands!r}.items():
    codes[name] = cli.main(argv)
imported = sorted(m for m in sys.modules if m.split(".")[0] in {blocked!r} and sys.modules[m])
print(json.dumps({{"success": est.success, "found": found, "codes": codes, "imported": imported}}))
"""


def test_estimators_work_and_commands_name_their_extra_without_optional_modules(tmp_path):
    points = tmp_path / "points.csv"
    seq = tmp_path / "seq.npy"
    commands = {
        "simulate": ["simulate", "--out", str(tmp_path / "gt.npz")],
        "demo": ["demo", "--out", str(tmp_path / "demo.png")],
        "experiment": ["experiment", "p1", "--quick", "--out", str(tmp_path / "p1")],
        "live": ["live", "--headless", "--frames", str(tmp_path / "frames")],
        "plot": ["estimate", str(points), "--truth", str(SHAPE), "--plot", str(tmp_path / "a.png")],
        # a sequence without tqdm: estimated frame by frame, without a progress bar
        "sequence": ["estimate", str(seq), "--truth", str(SHAPE), "--quiet", "-o", "/dev/null"],
        "list": ["experiment", "--list"],
    }
    import numpy as np

    from ds2f_opt import io
    from ds2f_opt.sim import GroundTruth

    nodes = GroundTruth.load(SHAPE).nodes
    io.save_points(points, nodes)
    np.save(seq, np.stack([nodes, nodes]))
    code = _CHILD.format(blocked=tuple(EXTRAS), shape=str(SHAPE), commands=commands)
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    truth = sorted(GroundTruth.load(SHAPE).load_forces.tolist(), key=lambda f: f[0])
    assert out["success"]
    np.testing.assert_allclose(out["found"], truth, atol=1e-6)
    assert out["imported"] == []  # none of the optional modules was imported after all
    codes = out["codes"]
    assert codes == {k: (0 if k in ("sequence", "list") else 2) for k in commands}, r.stderr
    errors = [line for line in r.stderr.splitlines() if line.startswith("ds2f-opt: error:")]
    # one line per failing command, each naming the extra to install
    assert len(errors) == 5, r.stderr
    assert sum("pip install 'ds2f-opt[sim]'" in e for e in errors) == 4
    assert sum("pip install 'ds2f-opt[lab]'" in e for e in errors) == 1  # matplotlib for --plot


def test_require_names_the_extra(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    with pytest.raises(MissingExtraError, match=r"pip install 'ds2f-opt\[sim\]'"):
        require("mujoco")
    assert require("json") is json
    with pytest.raises(ModuleNotFoundError):  # not an optional module: the plain error
        require("no_such_module_xyz")
    assert as_missing_extra(ModuleNotFoundError("x", name="no_such_module_xyz")) is None
    err = as_missing_extra(ModuleNotFoundError("x", name="matplotlib.pyplot"))
    assert err is not None and "ds2f-opt[lab]" in str(err)
