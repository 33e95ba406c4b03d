"""Stiffness (and rest shape) identification from real photographs of hanging wires.

For each photo of ``shared/real/white_loops.json`` (or another file of that format): the
points as nodes (z = 0), gravity along +y of the image, the measured mass per length, clamps
at the two end pieces, positions only; ``ds.identify`` of the bending stiffness from that
photo alone, started from a guess (``--guess`` times the authors' median), against the
authors' identification of that trial.  Then all photos together: the bending stiffness and
the rest shape shared by them.

Run: ``python experiments/identify_photos.py [PATH] [--guess 1.5] [--rest-basis 8]``
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

import ds2f_opt as ds

ROOT = Path(__file__).resolve().parents[1]
#: The shared data beside the repository, else the copy in the tests' data.
DEFAULT = next(
    (
        p
        for p in (
            ROOT.parent / "shared" / "real" / "white_loops.json",
            ROOT / "tests" / "data" / "real" / "white_loops.json",
        )
        if p.exists()
    ),
    ROOT / "tests" / "data" / "real" / "white_loops.json",
)
GRAVITY = np.array([0.0, 9.81, 0.0])


def load(path: Path) -> tuple[dict[str, ds.Rod], dict[str, float], float]:
    """The photos as rods (z = 0), the authors' stiffness per photo and the mass per length."""
    data = json.loads(path.read_text())
    rods, authors = {}, {}
    for name, trial in data["trials"].items():
        xy = np.asarray(trial["points_xy"], dtype=float)
        rods[name] = ds.Rod(np.c_[xy, np.zeros(len(xy))])
        authors[name] = float(trial["bend_stiffness"])
    return rods, authors, float(data["mass_per_length"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path", nargs="?", type=Path, default=DEFAULT)
    ap.add_argument("--guess", type=float, default=1.5, help="start: this × the authors' median")
    ap.add_argument("--rest-basis", type=int, default=8)
    a = ap.parse_args()
    rods, authors, mu = load(a.path)
    guess = a.guess * float(np.median(list(authors.values())))
    mat = ds.Material(bend_stiffness=guess, twist_stiffness=guess, mass_per_length=mu)
    n = next(iter(rods.values())).n
    print(
        f"{a.path.name}: {len(rods)} photos, {n} pieces, mass per length {mu} kg/m, "
        f"start EI {guess:.4g} N·m²"
    )
    print(
        f"{'photo':<8} {'authors EI':>11} {'identified':>11} {'ratio':>6} {'std':>10} "
        f"{'std %':>6} {'rms mm':>7} {'ρ':>5} {'time s':>7}  status"
    )
    ratios, values, stds = [], [], []
    for name, rod in rods.items():
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ds.EstimationWarning)
            ident = ds.identify(rod, mat, gravity=GRAVITY, clamps=(0, n - 1))
        dt = time.perf_counter() - t0
        ei, s = ident.material.bend_stiffness, ident.std["bend_stiffness"]
        ratios.append(ei / authors[name])
        values.append(ei)
        stds.append(s)
        print(
            f"{name:<8} {authors[name]:11.4e} {ei:11.4e} {ei / authors[name]:6.3f} {s:10.3e} "
            f"{100 * s / ei:6.1f} {1e3 * ident.rms[0]:7.2f} {ident.correlation[0]:5.2f} "
            f"{dt:7.2f}  {ident.status.code.value}"
        )
    spread = float(np.std(values, ddof=1))
    print(
        f"median ratio {np.median(ratios):.3f} (|ratio - 1| median "
        f"{np.median(np.abs(np.array(ratios) - 1)):.3f}); spread of the identified EI over the "
        f"photos (sample std) {spread:.3e} = {100 * spread / np.mean(values):.1f}%; median "
        f"per-photo std {np.median(stds):.3e} = {100 * np.median(stds) / np.mean(values):.1f}%; "
        f"std covers the spread in {sum(s >= spread for s in stds)}/{len(stds)} photos"
    )

    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ds.EstimationWarning)
        joint = ds.identify(
            list(rods.values()),
            mat,
            gravity=GRAVITY,
            clamps=(0, n - 1),
            unknowns=("bend_stiffness", "rest"),
            rest_basis=a.rest_basis,
        )
    dt = time.perf_counter() - t0
    med = float(np.median(list(authors.values())))
    print(
        f"all photos, bend_stiffness + rest ({a.rest_basis} B-splines per component): "
        f"EI {joint.material.bend_stiffness:.4e} ± {joint.std['bend_stiffness']:.2e} N·m² "
        f"(authors' median {med:.4e}, ratio {joint.material.bend_stiffness / med:.3f}), "
        f"{dt:.1f} s, status {joint.status.code.value}"
    )
    print("  rms per photo (mm): " + ", ".join(f"{1e3 * r:.2f}" for r in joint.rms))
    coef = np.asarray(joint.diagnostics["rest_curvature"]).reshape(2, -1)
    print(
        "  rest curvature coefficients (1/m), in-plane: "
        + " ".join(f"{c:+.2f}" for c in coef[1])
        + " | out of plane: "
        + " ".join(f"{c:+.2f}" for c in coef[0])
    )
    if joint.rest is not None:
        r = joint.rest
        chord = float(np.linalg.norm(r[-1] - r[0]))
        length = float(np.sum(np.linalg.norm(np.diff(r, axis=0), axis=1)))
        print(
            f"  rest shape: end-to-end {chord:.3f} m of {length:.3f} m, "
            f"largest out-of-plane excursion {np.abs(r[:, 2] - r[0, 2]).max() * 1e3:.1f} mm"
        )
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ds.EstimationWarning)
        straight = ds.identify(list(rods.values()), mat, gravity=GRAVITY, clamps=(0, n - 1))
    print(
        f"all photos, bend_stiffness only (straight rest): EI "
        f"{straight.material.bend_stiffness:.4e} ± {straight.std['bend_stiffness']:.2e}, rms (mm) "
        + ", ".join(f"{1e3 * r:.2f}" for r in straight.rms)
        + f", {time.perf_counter() - t0:.1f} s"
    )


if __name__ == "__main__":
    main()
