"""The experiment runner: scenarios, cached equilibria, parallel evaluation, tables and figures.

A *study* is a TOML file ``experiments/NAME.toml`` (read with :mod:`tomllib`) describing

- ``[scenes]``: the ground-truth scenarios — a seeded random design over the number of
  contacts K, their spacing, magnitudes, directions (including nearly tangential ones) and
  points of application, both scene kinds and several piece counts (``design = "random"``), or
  the paper's simulation experiments P1 (``"p1"``: force magnitude and direction varied at the
  centre of the wire) and P2 (``"p2"``: the point of application moved along the wire);
- ``[evaluation]``: node noise σ (mm), positions only or with the simulator's frames, and for
  positions only the twist mode (``"solve"`` / ``"zero"``);
- ``[[methods]]``: labelled estimator configurations (``method`` and ``options`` of
  :func:`ds2f_opt.estimate`);
- ``[report]``: which tables and figures to write;
- ``[quick]``: overrides for the tiny configuration run by the test suite.

Each scenario is simulated once (MuJoCo, :mod:`ds2f_opt.sim`) and its equilibrium cached as a
``GroundTruth`` ``.npz`` keyed by a hash of the scenario and of the simulator's source; every
estimate is cached as JSON keyed by the scenario, the evaluation setting, the method and a hash
of the estimator source (so editing an estimator re-runs its estimates, editing the simulator
re-simulates).  An interrupted study resumes from these caches.  Scenarios run in this process
(``workers=1``), a local process pool (spawned workers, one BLAS thread each) or on a Dask
distributed cluster (``scheduler=ADDRESS``; the workers need ``ds2f_opt`` installed and write
to the cache path they are given, so give the cluster a shared directory or accept one cache
per machine).  One scenario (its simulation and all its estimates) is one task.

Outputs (``docs/results/NAME/`` by default): ``rows.csv`` (one row per scenario × setting ×
method), ``contacts.csv`` (one row per true contact) and ``scenarios.csv`` (these three under
``.cache/results/NAME/`` with ``report.raw = "cache"``), ``summary.csv``, ``tables.md``,
``timings.md``, PNG figures, the config (``config.toml``), ``run.json`` (package version,
seed, git commit, timings) and ``runs.jsonl`` (every run's record appended).  Numbers other
than timings are reproducible from the config.

Run: ``ds2f-opt experiment NAME`` or ``python -m ds2f_opt.study NAME`` (``--quick``,
``--workers N``, ``--scheduler ADDRESS``, ``--out DIR``, ``--cache DIR``, ``--recompute``).
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import contextlib
import copy
import csv
import datetime as _dt
import hashlib
import json
import math
import multiprocessing
import os
import shutil
import subprocess
import sys
import time
import tomllib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .metrics import (
    DetectionCounts,
    angle_difference,
    paper_table_row,
    score_estimate,
    true_contacts,
)
from .results import Contact, Estimate, Status
from .rod import FloatArray, Rod, minimal_rotations

__all__ = [
    "EvalSpec",
    "LoadSpec",
    "MethodSpec",
    "Scenario",
    "aggregate",
    "aggregate_contacts",
    "build_evals",
    "build_scenarios",
    "build_tasks",
    "evaluate_scenario",
    "find_config",
    "load_config",
    "main",
    "noisy_rod",
    "observe",
    "run_experiment",
    "run_tasks",
]

_PACKAGE_DIR = Path(__file__).resolve().parent
_REPO_DIR = _PACKAGE_DIR.parent
#: Source of the estimators: a change invalidates cached estimates.
_ESTIMATOR_SOURCES = (
    "estimate.py",
    "problem.py",
    "mechanics.py",
    "elastic.py",
    "so3.py",
    "statics.py",
    "rod.py",
    "results.py",
    "io.py",
    "_jit.py",
    "solvers",
)
#: Source of the simulator: a change invalidates cached equilibria.
_SIM_SOURCES = ("sim",)
_INPUTS = ("frames", "positions")
_TWISTS = ("solve", "zero")
_DESIGNS = ("random", "p1", "p2")


# --- configuration ---------------------------------------------------------------------------


def find_config(name: str | Path) -> Path:
    """Path of a study config: a ``.toml`` path, or ``NAME`` in ``./experiments`` or the repo's.

    Raises
    ------
    ValueError
        If no such file exists.
    """
    p = Path(name)
    candidates = [p] if p.suffix == ".toml" else []
    candidates += [
        Path.cwd() / "experiments" / f"{name}.toml",
        _REPO_DIR / "experiments" / f"{name}.toml",
        _PACKAGE_DIR / "experiments" / f"{name}.toml",
    ]
    for c in candidates:
        if c.is_file():
            return c.resolve()
    known = sorted(
        {q.stem for d in (_REPO_DIR / "experiments",) if d.is_dir() for q in d.glob("*.toml")}
    )
    raise ValueError(
        f"no study config named {str(name)!r}; expected one of {known} or a .toml path"
    )


def _merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = copy.deepcopy(base)
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = _merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def load_config(name: str | Path, *, quick: bool = False) -> dict[str, Any]:
    """Read a study config; with ``quick``, apply its ``[quick]`` table of overrides.

    ``quick.methods`` may be a list of method labels (a subset of ``[[methods]]``) instead of
    a list of method tables.
    """
    path = find_config(name)
    with path.open("rb") as fh:
        cfg = tomllib.load(fh)
    over = cfg.pop("quick", {})
    if quick:
        over = dict(over)
        labels = over.pop("methods", None)
        cfg = _merge(cfg, over)
        if labels is not None:
            if all(isinstance(x, str) for x in labels):
                by_label = {m["label"]: m for m in cfg.get("methods", [])}
                missing = [x for x in labels if x not in by_label]
                if missing:
                    raise ValueError(f"quick.methods names unknown labels {missing}")
                cfg["methods"] = [by_label[x] for x in labels]
            else:
                cfg["methods"] = labels
    cfg.setdefault("name", path.stem)
    cfg["_path"] = str(path)
    cfg["_quick"] = bool(quick)
    _validate_config(cfg)
    return cfg


def _validate_config(cfg: Mapping[str, Any]) -> None:
    if "seed" not in cfg or not isinstance(cfg["seed"], int):
        raise ValueError(f"study config needs an integer 'seed', got {cfg.get('seed')!r}")
    scenes = cfg.get("scenes", {})
    design = scenes.get("design", "random")
    if design not in _DESIGNS:
        raise ValueError(f"scenes.design must be one of {_DESIGNS}, got {design!r}")
    ev = cfg.get("evaluation", {})
    for x in ev.get("inputs", ["frames"]):
        if x not in _INPUTS:
            raise ValueError(f"evaluation.inputs must be among {_INPUTS}, got {x!r}")
    for x in ev.get("twist", ["solve"]):
        if x not in _TWISTS:
            raise ValueError(f"evaluation.twist must be among {_TWISTS}, got {x!r}")
    methods = cfg.get("methods", [])
    if not methods:
        raise ValueError("study config needs at least one [[methods]] table")
    labels = [m.get("label") for m in methods]
    if len(set(labels)) != len(labels) or not all(isinstance(x, str) for x in labels):
        raise ValueError(f"[[methods]] need distinct string labels, got {labels}")


# --- scenarios -------------------------------------------------------------------------------


@dataclass(frozen=True)
class LoadSpec:
    """A point load of a scenario: piece, force (N, world frame) and fraction along the piece."""

    piece: int
    force: tuple[float, float, float]
    fraction: float = 0.5


@dataclass(frozen=True)
class Scenario:
    """One ground-truth equilibrium to simulate.

    Attributes
    ----------
    index : int
        Position in the study (the order of rows in the outputs).
    kind : str
        Scene kind of :class:`ds2f_opt.sim.SceneSpec` (``"clamped"`` or ``"dangling"``).
    n_pieces : int
    loads : tuple of LoadSpec
    scene : tuple of (str, value)
        Further ``SceneSpec`` keyword arguments from the config.
    tags : tuple of (str, value)
        Design labels copied into every output row (K, repetition, P1/P2 step ...).
    """

    index: int
    kind: str
    n_pieces: int
    loads: tuple[LoadSpec, ...]
    scene: tuple[tuple[str, Any], ...] = ()
    tags: tuple[tuple[str, Any], ...] = ()

    def spec_dict(self) -> dict[str, Any]:
        """The physical content of the scenario (what its equilibrium depends on)."""
        return {
            "kind": self.kind,
            "n_pieces": self.n_pieces,
            "scene": [[k, v] for k, v in self.scene],
            "loads": [[ld.piece, list(ld.force), ld.fraction] for ld in self.loads],
        }

    def key(self, sim_fingerprint: str = "") -> str:
        """Hash of the scenario's physical content and of the simulator's source."""
        blob = json.dumps({"spec": self.spec_dict(), "sim": sim_fingerprint}, sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:24]


@dataclass(frozen=True)
class MethodSpec:
    """A labelled estimator configuration (``ds2f_opt.estimate(method=..., **options)``).

    Attributes
    ----------
    label, method : str
    options : str
        Keyword arguments of the method as canonical JSON (hashable, exact).
    smooth : str or None
        Smooth the observed nodes first with :func:`ds2f_opt.io.smooth` (``"bending"``,
        ``"energy"``), keeping the clamp pieces' nodes; ``smooth_options`` as JSON.
    inputs, twist, noise_mm : tuple or None
        Restrict the settings the method is run in (``None``: all of the study's).
    only : str
        Restrict the scenes, as JSON ``{column: [values]}`` over the scenario columns
        (``kind``, ``n``, ``K``, ...), e.g. ``only = { n = [32], K = [1, 2, 3] }``.
    pass_noise : bool
        Pass the true σ as ``noise=`` (to the smoother and the method) when σ > 0.
    """

    label: str
    method: str
    options: str = "{}"
    smooth: str | None = None
    smooth_options: str = "{}"
    inputs: tuple[str, ...] | None = None
    twist: tuple[str, ...] | None = None
    noise_mm: tuple[float, ...] | None = None
    only: str = "{}"
    pass_noise: bool = True

    @classmethod
    def from_config(cls, m: Mapping[str, Any]) -> MethodSpec:
        known = {
            "label",
            "method",
            "options",
            "smooth",
            "smooth_options",
            "inputs",
            "twist",
            "noise_mm",
            "only",
            "pass_noise",
        }
        unknown = sorted(set(m) - known)
        if unknown:
            raise ValueError(
                f"[[methods]] {m.get('label')!r}: unknown keys {unknown}; expected {sorted(known)}"
            )

        def opt(key: str, conv: Callable[[Any], Any]) -> Any:
            return None if key not in m else tuple(conv(x) for x in m[key])

        return cls(
            label=str(m["label"]),
            method=str(m.get("method", m["label"])),
            options=json.dumps(dict(m.get("options", {})), sort_keys=True),
            smooth=None if m.get("smooth") in (None, "none") else str(m["smooth"]),
            smooth_options=json.dumps(dict(m.get("smooth_options", {})), sort_keys=True),
            inputs=opt("inputs", str),
            twist=opt("twist", str),
            noise_mm=opt("noise_mm", float),
            only=json.dumps(
                {str(k): list(v) for k, v in dict(m.get("only", {})).items()}, sort_keys=True
            ),
            pass_noise=bool(m.get("pass_noise", True)),
        )

    def applies_to(self, scenario: Scenario) -> bool:
        """Whether the method runs on a scenario (its ``only`` restriction)."""
        cols = {"kind": scenario.kind, "n": scenario.n_pieces, **dict(scenario.tags)}
        for key, values in json.loads(self.only).items():
            if key not in cols:
                raise ValueError(
                    f"{self.label!r}: 'only' names {key!r}, not a scenario column {sorted(cols)}"
                )
            if cols[key] not in values:
                return False
        return True

    @property
    def kwargs(self) -> dict[str, Any]:
        """The method options as keyword arguments."""
        out: dict[str, Any] = json.loads(self.options)
        return out

    def validate(self) -> None:
        """Raise ``ValueError`` for an unknown method, option or smoother (before a study runs)."""
        import importlib

        from .estimate import METHODS

        if self.method not in METHODS:
            raise ValueError(
                f"method {self.method!r} of {self.label!r} is not one of {sorted(METHODS)}"
            )
        allowed = getattr(importlib.import_module(METHODS[self.method]), "OPTIONS", None)
        if allowed is not None:
            allowed = (*allowed, "model")  # estimate()'s own keyword: the elastic model
            bad = sorted(set(self.kwargs) - set(allowed))
            if bad:
                raise ValueError(
                    f"{self.label!r}: unknown option(s) {bad} for method {self.method!r}; "
                    f"expected some of {sorted(allowed)}"
                )
        if self.smooth not in (None, "bending", "energy"):
            raise ValueError(
                f"{self.label!r}: smooth must be 'bending' or 'energy', got {self.smooth!r}"
            )


@dataclass(frozen=True)
class EvalSpec:
    """One evaluation of a scenario: noise, input mode, twist mode and method.

    Attributes
    ----------
    noise_mm : float
        Node noise σ (mm), added to every node except those of clamp pieces.
    input : {"frames", "positions"}
        The simulator's frames (twist known) or positions only.
    twist : {"given", "solve", "zero"}
        ``"given"`` with frames.
    method : MethodSpec
    """

    noise_mm: float
    input: str
    twist: str
    method: MethodSpec

    @property
    def setting(self) -> str:
        """``"frames"``, ``"positions/solve"`` or ``"positions/zero"``."""
        return "frames" if self.input == "frames" else f"positions/{self.twist}"

    def key(self) -> str:
        blob = json.dumps(
            {
                "noise_mm": self.noise_mm,
                "input": self.input,
                "twist": self.twist,
                "method": self.method.method,
                "options": self.method.kwargs,
                "smooth": self.method.smooth,
                "smooth_options": json.loads(self.method.smooth_options),
                "pass_noise": self.method.pass_noise,
            },
            sort_keys=True,
            default=str,
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:24]


def _fingerprint(names: Iterable[str]) -> str:
    h = hashlib.sha256()
    for name in names:
        p = _PACKAGE_DIR / name
        files = sorted(p.rglob("*.py")) if p.is_dir() else ([p] if p.is_file() else [])
        for f in files:
            h.update(str(f.relative_to(_PACKAGE_DIR)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


def estimator_fingerprint() -> str:
    """Hash of the estimator source (keys cached estimates)."""
    return _fingerprint(_ESTIMATOR_SOURCES)


def sim_fingerprint() -> str:
    """Hash of the simulator source (keys cached equilibria)."""
    return _fingerprint(_SIM_SOURCES)


def _rng(seed: int, *words: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, *map(int, words)]))


def _word(s: str) -> int:
    return int(hashlib.sha256(s.encode()).hexdigest()[:8], 16)


@dataclass(frozen=True)
class Reference:
    """What scenario generation needs of a scene: its clamp pieces and unloaded tangents.

    ``tangents`` (n, 3) are the piece tangents of the unloaded equilibrium (None when not
    needed); "nearly tangential" loads are drawn relative to them.
    """

    clamp_pieces: tuple[int, ...]
    free_ends: tuple[bool, bool]
    tangents: FloatArray | None = None


def _scene_spec(kind: str, n_pieces: int, scene: Sequence[tuple[str, Any]]) -> Any:
    from .sim import SceneSpec

    return SceneSpec(kind=kind, n_pieces=n_pieces, **dict(scene))


def _to_sim_loads(loads: Sequence[LoadSpec]) -> list[Any]:
    from .sim import Load

    return [Load(piece=ld.piece, force=tuple(ld.force), fraction=ld.fraction) for ld in loads]


def _atomic_save_gt(gt: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    gt.save(tmp)
    os.replace(tmp, path)


def ground_truth(scenario: Scenario, cache_dir: Path | None, sim_fp: str) -> tuple[Any, bool]:
    """The scenario's equilibrium from the cache, else simulated (and cached).

    Returns
    -------
    gt : ds2f_opt.sim.GroundTruth
    cached : bool
        Whether it came from the cache.
    """
    from .sim import GroundTruth, simulate

    path = None
    if cache_dir is not None:
        path = cache_dir / "equilibria" / f"{scenario.key(sim_fp)}.npz"
        if path.is_file():
            with contextlib.suppress(Exception):
                return GroundTruth.load(path), True
    gt = simulate(
        _scene_spec(scenario.kind, scenario.n_pieces, scenario.scene), _to_sim_loads(scenario.loads)
    )
    if path is not None:
        _atomic_save_gt(gt, path)
    return gt, False


def reference(
    kind: str,
    n_pieces: int,
    scene: Sequence[tuple[str, Any]],
    cache_dir: Path | None,
    sim_fp: str,
    *,
    tangents: bool = False,
) -> Reference:
    """Clamp pieces of a scene and, with ``tangents``, its unloaded equilibrium's tangents.

    The unloaded equilibrium is simulated (and cached) like any scenario.
    """
    clamps = tuple(int(c) for c in _scene_spec(kind, n_pieces, scene).clamp_pieces)
    free = (0 not in clamps, (n_pieces - 1) not in clamps)
    if not tangents:
        return Reference(clamps, free)
    gt, _ = ground_truth(Scenario(-1, kind, n_pieces, (), tuple(scene)), cache_dir, sim_fp)
    e = np.diff(np.asarray(gt.nodes, dtype=np.float64), axis=0)
    return Reference(clamps, free, e / np.linalg.norm(e, axis=1, keepdims=True))


def _allowed_pieces(ref: Reference, n: int, gap: int, end_gap: int) -> list[int]:
    """Pieces at least ``gap`` pieces from every clamp piece and ``end_gap`` from free ends."""
    out = []
    for p in range(n):
        if any(abs(p - c) <= gap for c in ref.clamp_pieces):
            continue
        if ref.free_ends[0] and p < end_gap:
            continue
        if ref.free_ends[1] and p > n - 1 - end_gap:
            continue
        out.append(p)
    return out


def _pick_pieces(
    rng: np.random.Generator, allowed: Sequence[int], k: int, gap: int
) -> list[int] | None:
    """``k`` pieces of ``allowed`` with more than ``gap`` pieces between consecutive ones.

    Exactly uniform over all such sets: the sets are counted by dynamic programming and drawn
    element by element with probabilities proportional to the counts.  None when no set exists.
    """
    if k == 0:
        return []
    a = sorted(int(p) for p in allowed)
    m = len(a)
    # count[r][i]: sets of size r whose smallest element is a[i]
    count = [[0] * m for _ in range(k + 1)]
    count[1] = [1] * m
    for r in range(2, k + 1):
        for i in range(m - 1, -1, -1):
            count[r][i] = sum(count[r - 1][j] for j in range(i + 1, m) if a[j] - a[i] > gap)
    if sum(count[k]) == 0:
        return None
    out: list[int] = []
    candidates = list(range(m))
    for r in range(k, 0, -1):
        w = np.array([count[r][i] for i in candidates], dtype=np.float64)
        i = candidates[int(rng.choice(len(candidates), p=w / w.sum()))]
        out.append(a[i])
        candidates = [j for j in range(i + 1, m) if a[j] - a[i] > gap]
    return out


def _direction(
    rng: np.random.Generator, tangent: FloatArray | None, tangential: bool, cone: Sequence[float]
) -> FloatArray:
    """A random unit direction; ``tangential``: within ``cone`` (deg range) of ±tangent."""
    if not tangential:
        v = rng.standard_normal(3)
        return v / np.linalg.norm(v)
    if tangent is None:
        raise ValueError("nearly tangential loads need the unloaded tangents of the scene")
    theta = math.radians(rng.uniform(cone[0], cone[1]))
    t = tangent * (1.0 if rng.random() < 0.5 else -1.0)
    a = np.array([1.0, 0.0, 0.0]) if abs(t[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    u = np.cross(t, a)
    u /= np.linalg.norm(u)
    w = np.cross(t, u)
    phi = rng.uniform(0.0, 2 * math.pi)
    return math.cos(theta) * t + math.sin(theta) * (math.cos(phi) * u + math.sin(phi) * w)


def _random_design(
    cfg: Mapping[str, Any], refs: Callable[[str, int], Reference]
) -> tuple[list[Scenario], list[str]]:
    sc = cfg["scenes"]
    seed = int(cfg["seed"])
    scene = tuple(sorted(sc.get("scene", {}).items()))
    gap = int(sc.get("min_gap", 3))
    clamp_gap = int(sc.get("clamp_gap", gap))
    end_gap = int(sc.get("end_gap", 2))
    mag = sc.get("magnitude", [0.3, 1.5])
    tang_frac = float(sc.get("tangential_fraction", 0.2))
    cone = sc.get("tangential_cone_deg", [5.0, 20.0])
    off_frac = float(sc.get("off_centre_fraction", 0.5))
    off_range = sc.get("off_centre_range", [0.1, 0.9])
    scenarios: list[Scenario] = []
    skipped: list[str] = []
    idx = 0
    for kind in sc.get("kinds", ["clamped"]):
        for n in sc.get("n_pieces", [32]):
            ref = refs(kind, int(n))
            allowed = _allowed_pieces(ref, int(n), clamp_gap, end_gap)
            for k in sc.get("contacts", [1]):
                reps = int(dict(sc.get("repeats_for_n", {})).get(str(n), sc.get("repeats", 1)))
                for rep in range(reps):
                    rng = _rng(seed, _word(kind), int(n), int(k), rep)
                    pieces = _pick_pieces(rng, allowed, int(k), gap)
                    if pieces is None:
                        skipped.append(f"{kind} n={n} K={k} rep={rep}: no room for K contacts")
                        continue
                    loads = []
                    n_tang = 0
                    for p in pieces:
                        tangential = bool(rng.random() < tang_frac)
                        n_tang += tangential
                        t = None if ref.tangents is None else ref.tangents[p]
                        d = _direction(rng, t, tangential, cone)
                        m = float(rng.uniform(mag[0], mag[1]))
                        off = bool(rng.random() < off_frac)
                        frac = float(rng.uniform(*off_range)) if off else 0.5
                        loads.append(LoadSpec(p, tuple(float(x) for x in m * d), frac))
                    tags = (("K", int(k)), ("rep", rep), ("n_tangential", n_tang))
                    scenarios.append(Scenario(idx, kind, int(n), tuple(loads), scene, tags))
                    idx += 1
    return scenarios, skipped


def _centre_piece(ref: Reference, n: int) -> int:
    """The piece at the centre of the wire between the clamps (of the whole wire without two)."""
    c = sorted(ref.clamp_pieces)
    if len(c) >= 2:
        return (c[0] + c[-1]) // 2
    return n // 2


def _p1_design(
    cfg: Mapping[str, Any], refs: Callable[[str, int], Reference]
) -> tuple[list[Scenario], list[str]]:
    """P1: magnitude and direction varied at the centre piece, one frame per step.

    The force follows a path over the sphere of directions: azimuth ``turns · 2π · s`` about
    the world z axis and elevation ``elevation_deg · sin(2π s)``, with the magnitude a
    triangle wave between the two magnitude bounds (s = step / steps).  One series per scene
    kind and piece count.
    """
    sc = cfg["scenes"]
    scene = tuple(sorted(sc.get("scene", {}).items()))
    steps = int(sc.get("steps", 24))
    lo, hi = sc.get("magnitude", [0.3, 1.5])
    turns = float(sc.get("turns", 1.0))
    elev = math.radians(float(sc.get("elevation_deg", 60.0)))
    frac = float(sc.get("fraction", 0.5))
    out: list[Scenario] = []
    for kind in sc.get("kinds", ["dangling"]):
        for n in sc.get("n_pieces", [32]):
            n = int(n)
            piece = int(sc.get("piece", _centre_piece(refs(kind, n), n)))
            for k in range(steps):
                s = k / steps
                az = 2 * math.pi * turns * s
                el = elev * math.sin(2 * math.pi * s)
                d = np.array(
                    [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
                )
                tri = 1.0 - abs(2.0 * ((2.0 * s) % 1.0) - 1.0)
                m = lo + (hi - lo) * tri
                load = LoadSpec(piece, tuple(float(x) for x in m * d), frac)
                tags = (("step", k), ("K", 1))
                out.append(Scenario(len(out), kind, n, (load,), scene, tags))
    return out, []


def _p2_design(
    cfg: Mapping[str, Any], refs: Callable[[str, int], Reference]
) -> tuple[list[Scenario], list[str]]:
    """P2: a fixed force whose point of application moves along the wire, piece by piece.

    Pieces from ``first_piece`` to ``last_piece`` (default: every piece between the clamps at
    least ``clamp_gap`` pieces from them) with a ``stride``, at the given ``fractions`` along
    each piece.  One series per scene kind and piece count.
    """
    sc = cfg["scenes"]
    scene = tuple(sorted(sc.get("scene", {}).items()))
    gap = int(sc.get("clamp_gap", 3))
    stride = int(sc.get("stride", 1))
    force = tuple(float(x) for x in sc.get("force", [0.0, 0.5, -0.5]))
    out: list[Scenario] = []
    for kind in sc.get("kinds", ["dangling"]):
        for n in sc.get("n_pieces", [32]):
            n = int(n)
            ref = refs(kind, n)
            allowed = _allowed_pieces(ref, n, gap, int(sc.get("end_gap", 2)))
            c = sorted(ref.clamp_pieces)
            if len(c) >= 2:
                allowed = [p for p in allowed if c[0] < p < c[-1]]
            if not allowed:
                raise ValueError(
                    f"P2 design: no piece of the {kind} scene with {n} pieces is more than "
                    f"clamp_gap={gap} pieces from the clamps {c}"
                )
            first = int(sc.get("first_piece", allowed[0]))
            last = int(sc.get("last_piece", allowed[-1]))
            k = 0
            for p in range(first, last + 1, stride):
                for frac in sc.get("fractions", [0.5]):
                    load = LoadSpec(p, force, float(frac))
                    tags = (("step", k), ("K", 1))
                    out.append(Scenario(len(out), kind, n, (load,), scene, tags))
                    k += 1
    return out, []


def build_scenarios(
    cfg: Mapping[str, Any], cache_dir: Path | None = None
) -> tuple[list[Scenario], list[str]]:
    """The study's scenarios (and notes on skipped combinations), deterministic in the seed.

    Each random scenario draws from its own stream seeded by (seed, kind, n, K, repetition),
    so adding grid values does not change the others.
    """
    sim_fp = sim_fingerprint()
    memo: dict[tuple[str, int], Reference] = {}
    scene = tuple(sorted(cfg.get("scenes", {}).get("scene", {}).items()))

    design = cfg.get("scenes", {}).get("design", "random")
    need_tangents = (
        design == "random" and float(cfg.get("scenes", {}).get("tangential_fraction", 0.2)) > 0
    )

    def refs(kind: str, n: int) -> Reference:
        if (kind, n) not in memo:
            memo[(kind, n)] = reference(kind, n, scene, cache_dir, sim_fp, tangents=need_tangents)
        return memo[(kind, n)]

    return {"random": _random_design, "p1": _p1_design, "p2": _p2_design}[design](cfg, refs)


def build_evals(cfg: Mapping[str, Any]) -> list[EvalSpec]:
    """Every (noise, input, twist, method) evaluation of the config, in a fixed order."""
    ev = cfg.get("evaluation", {})
    methods = [MethodSpec.from_config(m) for m in cfg["methods"]]
    out = []
    for sigma in ev.get("noise_mm", [0.0]):
        for inp in ev.get("inputs", ["frames"]):
            twists = ["given"] if inp == "frames" else list(ev.get("twist", ["solve"]))
            for tw in twists:
                for m in methods:
                    if m.inputs is not None and inp not in m.inputs:
                        continue
                    if m.twist is not None and tw != "given" and tw not in m.twist:
                        continue
                    if m.noise_mm is not None and float(sigma) not in m.noise_mm:
                        continue
                    out.append(EvalSpec(float(sigma), inp, tw, m))
    return out


# --- evaluation ------------------------------------------------------------------------------


def _clamp_nodes(clamp_pieces: Iterable[int]) -> list[int]:
    return sorted({j for c in clamp_pieces for j in (int(c), int(c) + 1)})


def noisy_rod(gt: Any, sigma_m: float, frames: bool, noise: FloatArray | None = None) -> Rod:
    """The observed rod: true nodes plus ``sigma_m ·`` unit noise, except at clamp nodes.

    Parameters
    ----------
    gt : GroundTruth
    sigma_m : float
        Noise standard deviation (m).
    frames : bool
        Keep the simulator's frames (turned onto the noisy tangents by the minimal rotation,
        i.e. the twist about the tangent is kept) or positions only (zero-twist frames).
    noise : ndarray, shape (n+1, 3), optional
        Standard normal draws (the same for every σ of a scenario); required if σ > 0.
    """
    nodes = np.array(gt.nodes, dtype=np.float64)
    if sigma_m > 0:
        if noise is None or noise.shape != nodes.shape:
            raise ValueError(f"noise must have shape {nodes.shape} for sigma > 0")
        d = sigma_m * noise
        d[_clamp_nodes(np.atleast_1d(gt.clamp_pieces))] = 0.0
        nodes = nodes + d
    if not frames:
        return Rod(nodes)
    f = np.asarray(gt.rod(frames=True).frames)
    if sigma_m > 0:
        e = np.diff(nodes, axis=0)
        t = e / np.linalg.norm(e, axis=1, keepdims=True)
        f = minimal_rotations(f[:, :, 0], t) @ f
    return Rod(nodes, f)


def observe(gt: Any, ev: EvalSpec, unit_noise: FloatArray) -> tuple[Rod, float]:
    """The rod an estimator sees in evaluation ``ev``: noisy nodes, optionally smoothed.

    Returns the rod and the smoothing time (s).  Smoothing keeps the clamp pieces' nodes and
    gets the true σ when the method is told the noise (``pass_noise``); the simulator's frames
    (with frames input) are turned onto the smoothed tangents.
    """
    sigma = ev.noise_mm * 1e-3
    rod = noisy_rod(gt, sigma, ev.input == "frames", unit_noise)
    if ev.method.smooth is None:
        return rod, 0.0
    from .io import smooth

    t0 = time.perf_counter()
    nodes = smooth(
        rod.nodes,
        ev.method.smooth,
        noise=sigma if (ev.method.pass_noise and sigma > 0) else None,
        clamps=[int(c) for c in np.atleast_1d(gt.clamp_pieces)],
        **json.loads(ev.method.smooth_options),
    )
    elapsed = time.perf_counter() - t0
    if not rod.frames_given:
        return Rod(nodes), elapsed
    e = np.diff(nodes, axis=0)
    t = e / np.linalg.norm(e, axis=1, keepdims=True)
    f = minimal_rotations(rod.frames[:, :, 0], t) @ rod.frames
    return Rod(nodes, f), elapsed


def _estimate_record(est: Estimate, elapsed: float) -> dict[str, Any]:
    return {
        "success": bool(est.success),
        "status": est.status.code,
        "message": est.status.message[:300],
        "time_s": elapsed,
        "contacts": [
            {
                "first": c.first_piece,
                "last": c.last_piece,
                "point": c.point.tolist(),
                "force": c.force.tolist(),
                "torque": c.torque.tolist(),
                "clamp": c.clamp,
                "at_node": c.at_node,
                "at_end": c.at_end,
                "tangential_weak": c.tangential_weak,
            }
            for c in est.contacts
        ],
        "n_disturbed": int(np.count_nonzero(est.disturbed)),
    }


def _estimate_from_record(rec: Mapping[str, Any], n: int) -> Estimate:
    contacts = [
        Contact(
            c["first"],
            c["last"],
            c["point"],
            c["force"],
            c["torque"],
            at_end=c["at_end"],
            clamp=c["clamp"],
            at_node=c["at_node"],
            tangential_weak=c["tangential_weak"],
        )
        for c in rec["contacts"]
    ]
    return Estimate(
        contacts=tuple(contacts),
        disturbed=np.zeros(n, dtype=bool),
        internal_forces=np.zeros((n, 3)),
        status=Status(rec["success"], rec["status"], rec["message"]),
        method="cached",
    )


def _run_estimate(gt: Any, rod: Rod, ev: EvalSpec) -> dict[str, Any]:
    from .estimate import estimate

    kwargs: dict[str, Any] = ev.method.kwargs
    if ev.input == "positions":
        kwargs["twist"] = ev.twist
    if ev.method.pass_noise and ev.noise_mm > 0:
        kwargs["noise"] = ev.noise_mm * 1e-3
    kwargs["clamps"] = [int(c) for c in np.atleast_1d(gt.clamp_pieces)]
    t0 = time.perf_counter()
    try:
        est = estimate(
            rod,
            gt.material,
            method=ev.method.method,
            gravity=tuple(np.asarray(gt.gravity)),
            **kwargs,
        )
    except Exception as exc:  # a failure on one case is a result (options were validated)
        return _failed_record(f"{type(exc).__name__}: {exc}", time.perf_counter() - t0, rod.n)
    return _estimate_record(est, time.perf_counter() - t0)


def _failed_record(message: str, elapsed: float, n: int) -> dict[str, Any]:
    return {
        "success": False,
        "status": "exception",
        "message": message[:300],
        "time_s": elapsed,
        "contacts": [],
        "n_disturbed": n,
    }


@dataclass(frozen=True)
class Task:
    """A scenario and all its evaluations: the unit of parallel work."""

    scenario: Scenario
    evals: tuple[EvalSpec, ...]
    cache_dir: str | None
    sim_fp: str
    est_fp: str
    seed: int
    min_force: float = 0.0
    neighbour: int = 1
    recompute: bool = False


@dataclass
class TaskResult:
    """Rows of one scenario (one per evaluation, one per true contact and evaluation)."""

    index: int
    rows: list[dict[str, Any]] = field(default_factory=list)
    contact_rows: list[dict[str, Any]] = field(default_factory=list)
    sim_cached: bool = False
    estimates_cached: int = 0
    sim_time_s: float = 0.0
    estimate_time_s: float = 0.0


def _mean(xs: Sequence[float]) -> float:
    return float(np.mean(xs)) if len(xs) else math.nan


def _max(xs: Sequence[float]) -> float:
    return float(np.max(xs)) if len(xs) else math.nan


def evaluate_scenario(task: Task) -> TaskResult:
    """Simulate (or load) a scenario's equilibrium and run and score all its evaluations."""
    sc = task.scenario
    cache = None if task.cache_dir is None else Path(task.cache_dir)
    t0 = time.perf_counter()
    gt, sim_cached = ground_truth(sc, cache, task.sim_fp)
    res = TaskResult(sc.index, sim_cached=sim_cached, sim_time_s=time.perf_counter() - t0)
    loads, clamps = true_contacts(gt)
    true_nodes = np.asarray(gt.nodes, dtype=np.float64)
    n = true_nodes.shape[0] - 1
    skey = sc.key(task.sim_fp)
    unit_noise = _rng(task.seed, _word(skey), 7).standard_normal(true_nodes.shape)
    base = {
        "scenario": sc.index,
        "key": skey[:12],
        "kind": sc.kind,
        "n": sc.n_pieces,
        **dict(sc.tags),
    }
    sim_info = {
        "converged": int(bool(getattr(gt, "converged", True))),
        "sim_residual": float(getattr(gt, "balance_residual", math.nan)),
    }
    t1 = time.perf_counter()
    for ev in task.evals:
        rec = None
        path = None
        if cache is not None:
            path = cache / "estimates" / skey / f"{ev.key()}-{task.est_fp}.json"
            if path.is_file() and not task.recompute:
                with contextlib.suppress(Exception):
                    rec = json.loads(path.read_text())
                    res.estimates_cached += 1
        if rec is None:
            try:
                rod, smooth_s = observe(gt, ev, unit_noise)
            except ValueError as exc:  # e.g. noise folded the polyline back on itself
                rec = _failed_record(f"observation: {exc}", 0.0, n)
            else:
                rec = _run_estimate(gt, rod, ev)
                rec["time_s"] += smooth_s
                rec["smooth_s"] = smooth_s
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
                tmp.write_text(json.dumps(rec))
                os.replace(tmp, path)
        est = _estimate_from_record(rec, n)
        score = score_estimate(
            est,
            loads,
            true_nodes,
            clamps=clamps,
            min_force=task.min_force,
            neighbour=task.neighbour,
        )
        errs = [e for e in score.errors if e is not None]
        row = {
            **base,
            "sigma_mm": ev.noise_mm,
            "setting": ev.setting,
            "method": ev.method.label,
            "success": int(rec["success"]),
            "status": rec["status"],
            "tp": score.contacts.tp,
            "fp": score.contacts.fp,
            "fn": score.contacts.fn,
            "clamp_tp": score.clamps.tp,
            "clamp_fp": score.clamps.fp,
            "clamp_fn": score.clamps.fn,
            "sections": len(rec["contacts"]),
            "rel_err_mean": _mean([e.relative for e in errs]),
            "rel_err_max": _max([e.relative for e in errs]),
            "angle_deg_mean": _mean([e.angle_deg for e in errs]),
            "pos_mm_mean": _mean([1e3 * e.position_m for e in errs]),
            "time_s": rec["time_s"],
            **sim_info,
        }
        if len(loads) == 1:
            pr = paper_table_row(est, loads[0].force, loads[0].point)
            row.update(
                {
                    "paper_abs_N": pr.absolute_n,
                    "paper_angle_rad": pr.angle_rad,
                    "paper_rel": pr.relative,
                    "paper_angle_deg": pr.angle_deg,
                    "paper_pos_mm": pr.position_mm,
                }
            )
        res.rows.append(row)
        matched_est = {
            ti: est.contacts[ei] for ei, ti in score.matches if not est.contacts[ei].clamp
        }
        for ti, (tc, err) in enumerate(zip(loads, score.errors, strict=True)):
            ld = sc.loads[ti] if ti < len(sc.loads) else None
            crow = {
                **base,
                "sigma_mm": ev.noise_mm,
                "setting": ev.setting,
                "method": ev.method.label,
                "contact": ti,
                "piece": tc.piece,
                "fraction": ld.fraction if ld is not None else math.nan,
                "magnitude": float(np.linalg.norm(tc.force)),
                "tangent_angle_deg": _tangent_angle(tc.force, tc.tangent),
                "true_x": tc.point[0],
                "true_y": tc.point[1],
                "true_z": tc.point[2],
                "true_fx": tc.force[0],
                "true_fy": tc.force[1],
                "true_fz": tc.force[2],
                "matched": int(err is not None),
            }
            if err is not None:
                ec = matched_est[ti]
                crow.update(
                    {
                        "rel_err": err.relative,
                        "abs_err_N": err.absolute,
                        "angle_deg": err.angle_deg,
                        "pos_mm": 1e3 * err.position_m,
                        "pos_pieces": err.position_pieces,
                        "along_N": err.along,
                        "across_N": err.across,
                        "piece_offset": err.piece_offset,
                        "est_x": ec.point[0],
                        "est_y": ec.point[1],
                        "est_z": ec.point[2],
                        "est_fx": ec.force[0],
                        "est_fy": ec.force[1],
                        "est_fz": ec.force[2],
                    }
                )
            res.contact_rows.append(crow)
    res.estimate_time_s = time.perf_counter() - t1
    return res


