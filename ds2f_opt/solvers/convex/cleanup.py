"""Greedy clean-up of the convex method's support: simpler supports while the runs still fit.

Moves (never touching a known clamp piece): drop the first or last piece of a disturbed
section; drop a whole section; carve an undisturbed stretch of >= 2 pieces out of a section
of at most :data:`MAX_CARVE` pieces; replace two sections at most :data:`MAX_MERGE_GAP` pieces
apart by one piece between them (a contact whose smoothed kink looks like two).  A move
changes the balance rows in the runs and the runs' free parameters; it is acceptable when the
rise of the residual sum of squares (:class:`~.refit.RunFitter`) stays within the
``1 - DROP_LEVEL`` quantile of ``σ² χ²`` with ``df = 3 Δrows + Δ(free parameters removed)``
degrees of freedom (a likelihood-ratio test of the nested model).  The most acceptable move
(smallest ratio to its quantile) is applied, and so on until none is acceptable.  This removes
the spread of a clamp couple over the pieces next to it (a contact 3 pieces from a clamp is
then separated), spurious pieces next to contacts, and spurious sections (DESIGN.md §5).
"""

from __future__ import annotations

import functools
import itertools
import math

import numpy as np

from ...rod import FloatArray
from .refit import DISTURBED_RUN, SHORT_RUN, RunFitter, merge_short_runs

__all__ = ["DROP_LEVEL", "MAX_CARVE", "MAX_MERGE_GAP", "chi2_quantiles", "cleanup"]

#: Likelihood-ratio test level of the clean-up (probability of dropping a real contact).
DROP_LEVEL = 1e-4
#: Longest disturbed section whose inside the clean-up tries to carve into a run, and the
#: largest gap between two sections that the clean-up tries to merge into one piece.
MAX_CARVE = 32
MAX_MERGE_GAP = 3


@functools.lru_cache(maxsize=16)
def chi2_quantiles(max_df: int, level: float) -> FloatArray:
    """The ``1 - level`` quantiles of ``χ²`` with 1 .. ``max_df`` degrees of freedom
    (read-only, cached)."""
    from scipy.stats import chi2

    out = np.asarray(chi2.ppf(1.0 - level, np.arange(1, max_df + 1)), dtype=np.float64)
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=8)
def _candidates(current: bytes, clamps: bytes) -> tuple[bytes, ...]:
    """The masks one move away from ``current`` (module docstring), without no-ops and
    masks with a one-piece interior run (:func:`~.refit.merge_short_runs`); ``clamps``: the
    known clamp pieces as a mask.  Cached (a few supports: a stream's frames meet the same
    ones, and a long rod's candidates take n bytes each)."""
    cands: list[bytes] = []
    clamp_count = [0, *itertools.accumulate(clamps)]  # clamps in [a, b]

    def clamped(a: int, b: int) -> bool:
        return clamp_count[b + 1] > clamp_count[a]

    def add(first: int, last: int, on: int = -1) -> None:
        new = bytearray(current)
        new[first : last + 1] = bytes(last - first + 1)
        if on >= 0:
            new[on] = 1
        cands.append(bytes(new))

    sections = [(m.start(), m.end() - 1) for m in DISTURBED_RUN.finditer(current)]
    for s, e in sections:
        if e > s and not clamps[s]:
            add(s, s)
        if e > s and not clamps[e]:
            add(e, e)
        if not clamped(s, e):
            add(s, e)
        for a in range(s + 1, e - 1 if e - s < MAX_CARVE else s + 1):
            for b in range(a + 1, e):
                if not clamped(a, b):
                    add(a, b)
    for (s1, e1), (s2, e2) in itertools.pairwise(sections):
        if s2 - e1 - 1 <= MAX_MERGE_GAP and not clamped(s1, e2):
            for p in range(s1, e2 + 1):
                add(s1, e2, p)
    return tuple(new for new in cands if new != current and SHORT_RUN not in new)


def cleanup(
    mask: np.ndarray, fitter: RunFitter, sigma: float, clamps: np.ndarray
) -> tuple[np.ndarray, int]:
    """The cleaned-up support (module docstring) and the number of moves applied.

    Parameters
    ----------
    mask : ndarray of bool, shape (n,)
        The disturbed pieces.
    fitter : RunFitter
        The runs' fits.
    sigma : float
        The rows' noise level (N).
    clamps : ndarray of bool, shape (n,)
        Known clamp pieces (never moved).
    """
    n = mask.size
    sigma2 = sigma**2
    quant = chi2_quantiles(3 * n + 8, DROP_LEVEL)
    mask = merge_short_runs(mask)
    # The masks are handled as bytes (b"\x01" disturbed): a candidate is a sliced copy and its
    # sections are regular-expression matches, and all of a move's candidates are scored in
    # one compiled call (RunFitter.scores), so a move costs microseconds.
    clamp_key = np.ascontiguousarray(clamps, dtype=bool).tobytes()
    quant_l: list[float] = quant.tolist()
    nq = len(quant_l)
    current = np.ascontiguousarray(mask, dtype=bool).tobytes()
    drops = 0
    while True:
        cands = _candidates(current, clamp_key)
        # The current mask and every candidate scored in one compiled call.
        rss, rows, npar = fitter.scores([current, *cands])
        cur_rss, cur_rows, cur_npar = rss[0], rows[0], npar[0]
        best: tuple[float, bytes] | None = None
        for j, new in enumerate(cands, start=1):
            df = 3 * (rows[j] - cur_rows) + (cur_npar - npar[j])
            if not math.isfinite(rss[j]) or df <= 0:
                continue
            ratio = max(rss[j] - cur_rss, 0.0) / sigma2 / quant_l[min(df, nq) - 1]
            if ratio <= 1.0 and (best is None or ratio < best[0]):
                best = (ratio, new)
        if best is None:
            return np.frombuffer(current, dtype=bool).copy(), drops
        current = best[1]
        drops += 1
