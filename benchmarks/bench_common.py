"""What the benchmark scripts share (imported as a sibling module when a script is run)."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

import numpy as np

import ds2f_opt as ds


def worst_load_error(
    est: ds.Estimate, pieces: list[int], forces: np.ndarray, *, require_success: bool = False
) -> float:
    """Largest relative force error over the loads on ``pieces`` (N, shape (k, 3)).

    ``inf`` when a load is missed, when any external section is spurious, or, with
    ``require_success``, when the estimate is not a success.
    """
    ext = est.external_contacts
    if (require_success and not est.success) or len(ext) != len(pieces):
        return float("inf")
    worst = 0.0
    for p, f in zip(pieces, forces, strict=True):
        hit = [c for c in ext if c.first_piece <= p <= c.last_piece]
        if len(hit) != 1:
            return float("inf")
        worst = max(worst, float(np.linalg.norm(hit[0].force - f) / np.linalg.norm(f)))
    return worst


def cold_and_warm(script: str, cwd: str) -> dict[str, list[str]]:
    """The printed words of ``python -c script`` in two new processes sharing one kernel cache:
    first with the cache empty (the first use after an install), then filled."""
    out: dict[str, list[str]] = {}
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache}
        for label in ("empty", "filled"):
            out[label] = subprocess.run(
                [sys.executable, "-c", script],
                cwd=cwd,
                env=env,
                check=True,
                capture_output=True,
                text=True,
            ).stdout.split()
    return out
