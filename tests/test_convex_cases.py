"""Shared helpers of the convex-method tests (no tests of their own).

- :func:`scene`: MuJoCo equilibria, simulated once per process (``functools.cache``) so that
  the test modules share them.
- :func:`match_contacts`: the one-to-one check "every contact found, no spurious section".
- :func:`noisy_frame`: the positions-only measurement model of the noise tests — Gaussian node
  noise except on the clamp pieces (their poses are known); the raw nodes, which the methods
  smooth themselves when given ``noise=σ``.
"""

from __future__ import annotations

from functools import cache

import numpy as np

import ds2f_opt as ds

#: Contact matches a section when it lies on it or on a neighbouring piece (a force at a node
#: can be reported on either side).
NEIGHBOUR = 1


@cache
def scene(
    kind: str,
    n_pieces: int,
    loads: tuple[tuple[int, tuple[float, float, float], float], ...],
    tol: float = 1e-8,
):
    """A settled MuJoCo scene ``(piece, force, fraction)`` loads, cached per process."""
    from ds2f_opt.sim import Load, SceneSpec, simulate

    spec = SceneSpec(kind=kind, n_pieces=n_pieces)
    gt = simulate(spec, [Load(piece=p, force=f, fraction=r) for p, f, r in loads], tol=tol)
    assert gt.converged, (kind, n_pieces, loads)
    return gt


def match_contacts(est: ds.Estimate, pieces, clamp_pieces=()) -> list[ds.Contact]:
    """The estimated contact of each true contact piece; asserts none missing or spurious.

    Sections that contain a clamp piece are clamps (whether or not ``clamps=`` was given).
    """
    clamp_set = {int(c) for c in clamp_pieces}
    ext = [c for c in est.contacts if not c.clamp and not clamp_set & set(c.pieces)]
    found = []
    for p in pieces:
        hits = [c for c in ext if c.first_piece - NEIGHBOUR <= int(p) <= c.last_piece + NEIGHBOUR]
        assert len(hits) == 1, (int(p), [(c.first_piece, c.last_piece) for c in ext])
        found.append(hits[0])
    assert len({id(c) for c in found}) == len(found) == len(ext), (
        [int(p) for p in pieces],
        [(c.first_piece, c.last_piece) for c in ext],
    )
    return found


def rel_err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)) / np.linalg.norm(b))


def noisy_frame(gt, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Settled nodes + N(0, σ²) per coordinate, the clamp-piece nodes exact (their poses are
    known): the raw measured nodes (the methods smooth them themselves, given ``noise=σ``)."""
    x = np.array(gt.nodes, dtype=np.float64)
    keep = np.zeros(x.shape[0], dtype=bool)
    for c in gt.clamp_pieces:
        keep[c] = keep[c + 1] = True
    return x + np.where(keep[:, None], 0.0, rng.normal(scale=sigma, size=x.shape))
