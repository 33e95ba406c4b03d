"""Issue 14's MuJoCo acceptance: noisy positions-only shapes of wires with a curved rest shape.

Scenes: the MuJoCo clamped wire (0.5 m, 32 pieces, both end pieces welded), settled once
(``tol=1e-8``, at most 60000 steps) and cached as ``.npz``.  Five groups:

========== ============================================ =========================================
group      scenes                                       acceptance target (issue 14)
========== ============================================ =========================================
curved0    curved rest, no contact                      ≤ 10% of frames with an invented contact
curved1    curved rest, one contact                     found in ≥ 90%, median force error ≤ 15%
curved2    curved rest, two contacts                    F1 ≥ 0.85, median force error ≤ 25%
straight1  straight rest, one contact (control)         median ≤ 5%, median angle ≤ 2°
straight2  straight rest, two contacts (control)        median ≤ 15%
========== ============================================ =========================================

Curved rest: a random smooth rest curvature (:func:`ds2f_opt.sim.scene.rest_nodes`) of RMS
uniform in [1, 3] 1/m; the rest shape is NOT given to the estimator (``--rest-given`` gives
it).  Contacts as in ``experiments/rest_shapes.py``: force components uniform in
[-0.3, 0.3] N (redrawn while ``|f| < 0.1 N``) at the middle of a piece, pieces 4-27 (at
least 4 pieces from a clamp piece), two contacts at least 5 pieces apart.  Scene ``i`` of a
straight group has the same loads as scene ``i`` of the curved group with the same K (the
pairs differ only in the rest shape).

A frame is the settled nodes plus iid Gaussian noise σ = 0.5 mm on every coordinate of
every node, the clamp pieces' nodes included (what a camera gives; ``--exact-clamp-nodes``
keeps them exact, the convention of ``experiments/fit_noise.py`` and
``tests/test_fit_mujoco.py``), positions only, fixed seeds (``--seed``).  The estimate is
the camera pipeline's default call::

    ds.estimate(ds.Rod(noisy_nodes), mat, method="fit", gravity=g, clamps=(0, n-1), noise=σ)

(``--no-noise-given`` leaves out ``noise=``, ``--method`` runs svd or convex instead,
``--options '{"max_contacts": 3}'`` adds keyword arguments).  Warnings are caught and
recorded.

Scores per frame (non-clamp estimated contacts of ``|f| > 0.02 N`` only; the estimate's
contacts are scored as reported, also when ``success`` is False, unless
``--failed-as-empty``):

- invented: an estimated contact more than 2 pieces from every true contact piece;
- matched: estimated and true contacts paired one to one within 2 pieces
  (:func:`ds2f_opt.metrics.match_sections`); recall, precision and F1 are micro-averaged
  over the group's frames (an extra section next to a true contact lowers the precision but
  is not invented);
- force error ``|f_est - f_true| / |f_true|`` and angle of the matched contacts (a missed
  contact has none: the recall tells).

Run (one worker; the equilibria are cached under ``--cache``, default
``$DS2F_OPT_CACHE/rest_noise``)::

    PYTHONPATH=. python experiments/rest_noise.py                        # 16 scenes per group
    PYTHONPATH=. python experiments/rest_noise.py --scenes 4 --groups curved1 --verbose
    PYTHONPATH=. python experiments/rest_noise.py --options '{"max_contacts": 2}' --out r.csv

Prints a markdown table with the targets beside; ``--out`` writes the group rows as CSV and
the frames to ``*_frames.csv`` beside it.

Measured (main at 2f34510, December 2026, 16 scenes per group, 1 draw, the fit's default
options, σ given; 2-core shared machine, one process).  Simulating the 80 scenes took 172 s
(median 2.1 s per scene, 2500-4600 steps, all settled, balance residual ≤ 9e-10); a run
from the cache simulates nothing.

Camera convention (noisy clamp nodes), ``experiments/rest_noise.py``; 1.5 s per frame:

| group | K | frames | invented | recall | precision | F1 | median | p90 | angle ° |
|---|---|---|---|---|---|---|---|---|---|
| curved0 | 0 | 16 | 16 (100%) | – | – | – | – | – | – |
| curved1 | 1 | 16 | 16 (100%) | 75% | 30% | 0.43 | 73.0% | 426.5% | 37.36 |
| curved2 | 2 | 16 | 11 (69%) | 75% | 65% | 0.70 | 149.6% | 665.0% | 47.93 |
| straight1 | 1 | 16 | 14 (88%) | 88% | 36% | 0.51 | 68.7% | 381.8% | 27.38 |
| straight2 | 2 | 16 | 5 (31%) | 88% | 80% | 0.84 | 184.3% | 2430.4% | 44.59 |

10 of the 80 fits end ``not_converged`` (least squares: maximum number of function
evaluations).  48 of the 105 invented sections lie within 3 pieces of a clamp, many of them
at ~7.6 N, the fit's force bound 1000 EI/L²: the fit keeps the clamp nodes it is given
(``clamps=``), and noisy ones bend the wire next to the clamps.  ``--no-noise-given``: about
the same (invented 100 / 100 / 69 / 88 / 31%, median errors 67-145%).

Clamp nodes exact (``--exact-clamp-nodes``, the convention of fit_noise.py); 0.8 s per frame:

| group | K | frames | invented | recall | precision | F1 | median | p90 | angle ° |
|---|---|---|---|---|---|---|---|---|---|
| curved0 | 0 | 16 | 16 (100%) | – | – | – | – | – | – |
| curved1 | 1 | 16 | 14 (88%) | 62% | 33% | 0.43 | 74.8% | 275.5% | 23.13 |
| curved2 | 2 | 16 | 8 (50%) | 78% | 74% | 0.76 | 83.9% | 300.2% | 32.87 |
| straight1 | 1 | 16 | 2 (12%) | 88% | 88% | 0.88 | 12.2% | 65.2% | 5.51 |
| straight2 | 2 | 16 | 1 (6%) | 91% | 97% | 0.94 | 45.2% | 291.7% | 18.78 |

No target is met.  The straight controls' forces (median 0.29 N, 0.11-0.40 N) are smaller
than fit_noise.py's (0.3-1.5 N, at least 10° from the tangent, clamp frames known), where
issue 14's straight-rest targets come from; fit_noise.py remains the measure of those.
``--rest-given`` stops at once today: the fit honours ``rest=`` only with frames given.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import math
import os
import time
import warnings
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

import ds2f_opt as ds
from ds2f_opt import metrics
from ds2f_opt.sim import GroundTruth, Load, SceneSpec

#: Scene parameters (module docstring).
N_PIECES = 32
WIRE_LENGTH = 0.5
RMS_RANGE = (1.0, 3.0)
PIECE_RANGE = (4, 27)  # at least 4 pieces from the clamp pieces 0 and 31
MIN_GAP = 5
FORCE_COMPONENT = 0.3
MIN_FORCE = 0.1
#: ``--loads camera``: experiments/fit_noise.py's loads (where the straight-rest targets come
#: from): |f| uniform in this range (N), a uniformly random direction, a random point of the
#: piece (fraction 0.2-0.8), pieces 5-26, contacts at least 6 pieces apart.
CAMERA_FORCE_RANGE = (0.3, 1.5)
CAMERA_PIECE_RANGE = (5, 26)
CAMERA_MIN_GAP = 6
SIM_TOL = 1e-8
SIM_MAX_STEPS = 60000
#: Scoring parameters.
SIGMA = 5e-4
DETECT_FORCE = 0.02  # N: smaller estimated contacts are not detections
WINDOW = 2  # pieces
#: Pieces from a clamp piece within which a section counts as "next to a clamp".
NEAR_CLAMP = 3
#: The fit's default bound of each force component, ``MAX_FORCE_FACTOR · EI / L²``
#: (ds2f_opt.solvers.fit.model, December 2026): sections with a component within 2% of the
#: bound are counted as "at the bound" (a component the data do not hold).
MAX_FORCE_FACTOR = 1000.0

#: group name -> (curved rest, number of contacts)
GROUPS: dict[str, tuple[bool, int]] = {
    "curved0": (True, 0),
    "curved1": (True, 1),
    "curved2": (True, 2),
    "straight1": (False, 1),
    "straight2": (False, 2),
}


@dataclass(frozen=True)
class Target:
    """An acceptance target of a group (None: not part of the target)."""

    max_invented: float | None = None  # fraction of frames
    min_recall: float | None = None
    min_f1: float | None = None
    max_median_error: float | None = None
    max_median_angle: float | None = None  # degrees

    def text(self) -> str:
        parts = []
        if self.max_invented is not None:
            parts.append(f"invented ≤ {100 * self.max_invented:.0f}%")
        if self.min_recall is not None:
            parts.append(f"recall ≥ {100 * self.min_recall:.0f}%")
        if self.min_f1 is not None:
            parts.append(f"F1 ≥ {self.min_f1:.2f}")
        if self.max_median_error is not None:
            parts.append(f"median ≤ {100 * self.max_median_error:.0f}%")
        if self.max_median_angle is not None:
            parts.append(f"angle ≤ {self.max_median_angle:g}°")
        return ", ".join(parts)

    def met(self, s: dict[str, Any]) -> bool:
        """Whether a group summary (:func:`summarise`) meets the target (NaN fails)."""
        checks = []
        if self.max_invented is not None:
            checks.append(s["invented_frames"] / max(s["frames"], 1) <= self.max_invented)
        if self.min_recall is not None:
            checks.append(s["recall"] >= self.min_recall)
        if self.min_f1 is not None:
            checks.append(s["f1"] >= self.min_f1)
        if self.max_median_error is not None:
            checks.append(s["median_error"] <= self.max_median_error)
        if self.max_median_angle is not None:
            checks.append(s["median_angle"] <= self.max_median_angle)
        return all(checks)


TARGETS = {
    "curved0": Target(max_invented=0.10),
    "curved1": Target(min_recall=0.90, max_median_error=0.15),
    "curved2": Target(min_f1=0.85, max_median_error=0.25),
    "straight1": Target(max_median_error=0.05, max_median_angle=2.0),
    "straight2": Target(max_median_error=0.15),
}


# --- scenes ------------------------------------------------------------------------------------


def case(group: str, index: int, loads: str = "small") -> tuple[SceneSpec, list[Load]]:
    """Scene ``index`` of ``group``: the spec (rest curvature and seed) and the loads.

    ``loads``: ``"small"`` (components uniform in ±0.3 N at the middle of a piece) or
    ``"camera"`` (experiments/fit_noise.py's distribution, :data:`CAMERA_FORCE_RANGE`).
    The random stream depends on K, the index and ``loads`` only, so that the straight and
    curved groups of one K share their loads."""
    curved, k = GROUPS[group]
    camera = loads == "camera"
    rng = np.random.default_rng([14, k, index, 1] if camera else [14, k, index])
    rms = float(rng.uniform(*RMS_RANGE))
    rest_seed = int(rng.integers(2**31))
    lo, hi = CAMERA_PIECE_RANGE if camera else PIECE_RANGE
    gap = CAMERA_MIN_GAP if camera else MIN_GAP
    pieces: list[int] = []
    while len(pieces) < k:
        p = int(rng.integers(lo, hi + 1))
        if all(abs(p - q) >= gap for q in pieces):
            pieces.append(p)
    out = []
    for p in sorted(pieces):
        if camera:
            u = rng.normal(size=3)
            f = u / np.linalg.norm(u) * rng.uniform(*CAMERA_FORCE_RANGE)
            fraction = float(rng.uniform(0.2, 0.8))
        else:
            f = rng.uniform(-FORCE_COMPONENT, FORCE_COMPONENT, size=3)
            while np.linalg.norm(f) < MIN_FORCE:
                f = rng.uniform(-FORCE_COMPONENT, FORCE_COMPONENT, size=3)
            fraction = 0.5
        out.append(Load(piece=p, force=tuple(float(v) for v in f), fraction=fraction))
    spec = SceneSpec(
        kind="clamped",
        n_pieces=N_PIECES,
        wire_length=WIRE_LENGTH,
        rest_curvature=rms if curved else 0.0,
        rest_seed=rest_seed if curved else 0,
    )
    return spec, out


def sim_fingerprint() -> str:
    """Hash of the simulator's source (:func:`ds2f_opt.lab.cache.sim_fingerprint`)."""
    from ds2f_opt.lab.cache import sim_fingerprint as fp

    return fp()


def case_key(spec: SceneSpec, loads: Sequence[Load], sim_fp: str) -> str:
    """Hash of everything the equilibrium depends on: scene, loads, settling, simulator."""
    blob = json.dumps(
        {
            "spec": spec.to_json(),
            "loads": [[ld.piece, list(ld.force), ld.fraction, list(ld.couple)] for ld in loads],
            "tol": SIM_TOL,
            "max_steps": SIM_MAX_STEPS,
            "sim": sim_fp,
        },
        sort_keys=True,
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def scene(
    group: str, index: int, cache: Path, sim_fp: str, loads: str = "small"
) -> tuple[GroundTruth, float | None]:
    """The settled scene, from the cache or simulated (and cached).

    Returns the ground truth and the wall time of the simulation (None: from the cache)."""
    spec, applied = case(group, index, loads)
    path = cache / f"{group}_s{index}_{case_key(spec, applied, sim_fp)}.npz"
    if path.is_file():
        try:
            return GroundTruth.load(path), None
        except (OSError, ValueError, KeyError):
            pass  # unreadable: simulate again
    from ds2f_opt.sim import simulate

    t0 = time.perf_counter()
    gt = simulate(spec, applied, tol=SIM_TOL, max_steps=SIM_MAX_STEPS)
    elapsed = time.perf_counter() - t0
    cache.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    gt.save(tmp)
    os.replace(tmp, path)
    return gt, elapsed


def noisy_nodes(
    gt: GroundTruth, sigma: float, rng: np.random.Generator, exact_clamp_nodes: bool = False
) -> np.ndarray:
    """Settled nodes + N(0, σ²) per coordinate (the clamp pieces' nodes exact if asked)."""
    x = np.array(gt.nodes, dtype=np.float64)
    noise = rng.normal(scale=sigma, size=x.shape)
    if exact_clamp_nodes:
        for c in gt.clamp_pieces:
            noise[[c, c + 1]] = 0.0
    return x + noise


# --- scoring -----------------------------------------------------------------------------------


@dataclass
class FrameScore:
    """Detection and errors of one frame (see the module docstring)."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    invented: int = 0
    invented_near_clamp: int = 0  # of the invented: within NEAR_CLAMP pieces of a rod end
    largest_invented: float = 0.0
    errors: list[float] = field(default_factory=list)  # matched contacts, per true contact order
    angles: list[float] = field(default_factory=list)
    found: list[bool] = field(default_factory=list)  # per true contact


def score_contacts(
    contacts: Iterable[Any],
    true_pieces: Sequence[int],
    true_forces: Sequence[Sequence[float]],
    *,
    n: int = N_PIECES,
    min_force: float = DETECT_FORCE,
    window: int = WINDOW,
) -> FrameScore:
    """Score estimated contacts (objects with ``first_piece``, ``last_piece``, ``force`` and
    ``clamp``) against the true contacts' pieces and forces on a rod of ``n`` pieces clamped
    at both end pieces."""
    ext = [c for c in contacts if not c.clamp and float(np.linalg.norm(c.force)) > min_force]
    tf = [np.asarray(f, dtype=np.float64) for f in true_forces]
    out = FrameScore()
    for c in ext:
        d = [metrics.section_distance(c.first_piece, c.last_piece, int(p)) for p in true_pieces]
        if not d or min(d) > window:
            out.invented += 1
            if c.first_piece <= NEAR_CLAMP or c.last_piece >= n - 1 - NEAR_CLAMP:
                out.invented_near_clamp += 1
            out.largest_invented = max(out.largest_invented, float(np.linalg.norm(c.force)))
    tie = np.array([[metrics.relative_force_error(c.force, f) for f in tf] for c in ext]).reshape(
        len(ext), len(tf)
    )
    pairs = metrics.match_sections(
        [(c.first_piece, c.last_piece) for c in ext],
        [int(p) for p in true_pieces],
        neighbour=window,
        tie_cost=tie,
    )
    by_true = {ti: si for si, ti in pairs}
    for ti, f in enumerate(tf):
        si = by_true.get(ti)
        out.found.append(si is not None)
        if si is not None:
            out.errors.append(metrics.relative_force_error(ext[si].force, f))
            out.angles.append(metrics.angle_difference(ext[si].force, f))
    out.tp = len(pairs)
    out.fp = len(ext) - len(pairs)
    out.fn = len(tf) - len(pairs)
    return out


# --- estimates ---------------------------------------------------------------------------------


def run_estimate(
    gt: GroundTruth, nodes: np.ndarray, args: argparse.Namespace, options: dict[str, Any]
) -> tuple[ds.Estimate | None, float, list[str], str]:
    """One estimate; returns it (None if it raised), its wall time, the warnings caught and
    the exception text (empty if none)."""
    kwargs: dict[str, Any] = {"gravity": gt.gravity, "clamps": (0, gt.n - 1)}
    if not args.no_noise_given:
        kwargs["noise"] = args.sigma * 1e-3
    if args.rest_given and gt.rest() is not None:
        kwargs["rest"] = gt.rest_nodes
    kwargs.update(options)
    est, error = None, ""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        t0 = time.perf_counter()
        try:
            est = ds.estimate(ds.Rod(nodes), gt.material, method=args.method, **kwargs)
        except Exception as exc:  # recorded as a failure
            error = f"{type(exc).__name__}: {exc}"
        elapsed = time.perf_counter() - t0
    caught_text = [f"{w.category.__name__}: {str(w.message)[:120]}" for w in caught]
    return est, elapsed, caught_text, error


def frame_row(
    group: str,
    index: int,
    draw: int,
    gt: GroundTruth,
    est: ds.Estimate | None,
    elapsed: float,
    caught: list[str],
    error: str,
    failed_as_empty: bool,
    max_force: float | None = None,
) -> dict[str, Any]:
    """Everything recorded of one frame (``max_force``: the fit's force bound, N)."""
    success = est is not None and est.success
    if est is None:
        reason = f"raised {error}"
    elif not est.success:
        reason = f"{est.status.code.value}: {est.status.message}"
    else:
        reason = ""
    contacts = () if est is None or (failed_as_empty and not success) else est.contacts
    s = score_contacts(contacts, gt.load_pieces.tolist(), gt.load_forces.tolist(), n=gt.n)
    ext = [c for c in contacts if not c.clamp]
    bound = max_force if max_force is not None else math.inf
    diag = {} if est is None else est.diagnostics
    return {
        "group": group,
        "scene": index,
        "draw": draw,
        "rest_rms": gt.spec.rest_curvature,
        "settled": gt.converged,
        "true_pieces": gt.load_pieces.tolist(),
        "true_force_N": [round(float(np.linalg.norm(f)), 4) for f in gt.load_forces],
        "est_sections": [(c.first_piece, c.last_piece) for c in ext],
        "est_force_N": [round(c.magnitude, 4) for c in ext],
        "tp": s.tp,
        "fp": s.fp,
        "fn": s.fn,
        "invented": s.invented,
        "invented_near_clamp": s.invented_near_clamp,
        "at_force_bound": sum(float(np.abs(c.force).max()) >= 0.98 * bound for c in ext),
        "largest_invented_N": s.largest_invented,
        "errors": s.errors,
        "angles": s.angles,
        "found": s.found,
        "success": success,
        "reason": reason,
        "warnings": caught,
        "chi2_dof": float(diag.get("chi2_dof", math.nan)),
        "time_s": elapsed,
    }


def _quantile(values: Sequence[float], q: float) -> float:
    return float(np.quantile(values, q)) if len(values) else math.nan


def summarise(group: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The group's row of the table."""
    counts = metrics.DetectionCounts(
        tp=sum(r["tp"] for r in rows), fp=sum(r["fp"] for r in rows), fn=sum(r["fn"] for r in rows)
    )
    errors = [e for r in rows for e in r["errors"]]
    angles = [a for r in rows for a in r["angles"]]
    reasons = Counter(r["reason"].split(":")[0] for r in rows if not r["success"])
    kinds = Counter(w.split(":")[0] for r in rows for w in r["warnings"])
    k = GROUPS[group][1]
    target = TARGETS[group]
    s: dict[str, Any] = {
        "group": group,
        "K": k,
        "curved": GROUPS[group][0],
        "scenes": len({r["scene"] for r in rows}),
        "frames": len(rows),
        "unsettled_scenes": len({r["scene"] for r in rows if not r["settled"]}),
        "invented_frames": sum(r["invented"] > 0 for r in rows),
        "invented_sections": sum(r["invented"] for r in rows),
        "invented_near_clamp": sum(r["invented_near_clamp"] for r in rows),
        "sections_at_force_bound": sum(r["at_force_bound"] for r in rows),
        "largest_invented_N": max((r["largest_invented_N"] for r in rows), default=0.0),
        "recall": counts.recall if k else math.nan,
        "precision": counts.precision if k else math.nan,
        "f1": counts.f1 if k else math.nan,
        "median_error": _quantile(errors, 0.5),
        "p90_error": _quantile(errors, 0.9),
        "median_angle": _quantile(angles, 0.5),
        "median_chi2_dof": float(np.nanmedian([r["chi2_dof"] for r in rows]))
        if any(np.isfinite(r["chi2_dof"]) for r in rows)
        else math.nan,
        "median_time_s": _quantile([r["time_s"] for r in rows], 0.5),
        "max_time_s": max(r["time_s"] for r in rows),
        "failures": sum(not r["success"] for r in rows),
        "failure_reasons": "; ".join(f"{n}× {k_}" for k_, n in reasons.most_common()),
        "warnings": "; ".join(f"{n}× {k_}" for k_, n in kinds.most_common()),
        "target": target.text(),
    }
    s["meets_target"] = target.met(s)
    return s


def _pct(v: float, digits: int = 0) -> str:
    return "–" if not np.isfinite(v) else f"{100 * v:.{digits}f}%"


def _num(v: float, fmt: str) -> str:
    return "–" if not np.isfinite(v) else format(v, fmt)


def table(summaries: list[dict[str, Any]]) -> str:
    """The markdown table of the group rows."""
    lines = [
        "| group | K | frames | invented frames | recall | precision | F1 | median err | "
        "p90 err | median angle ° | median χ²/dof | median time s | failures | target | met |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summaries:
        inv = f"{s['invented_frames']} ({_pct(s['invented_frames'] / max(s['frames'], 1))})"
        lines.append(
            f"| {s['group']} | {s['K']} | {s['frames']} | {inv} | {_pct(s['recall'])} | "
            f"{_pct(s['precision'])} | {_num(s['f1'], '.2f')} | {_pct(s['median_error'], 1)} | "
            f"{_pct(s['p90_error'], 1)} | {_num(s['median_angle'], '.2f')} | "
            f"{_num(s['median_chi2_dof'], '.2f')} | {_num(s['median_time_s'], '.2f')} | "
            f"{s['failures']} | {s['target']} | {'yes' if s['meets_target'] else 'NO'} |"
        )
    return "\n".join(lines)


def _write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for r in rows:
            w.writerow({k: json.dumps(v) if isinstance(v, list) else v for k, v in r.items()})


def _default_cache() -> Path:
    from ds2f_opt.lab.paths import default_cache_dir

    return default_cache_dir() / "rest_noise"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=16, help="scenes per group")
    ap.add_argument("--draws", type=int, default=1, help="noise draws per scene")
    ap.add_argument("--groups", nargs="+", choices=tuple(GROUPS), default=list(GROUPS))
    ap.add_argument("--sigma", type=float, default=SIGMA * 1e3, help="node noise σ in mm")
    ap.add_argument("--seed", type=int, default=0, help="seed of the noise draws")
    ap.add_argument(
        "--loads",
        choices=("small", "camera"),
        default="small",
        help="small: ±0.3 N components; camera: fit_noise.py's 0.3-1.5 N",
    )
    ap.add_argument("--method", default="fit", help="fit (default), svd or convex")
    ap.add_argument(
        "--options", type=json.loads, default={}, help="JSON dict of extra method options"
    )
    ap.add_argument("--no-noise-given", action="store_true", help="leave out noise=σ")
    ap.add_argument(
        "--exact-clamp-nodes", action="store_true", help="no noise on the clamp pieces' nodes"
    )
    ap.add_argument("--rest-given", action="store_true", help="pass the true rest shape")
    ap.add_argument(
        "--failed-as-empty",
        action="store_true",
        help="a failed estimate (success=False) detects nothing",
    )
    ap.add_argument("--cache", type=Path, default=None, help="default $DS2F_OPT_CACHE/rest_noise")
    ap.add_argument("--out", type=Path, default=None, help="CSV of the group rows")
    ap.add_argument("--verbose", action="store_true", help="print every frame")
    ap.add_argument("--sim-only", action="store_true", help="fill the cache, estimate nothing")
    args = ap.parse_args(argv)
    if not isinstance(args.options, dict):
        ap.error("--options must be a JSON object")
    if args.cache is None:
        args.cache = _default_cache()
    return args


def _frame_line(r: dict[str, Any]) -> str:
    errs = ", ".join(f"{100 * e:.1f}%" for e in r["errors"])
    angs = ", ".join(f"{a:.1f}°" for a in r["angles"])
    flag = "" if r["success"] else f" FAILED ({r['reason'][:80]})"
    settled = "" if r["settled"] else " UNSETTLED"
    return (
        f"{r['group']} scene {r['scene']} draw {r['draw']} rms {r['rest_rms']:.2f}{settled}: "
        f"true {r['true_pieces']} {r['true_force_N']} N | est {r['est_sections']} "
        f"{r['est_force_N']} N | err [{errs}] angle [{angs}] invented {r['invented']} "
        f"at bound {r['at_force_bound']} "
        f"χ²/dof {r['chi2_dof']:.2f} t {r['time_s']:.2f}s{flag}"
        + (f" warnings {r['warnings']}" if r["warnings"] else "")
    )


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    args = parse_args(argv)
    sim_fp = sim_fingerprint()
    options = dict(args.options)
    print(
        f"method {args.method} options {options} σ {args.sigma} mm noise given "
        f"{not args.no_noise_given} clamp nodes {'exact' if args.exact_clamp_nodes else 'noisy'} "
        f"rest given {args.rest_given} loads {args.loads} cache {args.cache} (sim {sim_fp})",
        flush=True,
    )
    t_start = time.perf_counter()
    sim_times: list[float] = []
    scenes: dict[str, list[GroundTruth]] = {}
    for group in args.groups:
        scenes[group] = []
        for i in range(args.scenes):
            gt, elapsed = scene(group, i, args.cache, sim_fp, args.loads)
            if elapsed is not None:
                sim_times.append(elapsed)
            if not gt.converged:
                print(f"warning: {group} scene {i} did not settle (max|qvel| {gt.max_qvel:.2g})")
            scenes[group].append(gt)
    n_scenes = sum(len(v) for v in scenes.values())
    print(
        f"scenes: {n_scenes}, simulated {len(sim_times)} in {sum(sim_times):.1f} s "
        f"(median {_quantile(sim_times, 0.5):.2f} s per scene), {n_scenes - len(sim_times)} "
        "from the cache",
        flush=True,
    )
    if args.sim_only:
        return []
    # warm-up (the kernels' compile or load), not timed; an estimate that raises here (bad
    # --options, rest= not honoured, ...) would raise on every frame: stop
    first = scenes[args.groups[0]][-1]
    error = run_estimate(first, np.array(first.nodes), args, options)[3]
    if error:
        raise SystemExit(f"rest_noise: the estimate raised on a noise-free frame: {error}")

    summaries, frames = [], []
    t_est = time.perf_counter()
    for group in args.groups:
        bound = options.get("max_force")
        if bound is None and args.method == "fit":
            ei, length = first.material.bend_stiffness, WIRE_LENGTH
            bound = MAX_FORCE_FACTOR * ei / length**2
        curved, k = GROUPS[group]
        rows = []
        for i, gt in enumerate(scenes[group]):
            for d in range(args.draws):
                rng = np.random.default_rng([args.seed, int(curved), k, i, d])
                nodes = noisy_nodes(gt, args.sigma * 1e-3, rng, args.exact_clamp_nodes)
                est, elapsed, caught, error = run_estimate(gt, nodes, args, options)
                r = frame_row(
                    group, i, d, gt, est, elapsed, caught, error, args.failed_as_empty, bound
                )
                rows.append(r)
                if args.verbose:
                    print(_frame_line(r), flush=True)
        s = summarise(group, rows)
        summaries.append(s)
        frames.extend(rows)
        if args.verbose:
            print(table([s]).splitlines()[-1], flush=True)
    est_total = time.perf_counter() - t_est
    print()
    print(table(summaries))
    print()
    for s in summaries:
        if s["failures"] or s["warnings"] or s["unsettled_scenes"] or s["invented_sections"]:
            print(
                f"{s['group']}: failures {s['failure_reasons'] or 0}; warnings "
                f"{s['warnings'] or 0}; unsettled scenes {s['unsettled_scenes']}; largest "
                f"invented {s['largest_invented_N']:.3f} N; invented sections "
                f"{s['invented_sections']}, {s['invented_near_clamp']} of them within "
                f"{NEAR_CLAMP} pieces of a clamp; sections at the force bound "
                f"{s['sections_at_force_bound']}"
            )
    print(
        f"estimates: {len(frames)} frames in {est_total:.1f} s (median "
        f"{_quantile([r['time_s'] for r in frames], 0.5):.2f} s per frame); total "
        f"{time.perf_counter() - t_start:.1f} s"
    )
    if args.out is not None:
        _write_csv(args.out, summaries)
        _write_csv(args.out.with_name(args.out.stem + "_frames.csv"), frames)
    return summaries


if __name__ == "__main__":
    main()
