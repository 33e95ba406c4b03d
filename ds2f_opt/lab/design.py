"""The scenarios of a study: the random multi-contact design and the paper's P1 and P2 designs.

Every scenario is deterministic in the study's seed; each random scenario draws from its own
stream seeded by (seed, kind, n, K, repetition), so adding grid values does not change the
others.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..rod import FloatArray
from .cache import ground_truth, sim_fingerprint

__all__ = [
    "LoadSpec",
    "Reference",
    "Scenario",
    "allowed_pieces",
    "build_scenarios",
    "p1_design",
    "p2_design",
    "pick_pieces",
    "random_design",
    "random_direction",
    "reference",
    "scenario_table",
    "seeded_rng",
    "text_word",
]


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

    def sim_spec(self) -> Any:
        """The scene as a :class:`ds2f_opt.sim.SceneSpec`."""
        from ..sim import SceneSpec

        return SceneSpec(kind=self.kind, n_pieces=self.n_pieces, **dict(self.scene))

    def sim_loads(self) -> list[Any]:
        """The loads as :class:`ds2f_opt.sim.Load` objects."""
        from ..sim import Load

        return [
            Load(piece=ld.piece, force=tuple(ld.force), fraction=ld.fraction) for ld in self.loads
        ]


def seeded_rng(seed: int, *words: int) -> np.random.Generator:
    """A generator seeded by the study seed and further integers (one stream per tuple)."""
    return np.random.default_rng(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, *map(int, words)]))


def text_word(s: str) -> int:
    """A 32-bit integer from a string (to seed a stream by a name or a key)."""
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
    unloaded = Scenario(-1, kind, n_pieces, (), tuple(scene))
    clamps = tuple(int(c) for c in unloaded.sim_spec().clamp_pieces)
    free = (0 not in clamps, (n_pieces - 1) not in clamps)
    if not tangents:
        return Reference(clamps, free)
    gt, _ = ground_truth(unloaded, cache_dir, sim_fp)
    e = np.diff(np.asarray(gt.nodes, dtype=np.float64), axis=0)
    return Reference(clamps, free, e / np.linalg.norm(e, axis=1, keepdims=True))


def allowed_pieces(ref: Reference, n: int, gap: int, end_gap: int) -> list[int]:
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


def pick_pieces(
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


def random_direction(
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


Refs = Callable[[str, int], Reference]


def _scene(sc: Mapping[str, Any]) -> tuple[tuple[str, Any], ...]:
    return tuple(sorted(sc.get("scene", {}).items()))


@dataclass(frozen=True)
class _LoadDraw:
    """The random design's load distribution (``[scenes]`` keys)."""

    magnitude: Sequence[float]
    tangential_fraction: float
    cone: Sequence[float]
    off_centre_fraction: float
    off_centre_range: Sequence[float]

    @classmethod
    def from_scenes(cls, sc: Mapping[str, Any]) -> _LoadDraw:
        return cls(
            magnitude=sc.get("magnitude", [0.3, 1.5]),
            tangential_fraction=float(sc.get("tangential_fraction", 0.2)),
            cone=sc.get("tangential_cone_deg", [5.0, 20.0]),
            off_centre_fraction=float(sc.get("off_centre_fraction", 0.5)),
            off_centre_range=sc.get("off_centre_range", [0.1, 0.9]),
        )

    def loads(
        self, rng: np.random.Generator, pieces: Sequence[int], ref: Reference
    ) -> tuple[list[LoadSpec], int]:
        """The loads on ``pieces`` and how many of them are nearly tangential."""
        loads = []
        n_tang = 0
        for p in pieces:
            tangential = bool(rng.random() < self.tangential_fraction)
            n_tang += tangential
            t = None if ref.tangents is None else ref.tangents[p]
            d = random_direction(rng, t, tangential, self.cone)
            m = float(rng.uniform(self.magnitude[0], self.magnitude[1]))
            off = bool(rng.random() < self.off_centre_fraction)
            frac = float(rng.uniform(*self.off_centre_range)) if off else 0.5
            loads.append(LoadSpec(p, tuple(float(x) for x in m * d), frac))
        return loads, n_tang