def _tangent_angle(force: FloatArray, tangent: FloatArray) -> float:
    """Angle (deg, 0..90) between a force and the tangent line."""
    a = angle_difference(force, tangent)
    return min(a, 180.0 - a)


# --- execution -------------------------------------------------------------------------------


def build_tasks(
    cfg: Mapping[str, Any],
    scenarios: Sequence[Scenario],
    cache_dir: Path | None,
    *,
    recompute: bool = False,
) -> list[Task]:
    """One task per scenario with every evaluation of the config."""
    evals = tuple(build_evals(cfg))
    for m in {e.method for e in evals}:
        m.validate()
    ev = cfg.get("evaluation", {})
    sim_fp, est_fp = sim_fingerprint(), estimator_fingerprint()
    return [
        Task(
            scenario=s,
            evals=tuple(e for e in evals if e.method.applies_to(s)),
            cache_dir=None if cache_dir is None else str(cache_dir),
            sim_fp=sim_fp,
            est_fp=est_fp,
            seed=int(cfg["seed"]),
            min_force=float(ev.get("min_force", 0.0)),
            neighbour=int(ev.get("neighbour", 1)),
            recompute=recompute,
        )
        for s in scenarios
    ]


@contextlib.contextmanager
def _single_threaded_blas() -> Iterator[None]:
    """Child processes inherit one BLAS thread each (the pool supplies the parallelism)."""
    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in names}
    try:
        for k in names:
            os.environ[k] = "1"
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _progress(total: int, desc: str, enabled: bool | None) -> Any:
    from tqdm.auto import tqdm

    return tqdm(
        total=total, desc=desc, unit="scenario", disable=None if enabled is None else not enabled
    )


