"""Streaming estimation (ds2f_opt.stream): ds.Estimator, ds.estimate_sequence, fusion.

Sequences come from the static forward model (exact cable equilibria of the 16-piece clamped
scene, no MuJoCo) so that these tests are fast.  No timing is asserted here; per-frame
timings are in benchmarks/bench_stream.py.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from typing import Any

import numpy as np
import pytest
from synthetic import synthetic_case

import ds2f_opt as ds
from ds2f_opt import registry
from ds2f_opt.problem import FrameTemplate, Problem, make_problem
from ds2f_opt.rod import MAX_MAGNITUDE, zero_twist_frames
from ds2f_opt.sim import SceneSpec, initial_nodes
from ds2f_opt.solvers.fit.model import Fitter
from ds2f_opt.solvers.fit.options import check_problem
from ds2f_opt.solvers.fit.stream import jumped
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium
from ds2f_opt.stream import Fusion, chi2_quantile, moved

SPEC = SceneSpec(kind="clamped", n_pieces=16)
MAT = SPEC.material
GRAVITY = np.array(SPEC.gravity)
CLAMPS = SPEC.clamp_pieces
ELL = SPEC.piece_length  # 31.25 mm
SIGMA = 5e-4
FORCE = np.array([0.1, 0.35, -0.2])


def shape(piece: int, force: np.ndarray, fraction: float) -> np.ndarray:
    """Nodes of the exact equilibrium under one point load."""
    x0 = initial_nodes(SPEC)
    f0 = zero_twist_frames(x0)
    poses = [ClampPose(c, x0[c], f0[c]) for c in CLAMPS]
    eq = equilibrium(np.full(SPEC.n, ELL), MAT, poses, [PointLoad(piece, force, fraction)], GRAVITY)
    assert eq.converged
    return np.array(eq.nodes)


def moving_sequence(frames: int) -> tuple[list[np.ndarray], list[tuple[float, np.ndarray]]]:
    """The contact slides 1 mm per frame along the wire (crossing from piece 7 to 8) and its
    force grows 3 % per frame: nodes and (arc length of the point, force) per frame."""
    out, truth = [], []
    for t in range(frames):
        s = 7.75 * ELL + 1e-3 * t
        piece = int(s // ELL)
        f = FORCE * (1.0 + 0.03 * t)
        out.append(shape(piece, f, s / ELL - piece))
        truth.append((s, f))
    return out, truth


def noisy(nodes: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """iid N(0, σ²) on every coordinate but the clamp pieces' nodes (their poses are known)."""
    y = np.array(nodes)
    keep = np.zeros(len(y), dtype=bool)
    for c in CLAMPS:
        keep[c] = keep[c + 1] = True
    y[~keep] += rng.normal(0.0, sigma, (int((~keep).sum()), 3))
    return y


def force_error(est: ds.Estimate, force: np.ndarray) -> float:
    """Relative error of the estimated contact nearest the truth (1 when none)."""
    ext = est.external_contacts
    if not est.success or not ext:
        return 1.0
    return min(float(np.linalg.norm(c.force - force)) for c in ext) / float(np.linalg.norm(force))


def same(a: ds.Estimate, b: ds.Estimate) -> None:
    """Equal estimates apart from the wall-clock times."""
    da, db = a.to_dict(), b.to_dict()
    for d in (da, db):
        d["diagnostics"] = {k: v for k, v in d["diagnostics"].items() if not k.endswith("time_s")}
    assert da == db


# --------------------------------------------------------------------------------------------
# The same answers as estimate() where a warm start cannot change them
# --------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def slow_frames() -> list[np.ndarray]:
    return moving_sequence(6)[0]


def test_svd_stream_equals_one_shot_bit_for_bit(slow_frames: list[np.ndarray]) -> None:
    tracker = ds.Estimator(MAT, method="svd", gravity=GRAVITY, clamps=CLAMPS)
    for nodes in slow_frames:
        rod = ds.Rod(nodes)
        same(tracker.update(rod), ds.estimate(rod, MAT, "svd", gravity=GRAVITY, clamps=CLAMPS))
    assert tracker.frames == len(slow_frames)


