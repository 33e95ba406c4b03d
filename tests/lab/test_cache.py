"""Source fingerprints that key the cache: the estimator modules, missing names skipped."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from ds2f_opt.lab.cache import ESTIMATOR_SOURCES, estimator_fingerprint, fingerprint
from ds2f_opt.lab.paths import PACKAGE_DIR


def test_estimator_sources_cover_every_module_the_methods_load():
    code = (
        "import sys, json, ds2f_opt as ds; ds.methods(); "
        "print(json.dumps({m: sys.modules[m].__file__ for m in sys.modules "
        "if m.startswith('ds2f_opt.')}))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = json.loads(out.stdout.strip().splitlines()[-1])
    assert "ds2f_opt.solvers.fit" in loaded
    for name, file in loaded.items():
        path = Path(file).resolve().relative_to(PACKAGE_DIR)
        covered = any(str(path) == src or path.parts[0] == src for src in ESTIMATOR_SOURCES)
        assert covered, f"{name} ({path}) is not fingerprinted"
    assert not any(name.startswith(("lab", "study", "cli")) for name in ESTIMATOR_SOURCES)
    assert all((PACKAGE_DIR / n).exists() for n in ESTIMATOR_SOURCES)


def test_fingerprint_skips_missing_names_and_follows_content(tmp_path: Path):
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "b.py").write_text("y = 2\n")
    base = fingerprint(["a.py", "pkg"], root=tmp_path)
    assert fingerprint(["a.py", "no_such.py", "pkg", "gone"], root=tmp_path) == base
    (tmp_path / "pkg" / "b.py").write_text("y = 3\n")
    assert fingerprint(["a.py", "pkg"], root=tmp_path) != base
    assert len(estimator_fingerprint()) == 16
