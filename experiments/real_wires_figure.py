"""The figure of docs/real_wires.md: one white-loop photo, its fitted equilibrium and forces.

Calibrate (``ds.identify`` on the photo, gravity only) then estimate (``method="fit"``, the
camera default call with the identified stiffness); draws the photo's points, the identified
equilibrium shape and the holders' reactions and any contact force as arrows.

Run: ``python experiments/real_wires_figure.py [--photo white0] [--out FILE.png]``
"""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

import numpy as np

import ds2f_opt as ds

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "real" / "white_loops.json"


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photo", default="white0")
    ap.add_argument("--out", type=Path, default=Path("docs/figures/real_wires.png"))
    a = ap.parse_args()
    data = json.loads(DATA.read_text())
    trial = data["trials"][a.photo]
    xy = np.asarray(trial["points_xy"], dtype=float)
    rod = ds.Rod(np.c_[xy, np.zeros(len(xy))])
    n = rod.n
    g = np.array([0.0, 9.81, 0.0])
    guess = ds.Material(
        bend_stiffness=1e-4, twist_stiffness=1e-4, mass_per_length=data["mass_per_length"]
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ds.WeakEstimateWarning)
        ident = ds.identify(rod, guess, gravity=g, clamps=(0, n - 1))
        est = ds.estimate(rod, ident.material, method="fit", gravity=g, clamps=(0, n - 1))
    fig, ax = plt.subplots(figsize=(5.5, 6))
    ax.plot(xy[:, 0], xy[:, 1], "o", ms=3, color="0.5", label="photo points")
    fitted = np.asarray(ident.fitted[0])
    ax.plot(fitted[:, 0], fitted[:, 1], "-", color="C0", label="identified equilibrium")
    scale = 0.15 / max(c.magnitude for c in est.contacts)  # 0.15 m per largest force
    ends = [fitted[:, :2]]
    for c in est.contacts:
        ends.append((c.point[:2] + scale * c.force[:2])[None])
        color = "C3" if c.clamp else "C1"
        ax.annotate(
            "",
            xy=c.point[:2] + scale * c.force[:2],
            xytext=c.point[:2],
            arrowprops={"arrowstyle": "->", "color": color, "lw": 2},
        )
        tip = c.point[:2] + scale * c.force[:2]
        ax.text(tip[0], tip[1], f"{c.magnitude:.3f} N", color=color, fontsize=8, ha="center")
    pts = np.vstack(ends)
    pad = 0.05
    ax.set_xlim(pts[:, 0].min() - 2 * pad, pts[:, 0].max() + 2 * pad)
    ax.set_ylim(
        pts[:, 1].max() + pad, pts[:, 1].min() - pad
    )  # gravity is +y of the image  # gravity is +y of the image
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m), gravity down")
    ei = ident.material.bend_stiffness
    ax.set_title(
        f"{a.photo}: EI = {ei:.3g} ± {ident.std['bend_stiffness']:.1g} N·m² "
        f"(authors {trial['bend_stiffness']:.3g}); external contacts: {len(est.external_contacts)}",
        fontsize=8,
    )
    ax.legend(loc="center", fontsize=8)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=120)
    print(f"wrote {a.out}; {est.summary().splitlines()[0]}")


if __name__ == "__main__":
    main()
