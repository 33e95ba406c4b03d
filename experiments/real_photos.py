"""The camera pipeline's default call on real photographs of hanging wires (nothing touches them).

For each photo of ``shared/real/white_loops.json`` (or another file of that format): the
points as nodes (z = 0), gravity along +y of the image, the authors' per-trial bending
stiffness, the measured mass per length, clamps at the two end pieces, positions only; the
default call ``ds.estimate(ds.Rod(points), mat, method=..., gravity=g, clamps=(0, n-1))``.
Prints, per photo, the invented external forces above 0.02 N, the holders' total against the
wire's weight, the status and the time.

Run: ``python experiments/real_photos.py [PATH] [--method fit] [--stiffness-scale 0.8]``
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np

import ds2f_opt as ds

DEFAULT = Path(__file__).resolve().parents[2] / "shared" / "real" / "white_loops.json"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("path", nargs="?", type=Path, default=DEFAULT)
    ap.add_argument("--method", default="fit")
    ap.add_argument("--threshold", type=float, default=0.02, help="invented force (N)")
    ap.add_argument(
        "--stiffness-scale",
        type=float,
        default=1.0,
        help="multiply the authors' stiffness (a stiffness known only roughly)",
    )
    a = ap.parse_args()
    data = json.loads(a.path.read_text())
    mu = float(data["mass_per_length"])
    g = np.array([0.0, 9.81, 0.0])
    invented_photos = 0
    for name, trial in data["trials"].items():
        xy = np.asarray(trial["points_xy"], dtype=float)
        nodes = np.c_[xy, np.zeros(len(xy))]
        n = len(nodes) - 1
        ei = a.stiffness_scale * float(trial["bend_stiffness"])
        mat = ds.Material(bend_stiffness=ei, twist_stiffness=ei, mass_per_length=mu)
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ds.EstimationWarning)
            est = ds.estimate(ds.Rod(nodes), mat, method=a.method, gravity=g, clamps=(0, n - 1))
        dt = time.perf_counter() - t0
        ext = [c for c in est.external_contacts if c.magnitude > a.threshold]
        weight = mu * float(np.sum(np.linalg.norm(np.diff(nodes, axis=0), axis=1))) * 9.81
        held = sum(c.force for c in est.contacts if c.clamp)
        held_err = abs(-float(held[1]) - weight) / weight if est.contacts else float("nan")
        invented_photos += bool(ext)
        biggest = max((c.magnitude for c in ext), default=0.0)
        print(
            f"{name}: {len(ext)} invented > {a.threshold} N (largest {biggest:.3f} N), "
            f"holders carry {100 * held_err:.1f}% off the weight {weight:.3f} N, "
            f"status {est.status.code.value}, {dt:.1f} s"
        )
    print(f"photos with an invented force: {invented_photos} / {len(data['trials'])}")


if __name__ == "__main__":
    main()
