"""Small dense linear algebra as compiled kernels (:mod:`ds2f_opt._jit`).

Systems of a few unknowns solved many times per estimate (the convex clean-up's runs, the
forward model's Schur complement) cost more in LAPACK's call overhead than in arithmetic; this
is their one solver.
"""

from __future__ import annotations

from ._jit import kernel
from .rod import FloatArray

__all__ = ["solve_small"]


@kernel
def solve_small(m: FloatArray, x: FloatArray, p: int) -> bool:
    """Solve ``m y = x`` (``p × p``, the leading block of ``m``) in place: ``x`` becomes
    ``y`` and ``m`` its elimination.  Gaussian elimination with partial pivoting (backward
    stable, as LAPACK's gesv); ``False`` (``x`` undefined) for an exactly zero pivot."""
    for col in range(p):
        piv = col
        for r in range(col + 1, p):
            if abs(m[r, col]) > abs(m[piv, col]):
                piv = r
        if m[piv, col] == 0.0:
            return False
        if piv != col:
            for k in range(col, p):
                m[col, k], m[piv, k] = m[piv, k], m[col, k]
            x[col], x[piv] = x[piv], x[col]
        for r in range(col + 1, p):
            fac = m[r, col] / m[col, col]
            for k in range(col, p):
                m[r, k] -= fac * m[col, k]
            x[r] -= fac * x[col]
    for i in range(p - 1, -1, -1):
        s = x[i]
        for k in range(i + 1, p):
            s -= m[i, k] * x[k]
        x[i] = s / m[i, i]
    return True
