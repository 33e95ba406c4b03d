"""The study cache: equilibria and estimates, keyed by content and by source fingerprints.

Each scenario's equilibrium is a ``GroundTruth`` ``.npz`` under ``equilibria/``, keyed by a hash
of the scenario and of the simulator's source; each estimate a JSON record under
``estimates/SCENARIO/``, keyed by the evaluation and a hash of the estimator source.  Editing
an estimator re-runs its estimates, editing the simulator re-simulates; an interrupted study
resumes from what is cached.  Files are written atomically (temporary file, then rename), so
that parallel workers sharing a cache never read half a file.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from .paths import PACKAGE_DIR

if TYPE_CHECKING:  # pragma: no cover
    from .design import Scenario

__all__ = [
    "ESTIMATOR_SOURCES",
    "SIM_SOURCES",
    "estimate_path",
    "estimator_fingerprint",
    "fingerprint",
    "ground_truth",
    "read_record",
    "sim_fingerprint",
    "write_record",
]

#: Source of the estimators (files or folders of ds2f_opt): a change invalidates cached
#: estimates.  Names that do not exist (yet) are skipped.
ESTIMATOR_SOURCES = (
    "estimate.py",
    "stream.py",
    "registry.py",
    "problem.py",
    "mechanics.py",
    "elastic.py",
    "statics.py",
    "identification.py",
    "so3.py",
    "linalg.py",
    "sections.py",
    "rod.py",
    "results.py",
    "io.py",
    "_jit.py",
    "version.py",
    "solvers",
)
#: Source of the simulator: a change invalidates cached equilibria.
SIM_SOURCES = ("sim",)


def fingerprint(names: Iterable[str], root: Path = PACKAGE_DIR) -> str:
    """Hash of the ``.py`` files named (files or folders under ``root``); missing names skipped."""
    h = hashlib.sha256()
    for name in names:
        p = root / name
        files = sorted(p.rglob("*.py")) if p.is_dir() else ([p] if p.is_file() else [])
        for f in files:
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def estimator_fingerprint() -> str:
    """Hash of the estimator source (keys cached estimates)."""
    return fingerprint(ESTIMATOR_SOURCES)


def sim_fingerprint() -> str:
    """Hash of the simulator source (keys cached equilibria)."""
    return fingerprint(SIM_SOURCES)


def _atomic_save_gt(gt: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    gt.save(tmp)
    os.replace(tmp, path)


def ground_truth(scenario: Scenario, cache_dir: Path | None, sim_fp: str) -> tuple[Any, bool]:
    """The scenario's equilibrium from the cache, else simulated (and cached).

    Returns
    -------
    gt : ds2f_opt.sim.GroundTruth
    cached : bool
        Whether it came from the cache.
    """
    from ..sim import GroundTruth, simulate

    path = None
    if cache_dir is not None:
        path = cache_dir / "equilibria" / f"{scenario.key(sim_fp)}.npz"
        if path.is_file():
            with contextlib.suppress(Exception):
                return GroundTruth.load(path), True
    gt = simulate(scenario.sim_spec(), scenario.sim_loads())
    if path is not None:
        _atomic_save_gt(gt, path)
    return gt, False


def estimate_path(cache_dir: Path, scenario_key: str, eval_key: str, est_fp: str) -> Path:
    """Where the estimate record of one evaluation of one scenario is cached."""
    return cache_dir / "estimates" / scenario_key / f"{eval_key}-{est_fp}.json"


def read_record(path: Path) -> dict[str, Any] | None:
    """A cached estimate record, or None (missing or unreadable)."""
    if not path.is_file():
        return None
    try:
        rec: dict[str, Any] = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return rec


def write_record(path: Path, record: Mapping[str, Any]) -> None:
    """Write an estimate record atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(record))
    os.replace(tmp, path)
