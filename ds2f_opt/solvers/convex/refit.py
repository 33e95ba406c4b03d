"""Unpenalised refits of the convex method on a fixed support.

The support (a mask of disturbed pieces) splits the rod into undisturbed runs; each has one
folded force ``G`` for all its pieces, with rows ``[t^i]_× G = b^i`` (:mod:`.system`; a run
containing piece 0 has ``G = -W`` and one containing piece ``n-1`` has ``G = 0``), so the
lasso's shrinkage is gone:

- :class:`RunFitter`: independent least squares per run (prefix sums of the normal
  equations: the clean-up scores many supports, all of a move's candidates in one compiled
  call, :meth:`RunFitter.scores`), optionally with one twist moment correction per run;
- :func:`twist_refit`: positions only, all runs jointly with the twist angle ``ψ_j`` of every
  joint and the couple slacks of the disturbed pieces (Gauss-Newton on the model's couples,
  :func:`ds2f_opt.solvers.twist.joint_terms`, or one linear step).

Masks as bytes (``mask.tobytes()``: 1 disturbed, 0 undisturbed) let regular expressions find
their runs (:data:`UNDISTURBED_RUN`, :data:`DISTURBED_RUN`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..._jit import kernel
from ...linalg import solve_small
from ...rod import FloatArray
from ...so3 import cross
from .system import System

__all__ = [
    "DENSE_COLUMNS",
    "DISTURBED_RUN",
    "SHORT_RUN",
    "TWIST_ITERATIONS",
    "UNDISTURBED_RUN",
    "RunFitter",
    "TwistFit",
    "merge_short_runs",
    "twist_refit",
    "undisturbed_runs",
]

#: Runs of a support mask as bytes, and an interior undisturbed run of one piece (what
#: :func:`merge_short_runs` removes).
UNDISTURBED_RUN = re.compile(b"\x00+")
DISTURBED_RUN = re.compile(b"\x01+")
SHORT_RUN = b"\x01\x00\x01"
#: Gauss-Newton iterations of the exact twist refit.
TWIST_ITERATIONS = 8
#: The joint refit's Gauss-Newton step (:func:`_twist_step`) assembles and solves its
#: matrix (3n rows, about n columns) dense up to this many columns, else sparse (SuperLU):
#: dense takes ~0.1 ms a step at n = 32 against ~1 ms, but grows as n³ (260 ms a step at
#: n = 1500 against 8 ms sparse; about equal at n = 200).
DENSE_COLUMNS = 250


def undisturbed_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """The maximal runs of undisturbed pieces of a support ``mask`` ((n,) bool) as inclusive
    ``(first, last)`` pairs (:func:`ds2f_opt.sections.runs_from_mask` of ``~mask``)."""
    key = np.ascontiguousarray(mask, dtype=bool).tobytes()
    return [(m.start(), m.end() - 1) for m in UNDISTURBED_RUN.finditer(key)]


def merge_short_runs(mask: np.ndarray, min_run: int = 2) -> np.ndarray:
    """Interior undisturbed runs shorter than ``min_run`` join the disturbed pieces around them
    (one piece does not determine its force: ``[e]_×`` has rank 2)."""
    out = np.array(mask, dtype=bool)
    n = out.size
    for run in UNDISTURBED_RUN.finditer(out.tobytes()):
        k, l = run.start(), run.end() - 1
        if k > 0 and l < n - 1 and l - k + 1 < min_run:
            out[k : l + 1] = True
    return out


class RunFitter:
    """Unpenalised least-squares force of undisturbed runs.

    A run ``k .. l`` has one ``G`` for all its pieces (rows ``[t^i]_× G = b^i``); a run
    containing piece 0 has ``G = -W`` and one containing piece ``n-1`` has ``G = 0``.  With
    ``twist_dir`` (n, 3), an interior run also has one correction of its twist moment along
    those row directions (the clean-up's runs of a positions-only problem: the twist of the
    refit it starts from was fitted on another support).

    Parameters
    ----------
    sys : System
    b : ndarray, shape (n, 3)
        The rows' right-hand sides (N).
    twist_dir : ndarray, shape (n, 3), optional
    """

    def __init__(self, sys: System, b: FloatArray, twist_dir: FloatArray | None = None) -> None:
        self.sys = sys
        self.b = b
        self.p = 3 if twist_dir is None else 4
        self._twist = sys.twist_dir if twist_dir is None else twist_dir
        self._blocks: FloatArray | None = None
        # Prefix sums of the normal equations (AᵀA, Aᵀb, bᵀb): a run's fit in O(1) (the
        # clean-up tries many).
        self._ata, self._atb, self._bb = _normal_prefix(sys.skew_t, self._twist, b, self.p)

    @property
    def blocks(self) -> FloatArray:
        """The rows' matrices ``[t^i]_×`` (and the twist column), shape (n, 3, p)."""
        if self._blocks is None:
            blocks = self.sys.skew_t
            if self.p == 4:
                blocks = np.concatenate([blocks, self._twist[:, :, None]], axis=2)
            self._blocks = blocks
        return self._blocks

    def scores(self, masks: Sequence[bytes]) -> tuple[list[float], list[int], list[int]]:
        """``(rss, rows, free parameters)`` of the undisturbed runs of each support mask
        (``mask.tobytes()`` of (n,) bool: 1 disturbed), summed per mask (N², counts).

        All masks in one compiled call: each run's normal equations by
        :func:`~ds2f_opt.linalg.solve_small`, its rss as in :meth:`fit`.  A mask with a
        singular normal matrix (an exactly zero pivot) is scored run by run by :meth:`fit`
        instead.
        """
        n = self.sys.n
        arr = np.frombuffer(b"".join(masks), dtype=np.uint8).reshape(len(masks), n)
        rss, rows, npar, ok = _run_scores(arr, self._ata, self._atb, self._bb, self.sys.W, self.p)
        rss_l: list[float] = rss.tolist()
        singular = [] if ok.all() else np.flatnonzero(~ok).tolist()
        for c in singular:  # a singular run: every run of that mask by fit()
            total = 0.0
            for run in UNDISTURBED_RUN.finditer(masks[c]):
                total += self.fit(run.start(), run.end() - 1)[1]
            rss_l[c] = total
        return rss_l, rows.tolist(), npar.tolist()

    def fit(self, k: int, l: int) -> tuple[FloatArray, float, int]:
        """``(G, rss, free parameters)`` of run ``k .. l`` (N, N², count), from the normal
        equations (the residual to ~1e-16 of ``Σ|b|²``, far below the noise floor; LAPACK's
        solve, and the orthogonal one for a singular matrix)."""
        n = self.sys.n
        if k == 0 and l == n - 1:
            return np.zeros(3), math.inf, 0
        ata = self._ata[l + 1] - self._ata[k]
        atb = self._atb[l + 1] - self._atb[k]
        bb = float(self._bb[l + 1] - self._bb[k])
        npar = 0
        x = np.zeros(self.p)
        if k == 0:
            x[:3] = -self.sys.W
        elif l < n - 1:
            npar = self.p
            try:
                x = np.linalg.solve(ata, atb)
            except np.linalg.LinAlgError:
                x = self.exact(k, l)
        rss = bb - 2.0 * float(x @ atb) + float(x @ ata @ x)
        return x[:3], max(rss, 0.0), npar

    def exact(self, k: int, l: int) -> FloatArray:
        """``[G, ...]`` of run ``k .. l`` by an orthogonal least-squares solve (the final
        forces: no squared condition number)."""
        n = self.sys.n
        x = np.zeros(self.p)
        if k == 0:
            x[:3] = -self.sys.W
        elif l < n - 1:
            a = self.blocks[k : l + 1].reshape(-1, self.p)
            x = np.linalg.lstsq(a, self.b[k : l + 1].ravel(), rcond=None)[0]
        return x


