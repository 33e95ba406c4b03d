"""The noise rule of the convex method: the rows' noise level σ and the penalty weights.

The rows ``r_i`` (:mod:`.system`) have a per-component noise ``σ`` (N):

- from the data (always): ``σ_d = 1.5 ×`` the lower quartile of the least-squares residuals
  of all three-piece windows (one ``G`` each, and one twist moment positions only), divided
  by the same quartile of ``χ²``; when the 10th percentile is below 0.3 of it (most windows
  disturbed) the 10th percentile is used;
- ``torque_noise=σ_c`` (couple noise, N·m): ``σ = σ_c / ℓ̄`` instead;
- ``noise=σ_x`` (node noise, m) floors ``σ_d`` at the couple noise the bending smoother
  leaves: raw nodes have ``σ_c = EI √6 σ_x / ℓ̄²``, smoothed ones
  ``0.05 σ_c sqrt(0.064 ℓ̄ / σ_x)``, so ``σ = max(σ_d, 0.05 σ_c / ℓ̄ sqrt(0.064 ℓ̄ / σ_x))``
  (the rule is made for nodes smoothed with the raw ``σ_x`` given);
- floored at ``10⁻⁶ F`` (``F`` the force scale: noise-free input).

Then ``λ = α 2σ√n`` and ``μ = α 2σ(√3 + √(2 ln n))``: at a jump the fused lasso's dual
variable is a cumulative sum of ``2 r_i``, a random walk of size ``2σ√n`` under pure noise, and
``μ`` is the same bound for the three components of one piece (the largest of ``n``).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from ..._jit import kernel
from ...linalg import solve_small
from ...problem import Problem
from ...rod import FloatArray
from .system import System

__all__ = [
    "MAX_DATA_SIGMA",
    "SIGMA_FLOOR",
    "SMOOTHED_FRACTION",
    "SMOOTHED_REF",
    "chi2_ppf",
    "noise_level",
    "penalties",
    "percentiles",
    "window_sigma",
]

#: Noise floor: a fraction of the force scale (noise-free input).  It keeps the penalty well
#: above the solvers' absolute tolerances (the program is solved in units of the force scale).
SIGMA_FLOOR = 1e-6
#: Fewer windows than this: no noise estimate from the data (the floor applies).
MIN_NOISE_WINDOWS = 10
#: A noise level estimated from the data above this fraction of the force scale: the data are
#: too noisy for the balance equations and the estimate is flagged "inaccurate".
MAX_DATA_SIGMA = 0.2
#: When the low percentile of the window residuals is below this fraction of the
#: ``WINDOW_PERCENTILE`` one, most windows are disturbed: the low percentile is used.
CONTAMINATION_RATIO = 0.3
LOW_PERCENTILE = 10.0
#: Percentile of the window residuals used to estimate the noise, and the factor from window
#: residuals to run residuals (windows absorb part of a smoothing residual that runs do not).
WINDOW_PERCENTILE = 25.0
WINDOW_FACTOR = 1.5
#: The couple noise the bending smoother leaves, as a fraction of the raw couple noise at node
#: noise ``SMOOTHED_REF`` piece lengths, scaling as sqrt(σ_x).
SMOOTHED_FRACTION = 0.05
SMOOTHED_REF = 0.064


def window_sigma(sys: System) -> float:
    """Row noise σ (N) from the least-squares residuals of all three-piece windows.

    Each window has one ``G`` (and, positions only, one twist moment along
    ``sys.twist_dir``): the ``WINDOW_PERCENTILE`` percentile of the window residual sums of
    squares divided by the same percentile of ``χ²`` with ``9 - p`` degrees of freedom, times
    ``WINDOW_FACTOR``.  Windows that straddle a contact (large residuals) do not move a low
    percentile; when the ``LOW_PERCENTILE`` estimate is far below it (most windows
    disturbed), that one is used.
    """
    p = 4 if sys.positions_only else 3
    rss = _window_rss(sys.skew_t, sys.twist_dir, sys.b, p)
    q, q_low = percentiles(rss, (WINDOW_PERCENTILE, LOW_PERCENTILE))
    sigma = math.sqrt(max(float(q), 0.0) / chi2_ppf(WINDOW_PERCENTILE / 100.0, 9 - p))
    low = math.sqrt(max(float(q_low), 0.0) / chi2_ppf(LOW_PERCENTILE / 100.0, 9 - p))
    if low < CONTAMINATION_RATIO * sigma:
        sigma = low
    return WINDOW_FACTOR * sigma


@kernel
def _window_rss(skew_t: FloatArray, twist: FloatArray, b: FloatArray, p: int) -> FloatArray:
    """Least-squares residual sums of squares (N², (n-2,)) of the three-piece windows of the
    rows ``A_i = [[t^i]_×, twist_i]`` (the twist column when ``p == 4``), ``b`` (n, 3).

    The windows' normal equations with a relative ridge of 1e-12 of their trace (straight
    windows are singular along the tangent; the ridge leaves their residual unchanged to
    ~1e-12), solved by :func:`~ds2f_opt.linalg.solve_small`; the residual from the rows themselves.
    """
    n = b.shape[0]
    ata = np.zeros((n, p, p))
    atb = np.zeros((n, p))
    blocks = np.zeros((n, 3, p))
    for i in range(n):
        for a in range(3):
            for c in range(3):
                blocks[i, a, c] = skew_t[i, a, c]
            if p == 4:
                blocks[i, a, 3] = twist[i, a]
        for c in range(p):
            for d in range(p):
                s = 0.0
                for a in range(3):
                    s += blocks[i, a, c] * blocks[i, a, d]
                ata[i, c, d] = s
            s = 0.0
            for a in range(3):
                s += blocks[i, a, c] * b[i, a]
            atb[i, c] = s
    rss = np.zeros(n - 2)
    m = np.empty((p, p))
    x = np.empty(p)
    for w in range(n - 2):
        for c in range(p):
            for d in range(p):
                m[c, d] = ata[w, c, d] + ata[w + 1, c, d] + ata[w + 2, c, d]
            x[c] = atb[w, c] + atb[w + 1, c] + atb[w + 2, c]
        tr = 0.0
        for c in range(p):
            tr += m[c, c]
        for c in range(p):
            m[c, c] += 1e-12 * tr
            m[c, c] += 1e-300
        solve_small(m, x, p)
        total = 0.0
        for k in range(3):
            j = w + k
            s = 0.0
            for a in range(3):
                r = -b[j, a]
                v = 0.0
                for c in range(p):
                    v += blocks[j, a, c] * x[c]
                r += v
                s += r * r
            total += s
        rss[w] = total
    return rss


def percentiles(values: FloatArray, qs: tuple[float, ...]) -> list[float]:
    """``np.percentile(values, qs)`` (linear method, the same arithmetic) for a few
    percentiles of a 1-D array, without numpy's general machinery (~40 µs a call)."""
    a = np.sort(values)
    if a.size == 0 or not math.isfinite(float(a[-1])):  # empty or NaN/inf: numpy's answer
        return [float(v) for v in np.percentile(values, qs)]
    last = a.size - 1
    out = []
    for q in qs:
        virtual = last * (q / 100.0)
        prev = math.floor(virtual)
        gamma = virtual - prev
        lo, hi = float(a[min(prev, last)]), float(a[min(prev + 1, last)])
        diff = hi - lo
        out.append(hi - diff * (1.0 - gamma) if gamma >= 0.5 else lo + diff * gamma)
    return out


