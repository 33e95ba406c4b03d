"""What the benchmark scripts share (imported as a sibling module when a script is run)."""

from __future__ import annotations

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