def random_design(cfg: Mapping[str, Any], refs: Refs) -> tuple[list[Scenario], list[str]]:
    """Random multi-contact scenes over kinds × piece counts × contact counts K × repetitions.

    Returns the scenarios and notes on the (kind, n, K, repetition) combinations skipped for
    lack of room for K contacts.
    """
    sc = cfg["scenes"]
    seed = int(cfg["seed"])
    scene = _scene(sc)
    gap = int(sc.get("min_gap", 3))
    clamp_gap = int(sc.get("clamp_gap", gap))
    end_gap = int(sc.get("end_gap", 2))
    draw = _LoadDraw.from_scenes(sc)
    scenarios: list[Scenario] = []
    skipped: list[str] = []
    for kind in sc.get("kinds", ["clamped"]):
        for n in sc.get("n_pieces", [32]):
            ref = refs(kind, int(n))
            allowed = allowed_pieces(ref, int(n), clamp_gap, end_gap)
            reps = int(dict(sc.get("repeats_for_n", {})).get(str(n), sc.get("repeats", 1)))
            for k in sc.get("contacts", [1]):
                for rep in range(reps):
                    rng = seeded_rng(seed, text_word(kind), int(n), int(k), rep)
                    pieces = pick_pieces(rng, allowed, int(k), gap)
                    if pieces is None:
                        skipped.append(f"{kind} n={n} K={k} rep={rep}: no room for K contacts")
                        continue
                    loads, n_tang = draw.loads(rng, pieces, ref)
                    tags = (("K", int(k)), ("rep", rep), ("n_tangential", n_tang))
                    scenarios.append(
                        Scenario(len(scenarios), kind, int(n), tuple(loads), scene, tags)
                    )
    return scenarios, skipped


def _centre_piece(ref: Reference, n: int) -> int:
    """The piece at the centre of the wire between the clamps (of the whole wire without two)."""
    c = sorted(ref.clamp_pieces)
    if len(c) >= 2:
        return (c[0] + c[-1]) // 2
    return n // 2


def p1_design(cfg: Mapping[str, Any], refs: Refs) -> tuple[list[Scenario], list[str]]:
    """P1: magnitude and direction varied at the centre piece, one frame per step.

    The force follows a path over the sphere of directions: azimuth ``turns · 2π · s`` about
    the world z axis and elevation ``elevation_deg · sin(2π s)``, with the magnitude a
    triangle wave between the two magnitude bounds (s = step / steps).  One series per scene
    kind and piece count.
    """
    sc = cfg["scenes"]
    scene = _scene(sc)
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


def _p2_pieces(sc: Mapping[str, Any], ref: Reference, kind: str, n: int) -> range:
    """The pieces P2 moves the load over (between the clamps, ``clamp_gap`` from them)."""
    gap = int(sc.get("clamp_gap", 3))
    allowed = allowed_pieces(ref, n, gap, int(sc.get("end_gap", 2)))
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
    return range(first, last + 1, int(sc.get("stride", 1)))


def p2_design(cfg: Mapping[str, Any], refs: Refs) -> tuple[list[Scenario], list[str]]:
    """P2: a fixed force whose point of application moves along the wire, piece by piece.

    Pieces from ``first_piece`` to ``last_piece`` (default: every piece between the clamps at
    least ``clamp_gap`` pieces from them) with a ``stride``, at the given ``fractions`` along
    each piece.  One series per scene kind and piece count.
    """
    sc = cfg["scenes"]
    scene = _scene(sc)
    force = tuple(float(x) for x in sc.get("force", [0.0, 0.5, -0.5]))
    out: list[Scenario] = []
    for kind in sc.get("kinds", ["dangling"]):
        for n in sc.get("n_pieces", [32]):
            n = int(n)
            k = 0
            for p in _p2_pieces(sc, refs(kind, n), kind, n):
                for frac in sc.get("fractions", [0.5]):
                    load = LoadSpec(p, force, float(frac))
                    tags = (("step", k), ("K", 1))
                    out.append(Scenario(len(out), kind, n, (load,), scene, tags))
                    k += 1
    return out, []


_DESIGN_FUNCTIONS = {"random": random_design, "p1": p1_design, "p2": p2_design}


def build_scenarios(
    cfg: Mapping[str, Any], cache_dir: Path | None = None
) -> tuple[list[Scenario], list[str]]:
    """The study's scenarios (and notes on skipped combinations), deterministic in the seed."""
    sim_fp = sim_fingerprint()
    memo: dict[tuple[str, int], Reference] = {}
    scenes = cfg.get("scenes", {})
    scene = _scene(scenes)
    design = scenes.get("design", "random")
    need_tangents = design == "random" and float(scenes.get("tangential_fraction", 0.2)) > 0

    def refs(kind: str, n: int) -> Reference:
        if (kind, n) not in memo:
            memo[(kind, n)] = reference(kind, n, scene, cache_dir, sim_fp, tangents=need_tangents)
        return memo[(kind, n)]

    return _DESIGN_FUNCTIONS[design](cfg, refs)


def scenario_table(scenarios: Sequence[Scenario], sim_fp: str) -> list[dict[str, Any]]:
    """One row per scenario (``scenarios.csv``): index, key, kind, n, tags and loads as JSON."""
    return [
        {
            "scenario": s.index,
            "key": s.key(sim_fp)[:12],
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
    ]
