"""Does ``ds.identify`` recover a wire's rest shape?  A simulated check with a known answer.

One wire (0.6 m, 32 pieces, EI = 1e-3 N·m², μ = 0.05 kg/m) with a random smooth 3D rest
curvature from :func:`ds2f_opt.sim.scene.rest_nodes` (Fourier modes: not identify's
B-spline family), RMS ``--curvature`` 1/m, seen in up to five equilibrium shapes
(:func:`ds2f_opt.statics.equilibrium` with ``rest=``): loops hanging between two clamps at
different gaps and angles, some with a known weight hung on them.  The clamps hold the wire
with the same roll in every shape (one set-up: column 2 of each clamp's frame along -y, the
convention ``identify`` uses for positions-only input).  Node noise σ (iid, the clamps'
nodes exact), positions only, or with the true frames as a control (``--frames``).

Measured per draw (seeds): the identified rest curvature ``κ_j = ω^rest_j / ℓ_{j-1}``
(1/m, the two bending components in the material frame) against the truth's

- ``err``: RMS of ``κ_id - κ_true`` over the joints / RMS of ``κ_true``;
- ``err_roll``: the same after the best uniform roll of ``κ_id`` (the gauge of
  positions-only data: rolling every material frame turns the curvature's direction);
- ``err_mag``: RMS of ``|κ_id| - |κ_true|`` / RMS of ``κ_true`` (gauge-free);
- ``err_dev``: as ``err`` for the curvature's deviation from its mean over the joints (a
  uniform rest curvature is, for planar shapes exactly, not seen between two clamps);
- ``z_dev``: as ``z_rest`` for that deviation (its covariance from the reported one);
- ``z_rest``: RMS over the joints of the error per reported standard error
  (``Identification.rest_curvature_std``), ~1 when the standard errors cover the error;
- ``chi2/dof``: the coefficient error (against the truth's least-squares projection on the
  basis) in the reported covariance ``diagnostics["rest_covariance"]``, per coefficient;
- ``z_EI``: the stiffness error per its standard error.

Run: ``python experiments/identify_rest.py [--shapes 1 2 3 5] [--seeds 6] [--sigma 4e-4]
[--curvature 2.5] [--frames] [--free-rolls]``
"""

from __future__ import annotations

import argparse
import math
import time
import warnings

import numpy as np

import ds2f_opt as ds
from ds2f_opt.elastic import rest_curvature_basis, rest_from_rotations, rest_shape
from ds2f_opt.identification import REST_BASIS
from ds2f_opt.sim.scene import SceneSpec, rest_nodes
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium

G = np.array([0.0, 0.0, -9.81])
N = 32
LENGTH = 0.6
ELL = np.full(N, LENGTH / N)
EI = 1e-3
MAT = ds.Material(EI, EI, 0.05)
NORMAL = np.array([0.0, -1.0, 0.0])
#: Shapes: (gap m, first clamp's lean a0 rad, last clamp's lean a1 rad, hung weight N).
PLACES = (
    (0.10, 0.30, -0.30, 0.0),
    (0.20, 0.20, 0.40, 0.03),
    (0.05, 0.50, 0.10, 0.0),
    (0.25, 0.60, -0.20, 0.06),
    (0.15, 0.10, 0.70, 0.015),
)


def _frame(t: np.ndarray) -> np.ndarray:
    t = t / np.linalg.norm(t)
    return np.column_stack([t, np.cross(NORMAL, t), NORMAL])


def true_rest(seed: int, curvature: float) -> np.ndarray:
    """The wire's rest nodes (n+1, 3), m: a random smooth space curve of RMS curvature."""
    spec = SceneSpec(
        kind="clamped", n_pieces=N, wire_length=LENGTH, rest_curvature=curvature, rest_seed=seed
    )
    return rest_nodes(spec)