@functools.lru_cache(maxsize=64)
def chi2_ppf(q: float, df: int) -> float:
    """``χ²`` quantile (cached: scipy's ppf costs ~0.1 ms a call)."""
    from scipy.stats import chi2

    return float(chi2.ppf(q, df))


def noise_level(problem: Problem, sys: System, torque_noise: float | None) -> tuple[float, str]:
    """Row noise σ (N) and where it came from: ``"torque_noise"``, ``"noise"`` or ``"data"``
    (module docstring)."""
    floor = SIGMA_FLOOR * sys.force_scale
    if torque_noise is not None:
        return max(torque_noise / sys.ellbar, floor), "torque_noise"
    data = window_sigma(sys) if sys.n - 2 >= MIN_NOISE_WINDOWS else 0.0
    if problem.noise is not None:
        sigma_c = problem.material.bend_stiffness * math.sqrt(6.0) * problem.noise / sys.ellbar**2
        raw = sigma_c / sys.ellbar
        rel = problem.noise / sys.ellbar
        if rel > 0:
            smoothed = SMOOTHED_FRACTION * raw * math.sqrt(SMOOTHED_REF / rel)
            if smoothed > data:
                return max(smoothed, floor), "noise"
    return max(data, floor), "data"


def penalties(
    n: int,
    sigma: float,
    clamps: np.ndarray,
    *,
    alpha: float,
    lam: float | None,
    mu: float | None,
) -> tuple[float, float, FloatArray, FloatArray]:
    """``λ`` and ``μ`` (N) and the per-piece base weights (n,) of the jumps and slacks.

    ``λ = α 2σ√n``, ``μ = α 2σ(√3 + √(2 ln n))``; a given ``lam`` or ``mu`` overrides its
    rule, and one given alone sets the other by the same ratio.  Known clamps (``clamps``,
    (n,) bool) are unpenalised (a tiny weight keeps the epigraph variables bounded).
    """
    ratio = (math.sqrt(3.0) + math.sqrt(2.0 * math.log(n))) / math.sqrt(n)
    lam_v = alpha * 2.0 * sigma * math.sqrt(n)
    if lam is not None:
        lam_v = lam
    elif mu is not None:
        lam_v = mu / ratio
    mu_v = mu if mu is not None else lam_v * ratio
    return lam_v, mu_v, np.where(clamps, 1e-9 * lam_v, lam_v), np.where(clamps, 1e-9 * mu_v, mu_v)