def run_tasks(
    tasks: Sequence[Task],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    desc: str = "study",
    progress: bool | None = None,
) -> list[TaskResult]:
    """Run tasks serially (``workers=1``), in a local process pool, or on a Dask cluster.

    Parameters
    ----------
    tasks : sequence of Task
    workers : int, optional
        Local processes (default: the number of cores); 1 runs in this process.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``); overrides ``workers``.
    progress : bool, optional
        Show a tqdm bar (default: only on a terminal).

    Returns
    -------
    list of TaskResult
        In the order of the tasks.
    """
    results: dict[int, TaskResult] = {}
    bar = _progress(len(tasks), desc, progress)
    try:
        if scheduler is not None:
            from distributed import Client, as_completed

            with Client(scheduler) as client:
                futures = client.map(evaluate_scenario, list(tasks), pure=False)
                for fut in as_completed(futures):
                    r = fut.result()
                    results[r.index] = r
                    bar.update(1)
        elif (workers or os.cpu_count() or 1) <= 1 or len(tasks) <= 1:
            for t in tasks:
                r = evaluate_scenario(t)
                results[r.index] = r
                bar.update(1)
        else:
            ctx = multiprocessing.get_context("spawn")
            with (
                _single_threaded_blas(),
                cf.ProcessPoolExecutor(
                    max_workers=workers or os.cpu_count(), mp_context=ctx
                ) as pool,
            ):
                futs = [pool.submit(evaluate_scenario, t) for t in tasks]
                try:
                    for fut in cf.as_completed(futs):
                        r = fut.result()
                        results[r.index] = r
                        bar.update(1)
                except BaseException:
                    for f in futs:
                        f.cancel()
                    raise
    finally:
        bar.close()
    return [results[t.scenario.index] for t in tasks]


