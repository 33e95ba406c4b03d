"""What an estimator sees in a study: the true nodes plus noise, optionally smoothed first.

Noise spares the clamp pieces' nodes (their poses are known); the simulator's frames, when
given, are turned onto the observed tangents by the minimal rotation (their twist is kept).
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterable
from typing import Any

import numpy as np

from ..rod import FloatArray, Rod, minimal_rotations
from .evals import EvalSpec

__all__ = ["clamp_nodes", "noisy_rod", "observe"]


def clamp_nodes(clamp_pieces: Iterable[int]) -> list[int]:
    """The nodes of the clamp pieces (both ends of each), sorted."""
    return sorted({j for c in clamp_pieces for j in (int(c), int(c) + 1)})


def _turned_frames(frames: FloatArray, nodes: FloatArray) -> FloatArray:
    """``frames`` turned onto the tangents of ``nodes`` by the minimal rotation (twist kept)."""
    e = np.diff(nodes, axis=0)
    t = e / np.linalg.norm(e, axis=1, keepdims=True)
    return minimal_rotations(frames[:, :, 0], t) @ frames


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
        d[clamp_nodes(np.atleast_1d(gt.clamp_pieces))] = 0.0
        nodes = nodes + d
    if not frames:
        return Rod(nodes)
    f = np.asarray(gt.rod(frames=True).frames)
    if sigma_m > 0:
        f = _turned_frames(f, nodes)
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
    from ..io import smooth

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
    return Rod(nodes, _turned_frames(rod.frames, nodes)), elapsed