def test_svd_stream_with_given_torques_equals_one_shot() -> None:
    tracker = ds.Estimator(MAT, method="svd", gravity=(0, 0, -9.81), clamps=(0, 19))
    for seed in range(3):
        rod, mat, torques, _ = synthetic_case(
            20, contacts=[(8 + seed, (0.0, 0.4, -0.2), 0.5)], material=MAT, seed=seed
        )
        one = ds.estimate(rod, mat, torques=torques, clamps=(0, 19))
        same(tracker.update(rod, torques=torques), one)


def test_convex_stream_equals_one_shot_noise_free(slow_frames: list[np.ndarray]) -> None:
    tracker = ds.Estimator(MAT, method="convex", gravity=GRAVITY, clamps=CLAMPS)
    for nodes in slow_frames[:4]:
        rod = ds.Rod(nodes)
        a = tracker.update(rod)
        b = ds.estimate(rod, MAT, "convex", gravity=GRAVITY, clamps=CLAMPS)
        same_sections_and_forces(a, b)
    # One program for the wire, re-solved every frame.
    assert tracker._stream.programs == 1  # type: ignore[union-attr]


def same_sections_and_forces(a: ds.Estimate, b: ds.Estimate) -> None:
    """Equal sections, and forces and internal forces to 1e-9 N (the refit on one support)."""
    assert a.success and b.success
    assert [(c.first_piece, c.last_piece) for c in a.contacts] == [
        (c.first_piece, c.last_piece) for c in b.contacts
    ]
    for ca, cb in zip(a.contacts, b.contacts, strict=True):
        assert np.allclose(ca.force, cb.force, rtol=0, atol=1e-9)
    assert np.allclose(a.internal_forces, b.internal_forces, rtol=0, atol=1e-9, equal_nan=True)


#: Loads per frame of :func:`changing_sequence`: (arc length in pieces, force).
F_OTHER = np.array([-0.2, 0.1, 0.3])
CHANGING = [
    [(5.3 + 0.35 * t, FORCE * (1 + 0.05 * t))] * (t < 9)
    + [(11.5 if t < 10 else 10.0 + 0.5 * (t - 10), F_OTHER)] * (t >= 4)
    for t in range(14)
]
#: Frames of CHANGING with a contact exactly at a node between a loaded and a free piece.
AT_NODES = (2, 10, 12)


@pytest.fixture(scope="module")
def changing_sequence() -> list[ds.Rod]:
    """Exact equilibria (with frames): a contact sliding over pieces 5 .. 8 with its force
    growing, a second one appearing at piece 11, the first vanishing, then the second on the
    nodes 10 and 11."""
    x0 = initial_nodes(SPEC)
    f0 = zero_twist_frames(x0)
    poses = [ClampPose(c, x0[c], f0[c]) for c in CLAMPS]
    rods = []
    for loads in CHANGING:
        pl = [PointLoad(int(s), f, s - int(s)) for s, f in loads]
        eq = equilibrium(np.full(SPEC.n, ELL), MAT, poses, pl, GRAVITY)
        assert eq.converged
        rods.append(ds.Rod(eq.nodes, eq.frames))
    return rods