# --- aggregation and tables ------------------------------------------------------------------


def _finite(xs: Iterable[Any]) -> list[float]:
    out = []
    for x in xs:
        if x is None or x == "":
            continue
        v = float(x)
        if math.isfinite(v):
            out.append(v)
    return out


def _median(xs: Sequence[float]) -> float:
    return float(np.median(xs)) if len(xs) else math.nan


def _q(xs: Sequence[float], q: float) -> float:
    return float(np.percentile(xs, q)) if len(xs) else math.nan


def aggregate(
    rows: Sequence[Mapping[str, Any]],
    contact_rows: Sequence[Mapping[str, Any]],
    by: Sequence[str],
) -> list[dict[str, Any]]:
    """Scores per group of rows: micro-averaged detection, force errors of matched contacts.

    Parameters
    ----------
    rows, contact_rows : sequences of dict
        From :func:`evaluate_scenario`.
    by : sequence of str
        Grouping columns (e.g. ``["method", "setting", "sigma_mm"]``).

    Returns
    -------
    list of dict
        One per group, sorted by the group values: ``frames``, ``P``, ``R``, ``F1`` (external
        contacts), ``clamp_F1``, ``success`` (fraction), ``rel_med``/``rel_p90`` (relative L2
        force error of matched contacts), ``angle_med`` (deg), ``pos_med_mm``,
        ``pos_med_pieces``, ``along_med``/``across_med`` (N), ``time_med_ms``.
    """
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(r.get(k) for k in by), []).append(r)
    cgroups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for r in contact_rows:
        cgroups.setdefault(tuple(r.get(k) for k in by), []).append(r)
    out = []
    for key in sorted(groups, key=lambda k: tuple((str(type(x)), x) for x in k)):
        g = groups[key]
        c = DetectionCounts()
        cc = DetectionCounts()
        for r in g:
            c = c + DetectionCounts(int(r["tp"]), int(r["fp"]), int(r["fn"]))
            cc = cc + DetectionCounts(int(r["clamp_tp"]), int(r["clamp_fp"]), int(r["clamp_fn"]))
        m = [r for r in cgroups.get(key, []) if int(r["matched"])]
        rel = _finite(r.get("rel_err") for r in m)
        out.append(
            {
                **dict(zip(by, key, strict=True)),
                "frames": len(g),
                "contacts": c.tp + c.fn,
                "P": c.precision,
                "R": c.recall,
                "F1": c.f1,
                "clamp_F1": cc.f1,
                "success": float(np.mean([int(r["success"]) for r in g])),
                "rel_med": _median(rel),
                "rel_p90": _q(rel, 90),
                "angle_med": _median(_finite(r.get("angle_deg") for r in m)),
                "pos_med_mm": _median(_finite(r.get("pos_mm") for r in m)),
                "pos_med_pieces": _median(_finite(r.get("pos_pieces") for r in m)),
                "along_med": _median(_finite(r.get("along_N") for r in m)),
                "across_med": _median(_finite(r.get("across_N") for r in m)),
                "time_med_ms": 1e3 * _median(_finite(r.get("time_s") for r in g)),
            }
        )
    return out


