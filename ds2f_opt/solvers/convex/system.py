"""The data of the convex program for one rod: its balance rows and their structure.

The balance of piece ``i`` (DESIGN.md §4, the paper's torque balance) with the force at the
piece's centre and row-normalised by ``ℓ_i``::

    r_i = [ e^i × (G^{i-1} + G^i)/2 + s_i - g^i ] / ℓ_i = M_i z - beta_i          (N)

over the unknowns ``z = [G^0 .. G^{n-2}, U]`` (N; ``U_i = s_i / ℓ_i`` the couple slacks),
with ``G^{-1} = -W`` before the first node and ``G^{n-1} = 0`` beyond the last
(:func:`~ds2f_opt.mechanics.boundary_forces`) and ``g^i`` the folded right-hand side
(:func:`~ds2f_opt.mechanics.folded_rhs`).  ``M`` has a fixed sparsity pattern for given ``n``
(:func:`m_pattern`); a rod only refills its values.  Positions only, the couples are the
elastic model's at given joint twist angles ``ψ`` (:mod:`ds2f_opt.solvers.twist`), and the
rows also carry the direction in which one twist moment correction of a run moves them.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from ..._jit import kernel, readonly
from ...problem import Problem
from ...rod import FloatArray
from ...so3 import skew

if TYPE_CHECKING:
    from ..twist import JointModel

__all__ = ["Structure", "System", "axial_pieces", "m_pattern"]

#: What fixes the program's sparsity pattern: ``n`` and the pieces whose couple slack has no
#: component along the tangent.
Structure = tuple[int, tuple[int, ...]]


def axial_pieces(problem: Problem, mode: str) -> np.ndarray:
    """Pieces whose couple slack may have a component along the tangent, (n,) bool.

    ``mode``: ``"any"`` (every piece), ``"clamps"`` (the pieces of ``problem.clamps``) or
    ``"auto"`` (``"clamps"`` for positions-only input with known clamps, else ``"any"``).
    """
    n = problem.n
    if mode == "auto":
        mode = "clamps" if problem.twist == "solve" and problem.clamps else "any"
    if mode == "any":
        return np.ones(n, dtype=bool)
    out = np.zeros(n, dtype=bool)
    out[list(problem.clamps)] = True
    return out


@dataclass(frozen=True, eq=False)
class System:
    """The rows of the program for one rod.

    Attributes
    ----------
    n : int
        Pieces.
    t : ndarray, shape (n, 3)
        Unit tangents.
    ell : ndarray, shape (n,)
        Piece lengths (m); ``ellbar`` their mean.
    b : ndarray, shape (n, 3)
        ``g^i / ℓ_i`` (N).
    W : ndarray, shape (3,)
        Total weight (N).
    beta : ndarray, shape (n, 3)
        The constant part of the rows: ``b`` minus the ``G^{-1} = -W`` term of row 0 (N).
    twist_dir : ndarray, shape (n, 3)
        Positions only: the change of row ``i`` per unit change ``T`` (N) of the scaled twist
        moment ``τ / ℓ̄`` of the run containing piece ``i`` (the linearisation of the couples
        about ``psi0``); zero with frames or torques given.
    axial : ndarray of bool, shape (n,)
        Pieces whose slack may have a tangential component (:func:`axial_pieces`).
    force_scale : float
        ``max(max_i |b_i|, |W|)`` (N): the program is solved in these units.
    jm : JointModel or None
        Positions only: the joint model of the twist solve.
    psi0 : ndarray, shape (n-1,)
        Twist angles (rad) the couples are taken at (zeros when not positions only).
    couples0 : ndarray, shape (n, 3)
        The couples of the rows (N·m); ``rhs`` their folded right-hand sides ``g^i`` (N·m).
    positions_only : bool
    """

    n: int
    t: FloatArray
    ell: FloatArray
    ellbar: float
    b: FloatArray
    W: FloatArray
    beta: FloatArray
    twist_dir: FloatArray
    axial: np.ndarray
    force_scale: float
    jm: JointModel | None = None
    psi0: Any = None
    couples0: Any = None
    positions_only: bool = False
    rhs: Any = None

    @classmethod
    def from_problem(
        cls, problem: Problem, axial_mode: str = "auto", psi0: FloatArray | None = None
    ) -> System:
        """The system of ``problem``; positions only, with the couples at the joint twist
        angles ``psi0`` (rad, (n-1,); default zero)."""
        from ...elastic import joint_terms
        from ..twist import joint_model

        rod = problem.rod
        n = rod.n
        t = rod.tangents
        ell = rod.lengths
        ellbar = float(ell.mean())
        couples0 = problem.couples
        positions_only = problem.twist == "solve"
        a_next = np.zeros_like(t)
        a_prev = np.zeros_like(t)
        jm = None
        psi = np.zeros(max(n - 1, 0))
        if positions_only:
            jm = joint_model(problem)
            if psi0 is not None:
                psi = np.asarray(psi0, dtype=np.float64)
            p_, q_, dp, dq = joint_terms(jm, np.arange(1, n), psi)
            couples0 = jm.base.copy()
            couples0[:-1] += p_
            couples0[1:] += q_
            k = jm.stiffness[:, None]
            # Row i moves by a_next_i T_{i+1} - a_prev_i T_i with the joint moments T_j.
            a_next[:-1] = ellbar * dp / k / ell[:-1, None]
            a_prev[1:] = -ellbar * dq / k / ell[1:, None]
        rhs = problem.rhs_for(couples0)
        b, beta, big_w, scale, skew_t = _rows(
            rhs, readonly(ell), readonly(t), readonly(problem.weights)
        )
        if scale <= 0:
            scale = float(problem.material.bend_stiffness / ellbar**2 * 1e-12)
        out = cls(
            n=n,
            t=t,
            ell=ell,
            ellbar=ellbar,
            b=b,
            W=big_w,
            beta=beta,
            twist_dir=a_next - a_prev,
            axial=axial_pieces(problem, axial_mode),
            force_scale=scale,
            jm=jm,
            psi0=psi,
            couples0=couples0,
            positions_only=positions_only,
            rhs=rhs,
        )
        skew_t.setflags(write=False)
        out.__dict__["skew_t"] = skew_t  # the cached property, from the same kernel
        return out

    @property
    def nz(self) -> int:
        """Number of unknowns ``[G (3(n-1)), U (3n)]``."""
        return 3 * (self.n - 1) + 3 * self.n

    @functools.cached_property
    def structure(self) -> Structure:
        """What fixes the sparsity pattern: ``n`` and the non-axial pieces (computed once per
        system)."""
        return self.n, tuple(int(i) for i in np.flatnonzero(~self.axial))

    def unit(self) -> System:
        """The system divided by its force scale.

        The program is homogeneous of degree one in ``b, W, λ, μ``; in these units the
        solver's tolerances do not depend on the problem's units (loads of 1e-9 N and of
        1e9 N are solved alike).
        """
        s = self.force_scale
        values = self.__dict__
        # The fields and the cached terms of the tangents alone (the same), without the
        # frozen dataclass's __init__ (one object.__setattr__ per field); no other state.
        out = object.__new__(System)
        out.__dict__.update(
            {k: values[k] for k in _FIELDS},
            **{k: values[k] for k in _TANGENT_TERMS if k in values},
            b=self.b / s,
            W=self.W / s,
            beta=self.beta / s,
            force_scale=1.0,
        )
        return out

    @functools.cached_property
    def skew_t(self) -> FloatArray:
        """``[t^i]_×`` of every piece, shape (n, 3, 3), read-only (computed once per system,
        by :meth:`from_problem` with the rows: the program, the noise rule and the refits use
        it)."""
        out = skew(self.t)
        out.setflags(write=False)
        return out


#: The fields of a :class:`System`, and its cached properties that depend on its tangents
#: and structure only (:meth:`System.unit` keeps them).
_FIELDS = tuple(f.name for f in dataclasses.fields(System))
_TANGENT_TERMS = ("structure", "skew_t")


@functools.lru_cache(maxsize=32)
def m_pattern(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns and value sources of the entries of ``M`` (3n × nz, module docstring).

    The value of entry ``k`` is ``flat[src[k]]`` with ``flat = [skew(t)/2 (9n), 1]``
    (:attr:`System.skew_t`; 1 the ``U`` identity); the arrays are read-only (cached per
    ``n``).
    """
    rows, cols, src = [], [], []
    ii, aa, bb = np.meshgrid(np.arange(n), np.arange(3), np.arange(3), indexing="ij")
    # G^{i-1} (i >= 1) and G^i (i <= n-2), each with [t^i]_× / 2 (no diagonal: zero).
    for shift, sel in ((-1, (ii >= 1) & (aa != bb)), (0, (ii <= n - 2) & (aa != bb))):
        i, a, b = ii[sel], aa[sel], bb[sel]
        rows.append(3 * i + a)
        cols.append(3 * (i + shift) + b)
        src.append(9 * i + 3 * a + b)
    off_u = 3 * (n - 1)
    i3 = np.arange(3 * n)
    rows.append(i3)
    cols.append(off_u + i3)
    src.append(np.full(3 * n, 9 * n))
    out = tuple(np.concatenate(x).astype(np.int64) for x in (rows, cols, src))
    for arr in out:
        arr.setflags(write=False)
    return out  # type: ignore[return-value]


