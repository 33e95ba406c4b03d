"""Where and how many contacts: the model search of ``method="fit"``.

Forward selection with a score (Lagrange-multiplier) test (:meth:`Fitter.scores
<ds2f_opt.solvers.fit.model.Fitter.scores>`): at the current fit the predicted drop of χ² from
a force on every candidate piece; the best local maxima of that profile above half a contact's
penalty are fitted (the start force is the linearised one, damped).  After each addition,
contacts are pruned while that lowers the criterion, re-placed where the score test puts them
given the others, and moved along the rod: with fitted fractions a contact's point is
continuous along the rod (fraction 1 on piece ``k`` is fraction 0 on piece ``k + 1``), so a
contact whose fraction ends on a bound slides on to the next piece; with a fixed fraction
neighbouring pieces are tried.  The criterion is ``BIC = χ² + penalty · K · q · ln(m)`` (``q``
parameters per contact, ``m`` residuals); ``max_contacts`` bounds ``K``, ``max_fits`` the
number of full least-squares fits, ``min_separation`` and ``max_moves`` the placements.

Pieces next to a clamp are never candidates: the force transmitted through the clamp's node
leaves only its moment about that node visible in the shape, so such a load is not
identifiable.
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import numpy as np

from ...rod import FloatArray
from .model import LS_TOL, FitResult, Fitter, State, parameter_covariance, wald_statistics

__all__ = [
    "CHI2_EXCESS",
    "FRACTION_EDGE",
    "QUICK_NFEV",
    "ROLL_RESTART",
    "SCREEN_MARGIN",
    "Search",
    "Start",
]

#: Least-squares evaluations of a screening fit (candidate moves and additions).
QUICK_NFEV = 5
#: A model is fitted again from a start whose twist differs by more than this (rad).
ROLL_RESTART = 0.3
#: A fitted fraction this close to 0 or 1 sits on its bound (the contact slides on).
FRACTION_EDGE = 1e-6
#: Least-squares tolerance of a warm frame's refit (relative change of χ² and of the scaled
#: parameters: far below a frame's noise; a χ² within 1e-4 χ² ≈ 0.01 of its minimum puts the
#: parameters within ~0.1 standard errors of it).
WARM_TOL = 1e-4
#: A screened move is fitted fully when its χ² is within this fraction of the current one.
SCREEN_MARGIN = 0.1
#: A fit "fits the noise" when its χ² exceeds its degrees of freedom by at most this many
#: standard deviations of χ² (:meth:`Search.fits_noise`); else the search also starts from
#: two contacts at once (:meth:`Search.pair_fit`).
CHI2_EXCESS = 3.0


class Start(NamedTuple):
    """A start of the search: contact pieces, their forces (N) and fractions by piece."""

    pieces: tuple[int, ...]
    forces: dict[int, FloatArray]
    fractions: dict[int, float]


class Search:
    """Fits of contact sets (cached) and the moves of the model search.

    Parameters
    ----------
    fitter : Fitter
    max_contacts, min_separation, max_moves, max_fits : int
        The options of the same names.
    """

    def __init__(
        self,
        fitter: Fitter,
        *,
        max_contacts: int,
        min_separation: int,
        max_moves: int,
        max_fits: int,
    ) -> None:
        self.fitter = fitter
        self.max_contacts = max_contacts
        self.min_separation = min_separation
        self.max_moves = max_moves
        self.max_fits = max_fits
        self.results: dict[tuple[int, ...], FitResult] = {}
        self.partial: dict[tuple[int, ...], FitResult] = {}
        self.n_fits = 0
        self.n_quick = 0

    # ---------------------------------------------------------------- fits
    def fit(
        self,
        pieces: tuple[int, ...],
        base: FitResult | None,
        forces: dict[int, FloatArray],
        fractions: dict[int, float] | None = None,
        *,
        quick: bool = False,
        tol: float = LS_TOL,
        start: State | None = None,
    ) -> FitResult:
        """Fit a contact set (cached).  ``quick``: only a few least-squares evaluations
        (:data:`QUICK_NFEV`), to screen candidates; :meth:`complete` finishes it.  ``tol``:
        the least squares' tolerance (:meth:`Fitter.fit <.model.Fitter.fit>`).  ``start``:
        the equilibrium the forward solves start from (default ``base``'s, else the fitter's
        start state), e.g. that of :meth:`damped_start` at the start parameters."""
        pieces = tuple(sorted(pieces))
        fitter = self.fitter
        cached = self.results.get(pieces)
        p0 = fitter.start_params(base, pieces, forces, fractions)
        start_roll = fitter.unpack(p0, len(pieces))[2]
        if cached is not None and (cached.success or not math.isinf(cached.chi2) or quick):
            # The twist is the one strongly non-convex parameter: a start with another twist
            # is fitted again (the better fit is kept); otherwise the cached fit answers.
            tried = cached.extra.get("start_rolls", [])
            if (
                quick
                or not tried
                or any(np.all(np.abs(t - start_roll) <= ROLL_RESTART) for t in tried)
            ):
                return cached
        if quick and pieces in self.partial:
            return self.partial[pieces]
        if start is not None:
            fitter.last = start
        else:
            fitter.last = base.state if base is not None else fitter.start_state
        r = fitter.fit(pieces, p0, max_nfev=QUICK_NFEV if quick else None, tol=tol)
        if not quick and not r.success and math.isfinite(r.chi2):
            # Out of evaluations (or a failed trial step): continue once from where it stopped.
            fitter.last = r.state
            r2 = fitter.fit(pieces, r.params, tol=tol)
            if r2.chi2 <= r.chi2:
                r = r2
        r.crit = fitter.criterion(r)
        if quick:
            r.extra["partial"] = True
            self.partial[pieces] = r
            self.n_quick += 1
        else:
            tried = [] if cached is None else list(cached.extra.get("start_rolls", []))
            if cached is not None and not r.chi2 < cached.chi2:
                r = cached  # a retry from another start did no better
            r.extra["start_rolls"] = [*tried, start_roll]
            self.results[pieces] = r
            self.n_fits += 1
        return r

    def complete(self, r: FitResult) -> FitResult:
        """The full fit of a screened contact set, continued from its parameters."""
        if not r.extra.get("partial"):
            return r
        if r.pieces in self.results:
            return self.results[r.pieces]
        self.fitter.last = r.state
        full = self.fitter.fit(r.pieces, r.params)
        full.crit = self.fitter.criterion(full)
        if full.chi2 > r.chi2:  # never worse than the screening fit
            full = r
            full.extra = {}
        self.results[r.pieces] = full
        self.n_fits += 1
        return full

    def budget_left(self) -> bool:
        """Whether full fits remain in the ``max_fits`` budget."""
        return self.n_fits < self.max_fits

    # ---------------------------------------------------------------- placements
    def valid(self, pieces: tuple[int, ...]) -> bool:
        """Pieces on the rod, off and not next to a clamp, ``min_separation`` apart."""
        n = self.fitter.n
        clamps = set(self.fitter.clamp_pieces)
        s = sorted(pieces)
        if any(p < 0 or p >= n or p in clamps or p - 1 in clamps or p + 1 in clamps for p in s):
            return False
        return all(b - a >= self.min_separation for a, b in itertools.pairwise(s))

    def candidates(self, pieces: tuple[int, ...]) -> list[int]:
        """Pieces where one more contact may go besides ``pieces``."""
        return [j for j in range(self.fitter.n) if self.valid((*pieces, j))]

    def scores(self, r: FitResult, cands: list[int]) -> tuple[FloatArray, FloatArray]:
        """The score test at ``r`` (:meth:`Fitter.scores`)."""
        self.fitter.last = r.state
        return self.fitter.scores(r, cands)

    # ---------------------------------------------------------------- moves
    def refine(self, r: FitResult) -> FitResult:
        """Move contacts along the rod while χ² drops.

        With fitted fractions the point of a contact is continuous along the rod: a force at
        the end node of piece ``k`` (fraction 1) acts the same as at the start node of piece
        ``k + 1`` (fraction 0).  A contact whose fraction ends on a bound is moved to the
        neighbouring piece at the opposite end (the same equilibrium) and the fit continues
        (:meth:`slide`).  With a fixed fraction, neighbouring pieces are tried instead.
        """
        if self.fitter.fit_fraction:
            return self.slide(r)
        return self.hop(r)

    def slide(self, r: FitResult) -> FitResult:
        """Slide contacts whose fraction sits on a bound to the next piece; intermediate
        positions are screening fits, the final one is completed (and slides on if it lands
        on a bound again)."""
        cur = r
        origin = {p: p for p in r.pieces}
        while self.budget_left():
            moved = self._slide_step(cur, origin)
            if moved is None:
                if not cur.extra.get("partial"):
                    return cur
                cur = self.complete(cur)
                continue
            cur = moved
        return self.complete(cur)

    def _slide_step(self, cur: FitResult, origin: dict[int, int]) -> FitResult | None:
        """The first slide of one contact on a fraction bound that lowers χ² (screened)."""
        forces, fracs = self.fitter.contact_forces(cur)
        for idx, p in enumerate(cur.pieces):
            step = -1 if fracs[p] <= FRACTION_EDGE else 1 if fracs[p] >= 1 - FRACTION_EDGE else 0
            if step == 0:
                continue
            q = p + step
            new = tuple(q if i == idx else x for i, x in enumerate(cur.pieces))
            start = origin.get(p, p)
            if not self.valid(new) or abs(q - start) > self.max_moves:
                continue
            f2 = {(q if x == p else x): v for x, v in forces.items()}
            r2 = {(q if x == p else x): v for x, v in fracs.items()}
            r2[q] = 1.0 if step < 0 else 0.0
            cand = self.fit(new, cur, f2, r2, quick=True)
            if cand.chi2 < cur.chi2 - 1e-9 * max(cur.chi2, 1.0):
                origin[q] = start
                return cand
        return None

    def hop(self, r: FitResult) -> FitResult:
        """Move each contact piece by piece in both directions while χ² drops (fixed
        fractions), until no move improves."""
        best = r
        origin = {p: p for p in r.pieces}
        improved = True
        while improved:
            improved = False
            for idx in range(len(best.pieces)):
                for step in (-1, 1):
                    cur = self._hop_along(best, idx, step, origin)
                    if cur is not best:
                        best = cur
                        improved = True
        return best

    def _hop_along(self, cur: FitResult, idx: int, step: int, origin: dict[int, int]) -> FitResult:
        """Contact ``idx`` moved by ``step`` pieces at a time while χ² drops."""
        while True:
            p_old = cur.pieces[idx]
            p_new = p_old + step
            start = origin.get(p_old, p_old)
            if abs(p_new - start) > self.max_moves:
                return cur
            new = tuple(p_new if i == idx else q for i, q in enumerate(cur.pieces))
            if not self.valid(new) or tuple(sorted(new)) != new or not self.budget_left():
                return cur
            forces, fracs = self.fitter.contact_forces(cur)
            forces = {(p_new if q == p_old else q): v for q, v in forces.items()}
            fracs = {(p_new if q == p_old else q): v for q, v in fracs.items()}
            cand = self.fit(new, cur, forces, fracs, quick=True)
            if self._close(cand, cur):
                cand = self.complete(cand)
            if not cand.chi2 < cur.chi2 - 1e-9 * max(cur.chi2, 1.0):
                return cur
            origin[p_new] = start
            cur = cand

    def relocate(self, r: FitResult) -> FitResult:
        """Re-place each contact where the score test puts it given the others.

        A contact placed early (e.g. the single contact that first explained two loads) can
        sit pieces away from any load once another contact joins it; sliding would take one
        fit per piece.  For each contact: the fit without it, the score test there, and a fit
        with it on the best piece if that is elsewhere (kept when χ² drops; not fitted when a
        screening fit of that placement, an addition's trial, ended beyond
        :data:`SCREEN_MARGIN` of the current χ²).
        """
        best = r
        for idx in range(len(r.pieces)):
            if not self.budget_left() or idx >= len(best.pieces):
                break
            rest = tuple(p for i, p in enumerate(best.pieces) if i != idx)
            forces, fracs = self.fitter.contact_forces(best)
            reduced = self.fit(rest, best, forces, fracs)
            cands = self.candidates(rest)
            if not cands:
                continue
            sc, fl = self.scores(reduced, cands)
            j = int(np.argmax(sc))
            q = cands[j]
            if q == best.pieces[idx]:
                continue
            screened = self.partial.get(tuple(sorted((*rest, q))))
            if screened is not None and not self._close(screened, best):
                continue  # screened out already (an addition's trial)
            f2, r2 = self.fitter.contact_forces(reduced)
            start, state = self.damped_start(reduced, {q: fl[j]})
            f2.update(start)
            cand = self.fit((*rest, q), reduced, f2, r2, start=state)
            if cand.chi2 < best.chi2:
                best = cand
        return best

    @staticmethod
    def _close(cand: FitResult, cur: FitResult) -> bool:
        """Whether a screening fit's χ² is within :data:`SCREEN_MARGIN` of the current fit's
        (the screened placement is then fitted fully)."""
        return cand.chi2 < cur.chi2 + SCREEN_MARGIN * max(cur.chi2, 1.0)

    # ---------------------------------------------------------------- additions, removals
    def add_best(self, r: FitResult) -> FitResult | None:
        """Fit the model with one more contact at the most promising pieces; the best one.

        Candidates are the local maxima of the score profile whose predicted χ² drop reaches
        half the penalty of a contact (a gate: a contact far below its penalty is not fitted),
        at most ``n_try`` of them (three from the contact-free model, whose linearisation is
        poorest, else two).
        """
        if len(r.pieces) >= self.max_contacts:
            return None
        cands = self.candidates(r.pieces)
        if not cands:
            return None
        if not r.pieces and self.fitter.n_roll and self.roll_on_bound(r):
            r = self.empty_base()
        s, f = self.scores(r, cands)
        peaks = _score_peaks(s, cands, 0.5 * self.fitter.penalty_per_contact())
        n_try = 3 if not r.pieces else 2
        trials = [{cands[j]: f[j]} for j in peaks[:n_try]]
        best: FitResult | None = None
        for lin in trials:
            if not self.budget_left():
                break
            forces, fracs = self.fitter.contact_forces(r)
            start, state = self.damped_start(r, lin)
            forces.update(start)
            new = self.fit((*r.pieces, *lin), r, forces, fracs, quick=len(trials) > 1, start=state)
            if best is None or new.crit < best.crit:
                best = new
        return None if best is None else self.complete(best)

    def pair_fit(self, empty: FitResult) -> FitResult | None:
        """The fit of two contacts at once from the contact-free fit ``empty``: at the pair of
        candidate pieces of the largest predicted χ² drop (the two-contact score test,
        :meth:`Fitter.pair_scores <.model.Fitter.pair_scores>`), when that drop exceeds the
        best single contact's by more than one contact's penalty (the second contact pays for
        itself); else None.

        Far from the data (a floppy wire bent by two loads) the contact-free model's
        linearisation is poor: its best single contact can sit where neither load is (at a
        cantilever's tip, taking up their net effect), and forward selection from there can
        end in another local minimum; the best pair is often at both loads.
        """
        if self.max_contacts < 2 or not self.budget_left():
            return None
        cands = self.candidates(())
        if len(cands) < 2:
            return None
        base = empty
        if self.fitter.n_roll and self.roll_on_bound(empty):
            base = self.empty_base()
        single, _ = self.scores(base, cands)
        drops, pairs, lin = self.fitter.pair_scores(base, cands, self.min_separation)
        if not drops.size or drops[0] <= float(np.max(single)) + self.fitter.penalty_per_contact():
            return None
        a, b = (int(k) for k in pairs[0])
        new = {cands[a]: lin[0, 0], cands[b]: lin[0, 1]}
        if not self.valid(tuple(new)):
            return None
        forces, state = self.damped_start(base, new)
        return self.fit(tuple(new), base, forces, {}, start=state)

    def roll_on_bound(self, r: FitResult) -> bool:
        """Whether a fit's roll ended on its bound (unconstrained, e.g. without contacts)."""
        _, _, rolls, _ = self.fitter.unpack(r.params, len(r.pieces))
        off = np.abs(np.asarray(rolls) - self.fitter.roll0)
        return bool(np.any(off > math.pi - 1e-6))

    def empty_base(self) -> FitResult:
        """The contact-free model at the start twist (no fit): where contacts are added first.

        The contact-free fit's roll is unconstrained by any load (it may run to a bound); the
        score test and the new contact's fit start from the initial twist instead.
        """
        fitter = self.fitter
        fitter.last = fitter.start_state
        p = fitter.start_params(None, (), {})
        res = fitter.residual(p, ())
        jac = fitter.jacobian(p, ())
        state, ok = fitter.evaluate(p, ())
        r = FitResult((), p, float(res @ res), res, jac, state, ok, 0)
        r.crit = fitter.criterion(r)
        return r

    def damped_start(
        self, r: FitResult, new: dict[int, FloatArray]
    ) -> tuple[dict[int, FloatArray], State | None]:
        """Start forces of new contacts: the score test's linearised forces ``new`` (piece:
        force, N) scaled together by the best of α = 1/4, 1/2, 1 (increasing, each
        warm-started from the previous; the linearisation from a far model overshoots), 0 if
        none lowers χ²; and the equilibrium at those forces (None for α = 0: ``r``'s, and for
        a force beyond ``max_force``, which the fit clips)."""
        fitter = self.fitter
        pieces = tuple(sorted((*r.pieces, *new)))
        forces, fracs = fitter.contact_forces(r)
        best_a, best_chi2, best_state = 0.0, r.chi2, None
        fitter.last = r.state
        for a in (0.25, 0.5, 1.0):
            for q, f_lin in new.items():
                forces[q] = a * np.asarray(f_lin)
            p = fitter.start_params(r, pieces, forces, fracs)
            res = fitter.residual(p, pieces)
            chi2 = float(res @ res)
            if not chi2 < best_chi2:
                break
            best_a, best_chi2, best_state = a, chi2, fitter.evaluate(p, pieces)[0]
        fitter.last = r.state
        out = {q: best_a * np.asarray(f_lin) for q, f_lin in new.items()}
        if any(np.abs(f).max() >= fitter.max_force for f in out.values()):
            best_state = None  # the fit starts on the bound instead
        return out, best_state

    def prune(self, r: FitResult) -> FitResult:
        """Drop contacts while that lowers the criterion (a contact placed early from a poor
        linearisation can become superfluous once a better one is found)."""
        while len(r.pieces) > 1 and self.budget_left():
            new = self.remove_one(r)
            if new is None or new.crit >= r.crit:
                break
            r = new
        return r

    def remove_one(self, r: FitResult) -> FitResult | None:
        """The best fit by the criterion with one contact of ``r`` removed."""
        best = None
        for idx in range(len(r.pieces)):
            pieces = tuple(p for i, p in enumerate(r.pieces) if i != idx)
            forces, fracs = self.fitter.contact_forces(r)
            cand = self.fit(pieces, r, forces, fracs)
            if best is None or cand.crit < best.crit:
                best = cand
        return best

    # ---------------------------------------------------------------- the search
    def run(self, starts: list[Start], from_empty: bool = True) -> FitResult:
        """Best model by the criterion over the searches: forward selection from the start
        contacts (the initial estimate or a previous frame) and from no contact at all
        (``from_empty``; a warm start from a previous frame skips it and takes the short path
        of :meth:`warm` when that answers), and when their best does not fit the noise
        (:meth:`fits_noise`) from the pair of :meth:`pair_fit`."""
        if not from_empty and len(starts) == 1:
            warm = self.warm(starts[0])
            if warm is not None:
                return warm
        empty = self.fit((), None, {})
        finals = []
        for pieces, forces, fracs in starts:
            kept: list[int] = []
            order = sorted(set(pieces), key=lambda p: -float(np.linalg.norm(forces.get(p, 0.0))))
            for p in order:
                if len(kept) < self.max_contacts and self.valid((*kept, p)):
                    kept.append(p)
            if not kept:
                continue
            # From the initial estimate's own twist and length (not the contact-free fit's,
            # whose roll is unconstrained).
            r = self.prune(self.fit(tuple(kept), None, forces, fracs))
            finals.append(self.forward(self.refine(r) if r.crit < empty.crit else empty))
        if from_empty or not finals:
            finals.append(self.forward(empty))
            if not self.fits_noise(_best(finals)):
                pair = self.pair_fit(empty)
                if pair is not None and pair.crit < empty.crit:
                    finals.append(self.forward(self.refine(self.prune(pair))))
        return _best(finals)

    def fits_noise(self, r: FitResult) -> bool:
        """Whether a fit converged and its χ² is within :data:`CHI2_EXCESS` standard
        deviations of its degrees of freedom (χ² of ``dof`` has standard deviation
        ``√(2 dof)``)."""
        return r.success and self.fitter.chi2_excess(r) <= CHI2_EXCESS

    def warm(self, start: Start) -> FitResult | None:
        """The short search of a frame that follows a fit of the same wire: the previous
        contacts fitted again (sliding along the rod), then one more contact only where the
        score test predicts a χ² drop above a contact's penalty, and a removal only where a
        contact's Wald statistic ``fᵀ Cov(f)⁻¹ f`` (the linearised χ² rise without it) falls
        below it.  ``None`` (the full search follows) when the refit fails."""
        pieces, forces, fracs = start
        kept = [p for p in pieces if self.valid((p,))][: self.max_contacts]
        if not kept or not self.valid(tuple(kept)):
            return None
        fitter = self.fitter
        r = self.fit(tuple(kept), None, forces, fracs, tol=WARM_TOL)
        if not r.success:
            return None
        r = self.refine(r)
        penalty = fitter.penalty_per_contact()
        if self._weakest_wald(r) < penalty:
            r = self.prune(r) if len(r.pieces) > 1 else r
            if len(r.pieces) == 1 and self._weakest_wald(r) < penalty:
                empty = self.fit((), r, {})
                r = empty if empty.crit < r.crit else r
        cands = self.candidates(r.pieces)
        if len(r.pieces) < self.max_contacts and cands:
            s, _ = self.scores(r, cands)
            if float(np.max(s)) > penalty:
                r = self.forward(r)
        return r

    def _weakest_wald(self, r: FitResult) -> float:
        """The smallest Wald statistic ``fᵀ Cov(f)⁻¹ f`` of a fit's contacts (inf without)."""
        if not r.pieces:
            return math.inf
        forces, _, _, _ = self.fitter.unpack(r.params, len(r.pieces))
        return float(np.min(wald_statistics(forces, parameter_covariance(r.jac))))

    def forward(self, best: FitResult) -> FitResult:
        """Forward selection from ``best``, each step followed by pruning and local moves."""
        while self.budget_left():
            new = self.add_best(best)
            if new is None:
                break
            new = self.prune(new)
            if len(new.pieces) > 1:
                new = self.relocate(new)
            if new.crit >= best.crit:
                break
            best = self.merge_close(self.refine(new))
            # A move can leave a contact with nothing to carry (another took its load).
            weak = self._weakest_wald(best) < self.fitter.penalty_per_contact()
            if len(best.pieces) > 1 and weak:
                best = self.prune(best)
        return best

    def merge_close(self, r: FitResult) -> FitResult:
        """Fit each pair of contacts at most ``min_separation`` pieces apart as one contact;
        kept when the criterion drops.

        One load can be taken up by two contacts on either side of its piece, each at the end
        node it shares with that piece: together they act like the single load (plus a couple
        the data need not show), and sliding cannot join them (two contacts on one piece are
        not a placement).  The merged contact carries the summed force ``F`` at the arc
        position ``s = Σ_k (f_k·F / |F|²) s_k`` (``s_k`` = piece + fraction of contact ``k``),
        on the piece containing ``s``.
        """
        fitter = self.fitter
        best = r
        forces, fracs = fitter.contact_forces(r)
        for a, b in itertools.pairwise(r.pieces):
            if b - a > self.min_separation or not self.budget_left():
                continue
            total = forces[a] + forces[b]
            norm2 = float(total @ total)
            if norm2 <= 0.0:
                continue
            w = np.array([forces[a] @ total, forces[b] @ total]) / norm2
            pos = float(w @ [a + fracs[a], b + fracs[b]])
            q = int(min(max(math.floor(pos), a), b))
            rest = tuple(p for p in r.pieces if p not in (a, b))
            if not self.valid((*rest, q)):
                continue
            f2 = {p: v for p, v in forces.items() if p not in (a, b)}
            r2 = {p: v for p, v in fracs.items() if p not in (a, b)}
            f2[q] = total
            r2[q] = float(min(max(pos - q, 0.0), 1.0)) if fitter.fit_fraction else fracs[a]
            cand = self.fit((*rest, q), r, f2, r2)
            if cand.success and cand.crit < best.crit:
                best = cand
        return best if best is r else self.refine(best)


def _best(fits: list[FitResult]) -> FitResult:
    """The fit of the lowest criterion among the converged ones (else among all)."""
    return min([r for r in fits if r.success] or fits, key=lambda r: r.crit)


def _score_peaks(s: FloatArray, cands: list[int], gate: float) -> list[int]:
    """Indices of the local maxima of the score profile ``s`` over consecutive candidate
    pieces that reach ``gate``, best first."""
    order = np.argsort(-s)
    peaks: list[int] = []
    for j in order:
        if s[j] < gate:
            break
        left = s[j - 1] if j > 0 and cands[j - 1] == cands[j] - 1 else -np.inf
        right = s[j + 1] if j + 1 < len(cands) and cands[j + 1] == cands[j] + 1 else -np.inf
        if s[j] >= left and s[j] >= right:
            peaks.append(int(j))
    return peaks
