"""Figures of the studies: metric-vs-parameter sweeps and the paper's P1/P2 plots.

Matplotlib (the ``lab`` extra) with the non-interactive Agg backend, imported on first use;
every function writes one PNG (small: 100 dpi) and returns its path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..extras import require

__all__ = ["metric_vs", "paper_p1", "paper_p2"]

_DPI = 100
_COMPONENTS = ("x", "y", "z")
_COLOURS = ("tab:red", "tab:green", "tab:blue")


def _pyplot() -> Any:
    matplotlib = require("matplotlib")
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(plt: Any, fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=_DPI)
    plt.close(fig)
    return path


def _num(v: Any) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x


def metric_vs(
    rows: Sequence[Mapping[str, Any]],
    x: str,
    y: str,
    path: Path,
    *,
    xlabel: str | None = None,
    ylabel: str | None = None,
    log: bool = False,
) -> Path:
    """Plot ``y`` against ``x``: one panel per input setting, one line per method.

    Parameters
    ----------
    rows : sequence of dict
        Aggregated rows (:func:`ds2f_opt.lab.tables.aggregate`) with ``method``, ``setting``, ``x``
        and ``y`` keys.
    path : Path
        Output PNG.
    log : bool
        Logarithmic y axis (non-positive values are dropped).
    """
    plt = _pyplot()
    settings = sorted({str(r.get("setting", "")) for r in rows})
    methods = sorted({str(r.get("method", "")) for r in rows})
    fig, axes = plt.subplots(
        1, len(settings), figsize=(4.2 * len(settings), 3.4), squeeze=False, sharey=True
    )
    cmap = plt.get_cmap("tab20")
    markers = ("o", "s", "^", "D", "v", "P", "X", "*")
    for ax, s in zip(axes[0], settings, strict=True):
        for k, m in enumerate(methods):
            pts = sorted(
                (_num(r[x]), _num(r[y]))
                for r in rows
                if str(r.get("setting", "")) == s and str(r.get("method", "")) == m
            )
            pts = [(a, b) for a, b in pts if math.isfinite(a) and math.isfinite(b)]
            if log:
                pts = [(a, b) for a, b in pts if b > 0]
            if not pts:
                continue
            xs, ys = zip(*pts, strict=True)
            # 20 colours (even entries first: the strong shades) and 8 markers: every method
            # of a study gets its own (colour, marker) pair
            colour = cmap((2 * k) % 20 + (k // 10) % 2)
            ax.plot(xs, ys, marker=markers[k % len(markers)], ms=4, lw=1.2, color=colour, label=m)
        ax.set_title(s, fontsize=9)
        ax.set_xlabel(xlabel or x)
        if log:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(ylabel or y)
    handles, labels = [], []
    for ax in axes[0]:
        for h, lab in zip(*ax.get_legend_handles_labels(), strict=True):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
    if handles:
        fig.legend(
            handles, labels, loc="lower center", ncol=min(len(labels), 4), fontsize=7, frameon=False
        )
    bottom = 0.16 + 0.05 * math.ceil(len(labels) / 4)
    fig.subplots_adjust(left=0.09, right=0.98, top=0.9, bottom=bottom, wspace=0.08)
    return _save(plt, fig, path)


def _series(rows: Sequence[Mapping[str, Any]], key: str) -> np.ndarray:
    return np.array([_num(r.get(key, math.nan)) for r in rows])


def paper_p1(rows: Sequence[Mapping[str, Any]], path: Path, *, title: str = "P1") -> Path:
    """The paper's P1 plot: force components per step, actual solid and estimated dotted.

    Parameters
    ----------
    rows : sequence of dict
        Per-contact rows of one method and setting (``step``, ``true_f*``, ``est_f*``,
        ``rel_err``, ``angle_deg``).
    """
    plt = _pyplot()
    rows = sorted(rows, key=lambda r: r["step"])
    step = _series(rows, "step")
    fig, (ax, ax2) = plt.subplots(
        2, 1, figsize=(6.4, 4.6), sharex=True, gridspec_kw={"height_ratios": [2, 1]}
    )
    for c, col in zip(_COMPONENTS, _COLOURS, strict=True):
        ax.plot(step, _series(rows, f"true_f{c}"), "-", color=col, lw=1.5, label=f"$f_{c}$ actual")
        ax.plot(
            step, _series(rows, f"est_f{c}"), ":", color=col, lw=2.0, label=f"$f_{c}$ estimated"
        )
    ax.set_ylabel("force (N)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3, frameon=False)
    ax2.plot(step, 100 * _series(rows, "rel_err"), "k.-", lw=1, label="relative L2 error (%)")
    ax2.plot(step, _series(rows, "angle_deg"), ".--", color="tab:purple", lw=1, label="angle (°)")
    ax2.set_xlabel("step")
    ax2.set_ylabel("error")
    ax2.grid(alpha=0.3)
    ax2.legend(fontsize=7, frameon=False)
    fig.subplots_adjust(left=0.11, right=0.98, top=0.93, bottom=0.1, hspace=0.12)
    return _save(plt, fig, path)


def paper_p2(rows: Sequence[Mapping[str, Any]], path: Path, *, title: str = "P2") -> Path:
    """The paper's P2 plot: point of application per step (mm), actual solid, estimated dotted.

    The lower panel shows the force components the same way.
    """
    plt = _pyplot()
    rows = sorted(rows, key=lambda r: r["step"])
    step = _series(rows, "step")
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(6.4, 4.6), sharex=True)
    for c, col in zip(_COMPONENTS, _COLOURS, strict=True):
        ax.plot(
            step, 1e3 * _series(rows, f"true_{c}"), "-", color=col, lw=1.5, label=f"$p_{c}$ actual"
        )
        ax.plot(
            step,
            1e3 * _series(rows, f"est_{c}"),
            ":",
            color=col,
            lw=2.0,
            label=f"$p_{c}$ estimated",
        )
        ax2.plot(step, _series(rows, f"true_f{c}"), "-", color=col, lw=1.5)
        ax2.plot(step, _series(rows, f"est_f{c}"), ":", color=col, lw=2.0)
    ax.set_ylabel("point of application (mm)")
    ax.set_title(title, fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=3, frameon=False)
    ax2.set_ylabel("force (N)")
    ax2.set_xlabel("step (load moved along the wire)")
    ax2.grid(alpha=0.3)
    fig.subplots_adjust(left=0.11, right=0.98, top=0.93, bottom=0.1, hspace=0.12)
    return _save(plt, fig, path)
