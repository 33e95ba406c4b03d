"""Paper-style figures: black actual, green estimated external, red clamp arrows."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from matplotlib.colors import to_rgba

from ds2f_opt import plot
from ds2f_opt.results import Contact, Estimate, Status


def _scene() -> tuple[np.ndarray, Estimate, np.ndarray, np.ndarray]:
    t = np.linspace(0.0, np.pi, 17)
    nodes = np.c_[0.15 * np.cos(t), np.zeros(17), -0.15 * np.sin(t)]
    z = np.zeros(3)
    contacts = (
        Contact(0, 0, nodes[0], np.array([0.0, 0.0, 0.4]), z, at_end=True, clamp=True),
        Contact(8, 8, nodes[8], np.array([0.0, 0.5, -0.3]), z),
        Contact(15, 15, nodes[16], np.array([0.0, 0.0, 0.3]), z, at_end=True, clamp=True),
    )
    est = Estimate(contacts, np.zeros(16, bool), np.zeros((16, 3)), Status(), "svd")
    return nodes, est, nodes[8][None], np.array([[0.0, 0.5, -0.3]])


def _arrow_colours(fig) -> list[tuple[float, ...]]:  # type: ignore[no-untyped-def]
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    ax = fig.axes[0]
    return [
        tuple(np.round(c.get_color()[0], 3))
        for c in ax.collections
        if isinstance(c, Line3DCollection)
    ]


def test_arrow_colours_and_counts() -> None:
    nodes, est, tp, tf = _scene()
    fig = plot.plot_forces(nodes, est, actual_points=tp, actual_forces=tf)
    colours = _arrow_colours(fig)
    rgba = {k: tuple(np.round(to_rgba(v), 3)) for k, v in
            {"black": plot.ACTUAL_COLOUR, "green": plot.EXTERNAL_COLOUR,
             "red": plot.CLAMP_COLOUR}.items()}  # fmt: skip
    assert colours.count(rgba["black"]) == 1
    assert colours.count(rgba["green"]) == 1
    assert colours.count(rgba["red"]) == 2
    # Draw order: clamps, estimates, then the actual force on top.
    assert colours[-1] == rgba["black"]
    no_clamps = _arrow_colours(plot.plot_forces(nodes, est, show_clamps=False))
    assert rgba["red"] not in no_clamps and len(no_clamps) == 1


def test_common_scale_makes_lengths_comparable() -> None:
    nodes, est, tp, tf = _scene()
    fig = plot.plot_forces(nodes, est, actual_points=tp, actual_forces=tf, scale=0.2)
    from mpl_toolkits.mplot3d.art3d import Line3DCollection

    lines = [c for c in fig.axes[0].collections if isinstance(c, Line3DCollection)]
    shaft = [np.asarray(c._segments3d[0]) for c in lines]  # the shaft of each arrow
    lengths = sorted(float(np.linalg.norm(s[1] - s[0])) for s in shaft)
    # 0.2 m/N: 0.3 N -> 0.06 m, 0.4 N -> 0.08 m, |(0, 0.5, -0.3)| = 0.583 N -> 0.1166 m (twice).
    np.testing.assert_allclose(lengths, [0.06, 0.08, 0.1166, 0.1166], atol=1e-3)


def test_save_png_has_arrow_pixels(tmp_path: Path) -> None:
    from matplotlib.image import imread

    nodes, est, tp, tf = _scene()
    path = plot.save_forces(tmp_path / "f.png", nodes, est, actual_points=tp, actual_forces=tf)
    im = imread(path)[..., :3]
    r, g, b = im[..., 0], im[..., 1], im[..., 2]
    assert ((g > 0.5) & (r < 0.2) & (b < 0.2)).sum() > 30  # green estimate
    assert ((r > 0.7) & (g < 0.2) & (b < 0.2)).sum() > 30  # red clamps
    with pytest.raises(ValueError, match=r"\.png"):
        plot.save_forces(tmp_path / "f.jpg", nodes, est)


def test_rejects_bad_input() -> None:
    nodes, est, tp, _ = _scene()
    with pytest.raises(ValueError, match="together"):
        plot.plot_forces(nodes, est, actual_points=tp)
    with pytest.raises(ValueError, match="shape"):
        plot.plot_forces(np.zeros((5, 2)))