@kernel
def _dot(a: FloatArray, b: FloatArray, p: int) -> float:
    """``a · b`` of the leading ``p`` entries."""
    s = 0.0
    for i in range(p):
        s += a[i] * b[i]
    return s


@kernel
def _quad(m: FloatArray, x: FloatArray, p: int) -> float:
    """``(x m) x`` of the leading ``p × p`` block."""
    s = 0.0
    for j in range(p):
        v = 0.0
        for i in range(p):
            v += x[i] * m[i, j]
        s += v * x[j]
    return s


@kernel
def _normal_prefix(
    skew_t: FloatArray, twist: FloatArray, b: FloatArray, p: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Prefix sums over the pieces of ``AᵀA`` (n+1, p, p), ``Aᵀb`` (n+1, p) and ``bᵀb``
    (n+1,) of the rows ``A_i = [[t^i]_×, twist_i]`` (the twist column when ``p == 4``)."""
    n = b.shape[0]
    ata = np.zeros((n + 1, p, p))
    atb = np.zeros((n + 1, p))
    bb = np.zeros(n + 1)
    blk = np.empty((3, p))
    for i in range(n):
        for a in range(3):
            for c in range(3):
                blk[a, c] = skew_t[i, a, c]
            if p == 4:
                blk[a, 3] = twist[i, a]
        for c in range(p):
            for d in range(p):
                s = 0.0
                for a in range(3):
                    s += blk[a, c] * blk[a, d]
                ata[i + 1, c, d] = ata[i, c, d] + s
            s = 0.0
            for a in range(3):
                s += blk[a, c] * b[i, a]
            atb[i + 1, c] = atb[i, c] + s
        s = 0.0
        for a in range(3):
            s += b[i, a] * b[i, a]
        bb[i + 1] = bb[i] + s
    return ata, atb, bb


@kernel
def _run_scores(
    masks: np.ndarray, ata: FloatArray, atb: FloatArray, bb: FloatArray, w: FloatArray, p: int
) -> tuple[FloatArray, np.ndarray, np.ndarray, np.ndarray]:
    """:meth:`RunFitter.scores` of the masks (m, n) (uint8, 1 disturbed) from the prefix
    sums: rss (m,), rows (m,), free parameters (m,) and whether every run's normal matrix
    was regular (m,) (else that mask's rss is not final)."""
    m, n = masks.shape
    rss = np.zeros(m)
    rows = np.zeros(m, dtype=np.int64)
    npar = np.zeros(m, dtype=np.int64)
    ok = np.ones(m, dtype=np.bool_)
    mat = np.empty((p, p))
    atb_r = np.empty(p)
    x = np.empty(p)
    for c in range(m):
        total = 0.0
        i = 0
        while i < n:
            if masks[c, i] != 0:
                i += 1
                continue
            k = i
            while i < n and masks[c, i] == 0:
                i += 1
            l = i - 1
            rows[c] += l - k + 1
            if k == 0 and l == n - 1:
                total += math.inf
                continue
            for a in range(p):
                for d in range(p):
                    mat[a, d] = ata[l + 1, a, d] - ata[k, a, d]
                atb_r[a] = atb[l + 1, a] - atb[k, a]
                x[a] = 0.0
            bb_r = bb[l + 1] - bb[k]
            if k == 0:
                x[0], x[1], x[2] = -w[0], -w[1], -w[2]
            elif l < n - 1:
                npar[c] += p
                for a in range(p):
                    x[a] = atb_r[a]
                lu = mat.copy()
                if not solve_small(lu, x, p):
                    ok[c] = False
                    continue
            r = bb_r - 2.0 * _dot(x, atb_r, p) + _quad(mat, x, p)
            if r < 0.0:
                r = 0.0
            total += r
        rss[c] = total
    return rss, rows, npar, ok


@dataclass(frozen=True)
class TwistFit:
    """Joint refit with the twist: run forces (N), angles (rad, (n-1,)), couples (N·m, (n, 3)),
    the rows' right-hand sides (N, (n, 3)), Gauss-Newton iterations and convergence."""

    forces: list[FloatArray]
    angles: FloatArray
    couples: FloatArray
    b: FloatArray
    iterations: int
    converged: bool


@dataclass(frozen=True)
class _TwistColumns:
    """The columns of the joint refit on one support: ``G`` of each interior run (``None``
    for the runs with a boundary value), then ``s_j = k_j δψ_j / ℓ̄`` (N) from ``off_s``, then
    the slacks; the triplets of the support-fixed entries and, for the twist columns, their
    rows and columns (values per iteration), and their flat indices in the dense matrix."""

    runs: list[tuple[int, int]]
    g_cols: list[int | None]
    fixed_rows: FloatArray
    off_s: int
    ncol: int
    rows_all: np.ndarray
    cols_all: np.ndarray
    static: FloatArray
    flat_index: np.ndarray


def _slack_bases(sys: System, mask: np.ndarray) -> list[tuple[int, FloatArray]]:
    """``(piece, basis (3, m))`` of the couple slack of every disturbed piece: all three
    components on ``axial`` pieces, else the two normal to the tangent."""
    pieces = np.flatnonzero(mask)
    t = sys.t[pieces]
    # The normal pair of every disturbed piece at once (np.cross costs ~15 µs a call).
    n1 = cross(t, np.eye(3)[np.argmin(np.abs(t), axis=1)])
    n1 /= np.linalg.norm(n1, axis=1, keepdims=True)
    normal = np.stack([n1, cross(t, n1)], axis=2)
    eye = np.eye(3)
    return [(int(i), eye if sys.axial[i] else normal[k]) for k, i in enumerate(pieces.tolist())]


#: Row and column offsets of the entries of a (3, m) slack basis in row-major order.
_BASIS_INDEX = {m: (np.repeat(np.arange(3), m), np.tile(np.arange(m), 3)) for m in (2, 3)}


def _twist_columns(sys: System, mask: np.ndarray) -> _TwistColumns:
    """The column layout and support-fixed entries of :func:`twist_refit`."""
    n = sys.n
    runs = undisturbed_runs(mask)
    col = 0
    g_cols: list[int | None] = []
    fixed_rows = np.zeros((n, 3))
    sk = sys.skew_t
    run_of = np.full(n, -1)
    for r, (k, l) in enumerate(runs):
        run_of[k : l + 1] = r
        if k == 0 and l < n - 1:
            fixed_rows[k : l + 1] = sk[k : l + 1] @ -sys.W
            g_cols.append(None)
        elif l == n - 1:
            g_cols.append(None)
        else:
            g_cols.append(col)
            col += 3
    off_s = col
    col += n - 1
    slack = _slack_bases(sys, mask)
    off_u = col
    col += sum(bs.shape[1] for _, bs in slack)
    # Static entries: G blocks of the interior runs' pieces and the slack bases.
    rr, cc, vv = [], [], []
    pieces = np.flatnonzero(run_of >= 0)
    gcol = np.array([-1 if g_cols[r] is None else g_cols[r] for r in run_of[pieces]])
    pieces, gcol = pieces[gcol >= 0], gcol[gcol >= 0]
    ia, ib = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
    rr.append((3 * pieces[:, None, None] + ia[None]).ravel())
    cc.append((gcol[:, None, None] + ib[None]).ravel())
    vv.append(sk[pieces].ravel())
    c0 = off_u
    for i, basis in slack:
        m = basis.shape[1]
        ia, ib = _BASIS_INDEX[m]  # the entries of basis.ravel()
        rr.append(3 * i + ia)
        cc.append(c0 + ib)
        vv.append(basis.ravel())
        c0 += m
    # Twist columns: joint j on the rows of pieces j-1 and j.
    jj = np.arange(1, n)
    a3 = np.arange(3)
    tw_rows = np.concatenate([(3 * (jj - 1))[:, None] + a3, (3 * jj)[:, None] + a3]).ravel()
    tw_cols = np.concatenate([np.repeat(off_s + jj - 1, 3), np.repeat(off_s + jj - 1, 3)])
    rows_all = np.concatenate([*rr, tw_rows])
    cols_all = np.concatenate([*cc, tw_cols])
    return _TwistColumns(
        runs=runs,
        g_cols=g_cols,
        fixed_rows=fixed_rows,
        off_s=off_s,
        ncol=col,
        rows_all=rows_all,
        cols_all=cols_all,
        static=np.concatenate(vv),
        flat_index=rows_all * col + cols_all,
    )


def _model_couples(sys: System, psi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The model's couples (N·m, (n, 3)) at the twist angles ``psi`` and their derivatives
    ``dP``, ``dQ`` (N·m/rad, (n-1, 3)) (:func:`ds2f_opt.solvers.twist.joint_terms`)."""
    from ...elastic import joint_terms

    jm = sys.jm
    assert jm is not None
    p_, q_, dp, dq = joint_terms(jm, np.arange(1, sys.n), psi)
    c = jm.base.copy()
    c[:-1] += p_
    c[1:] += q_
    return c, dp, dq


def _twist_step(
    sys: System,
    lay: _TwistColumns,
    b: FloatArray,
    dp: FloatArray,
    dq: FloatArray,
    scale_prev: FloatArray,
) -> FloatArray:
    """The least-squares solution (N; twist columns ``s_j``) of the linearised rows ``b``
    (``dp``, ``dq`` the couples' ψ-derivatives, ``δψ_j = scale_prev_j s_j``)."""
    n, ell, nc = sys.n, sys.ell, lay.ncol
    tw_vals = np.concatenate(
        [
            dp * (scale_prev / ell[:-1])[:, None],
            dq * (scale_prev / ell[1:])[:, None],
        ]
    ).ravel()
    vals = np.concatenate([lay.static, tw_vals])
    y = (b - lay.fixed_rows).ravel()
    # Normal equations on unit columns with a 1e-14 ridge (joints inside disturbed sections
    # that take axial couples are undetermined: they get no step).
    if nc <= DENSE_COLUMNS:
        am = np.bincount(lay.flat_index, weights=vals, minlength=3 * n * nc).reshape(3 * n, nc)
        norms = np.sqrt(np.einsum("ij,ij->j", am, am))
        norms[norms == 0] = 1.0
        an = am / norms
        h = an.T @ an
        h[np.diag_indices(nc)] += 1e-14
        return np.asarray(np.linalg.solve(h, an.T @ y) / norms)
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    sa = sp.csr_matrix((vals, (lay.rows_all, lay.cols_all)), shape=(3 * n, nc))
    norms = np.sqrt(np.asarray(sa.multiply(sa).sum(axis=0)).ravel())
    norms[norms == 0] = 1.0
    sn = sa @ sp.diags(1.0 / norms)
    sh = (sn.T @ sn).tocsc() + sp.identity(nc, format="csc") * 1e-14
    return np.asarray(spla.spsolve(sh, sn.T @ y) / norms)


def _run_forces(sys: System, lay: _TwistColumns, x: FloatArray) -> list[FloatArray]:
    """The force of every run from the refit's solution ``x`` (boundary values: ``-W``, 0)."""
    forces = []
    for r, (k, _) in enumerate(lay.runs):
        gc = lay.g_cols[r]
        if gc is not None:
            forces.append(x[gc : gc + 3].copy())
        elif k == 0:
            forces.append(-sys.W.copy())
        else:
            forces.append(np.zeros(3))
    return forces


def twist_refit(sys: System, mask: np.ndarray, psi0: FloatArray, exact: bool) -> TwistFit:
    """Least squares on a support with the twist angle of every joint (positions only).

    Unknowns: ``G`` of every interior run, the twist angle ``ψ_j`` of every joint, and the
    couple slack of every disturbed piece (tangential component only on ``axial`` pieces).
    Rows: all pieces.  ``exact``: Gauss-Newton on ``ψ`` with the model's couples
    (:func:`ds2f_opt.solvers.twist.joint_terms`, at most :data:`TWIST_ITERATIONS` steps,
    converged when no angle moves by 1e-12 rad), else one linear step from ``psi0``.

    Parameters
    ----------
    sys : System
        A positions-only system (its joint model ``sys.jm``).
    mask : ndarray of bool, shape (n,)
        The disturbed pieces.
    psi0 : ndarray, shape (n-1,)
        Starting twist angles (rad).
    exact : bool

    Returns
    -------
    TwistFit
    """
    jm = sys.jm
    assert jm is not None
    lay = _twist_columns(sys, mask)
    gravity_term, ell = jm.gravity_term, sys.ell
    scale_prev = sys.ellbar / jm.stiffness  # δψ_j = s_j ℓ̄ / k_j
    psi = np.array(psi0, dtype=np.float64)
    converged = not exact
    iterations = 0
    for iterations in range(1, (TWIST_ITERATIONS if exact else 1) + 1):  # noqa: B007
        c, dp, dq = _model_couples(sys, psi)
        b = -(c + gravity_term) / ell[:, None]
        x = _twist_step(sys, lay, b, dp, dq, scale_prev)
        dpsi = x[lay.off_s : lay.off_s + sys.n - 1] * scale_prev
        psi = psi + dpsi
        if exact and float(np.abs(dpsi).max(initial=0.0)) < 1e-12:
            converged = True
            break
    forces = _run_forces(sys, lay, x)
    if exact:
        couples = _model_couples(sys, psi)[0]
    else:
        # Linearised couples about psi0.
        couples = c.copy()
        couples[:-1] += dp * dpsi[:, None]
        couples[1:] += dq * dpsi[:, None]
    b = -(couples + gravity_term) / ell[:, None]
    return TwistFit(forces, psi, couples, b, iterations, converged)