@pytest.mark.parametrize("frames_given", [True, False], ids=["frames", "positions"])
def test_convex_warm_stream_equals_one_shot_on_changing_loads(
    changing_sequence: list[ds.Rod], frames_given: bool
) -> None:
    """The stream starts each frame's reweighting from the previous frame's: one pass when
    it keeps that frame's support, else the one-shot passes.  Contacts that slide over
    pieces, appear, vanish or sit on a node: the sections and forces of one estimate (CVXPY)
    and of a stream without the warm start, every frame."""
    from ds2f_opt.solvers.convex import ConvexEstimator

    rods = changing_sequence if frames_given else [ds.Rod(r.nodes) for r in changing_sequence]
    kw: dict[str, Any] = {"gravity": GRAVITY, "clamps": CLAMPS}
    tracker = ds.Estimator(MAT, method="convex", **kw)
    cold = ConvexEstimator(SPEC.n, MAT, warm_start=False, **kw)
    warm = []
    for rod in rods:
        a = tracker.update(rod)
        same_sections_and_forces(a, ds.estimate(rod, MAT, "convex", **kw))
        same_sections_and_forces(a, cold.estimate(rod))
        warm.append(bool(a.diagnostics.get("warm_start")))
    # Steady frames take the warm pass; a moved support, and a force on a node where the
    # one-shot passes choose its piece by rounding, do not.
    assert sum(warm) >= 3
    assert not warm[0] and not any(warm[t] for t in AT_NODES)


def test_convex_stream_is_one_shot_on_noisy_frames() -> None:
    """Under noise the one-shot support changes with the noise: no warm start."""
    rng = np.random.default_rng(3)
    frames, _ = moving_sequence(4)
    kw: dict[str, Any] = {"gravity": GRAVITY, "clamps": CLAMPS, "noise": SIGMA}
    tracker = ds.Estimator(MAT, method="convex", **kw)
    for nodes in frames:
        rod = ds.Rod(noisy(nodes, SIGMA, rng))
        a = tracker.update(rod)
        assert "warm_start" not in a.diagnostics and "warm_start_rejected" not in a.diagnostics
        same_sections_and_forces(a, ds.estimate(rod, MAT, "convex", **kw))


def test_estimate_sequence_is_the_estimator(slow_frames: list[np.ndarray]) -> None:
    rods = [ds.Rod(x) for x in slow_frames[:3]]
    seq = ds.estimate_sequence(rods, MAT, "svd", GRAVITY, clamps=CLAMPS)
    tracker = ds.Estimator(MAT, "svd", GRAVITY, clamps=CLAMPS)
    assert len(seq) == 3
    for rod, est in zip(rods, seq, strict=True):
        same(est, tracker.update(rod))


# --------------------------------------------------------------------------------------------
# The fit's warm start
# --------------------------------------------------------------------------------------------
def clamp_frames() -> np.ndarray:
    """The clamp pieces' orientations (a gripper's known pose)."""
    return zero_twist_frames(initial_nodes(SPEC))[list(CLAMPS)]


def assert_warm_keeps_the_one_shot_accuracy(**kw: object) -> None:
    """Stream and one-shot fits of the same 12 noisy frames of a contact sliding 1 mm per
    frame, its force growing 3 % per frame, σ = 0.5 mm: every frame after the first starts
    from the previous fit, and the streamed median force error is at most the one-shot
    median plus 1 percentage point and at most 1.3x of it.

    Both see the same noise draws, so their errors differ only by the estimator.  The
    frame-to-frame spread of either error at this σ is ~2-5 %, and a real loss from a stale
    start (a contact stuck on the old piece, or the fitted roll drifting along its valley:
    9.4 % against 6.0 %) shows as far more."""
    frames, truth = moving_sequence(12)
    rng = np.random.default_rng(7)
    data = [noisy(x, SIGMA, rng) for x in frames]
    kw = dict(gravity=GRAVITY, clamps=CLAMPS, noise=SIGMA, **kw)
    tracker = ds.Estimator(MAT, method="fit", **kw)
    warm, cold, inits = [], [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ds.WeakEstimateWarning)
        for y, (_, f) in zip(data, truth, strict=True):
            est = tracker.update(ds.Rod(y))
            inits.append(est.diagnostics["init"])
            warm.append(force_error(est, f))
            cold.append(force_error(ds.estimate(ds.Rod(y), MAT, "fit", **kw), f))
    assert inits[0] != "initial" and set(inits[1:]) == {"initial"}
    med_w, med_c = float(np.median(warm)), float(np.median(cold))
    assert med_w <= min(1.3 * med_c, med_c + 0.01) + 1e-12, (warm, cold)