def aggregate_contacts(
    contact_rows: Sequence[Mapping[str, Any]], by: Sequence[str]
) -> list[dict[str, Any]]:
    """Per group of true contacts: count, recall ``R`` (matched fraction) and force errors."""
    groups: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for r in contact_rows:
        groups.setdefault(tuple(r.get(k) for k in by), []).append(r)
    out = []
    for key in sorted(groups, key=lambda k: tuple((str(type(x)), x) for x in k)):
        g = groups[key]
        m = [r for r in g if int(r["matched"])]
        rel = _finite(r.get("rel_err") for r in m)
        out.append(
            {
                **dict(zip(by, key, strict=True)),
                "contacts": len(g),
                "R": len(m) / len(g),
                "rel_med": _median(rel),
                "rel_p90": _q(rel, 90),
                "angle_med": _median(_finite(r.get("angle_deg") for r in m)),
                "pos_med_mm": _median(_finite(r.get("pos_mm") for r in m)),
                "along_med": _median(_finite(r.get("along_N") for r in m)),
                "across_med": _median(_finite(r.get("across_N") for r in m)),
            }
        )
    return out


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        if v == 0:
            return "0"
        if abs(v) >= 100:
            return f"{v:.0f}"
        if abs(v) >= 1:
            return f"{v:.3g}"
        return f"{v:.3f}" if abs(v) >= 0.01 else f"{v:.2g}"
    return str(v)


