"""Source fingerprints that key the cache: the estimator modules, missing names skipped."""

from __future__ import annotations

from pathlib import Path

from ds2f_opt.lab.cache import ESTIMATOR_SOURCES, estimator_fingerprint, fingerprint
from ds2f_opt.lab.paths import PACKAGE_DIR


def test_estimator_sources_name_the_estimator_modules():
    for name in ("estimate.py", "problem.py", "mechanics.py", "rod.py", "solvers", "forward.py"):
        assert name in ESTIMATOR_SOURCES
    for coming in ("registry.py", "statics.py", "so3.py", "sections.py", "smoothing.py"):
        assert coming in ESTIMATOR_SOURCES
    assert not any(name.startswith(("lab", "study", "cli")) for name in ESTIMATOR_SOURCES)
    # every file the estimators import from (the solvers' forward model too) is hashed
    assert all((PACKAGE_DIR / n).exists() for n in ("estimate.py", "forward.py", "solvers"))


def test_fingerprint_skips_missing_names_and_follows_content(tmp_path: Path):
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "b.py").write_text("y = 2\n")
    base = fingerprint(["a.py", "pkg"], root=tmp_path)
    assert fingerprint(["a.py", "no_such.py", "pkg", "gone"], root=tmp_path) == base
    (tmp_path / "pkg" / "b.py").write_text("y = 3\n")
    assert fingerprint(["a.py", "pkg"], root=tmp_path) != base
    assert len(estimator_fingerprint()) == 16