def test_fit_warm_start_keeps_the_one_shot_accuracy() -> None:
    """The clamps' orientations known (measured on 66 frames of six seeds: median 3.10 %
    warm and cold)."""
    assert_warm_keeps_the_one_shot_accuracy(clamp_frames=clamp_frames())


def test_fit_with_a_fitted_roll_keeps_the_one_shot_accuracy() -> None:
    """Positions only, the roll between the clamps fitted: later frames start from the
    previous fit's contacts, equilibrium and roll, within the roll bounds of the first frame:
    5.7 % against 5.5 % cold on 66 frames of six seeds (9.8 % with the bounds re-centred on
    each previous roll, 5.1 % with each frame's roll started from its own initial estimate)."""
    assert_warm_keeps_the_one_shot_accuracy()


def test_a_warm_fit_starts_at_the_previous_equilibrium_and_roll() -> None:
    """Positions only: the next frame's model keeps the previous fit's clamp reference frames,
    so its start state (Newton at the previous loads and roll, from the previous frames) is the
    previous equilibrium itself, and the rolls' bounds stay centred where that fit's were."""
    frames, _ = moving_sequence(2)
    rng = np.random.default_rng(5)
    y0, y1 = (noisy(x, SIGMA, rng) for x in frames)
    kw: dict[str, Any] = dict(gravity=GRAVITY, clamps=CLAMPS, noise=SIGMA)
    prev = ds.estimate(ds.Rod(y0), MAT, "fit", **kw)
    state = prev.warm_start
    assert prev.success and state.reference is not None and state.roll_centre is not None
    assert state.reference.shape == (len(CLAMPS), 3, 3) and state.rolls.shape == (1,)
    fit = registry.get("fit")
    problem = make_problem(ds.Rod(y1), MAT, method=fit, options={"initial": prev}, **kw)
    opts = check_problem(problem).replace(lengths="clamps")
    fitter = Fitter(
        problem, SIGMA, np.array(state.nodes), opts, roll0=state.roll_centre, warm=state
    )
    start = fitter.start_state
    assert np.array_equal(start.rolls, state.rolls)
    assert np.allclose(start.frames, state.frames, rtol=0, atol=1e-9)
    assert np.allclose(start.rod.nodes(start.frames), state.nodes, rtol=0, atol=1e-10)
    lo, hi = fitter.bounds(0)
    assert np.allclose([lo[0], hi[0]], state.roll_centre[0] + np.array([-math.pi, math.pi]))
    # A stream's warm frames keep the cold frame's reference and bounds.
    tracker = ds.Estimator(MAT, method="fit", **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ds.WeakEstimateWarning)
        ests = [tracker.update(ds.Rod(y)) for y in (y0, y1, noisy(frames[1], SIGMA, rng))]
    assert [e.diagnostics["init"] == "initial" for e in ests] == [False, True, True]
    for e in ests[1:]:
        assert np.allclose(e.warm_start.reference, state.reference, rtol=0, atol=1e-12)
        assert np.array_equal(e.warm_start.roll_centre, state.roll_centre)


def test_fit_stream_restarts_cold_after_a_jump() -> None:
    a = shape(8, FORCE, 0.3)
    b = shape(4, np.array([0.0, -0.6, 0.4]), 0.5)  # another load: the wire jumps
    assert jumped(a, b, 0.0) and not jumped(a, a + 1e-4, 0.0)
    tracker = ds.Estimator(
        MAT, method="fit", gravity=GRAVITY, clamps=CLAMPS, noise=0.0, clamp_frames=clamp_frames()
    )
    inits = [tracker.update(ds.Rod(x)).diagnostics["init"] for x in (a, a, b, b)]
    assert inits[0] != "initial" and inits[1] == "initial"
    assert inits[2] != "initial" and inits[3] == "initial"