def markdown_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str],
    headers: Mapping[str, str] | None = None,
) -> str:
    """A GitHub markdown table of ``columns`` of ``rows`` (numbers to 3 significant digits)."""
    headers = headers or {}
    head = "| " + " | ".join(headers.get(c, c) for c in columns) + " |"
    sep = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(_fmt(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write dict rows to CSV (union of keys, in first-seen order; floats with repr)."""
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: _csv_value(r.get(k, "")) for k in cols})


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    if isinstance(v, np.generic):
        return _csv_value(v.item())
    return v


HEADERS = {
    "method": "method",
    "setting": "input",
    "sigma_mm": "σ (mm)",
    "frames": "frames",
    "contacts": "contacts",
    "P": "precision",
    "R": "recall",
    "F1": "F1",
    "clamp_F1": "clamp F1",
    "success": "success",
    "rel_med": "rel. L2 err (median)",
    "rel_p90": "rel. L2 err (p90)",
    "angle_med": "angle (°, median)",
    "pos_med_mm": "position (mm, median)",
    "pos_med_pieces": "position (pieces, median)",
    "along_med": "err ∥ tangent (N)",
    "across_med": "err ⊥ tangent (N)",
    "time_med_ms": "time/frame (ms, median)",
    "K": "K",
    "n": "n",
    "kind": "scene",
    "step": "step",
}

_SCORE_COLS = [
    "frames",
    "contacts",
    "P",
    "R",
    "F1",
    "rel_med",
    "rel_p90",
    "angle_med",
    "pos_med_mm",
]


# --- reports ---------------------------------------------------------------------------------


def _distinct(rows: Sequence[Mapping[str, Any]], key: str) -> list[Any]:
    return sorted({r.get(key) for r in rows}, key=lambda x: (str(type(x)), x))


def _figure(enabled: bool, fn: Callable[..., Path], *args: Any, **kwargs: Any) -> Path | None:
    """Call a plot function, or skip it (``figures=False``)."""
    return fn(*args, **kwargs) if enabled else None


def _report_sweep(
    cfg: Mapping[str, Any],
    rows: list[dict[str, Any]],
    crows: list[dict[str, Any]],
    out: Path,
    figures: bool = True,
) -> tuple[str, str]:
    from . import plot_sweeps

    parts = []
    title = cfg.get("title", cfg["name"])
    # report.focus: the methods of the tables by K, n, scene and load direction (all if unset)
    focus_labels = cfg.get("report", {}).get("focus")

    def focus(r: Mapping[str, Any]) -> bool:
        return focus_labels is None or r["method"] in focus_labels

    parts.append(f"### {title}: scores by method, input and noise\n")
    parts.append(
        "Detection: one-to-one matching, an estimated section matches a true contact on it or "
        "on a neighbouring piece; clamp sections scored separately; sections below "
        f"{float(cfg.get('evaluation', {}).get('min_force', 0.0))} N ignored. "
        "Force errors over matched contacts only.\n"
    )
    by_sigma = aggregate(rows, crows, ["method", "setting", "sigma_mm"])
    cols = [*_SCORE_COLS, "pos_med_pieces", "along_med", "across_med", "clamp_F1"]
    for setting in _distinct(by_sigma, "setting"):
        parts.append(f"\nInput: {setting}.\n")
        sel = [r for r in by_sigma if r["setting"] == setting]
        parts.append(markdown_table(sel, ["method", "sigma_mm", *cols], HEADERS))
    figs = []
    if len(_distinct(rows, "sigma_mm")) > 1:
        figs.append(
            _figure(
                figures,
                plot_sweeps.metric_vs,
                by_sigma,
                "sigma_mm",
                "F1",
                out / "f1_vs_noise.png",
                xlabel="node noise σ (mm)",
            )
        )
        figs.append(
            _figure(
                figures,
                plot_sweeps.metric_vs,
                by_sigma,
                "sigma_mm",
                "rel_med",
                out / "error_vs_noise.png",
                xlabel="node noise σ (mm)",
                ylabel="relative L2 force error (median)",
                log=True,
            )
        )
    if len(_distinct(rows, "K")) > 1:
        sig0 = min(_distinct(rows, "sigma_mm"))
        sel = [r for r in rows if r["sigma_mm"] == sig0 and focus(r)]
        csel = [r for r in crows if r["sigma_mm"] == sig0 and focus(r)]
        by_k = aggregate(sel, csel, ["method", "setting", "K"])
        parts.append(f"\n### {title}: scores by number of contacts K (σ = {_fmt(sig0)} mm)\n")
        parts.append(markdown_table(by_k, ["method", "setting", "K", *_SCORE_COLS], HEADERS))
        figs.append(
            _figure(
                figures,
                plot_sweeps.metric_vs,
                by_k,
                "K",
                "F1",
                out / "f1_vs_k.png",
                xlabel="contacts K",
            )
        )
        figs.append(
            _figure(
                figures,
                plot_sweeps.metric_vs,
                by_k,
                "K",
                "rel_med",
                out / "error_vs_k.png",
                xlabel="contacts K",
                ylabel="relative L2 force error (median)",
                log=True,
            )
        )
    if len(_distinct(rows, "n")) > 1:
        sig0 = min(_distinct(rows, "sigma_mm"))
        sel = [r for r in rows if r["sigma_mm"] == sig0 and focus(r)]
        csel = [r for r in crows if r["sigma_mm"] == sig0 and focus(r)]
        by_n = aggregate(sel, csel, ["method", "setting", "n"])
        parts.append(f"\n### {title}: scores by piece count n (σ = {_fmt(sig0)} mm)\n")
        parts.append(markdown_table(by_n, ["method", "setting", "n", *_SCORE_COLS], HEADERS))
    if len(_distinct(rows, "kind")) > 1:
        sig0 = min(_distinct(rows, "sigma_mm"))
        sel = [r for r in rows if r["sigma_mm"] == sig0 and focus(r)]
        csel = [r for r in crows if r["sigma_mm"] == sig0 and focus(r)]
        by_kind = aggregate(sel, csel, ["method", "setting", "kind"])
        parts.append(f"\n### {title}: scores by scene (σ = {_fmt(sig0)} mm)\n")
        parts.append(
            markdown_table(
                by_kind, ["method", "setting", "kind", *_SCORE_COLS, "clamp_F1"], HEADERS
            )
        )
    sig0 = min(_distinct(rows, "sigma_mm"))
    tang = [
        {
            **r,
            "_load": "≤ 20° from tangent"
            if r["tangent_angle_deg"] <= 20.0
            else "> 20° from tangent",
        }
        for r in crows
        if r["sigma_mm"] == sig0 and focus(r)
    ]
    if len(_distinct(tang, "_load")) > 1:
        by_t = aggregate_contacts(tang, ["method", "setting", "_load"])
        parts.append(f"\n### {title}: nearly tangential loads (σ = {_fmt(sig0)} mm)\n")
        parts.append(
            markdown_table(
                by_t,
                [
                    "method",
                    "setting",
                    "_load",
                    "contacts",
                    "R",
                    "rel_med",
                    "angle_med",
                    "along_med",
                    "across_med",
                ],
                {**HEADERS, "_load": "load direction"},
            )
        )
    by_n_time = aggregate(rows, crows, ["method", "setting", "n"])
    timing = markdown_table(by_n_time, ["method", "setting", "n", "frames", "time_med_ms"], HEADERS)
    figs.append(
        _figure(
            figures and len(_distinct(rows, "n")) > 1,
            plot_sweeps.metric_vs,
            by_n_time,
            "n",
            "time_med_ms",
            out / "time_vs_n.png",
            xlabel="pieces n",
            ylabel="time per frame (ms, median)",
            log=True,
        )
    )
    fig_md = "\n".join(f"![{p.stem}]({p.name})" for p in figs if p is not None)
    return "\n".join(parts) + "\n\n" + fig_md + "\n", timing


_PAPER_HEADERS = {
    **HEADERS,
    "detected": "detected",
    "spurious": "spurious/frame",
    "rel_mean": "rel. L2 (mean)",
    "rel_max": "rel. L2 (max)",
    "angle_mean": "angle ° (mean)",
    "angle_max": "angle ° (max)",
    "pos_mean": "pos. mm (mean)",
    "pos_max": "pos. mm (max)",
    "paper_abs": "paper: abs. N",
    "paper_rad": "paper: angle rad",
    "rel_err": "rel. L2",
    "angle_deg": "angle (°)",
    "pos_mm": "position (mm)",
    "magnitude": "|f| (N)",
    "piece": "piece",
    "fraction": "fraction",
}


def _report_paper(
    cfg: Mapping[str, Any],
    rows: list[dict[str, Any]],
    crows: list[dict[str, Any]],
    out: Path,
    figures: bool = True,
) -> tuple[str, str]:
    """P1/P2: a summary table per series, per-step tables and one paper-style plot per series.

    A series is one (scene kind, n, method, setting, σ); its steps are the frames.
    """
    from . import plot_sweeps

    design = cfg["scenes"]["design"]
    title = cfg.get("title", cfg["name"])

    def series_key(r: Mapping[str, Any]) -> tuple[Any, ...]:
        return (r["kind"], r["n"], r["method"], r["setting"], r["sigma_mm"])

    keys = sorted({series_key(r) for r in rows}, key=lambda k: tuple(map(str, k)))
    summary, figs, steps_md = [], [], []
    for key in keys:
        kind, n, method, setting, sigma = key
        sel = [r for r in rows if series_key(r) == key]
        csel = sorted((r for r in crows if series_key(r) == key), key=lambda r: r["step"])
        m = [r for r in csel if int(r["matched"])]
        summary.append(
            {
                "kind": kind,
                "n": n,
                "method": method,
                "setting": setting,
                "sigma_mm": sigma,
                "frames": len(sel),
                "detected": sum(int(r["matched"]) for r in csel) / max(len(csel), 1),
                "spurious": float(np.mean([int(r["fp"]) for r in sel])),
                "rel_mean": _mean(_finite(r.get("rel_err") for r in m)),
                "rel_max": _max(_finite(r.get("rel_err") for r in m)),
                "angle_mean": _mean(_finite(r.get("angle_deg") for r in m)),
                "angle_max": _max(_finite(r.get("angle_deg") for r in m)),
                "pos_mean": _mean(_finite(r.get("pos_mm") for r in m)),
                "pos_max": _max(_finite(r.get("pos_mm") for r in m)),
                "paper_abs": _mean(_finite(r.get("paper_abs_N") for r in sel)),
                "paper_rad": _mean(_finite(r.get("paper_angle_rad") for r in sel)),
            }
        )
        tag = f"{kind}_n{n}_{method}_{setting.replace('/', '-')}_s{_fmt(sigma)}".replace(".", "p")
        path = out / f"{design}_{tag}.png"
        label = f"{design.upper()} ({kind}, {n} pieces): {method}, {setting}, σ = {_fmt(sigma)} mm"
        plot = plot_sweeps.paper_p1 if design == "p1" else plot_sweeps.paper_p2
        figs.append(_figure(figures, plot, csel, path, title=label))
        per = [
            {
                "step": r["step"],
                "piece": r["piece"],
                "fraction": r["fraction"],
                "magnitude": r["magnitude"],
                "rel_err": r.get("rel_err", math.nan),
                "angle_deg": r.get("angle_deg", math.nan),
                "pos_mm": r.get("pos_mm", math.nan),
            }
            for r in csel
        ]
        write_csv(out / f"{design}_{tag}.csv", per)
        steps_md.append(f"\n#### {label}\n")
        steps_md.append(
            markdown_table(
                per,
                ["step", "piece", "fraction", "magnitude", "rel_err", "angle_deg", "pos_mm"],
                _PAPER_HEADERS,
            )
        )
    (out / "steps.md").write_text(
        f"### {title}: errors per step (– = not detected)\n" + "\n".join(steps_md) + "\n"
    )
    parts = [f"### {title}\n"]
    parts.append(
        "Errors of the matched estimated contact (one-to-one, on the loaded piece or a "
        "neighbour): relative L2 force error, angle difference (°), position difference (mm). "
        "The last two columns follow the paper's table as its authors computed it: largest "
        "estimated force against the actual one, absolute error in N and angle in radians. "
        "Per-step errors: [steps.md](steps.md).\n"
    )
    parts.append(
        markdown_table(
            summary,
            [
                "kind",
                "n",
                "method",
                "setting",
                "sigma_mm",
                "frames",
                "detected",
                "spurious",
                "rel_mean",
                "rel_max",
                "angle_mean",
                "angle_max",
                "pos_mean",
                "pos_max",
                "paper_abs",
                "paper_rad",
            ],
            _PAPER_HEADERS,
        )
    )
    fig_md = "\n".join(f"![{p.stem}]({p.name})" for p in figs if p is not None)
    timing_rows = aggregate(rows, crows, ["kind", "method", "setting", "sigma_mm"])
    timing = markdown_table(
        timing_rows, ["kind", "method", "setting", "sigma_mm", "frames", "time_med_ms"], HEADERS
    )
    return "\n".join(parts) + "\n\n" + fig_md + "\n", timing


_REPORTS = {"sweep": _report_sweep, "p1": _report_paper, "p2": _report_paper}


# --- the experiment command ------------------------------------------------------------------


def default_cache_dir() -> Path:
    """``$DS2F_OPT_CACHE``, else ``.cache/`` of the source checkout, else ``~/.cache/ds2f_opt``."""
    env = os.environ.get("DS2F_OPT_CACHE")
    if env:
        return Path(env)
    if (_REPO_DIR / "pyproject.toml").is_file():
        return _REPO_DIR / ".cache"
    return Path.home() / ".cache" / "ds2f_opt"


def _git_commit() -> str | None:
    try:
        out = subprocess.run(
            ["git", "-C", str(_REPO_DIR), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def _update_results_doc(name: str, body: str, doc: Path) -> None:
    """Replace the generated block of study ``name`` in ``docs/results.md`` (or append it)."""
    begin, end = f"<!-- BEGIN GENERATED {name} -->", f"<!-- END GENERATED {name} -->"
    text = doc.read_text() if doc.is_file() else "# Results\n"
    block = f"{begin}\n{body.strip()}\n{end}"
    if begin in text and end in text:
        pre, rest = text.split(begin, 1)
        _, post = rest.split(end, 1)
        text = pre + block + post
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    doc.write_text(text)


def _repo_relative(path: Path) -> str:
    """``path`` relative to the source checkout when inside it (no machine paths in outputs)."""
    try:
        return str(Path(path).resolve().relative_to(_REPO_DIR))
    except ValueError:
        return str(path)


def _relink(md: str, rel: str) -> str:
    """Point the figure links of a study's tables.md at ``rel/`` (for docs/results.md)."""
    return md.replace("](", f"]({rel}/")


def run_experiment(
    name: str,
    *,
    quick: bool = False,
    scheduler: str | None = None,
    workers: int | None = None,
    out: Path | None = None,
    cache: Path | None = None,
    recompute: bool = False,
    progress: bool | None = None,
    figures: bool = True,
) -> Path:
    """Run a study from its config and write its tables, figures and CSV files.

    Parameters
    ----------
    name : str
        Study name (``experiments/NAME.toml``) or a path to a ``.toml`` config.
    quick : bool
        Use the config's ``[quick]`` overrides (tiny sizes, for tests).
    scheduler : str, optional
        Dask distributed scheduler address; default a local process pool.
    workers : int, optional
        Local processes (default: all cores; 1 = in this process).
    out : Path, optional
        Output directory; default ``docs/results/NAME`` (``.cache/quick/NAME`` with ``quick``).
    cache : Path, optional
        Cache directory for equilibria and estimates (default :func:`default_cache_dir`).
    recompute : bool
        Re-run every estimate (equilibria still come from the cache), e.g. to time them.
    progress : bool, optional
        Show a progress bar (default: only on a terminal).
    figures : bool
        Write the PNG figures (default); False writes the tables only.

    Returns
    -------
    Path
        The output directory.
    """
    from . import __version__

    t_start = time.perf_counter()
    started = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    cfg = load_config(name, quick=quick)
    study = str(cfg["name"])
    cache_dir = Path(cache) if cache is not None else default_cache_dir()
    if out is None:
        out = (cache_dir / "quick" / study) if quick else (_REPO_DIR / "docs" / "results" / study)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if (out / "run.json").is_file():  # a previous run of a study: drop its generated files
        for pattern in ("*.png", "*.csv", "tables.md", "steps.md", "timings.md"):
            for f in out.glob(pattern):
                f.unlink()
    scenarios, skipped = build_scenarios(cfg, cache_dir)
    tasks = build_tasks(cfg, scenarios, cache_dir, recompute=recompute)
    t_tasks = time.perf_counter()
    results = run_tasks(tasks, workers=workers, scheduler=scheduler, desc=study, progress=progress)
    t_run = time.perf_counter() - t_tasks
    rows = [r for res in results for r in res.rows]
    crows = [r for res in results for r in res.contact_rows]
    # Raw per-estimate tables: next to the outputs, or (report.raw = "cache", large studies)
    # under the cache, with the aggregated summary.csv next to the outputs.
    raw = str(cfg.get("report", {}).get("raw", "out"))
    if raw not in ("out", "cache"):
        raise ValueError(f"report.raw must be 'out' or 'cache', got {raw!r}")
    raw_dir = out if raw == "out" else cache_dir / "results" / study
    write_csv(raw_dir / "rows.csv", rows)
    write_csv(raw_dir / "contacts.csv", crows)
    paper = cfg["scenes"].get("design", "random") != "random"
    summary_by = ["method", "setting", "sigma_mm"]
    if paper:
        summary_by = ["kind", "n", *summary_by]
    write_csv(out / "summary.csv", aggregate(rows, crows, summary_by))
    write_csv(
        raw_dir / "scenarios.csv",
        [
            {
                "scenario": s.index,
                "key": s.key(tasks[0].sim_fp if tasks else "")[:12],
                "kind": s.kind,
                "n": s.n_pieces,
                **dict(s.tags),
                "loads": json.dumps(
                    [
                        [ld.piece, [round(x, 6) for x in ld.force], round(ld.fraction, 6)]
                        for ld in s.loads
                    ]
                ),
            }
            for s in scenarios
        ],
    )
    report = _REPORTS[
        str(
            cfg.get("report", {}).get(
                "kind",
                "sweep"
                if cfg["scenes"].get("design", "random") == "random"
                else cfg["scenes"]["design"],
            )
        )
    ]
    tables, timing = report(cfg, rows, crows, out, figures)
    cfg_src = Path(cfg["_path"])
    try:
        cfg_name = str(cfg_src.relative_to(_REPO_DIR))
    except ValueError:
        cfg_name = str(cfg_src)
    command = (
        f"python -m ds2f_opt.study {study if cfg_name.startswith('experiments/') else cfg_name}"
    )
    header = (
        f"<!-- generated by `{command}{' --quick' if quick else ''}` from {cfg_name} "
        f"(seed {cfg['seed']}); do not edit -->\n"
    )
    unconverged = sorted({r["scenario"] for r in rows if not int(r["converged"])})
    notes = ""
    if unconverged:
        notes += (
            f"\n{len(unconverged)} of {len(scenarios)} equilibria did not settle within the "
            f"simulator's step budget (scenarios {unconverged[:20]}); they are included.\n"
        )
    if skipped:
        notes += (
            "\nSkipped combinations: "
            + "; ".join(skipped[:20])
            + (" ..." if len(skipped) > 20 else "")
            + "\n"
        )
    (out / "tables.md").write_text(header + tables + notes)
    n_est = sum(len(t.evals) for t in tasks)
    sim_cached = sum(r.sim_cached for r in results)
    est_cached = sum(r.estimates_cached for r in results)
    wall = time.perf_counter() - t_start
    timing_md = (
        header + f"Run: {len(scenarios)} scenarios ({sim_cached} equilibria from cache), "
        f"{n_est} estimates ({est_cached} from cache), {_fmt(wall)} s wall "
        f"({_fmt(t_run)} s in the sweep), "
        f"{'Dask ' + scheduler if scheduler else f'{workers or os.cpu_count()} local worker(s)'}, "
        f"sum of simulation time {_fmt(sum(r.sim_time_s for r in results))} s, "
        f"sum of estimation+scoring time {_fmt(sum(r.estimate_time_s for r in results))} s. "
        "Timings vary from run to run and are not part of the reproducible numbers.\n\n"
        + timing
        + "\n"
    )
    (out / "timings.md").write_text(timing_md)
    shutil.copyfile(cfg_src, out / "config.toml")
    run_info = {
        "study": study,
        "config": _repo_relative(cfg_src),
        "quick": quick,
        "seed": cfg["seed"],
        "version": __version__,
        "git_commit": _git_commit(),
        "python": sys.version.split()[0],
        "started": started,
        "scenarios": len(scenarios),
        "skipped": skipped,
        "unconverged": unconverged,
        "raw_tables": _repo_relative(raw_dir),
        "estimates": n_est,
        "equilibria_from_cache": sim_cached,
        "estimates_from_cache": est_cached,
        "wall_s": wall,
        "sweep_s": t_run,
        "simulation_s": sum(r.sim_time_s for r in results),
        "estimation_s": sum(r.estimate_time_s for r in results),
        "workers": workers,
        "scheduler": scheduler,
        "sim_fingerprint": tasks[0].sim_fp if tasks else sim_fingerprint(),
        "estimator_fingerprint": tasks[0].est_fp if tasks else estimator_fingerprint(),
    }
    (out / "run.json").write_text(json.dumps(run_info, indent=2))
    with (out / "runs.jsonl").open("a") as fh:  # the history of runs (run.json: the last one)
        fh.write(json.dumps(run_info) + "\n")
    if not quick and out.resolve() == (_REPO_DIR / "docs" / "results" / study).resolve():
        _update_results_doc(
            study, _relink(tables, f"results/{study}") + notes, _REPO_DIR / "docs" / "results.md"
        )
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m ds2f_opt.study NAME [--quick] [--workers N] [--scheduler ADDR] ...``."""
    ap = argparse.ArgumentParser(
        prog="python -m ds2f_opt.study", description=__doc__.split("\n")[0]
    )
    ap.add_argument("name", help="study name (experiments/NAME.toml) or a .toml path")
    ap.add_argument(
        "--quick", action="store_true", help="tiny configuration (the config's [quick])"
    )
    ap.add_argument(
        "--workers", type=int, default=None, help="local processes (default: all cores)"
    )
    ap.add_argument("--scheduler", default=None, help="Dask distributed scheduler address")
    ap.add_argument("--out", type=Path, default=None, help="output directory")
    ap.add_argument("--cache", type=Path, default=None, help="cache directory")
    ap.add_argument("--recompute", action="store_true", help="re-run estimates (not equilibria)")
    ap.add_argument("--no-figures", action="store_true", help="write tables only")
    a = ap.parse_args(argv)
    out = run_experiment(
        a.name,
        quick=a.quick,
        scheduler=a.scheduler,
        workers=a.workers,
        out=a.out,
        cache=a.cache,
        recompute=a.recompute,
        figures=not a.no_figures,
    )
    print(out)
    return 0


if __name__ == "__main__":
    # Run through the package module so that pickled functions resolve in worker processes.
    from ds2f_opt.study import main as _main

    raise SystemExit(_main())
