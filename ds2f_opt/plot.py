"""Figures in the paper's style: the wire in 3D with force arrows.

Colours follow the paper's figures ("Physical Experiments", Fig. 1): black — actual force,
green — estimated external force, red — estimated clamp force.  Arrows start at the point of
application and point along the force; all arrows of one figure share one scale (N → m), so
their lengths compare.

Matplotlib is imported inside the functions, with its object-oriented API and the Agg canvas
(no pyplot, no global backend state), so ``import ds2f_opt.plot`` is cheap and works headless.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from .results import Estimate
from .rod import Rod

if TYPE_CHECKING:  # pragma: no cover
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

__all__ = ["ACTUAL_COLOUR", "CLAMP_COLOUR", "EXTERNAL_COLOUR", "plot_forces", "save_forces"]

#: Colours of the paper's figures (RGB hex).
ACTUAL_COLOUR = "#000000"
EXTERNAL_COLOUR = "#00b000"
CLAMP_COLOUR = "#e00000"
WIRE_COLOUR = "#4a6fa5"


def _as_pairs(points: ArrayLike | None, forces: ArrayLike | None) -> tuple[np.ndarray, np.ndarray]:
    if points is None and forces is None:
        return np.zeros((0, 3)), np.zeros((0, 3))
    if points is None or forces is None:
        raise ValueError("actual_points and actual_forces must be given together")
    p = np.atleast_2d(np.asarray(points, dtype=np.float64))
    f = np.atleast_2d(np.asarray(forces, dtype=np.float64))
    if p.shape != f.shape or p.shape[-1] != 3:
        raise ValueError(
            f"actual_points and actual_forces must both have shape (k, 3), got {p.shape} and "
            f"{f.shape}"
        )
    return p, f


def plot_forces(
    rod: Rod | ArrayLike,
    estimate: Estimate | None = None,
    *,
    actual_points: ArrayLike | None = None,
    actual_forces: ArrayLike | None = None,
    show_clamps: bool = True,
    scale: float | None = None,
    title: str | None = None,
    ax: Axes | None = None,
    elev: float = 20.0,
    azim: float = -60.0,
) -> Figure:
    """Draw the wire and its forces in 3D.

    Parameters
    ----------
    rod : Rod or array_like, shape (n+1, 3)
        The shape (m).
    estimate : Estimate, optional
        Estimated contacts: external ones in green; clamps and sections at a rod end (the
        paper's "end-clamp" forces) in red (``show_clamps``).
    actual_points, actual_forces : array_like, shape (k, 3), optional
        True loads (points in m, forces in N), drawn in black.
    show_clamps : bool
        Draw the estimated clamp forces.
    scale : float, optional
        Arrow length per newton (m/N).  Default: the largest arrow is 30% of the wire's extent.
    title : str, optional
    ax : matplotlib 3D Axes, optional
        Draw into it (its figure is returned); default a new 6.4 × 4.8 in figure.
    elev, azim : float
        View angles (degrees).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.ticker import MaxNLocator

    nodes = rod.nodes if isinstance(rod, Rod) else np.asarray(rod, dtype=np.float64)
    if nodes.ndim != 2 or nodes.shape[1] != 3 or nodes.shape[0] < 2:
        raise ValueError(f"rod nodes must have shape (n+1, 3), got {nodes.shape}")
    ap, af = _as_pairs(actual_points, actual_forces)
    arrows: list[tuple[np.ndarray, np.ndarray, str]] = []
    for p, f in zip(ap, af, strict=True):
        arrows.append((p, f, ACTUAL_COLOUR))
    if estimate is not None:
        for c in estimate.contacts:
            if c.clamp or c.at_end:
                if show_clamps:
                    arrows.append((c.point, c.force, CLAMP_COLOUR))
            else:
                arrows.append((c.point, c.force, EXTERNAL_COLOUR))

    if ax is None:
        fig = Figure(figsize=(6.4, 4.8), dpi=100)
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(projection="3d")
    else:
        fig = ax.get_figure()

    lo, hi = nodes.min(axis=0), nodes.max(axis=0)
    extent = float(np.linalg.norm(hi - lo)) or 1.0
    fmax = max((float(np.linalg.norm(f)) for _, f, _ in arrows), default=0.0)
    if scale is None:
        scale = 0.3 * extent / fmax if fmax > 0 else 0.0

    # Draw order = stacking order (no depth sorting): wire, estimates, then the actual forces
    # thinner on top, so an exact estimate shows as a green rim around the black arrow.
    ax.computed_zorder = False
    ax.plot(nodes[:, 0], nodes[:, 1], nodes[:, 2], "-", color=WIRE_COLOUR, lw=2.5, zorder=1)
    ax.plot(nodes[:, 0], nodes[:, 1], nodes[:, 2], ".", color=WIRE_COLOUR, ms=3, zorder=1)
    tips = [nodes]
    order = {CLAMP_COLOUR: 0, EXTERNAL_COLOUR: 1, ACTUAL_COLOUR: 2}
    for p, f, colour in sorted(arrows, key=lambda a: order[a[2]]):
        v = f * scale
        actual = colour == ACTUAL_COLOUR
        ax.quiver(
            *p,
            *v,
            color=colour,
            lw=1.6 if actual else 4.0,
            arrow_length_ratio=0.2,
            normalize=False,
            zorder=2 + order[colour],
        )
        tips.append(np.stack([p, p + v]))
    pts = np.concatenate(tips)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = 0.5 * (lo + hi), 0.5 * float((hi - lo).max()) * 1.05 or 0.5
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1.0, 1.0, 1.0))
    for axis, label in ((ax.xaxis, "x (m)"), (ax.yaxis, "y (m)"), (ax.zaxis, "z (m)")):
        axis.set_major_locator(MaxNLocator(4))
        axis.set_label_text(label, fontsize=8)
    ax.tick_params(labelsize=7)
    ax.view_init(elev=elev, azim=azim)
    handles = [Line2D([], [], color=WIRE_COLOUR, lw=2.5, label="wire")]
    colours = {c for _, _, c in arrows}
    for colour, label in (
        (ACTUAL_COLOUR, "actual force"),
        (EXTERNAL_COLOUR, "estimated external force"),
        (CLAMP_COLOUR, "estimated clamp force"),
    ):
        if colour in colours:
            lw = 1.6 if colour == ACTUAL_COLOUR else 4.0
            handles.append(Line2D([], [], color=colour, lw=lw, label=label))
    ax.legend(handles=handles, loc="upper left", fontsize=7, frameon=False)
    if scale:
        ax.text2D(
            0.99, 0.97, f"arrows: {scale:.3g} m/N", transform=ax.transAxes, ha="right", fontsize=7
        )
    if title:
        ax.set_title(title, fontsize=10)
    return fig


def save_forces(
    path: str | Path, rod: Rod | ArrayLike, estimate: Estimate | None = None, **kwargs: Any
) -> Path:
    """:func:`plot_forces` written to ``path`` (PNG, PDF or SVG by suffix); returns the path.

    Keyword arguments go to :func:`plot_forces`, plus ``dpi`` (default 150).
    """
    dpi = kwargs.pop("dpi", 150)
    fig = plot_forces(rod, estimate, **kwargs)
    p = Path(path)
    if p.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise ValueError(f"plot file must end in .png, .pdf or .svg, got {p.name!r}")
    if not p.parent.exists():
        p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=dpi, bbox_inches="tight")
    return p