@kernel
def _rows(
    rhs: FloatArray, ell: FloatArray, t: FloatArray, weights: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, float, FloatArray]:
    """The rows' ``b = g / ℓ`` and ``beta`` (N, (n, 3) each), the total weight ``W`` (N,
    (3,)), the force scale ``max(max_i |b_i|, |W|)`` (NaN when a ``|b_i|`` is) and the
    tangents' ``[t^i]_×`` ((n, 3, 3), :func:`ds2f_opt.so3.skew`) of
    :meth:`System.from_problem`."""
    n = rhs.shape[0]
    b = np.empty((n, 3))
    sk = np.zeros((n, 3, 3))
    for i in range(n):
        sk[i, 0, 1], sk[i, 0, 2] = -t[i, 2], t[i, 1]
        sk[i, 1, 0], sk[i, 1, 2] = t[i, 2], -t[i, 0]
        sk[i, 2, 0], sk[i, 2, 1] = -t[i, 1], t[i, 0]
    w = np.zeros(3)
    b_max = 0.0
    for i in range(n):
        for a in range(3):
            b[i, a] = rhs[i, a] / ell[i]
            w[a] += weights[i, a]
        nb = math.sqrt(b[i, 0] * b[i, 0] + b[i, 1] * b[i, 1] + b[i, 2] * b[i, 2])
        if math.isnan(nb) or math.isnan(b_max):
            b_max = math.nan
        elif nb > b_max:
            b_max = nb
    beta = b.copy()
    # beta_0 = b_0 - ½ t^0 × (-W): the G^{-1} = -W term of row 0.
    m0, m1, m2 = -w[0], -w[1], -w[2]
    beta[0, 0] -= 0.5 * (t[0, 1] * m2 - t[0, 2] * m1)
    beta[0, 1] -= 0.5 * (t[0, 2] * m0 - t[0, 0] * m2)
    beta[0, 2] -= 0.5 * (t[0, 0] * m1 - t[0, 1] * m0)
    w_norm = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    return b, beta, w, w_norm if w_norm > b_max else b_max, sk