def shape(rest: np.ndarray, place: tuple[float, float, float, float]) -> tuple[ds.Rod, list]:
    """One equilibrium (true frames) and its known loads in identify's format."""
    gap, a0, a1, weight = place
    r0 = _frame(np.array([-math.sin(a0), 0.0, -math.cos(a0)]))
    r1 = _frame(np.array([-math.sin(a1), 0.0, math.cos(a1)]))
    held = [
        ClampPose(0, np.zeros(3), r0),
        ClampPose(N - 1, np.array([gap, 0.0, 0.0]) - ELL[-1] * r1[:, 0], r1),
    ]
    loads = [(N // 2, 0.5, (0.0, 0.0, -weight))] if weight > 0 else []
    point = [PointLoad(p, np.array(f), fr) for p, fr, f in loads]
    # continuation in the rest curvature (a curved rest from the straight start can fail)
    true = rest_shape(rest)
    frames = None
    for t in np.linspace(0.0, 1.0, 11):
        step = rest_from_rotations(t * np.array(true.rotations), ELL, true.frames[0])
        eq = equilibrium(ELL, MAT, held, point, G, rest=step, initial=frames, max_iter=60)
        if eq.converged:
            frames = eq.frames
    if not eq.converged:
        raise RuntimeError(f"no equilibrium for {place}")
    return ds.Rod(eq.nodes, eq.frames), loads


def noisy(rod: ds.Rod, sigma: float, rng: np.random.Generator, frames: bool) -> ds.Rod:
    y = rod.nodes + rng.normal(0.0, sigma, rod.nodes.shape)
    y[[0, 1, N - 1, N]] = rod.nodes[[0, 1, N - 1, N]]  # the clamps' nodes are known
    if not frames:
        return ds.Rod(y)
    # the true material frames, with the noisy nodes' tangents (a small re-orthonormalisation)
    t = np.diff(y, axis=0)
    t /= np.linalg.norm(t, axis=1)[:, None]
    f = np.array(rod.frames)
    out = np.empty_like(f)
    for i in range(N):
        b = f[i][:, 2] - np.dot(f[i][:, 2], t[i]) * t[i]
        b /= np.linalg.norm(b)
        out[i] = np.column_stack([t[i], np.cross(b, t[i]), b])
    return ds.Rod(y, out)


def best_roll(k_id: np.ndarray, k_true: np.ndarray) -> float:
    """The uniform roll φ (rad) that best turns ``k_id`` (m, 2) onto ``k_true``."""
    a = k_id[:, 0] + 1j * k_id[:, 1]
    b = k_true[:, 0] + 1j * k_true[:, 1]
    return float(np.angle(np.vdot(a, b)))


def measure(
    seed: int,
    n_shapes: int,
    sigma: float,
    curvature: float,
    frames: bool,
    basis: int,
    same_setup: bool = True,
) -> dict[str, float]:
    rest = true_rest(seed, curvature)
    k_true = np.array(rest_shape(rest).rotations)[:, 1:] / ELL[:-1, None]
    rng = np.random.default_rng(1000 + seed)
    rods, loads = [], []
    for place in PLACES[:n_shapes]:
        rod, ld = shape(rest, place)
        rods.append(noisy(rod, sigma, rng, frames))
        loads.append(ld)
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ds.EstimationWarning)
        ident = ds.identify(
            rods,
            MAT.scaled(1.5),
            gravity=G,
            loads=loads,
            unknowns=("bend_stiffness", "rest"),
            rest_basis=basis,
            same_setup=same_setup,
        )
    dt = time.perf_counter() - t0
    weak = any(issubclass(w.category, ds.WeakEstimateWarning) for w in caught)
    k_id = np.asarray(ident.rest_curvature)
    k_std = np.asarray(ident.rest_curvature_std)
    scale = float(np.sqrt(np.mean(np.sum(k_true**2, axis=1))))
    d = k_id - k_true
    err = float(np.sqrt(np.mean(np.sum(d**2, axis=1)))) / scale
    phi = best_roll(k_id, k_true)
    c, s = math.cos(phi), math.sin(phi)
    k_rot = k_id @ np.array([[c, s], [-s, c]])
    err_roll = float(np.sqrt(np.mean(np.sum((k_rot - k_true) ** 2, axis=1)))) / scale
    mag = np.linalg.norm(k_id, axis=1) - np.linalg.norm(k_true, axis=1)
    err_mag = float(np.sqrt(np.mean(mag**2))) / scale
    z_rest = float(np.sqrt(np.mean((d / k_std) ** 2)))
    # the identifiable part between two clamps: the curvature's deviation from its mean
    m = d.shape[0]
    centre = np.eye(m) - 1.0 / m
    dd = centre @ d
    err_dev = float(np.sqrt(np.mean(np.sum(dd**2, axis=1)))) / scale
    # coefficient χ² against the truth's projection on the basis
    b = rest_curvature_basis(np.mean([r.lengths for r in rods], axis=0), basis)
    omega_true = np.array(rest_shape(rest).rotations)
    c_true = np.concatenate([np.linalg.lstsq(b, omega_true[:, a], rcond=None)[0] for a in (1, 2)])
    c_id = np.asarray(ident.diagnostics["rest_curvature"])
    cov = np.asarray(ident.diagnostics["rest_covariance"])
    dc = c_id - c_true
    chi2 = float(dc @ np.linalg.solve(cov, dc)) / dc.size
    proj = np.stack([b @ c_true[:basis], b @ c_true[basis:]], axis=1) / ELL[:-1, None]
    err_basis = float(np.sqrt(np.mean(np.sum((proj - k_true) ** 2, axis=1)))) / scale
    bk = b / ELL[:-1, None]
    sd = np.stack(
        [
            np.sqrt(np.diag(centre @ bk @ cov[sl, sl] @ bk.T @ centre))
            for sl in (slice(0, basis), slice(basis, 2 * basis))
        ],
        axis=1,
    )
    z_dev = float(np.sqrt(np.mean((dd / sd) ** 2)))
    ei, s_ei = ident.material.bend_stiffness, ident.std["bend_stiffness"]
    return {
        "err": err,
        "err_roll": err_roll,
        "err_dev": err_dev,
        "z_dev": z_dev,
        "roll": phi,
        "err_mag": err_mag,
        "err_basis": err_basis,
        "std_rel": float(np.sqrt(np.mean(k_std**2))) / scale,
        "z_rest": z_rest,
        "chi2": chi2,
        "z_ei": (ei - EI) / s_ei,
        "ei_std": s_ei / EI,
        "rms_sigma": float(np.max(ident.rms)) / sigma,
        "weak": float(weak),
        "ok": float(ident.success),
        "time": dt,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shapes", type=int, nargs="+", default=[1, 2, 3, 5])
    ap.add_argument("--seeds", type=int, default=6)
    ap.add_argument("--sigma", type=float, default=4e-4, help="node noise (m)")
    ap.add_argument("--curvature", type=float, default=2.5, help="RMS rest curvature (1/m)")
    ap.add_argument("--basis", type=int, default=REST_BASIS)
    ap.add_argument("--frames", action="store_true", help="give the true frames (control)")
    ap.add_argument(
        "--free-rolls", action="store_true", help="identify(same_setup=False): a roll per shape"
    )
    a = ap.parse_args()
    print(
        f"rest RMS {a.curvature} 1/m, σ {1e3 * a.sigma} mm, {'frames' if a.frames else 'positions'}"
        f" only, {a.basis} B-splines, {a.seeds} seeds; medians over seeds (chi2 per coefficient)"
    )
    keys = ("err", "err_dev", "err_mag", "std_rel", "z_rest", "z_dev", "chi2", "z_ei")
    print(f"{'shapes':>6} " + " ".join(f"{k:>9}" for k in keys) + "   |z_EI|max  weak  ok  time")
    for k in a.shapes:
        rows = [
            measure(s, k, a.sigma, a.curvature, a.frames, a.basis, not a.free_rolls)
            for s in range(a.seeds)
        ]
        med = {key: float(np.median([r[key] for r in rows])) for key in keys}
        print(
            f"{k:>6} "
            + " ".join(f"{med[key]:9.3f}" for key in keys)
            + f"   {max(abs(r['z_ei']) for r in rows):9.2f}"
            + f"  {sum(r['weak'] for r in rows):.0f}/{a.seeds}"
            + f"  {sum(r['ok'] for r in rows):.0f}/{a.seeds}"
            + f"  {np.median([r['time'] for r in rows]):.1f}s"
        )
        if a.seeds <= 8:
            for s, r in enumerate(rows):
                print(
                    f"{'':>6}   seed {s}: err {r['err']:.3f} roll {r['roll']:+.2f} rad, "
                    f"err_dev {r['err_dev']:.3f}, z_rest {r['z_rest']:.2f}, "
                    f"chi2 {r['chi2']:.2f}, z_EI {r['z_ei']:+.2f}, rms/σ {r['rms_sigma']:.2f}"
                )


if __name__ == "__main__":
    main()