def test_another_piece_count_restarts_the_stream() -> None:
    x = shape(8, FORCE, 0.3)
    tracker = ds.Estimator(MAT, method="convex", gravity=GRAVITY)
    tracker.update(ds.Rod(x))
    first = tracker._stream
    tracker.update(ds.Rod(x))
    assert tracker._stream is first
    est = tracker.update(ds.Rod(ds.io.resample(x, 15)))  # the wire resampled: a new stream
    assert est.n == 15 and tracker._stream is not first


# --------------------------------------------------------------------------------------------
# Temporal fusion
# --------------------------------------------------------------------------------------------
def test_chi2_quantile_matches_scipy() -> None:
    stats = pytest.importorskip("scipy.stats")
    for dof in (12, 51, 99, 300):
        for level, rel in ((1e-2, 0.002), (1e-3, 0.006), (1e-6, 0.025)):
            exact = stats.chi2.isf(level, dof)
            assert exact <= chi2_quantile(dof, level) <= exact * (1 + rel)


def test_motion_test_false_alarms_and_power() -> None:
    rng = np.random.default_rng(3)
    x = shape(8, FORCE, 0.3)
    fusion = Fusion(max_frames=1000, noise=SIGMA)
    restarts = sum(fusion.add(noisy(x, SIGMA, rng)).restarted for _ in range(300))
    assert restarts <= 3  # the first frame, and ~0.3 false alarms expected at level 1e-3
    assert fusion.frames >= 100
    # A 1 mm shift of the free nodes is far beyond σ = 0.5 mm over 51 coordinates.
    shifted = noisy(x, SIGMA, rng)
    shifted[2:-2] += 1e-3 * np.array([0.0, 0.0, 1.0])
    assert moved(shifted, x, 100, SIGMA)[0]
    assert not moved(x, x, 5, 0.0)[0] and moved(x + 1e-12, x, 5, 0.0)[0]


def test_fusion_estimates_noise_when_not_given() -> None:
    rng = np.random.default_rng(4)
    x = shape(8, FORCE, 0.3)
    fusion = Fusion(max_frames=8)
    out = [fusion.add(noisy(x, SIGMA, rng)) for _ in range(8)]
    assert [f.frames for f in out] == list(range(1, 9))
    assert 0.5 * SIGMA < out[-1].sigma < 2.0 * SIGMA
    # The window slides: never more than max_frames.
    assert fusion.add(noisy(x, SIGMA, rng)).frames == 8


def test_fused_static_sequence_beats_one_frame() -> None:
    """Static wire, σ = 0.5 mm, fixed seeds, the fit with the clamps' orientations known: the
    estimate after 8 fused frames has a smaller error than the first frame's, averaged over
    six noise sequences, by a wide margin (1/√8 = 0.35 is expected for independent noise,
    0.37 measured on these seeds; asserted: below 0.7)."""
    x = shape(8, FORCE, 0.3)
    frames = clamp_frames()
    one, fused = [], []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for seed in range(6):
            rng = np.random.default_rng(100 + seed)
            tracker = ds.Estimator(
                MAT,
                method="fit",
                gravity=GRAVITY,
                clamps=CLAMPS,
                noise=SIGMA,
                fuse=True,
                clamp_frames=frames,
            )
            for k in range(1, 9):
                est = tracker.update(ds.Rod(noisy(x, SIGMA, rng)))
                assert est.diagnostics["fused_frames"] == k
                assert est.diagnostics["fused_noise"] == pytest.approx(SIGMA / math.sqrt(k))
                if k == 1:
                    one.append(force_error(est, FORCE))
            fused.append(force_error(est, FORCE))
    assert np.mean(fused) < 0.7 * np.mean(one), (one, fused)


def test_fusion_resets_when_the_wire_moves() -> None:
    rng = np.random.default_rng(5)
    a = shape(8, FORCE, 0.3)
    b = shape(8, 1.2 * FORCE, 0.3)  # the load grows by 20 %: the wire moves a few mm
    tracker = ds.Estimator(
        MAT, method="svd", gravity=GRAVITY, clamps=CLAMPS, noise=SIGMA, fuse=True
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ks = [
            tracker.update(ds.Rod(noisy(x, SIGMA, rng))).diagnostics["fused_frames"]
            for x in (a, a, a, b, b)
        ]
    assert ks == [1, 2, 3, 1, 2]


def test_fusion_off_by_default_and_window_cap() -> None:
    x = shape(8, FORCE, 0.3)
    tracker = ds.Estimator(MAT, method="svd", gravity=GRAVITY, clamps=CLAMPS)
    assert "fused_frames" not in tracker.update(ds.Rod(x)).diagnostics
    capped = ds.Estimator(MAT, method="svd", gravity=GRAVITY, clamps=CLAMPS, fuse=3, noise=0.0)
    assert [capped.update(ds.Rod(x)).diagnostics["fused_frames"] for _ in range(5)] == [
        1,
        2,
        3,
        3,
        3,
    ]
    with pytest.raises(ValueError, match="fuse"):
        ds.Estimator(MAT, fuse=0)


# --------------------------------------------------------------------------------------------
# Contract: options validated once, method capabilities, warnings, the hook
# --------------------------------------------------------------------------------------------
def test_options_are_validated_at_construction() -> None:
    with pytest.raises(TypeError, match="unknown option"):
        ds.Estimator(MAT, method="svd", no_such_option=1)
    with pytest.raises(ValueError, match="needs clamps"):
        ds.Estimator(MAT, method="fit")
    with pytest.raises(ValueError, match="method must be one of"):
        ds.Estimator(MAT, method="nope")
    with pytest.raises(TypeError, match="material"):
        ds.Estimator("steel")  # type: ignore[arg-type]
    tracker = ds.Estimator(MAT, method="fit", clamps=CLAMPS, max_contacts=2)
    assert tracker.options.max_contacts == 2 and tracker.method == "fit"
    with pytest.raises(ValueError, match="torques"):
        tracker.update(ds.Rod(shape(8, FORCE, 0.3)), torques=np.zeros((16, 3)))


def test_estimator_warns_as_estimate_does() -> None:
    straight = np.column_stack([np.linspace(0, 0.5, 17), np.zeros(17), np.zeros(17)])
    with pytest.warns(ds.EstimationWarning):
        ds.estimate(ds.Rod(straight), MAT, gravity=(0, 0, 0))
    with pytest.warns(ds.EstimationWarning):
        ds.Estimator(MAT, gravity=(0, 0, 0)).update(ds.Rod(straight))


def test_stream_hook_of_the_methods() -> None:
    """Every method has its own stream (svd: no warm start, the per-wire structure kept)."""
    from ds2f_opt.solvers.svd import SvdStream

    svd = registry.get("svd")
    assert isinstance(svd.open_stream(svd.defaults), SvdStream)
    for name in ("convex", "fit"):
        m = registry.get(name)
        assert m.stream is not None and hasattr(m.open_stream(m.defaults), "update")


def test_convex_stream_takes_the_direct_backend_unless_told_otherwise(
    slow_frames: list[np.ndarray],
) -> None:
    """The convex stream's default backend is "auto" (the direct Clarabel program for the
    default solver); a backend or solver the caller gives is honoured, and one estimate keeps
    the method's default (CVXPY)."""
    rod = ds.Rod(slow_frames[0])
    kw: dict[str, Any] = {"gravity": GRAVITY, "clamps": CLAMPS}
    cases = [({}, "clarabel"), ({"backend": "cvxpy"}, "cvxpy"), ({"solver": "ECOS"}, "cvxpy")]
    for given, backend in cases:
        tracker = ds.Estimator(MAT, method="convex", **kw, **given)
        assert tracker.options["backend"] == backend
        assert tracker.update(rod).diagnostics["backend"] == backend
    assert ds.estimate(rod, MAT, "convex", **kw).diagnostics["backend"] == "cvxpy"
    convex = registry.get("convex")
    assert convex.parse_stream_options({})["backend"] == "clarabel"
    assert convex.defaults["backend"] == "cvxpy"
    with pytest.raises(ValueError, match="not declared"):
        dataclasses.replace(convex, stream_options={"lambda_": 1.0})


@pytest.mark.parametrize("method", ["svd", "convex"])
def test_stream_frames_are_checked_like_one_estimate(method: str) -> None:
    """Each frame goes through make_problem's capability checks: a rest shape with
    positions-only input is refused by the stream exactly as by estimate()."""
    nodes = shape(10, np.array([0.0, 0.2, -0.1]), 0.5)
    n = nodes.shape[0] - 1
    kw = dict(method=method, clamps=(0, n - 1), rest=nodes)
    with pytest.raises(ValueError, match="honours rest= only with") as one:
        ds.estimate(ds.Rod(nodes), MAT, **kw)
    with pytest.raises(ValueError, match="honours rest= only with") as streamed:
        ds.Estimator(MAT, **kw).update(ds.Rod(nodes))
    assert str(streamed.value) == str(one.value)


# --------------------------------------------------------------------------------------------
# Later frames: the stream's problem template (problem.FrameTemplate)
# --------------------------------------------------------------------------------------------
def _same_problem(a: Problem, b: Problem) -> None:
    """Two problems with the same inputs (arrays to the bit)."""
    assert a.rod is b.rod and a.material == b.material
    for name in ("gravity", "weights", "couples"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y) and not x.flags.writeable, name
    for name in ("model", "twist", "clamps", "noise", "torques_given", "method", "options"):
        assert getattr(a, name) == getattr(b, name), name
    assert (a.rest is None) == (b.rest is None)
    if a.rest is not None:
        assert np.array_equal(a.rest.rotations, b.rest.rotations)


@pytest.mark.parametrize(
    "case",
    ["frames", "positions", "zero-twist", "torques", "rest", "noise-convex"],
)
def test_frame_template_gives_make_problems_problem(
    case: str, slow_frames: list[np.ndarray]
) -> None:
    """Every later frame's problem is the one make_problem builds from the same inputs."""
    rods = [ds.Rod(x, zero_twist_frames(x)) for x in slow_frames[:3]]
    method = registry.get("convex" if case == "noise-convex" else "svd")
    kw: dict = dict(gravity=GRAVITY, clamps=CLAMPS, method=method)
    kw["options"] = method.parse_options({})
    torques = [None] * 3
    if case in ("positions", "zero-twist"):
        rods = [ds.Rod(r.nodes) for r in rods]
        kw["twist"] = "zero" if case == "zero-twist" else None
    elif case == "torques":
        torques = [ds.elastic_torques(r, MAT) * 1.01 for r in rods]
    elif case == "rest":
        kw["rest"] = slow_frames[-1]
    elif case == "noise-convex":
        kw["noise"] = 1e-4
    first = make_problem(rods[0], MAT, torques=torques[0], **kw)
    template = FrameTemplate(first, method, kw.get("twist"))
    assert template.n == first.n
    for rod, tq in zip(rods[1:], torques[1:], strict=True):
        _same_problem(
            template.problem(rod, tq, kw.get("noise")), make_problem(rod, MAT, torques=tq, **kw)
        )


def test_stream_positions_only_with_rest_equals_one_shot(slow_frames: list[np.ndarray]) -> None:
    """Frames with a rest shape through the template: estimate()'s numbers (to 1e-12)."""
    angle = 0.3 * ELL * np.arange(SPEC.n + 1)  # a rest arc of radius 1/0.3 m
    rest = np.column_stack([np.sin(angle), np.zeros_like(angle), 1.0 - np.cos(angle)]) / 0.3
    kw = dict(gravity=GRAVITY, clamps=CLAMPS, rest=rest)
    tracker = ds.Estimator(MAT, method="svd", **kw)
    for nodes in slow_frames[:4]:
        rod = ds.Rod(nodes, zero_twist_frames(nodes))
        a, b = tracker.update(rod), ds.estimate(rod, MAT, "svd", **kw)
        assert len(a.contacts) == len(b.contacts) and a.contacts
        np.testing.assert_allclose(a.internal_forces, b.internal_forces, rtol=1e-12, atol=0.0)
        for ca, cb in zip(a.contacts, b.contacts, strict=True):
            assert (ca.first_piece, ca.last_piece) == (cb.first_piece, cb.last_piece)
            np.testing.assert_allclose(ca.force, cb.force, rtol=1e-12, atol=1e-12)


def _message(call: Any, *args: Any, **kw: Any) -> tuple[type, str]:
    """The type and text of the error ``call(*args, **kw)`` raises."""
    with pytest.raises((TypeError, ValueError)) as info:
        call(*args, **kw)
    return type(info.value), str(info.value)


def test_a_bad_later_frame_raises_what_estimate_raises(slow_frames: list[np.ndarray]) -> None:
    """After a good first frame, a bad frame raises the ValueError ds.estimate raises for it
    (and the stream goes on with the next good frame)."""
    nodes = slow_frames[0]
    rod = ds.Rod(nodes, zero_twist_frames(nodes))
    good = ds.elastic_torques(rod, MAT)
    bad_torques = {
        "shape": good[:-1],
        "nan": np.where(np.arange(good.size).reshape(good.shape) == 5, np.nan, good),
        "huge": np.full_like(good, 2.0 * MAX_MAGNITUDE),
    }
    for label, torques in bad_torques.items():
        tracker = ds.Estimator(MAT, method="svd", gravity=GRAVITY, clamps=CLAMPS)
        tracker.update(rod)
        streamed = _message(tracker.update, rod, torques)
        kw = dict(gravity=GRAVITY, clamps=CLAMPS, torques=torques)
        one = _message(ds.estimate, rod, MAT, "svd", **kw)
        assert streamed == one, label
        same(tracker.update(rod), ds.estimate(rod, MAT, "svd", gravity=GRAVITY, clamps=CLAMPS))
    # Torques where the method computes its own couples, and where rest= is given.
    for method, extra in (("fit", {}), ("svd", dict(rest=nodes))):
        tracker = ds.Estimator(MAT, method=method, gravity=GRAVITY, clamps=CLAMPS, **extra)
        if method == "svd":
            tracker.update(rod)
        else:
            tracker._template = FrameTemplate(
                make_problem(rod, MAT, gravity=GRAVITY, clamps=CLAMPS, method=registry.get("fit")),
                registry.get("fit"),
                None,
            )  # the fit's first frame is slow: its problem is what update() would keep
        streamed = _message(tracker.update, rod, good)
        one = _message(
            ds.estimate, rod, MAT, method, gravity=GRAVITY, clamps=CLAMPS, torques=good, **extra
        )
        assert streamed == one, method
    # A positions-only frame after framed ones, with rest= (svd honours it with frames only).
    tracker = ds.Estimator(MAT, method="svd", gravity=GRAVITY, clamps=CLAMPS, rest=nodes)
    tracker.update(rod)
    streamed = _message(tracker.update, ds.Rod(nodes))
    one = _message(
        ds.estimate, ds.Rod(nodes), MAT, "svd", gravity=GRAVITY, clamps=CLAMPS, rest=nodes
    )
    assert streamed == one and "honours rest= only with" in streamed[1]


def test_frame_template_refuses_another_wire(slow_frames: list[np.ndarray]) -> None:
    method = registry.get("svd")
    first = make_problem(ds.Rod(slow_frames[0]), MAT, method=method)
    template = FrameTemplate(first, method, None)
    x = np.zeros((9, 3))
    x[:, 0] = np.linspace(0.0, 0.3, 9)
    with pytest.raises(ValueError, match="8 pieces"):
        template.problem(ds.Rod(x))
    with pytest.raises(TypeError, match=r"rod must be a ds2f_opt\.Rod"):
        template.problem(x)  # type: ignore[arg-type]
