"""Property-based tests of the rod layer: Rod, Material, frames, elastic couples, gravity folding.

Two kinds of input (issue 8):

- arbitrary arrays and scalars (any dtype, shape, NaN, inf, huge, subnormal, nested lists):
  the public functions either raise ``ValueError`` or return finite, well-formed results, and
  never emit a warning;
- smooth random rods (3–40 pieces, lengths 1 mm – 1 m, unequal pieces, turning angles up to
  1.2 rad): the physics is covariant under rigid motions, linear in the stiffness, symmetric
  under reversed node order where the model is, deterministic bit for bit, and never mutates
  its inputs.

Example counts come from the Hypothesis profile (``tests/conftest.py``).
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation

import ds2f_opt as ds
from ds2f_opt.mechanics import folded_rhs, piece_weights, weight_beyond

EPS = np.finfo(np.float64).eps

# --- strategies ------------------------------------------------------------------------------

#: Any float64 including NaN, ±inf, subnormals and the extremes.
any_float = st.floats(allow_nan=True, allow_infinity=True)

arbitrary_arrays = st.one_of(
    hnp.arrays(
        dtype=st.sampled_from([np.float64, np.float32, np.float16, np.int64, np.int8, np.bool_]),
        shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=7),
    ),
    # Biased towards the expected (k, 3) shape so that validation beyond the shape check runs.
    hnp.arrays(
        dtype=st.sampled_from([np.float64, np.float32]),
        shape=st.tuples(st.integers(0, 8), st.just(3)),
        elements=st.one_of(st.floats(-10, 10, width=32), st.floats(width=32)),
    ),
    hnp.arrays(dtype=np.complex128, shape=st.tuples(st.integers(4, 6), st.just(3))),
    st.lists(st.lists(st.one_of(any_float, st.integers(), st.text(max_size=2)), max_size=4)),
    st.sampled_from([None, "nodes", 3.0, object()]),
)


@st.composite
def smooth_nodes(draw: st.DrawFn, min_pieces: int = 3, max_pieces: int = 40) -> np.ndarray:
    """A smooth random polyline: unequal pieces, turning angles up to ~1.2 rad, any orientation."""
    n = draw(st.integers(min_pieces, max_pieces))
    base = draw(st.sampled_from([1e-3, 1e-2, 0.1, 1.0]))
    ratio = draw(st.sampled_from([1.0, 3.0, 20.0]))  # longest / shortest piece
    u = draw(hnp.arrays(np.float64, n, elements=st.floats(0.0, 1.0)))
    lengths = base * ratio**u
    steps = draw(hnp.arrays(np.float64, (n - 1, 2), elements=st.floats(-0.6, 0.6)))
    theta = np.concatenate([[0.0], np.cumsum(steps[:, 0])])
    phi = np.concatenate([[0.0], np.cumsum(steps[:, 1])])
    phi = np.clip(phi, -1.4, 1.4)
    t = np.stack([np.cos(theta) * np.cos(phi), np.sin(theta) * np.cos(phi), np.sin(phi)], axis=1)
    rot = Rotation.from_rotvec(draw(hnp.arrays(np.float64, 3, elements=st.floats(-3, 3))))
    offset = draw(hnp.arrays(np.float64, 3, elements=st.floats(-1, 1)))
    x = np.vstack([np.zeros(3), np.cumsum(lengths[:, None] * t, axis=0)])
    return rot.apply(x) + offset


@st.composite
def twists(draw: st.DrawFn, n: int) -> np.ndarray:
    return draw(hnp.arrays(np.float64, n - 1, elements=st.floats(-0.5, 0.5)))


rotations = hnp.arrays(np.float64, 3, elements=st.floats(-4, 4)).map(
    lambda v: Rotation.from_rotvec(v).as_matrix()
)
translations = hnp.arrays(np.float64, 3, elements=st.floats(-2, 2))
materials = st.builds(
    ds.Material,
    bend_stiffness=st.floats(1e-6, 10.0),
    twist_stiffness=st.floats(1e-6, 10.0),
    mass_per_length=st.floats(0.0, 1.0),
)
models = st.sampled_from(["cable", "der"])


def _strict(fn, *args, **kwargs):
    """Call ``fn`` with every warning an error; return the result or the ValueError."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            return fn(*args, **kwargs)
        except ValueError as exc:
            assert str(exc), "a ValueError must say what was expected"
            return exc


def _assert_valid_rod(rod: ds.Rod) -> None:
    n = rod.n
    assert n >= 3
    assert rod.nodes.shape == (n + 1, 3) and rod.nodes.dtype == np.float64
    assert rod.frames.shape == (n, 3, 3) and rod.frames.dtype == np.float64
    assert np.all(np.isfinite(rod.nodes)) and np.all(np.isfinite(rod.frames))
    assert np.all(rod.lengths > 0) and np.all(np.isfinite(rod.lengths))
    gram = np.einsum("nki,nkj->nij", rod.frames, rod.frames)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rod.frames), 1.0, atol=1e-12)
    np.testing.assert_allclose(rod.frames[:, :, 0], rod.tangents, atol=1e-9)


# --- arbitrary input: ValueError or a well-formed result ----------------------------------


@given(nodes=arbitrary_arrays, material=materials, model=models)
def test_rod_and_couples_on_arbitrary_arrays(nodes, material, model) -> None:
    rod = _strict(ds.Rod, nodes)
    if isinstance(rod, ValueError):
        return
    _assert_valid_rod(rod)
    c = _strict(ds.elastic_torques, rod, material, model)
    assert not isinstance(c, ValueError), c
    assert c.shape == (rod.n, 3) and np.all(np.isfinite(c))


@st.composite
def corrupted_nodes(draw: st.DrawFn) -> np.ndarray:
    """Smooth nodes with a few entries or rows replaced by something nasty."""
    x = draw(smooth_nodes(max_pieces=12)).copy()
    k = draw(st.integers(1, 3))
    for _ in range(k):
        i = draw(st.integers(0, x.shape[0] - 1))
        kind = draw(st.sampled_from(["value", "duplicate", "fold", "collinear", "scale"]))
        if kind == "value":
            j = draw(st.integers(0, 2))
            x[i, j] = draw(
                st.sampled_from([np.nan, np.inf, -np.inf, 1e300, -1e300, 1e12, 5e-324, 0.0])
            )
        elif kind == "duplicate" and i > 0:
            x[i] = x[i - 1] + draw(st.sampled_from([0.0, 1e-15, 1e-10]))
        elif kind == "fold" and 0 < i < x.shape[0] - 1:
            x[i + 1] = x[i - 1] + draw(st.sampled_from([0.0, 1e-12, 1e-6])) * np.ones(3)
        elif kind == "collinear":
            x[:] = np.linspace(0, 1, x.shape[0])[:, None] * np.array([1.0, 2.0, 3.0])
        elif kind == "scale":
            x *= draw(st.sampled_from([1e-160, 1e-20, 1e-12, 1e8, 1e150]))
    return x


@given(nodes=corrupted_nodes(), material=materials, model=models)
def test_rod_and_couples_on_corrupted_shapes(nodes, material, model) -> None:
    rod = _strict(ds.Rod, nodes)
    if isinstance(rod, ValueError):
        return
    _assert_valid_rod(rod)
    c = _strict(ds.elastic_torques, rod, material, model)
    assert not isinstance(c, ValueError), c
    assert np.all(np.isfinite(c))


@given(nodes=smooth_nodes(max_pieces=8), frames=arbitrary_arrays)
def test_rod_frames_on_arbitrary_arrays(nodes, frames) -> None:
    rod = _strict(ds.Rod, nodes, frames)
    if isinstance(rod, ValueError):
        return
    _assert_valid_rod(rod)
    assert rod.frames_given == (frames is not None)


@given(
    nodes=smooth_nodes(max_pieces=8),
    noise=hnp.arrays(np.float64, 1, elements=st.sampled_from([0.0, 1e-8, 1e-5, 1e-3, 0.1, 1e3])),
    tilt=st.sampled_from([0.0, 0.05, 0.19, 0.3, np.pi]),
    seed=st.integers(0, 2**16),
)
def test_rod_frames_near_valid(nodes, noise, tilt, seed) -> None:
    """Frames that are rotations up to noise, tilted off the tangent: fixed or rejected."""
    rng = np.random.default_rng(seed)
    n = nodes.shape[0] - 1
    f = ds.zero_twist_frames(nodes, twist=rng.uniform(-1, 1, n - 1))
    tilt_rot = Rotation.from_rotvec(tilt * np.array([0.0, 0.0, 1.0])).as_matrix()
    f = f @ tilt_rot + noise[0] * rng.normal(size=f.shape)
    rod = _strict(ds.Rod, nodes, f)
    if isinstance(rod, ValueError):
        assert noise[0] > 1e-6 or tilt > 0.2
        return
    _assert_valid_rod(rod)


@given(quats=arbitrary_arrays)
def test_frames_from_quaternions_on_arbitrary_arrays(quats) -> None:
    r = _strict(ds.frames_from_quaternions, quats)
    if isinstance(r, ValueError):
        return
    assert r.ndim == 3 and r.shape[1:] == (3, 3) and np.all(np.isfinite(r))
    gram = np.einsum("nki,nkj->nij", r, r)
    np.testing.assert_allclose(gram, np.broadcast_to(np.eye(3), gram.shape), atol=1e-12)


scalars = st.one_of(
    any_float, st.integers(-(10**400), 10**400), st.sampled_from([None, "1", "x", [1.0], 1j])
)


@given(a=scalars, b=scalars, c=scalars)
def test_material_on_arbitrary_scalars(a, b, c) -> None:
    mat = _strict(ds.Material, a, b, c)
    if isinstance(mat, ValueError):
        return
    for v in (mat.bend_stiffness, mat.twist_stiffness):
        assert isinstance(v, float) and np.isfinite(v) and v > 0
    assert isinstance(mat.mass_per_length, float)
    assert np.isfinite(mat.mass_per_length) and mat.mass_per_length >= 0


@given(r=scalars, e=scalars, g=scalars, rho=scalars)
def test_material_round_on_arbitrary_scalars(r, e, g, rho) -> None:
    mat = _strict(ds.Material.round, r, e, g, rho)
    if isinstance(mat, ValueError):
        return
    assert mat.bend_stiffness > 0 and np.isfinite(mat.bend_stiffness)
    assert mat.twist_stiffness > 0 and np.isfinite(mat.twist_stiffness)
    assert mat.mass_per_length >= 0 and np.isfinite(mat.mass_per_length)


@given(nodes=smooth_nodes(max_pieces=10), material=materials, gravity=arbitrary_arrays)
def test_piece_weights_on_arbitrary_gravity(nodes, material, gravity) -> None:
    w = _strict(piece_weights, ds.Rod(nodes), material, gravity)
    if isinstance(w, ValueError):
        return
    assert w.shape == (nodes.shape[0] - 1, 3) and np.all(np.isfinite(w))


# --- physics on smooth rods ---------------------------------------------------------------


def _couple_tol(c: np.ndarray, rod: ds.Rod, material: ds.Material) -> float:
    """Rounding tolerance of couples.

    Relative 1e-9 of their size (angles come from logs of rotations), plus the couple of a
    rounding-sized angle: node rounding ``eps·|x|`` turns a piece by ``eps·|x| / l_min`` and
    costs ``max(EI, GJ) / l_min`` per radian (what a straight rod shows instead of zero).
    """
    ell = float(rod.lengths.min())
    angle = 100 * EPS * (1.0 + float(np.abs(rod.nodes).max()) / ell)
    stiff = max(material.bend_stiffness, material.twist_stiffness) / ell
    return 1e-9 * float(np.abs(c).max()) + angle * stiff


@given(nodes=smooth_nodes(), material=materials, model=models, data=st.data())
def test_couples_balance_and_are_deterministic(nodes, material, model, data) -> None:
    """Internal couples sum to zero, repeat bit for bit and leave the input untouched."""
    frames = data.draw(st.one_of(st.none(), twists(nodes.shape[0] - 1)))
    if frames is not None:
        frames = ds.zero_twist_frames(nodes, twist=frames)
    nodes_in = nodes.copy()
    frames_in = None if frames is None else frames.copy()
    rod = ds.Rod(nodes, frames)
    c1 = ds.elastic_torques(rod, material, model)
    c2 = ds.elastic_torques(ds.Rod(nodes, frames), material, model)
    assert np.array_equal(c1, c2)  # bit for bit
    np.testing.assert_array_equal(nodes, nodes_in)
    if frames is not None:
        np.testing.assert_array_equal(frames, frames_in)
    # Σ c^i = 0: the joints' moments act on both neighbours with opposite signs (cable) and the
    # DER energy is rotation invariant (Σ e × ∇E = 0).
    np.testing.assert_allclose(c1.sum(axis=0), 0.0, atol=rod.n * _couple_tol(c1, rod, material))


@given(
    nodes=smooth_nodes(),
    material=materials,
    model=models,
    rot=rotations,
    shift=translations,
    data=st.data(),
)
def test_couples_rotate_with_the_rod(nodes, material, model, rot, shift, data) -> None:
    """c(Q x + p) = Q c(x), with zero-twist or given frames."""
    psi = data.draw(st.one_of(st.none(), twists(nodes.shape[0] - 1)))
    rod = ds.Rod(nodes) if psi is None else ds.Rod(nodes, ds.zero_twist_frames(nodes, twist=psi))
    moved = rod.transformed(rot, shift)
    c = ds.elastic_torques(rod, material, model)
    c_moved = ds.elastic_torques(moved, material, model)
    # Moving the nodes (|x| up to ~40 m, pieces down to 1 mm) costs digits in the edges.
    tol = _couple_tol(c, rod, material) + _couple_tol(c, moved, material)
    np.testing.assert_allclose(c_moved, c @ rot.T, atol=tol)


@given(
    nodes=smooth_nodes(),
    material=materials,
    model=models,
    k=st.sampled_from([1e-6, 1e-3, 0.5, 7.0, 1e4, 1e8]),
)
def test_couples_scale_with_stiffness(nodes, material, model, k) -> None:
    rod = ds.Rod(
        nodes, ds.zero_twist_frames(nodes, twist=np.linspace(-0.1, 0.2, nodes.shape[0] - 2))
    )
    c = ds.elastic_torques(rod, material, model)
    ck = ds.elastic_torques(rod, material.scaled(k), model)
    np.testing.assert_allclose(ck, k * c, rtol=1e-12, atol=k * 1e-12 * np.abs(c).max())


@given(nodes=smooth_nodes(), material=materials, twisted=st.booleans())
def test_der_couples_are_symmetric_under_reversal(nodes, material, twisted) -> None:
    """DER's energy treats both neighbours of a joint alike: reversing the nodes reverses c."""
    psi = np.linspace(-0.2, 0.3, nodes.shape[0] - 2) if twisted else None
    rod = ds.Rod(nodes) if psi is None else ds.Rod(nodes, ds.zero_twist_frames(nodes, twist=psi))
    c = ds.elastic_torques(rod, material, "der")
    c_rev = ds.elastic_torques(rod.reversed(), material, "der")
    np.testing.assert_allclose(c_rev[::-1], c, atol=_couple_tol(c, rod, material))


@given(nodes=smooth_nodes(), material=materials)
def test_cable_couples_reversal_with_equal_pieces(nodes, material) -> None:
    """The cable joint moment divides by the previous piece's length (DESIGN.md section 3), so
    reversal symmetry holds exactly for equal pieces, and the two orders differ by exactly the
    ratio of neighbouring lengths otherwise."""
    e = np.diff(nodes, axis=0)
    e = e / np.linalg.norm(e, axis=1, keepdims=True) * 0.01
    x = np.vstack([nodes[:1], nodes[0] + np.cumsum(e, axis=0)])
    rod = ds.Rod(x)
    c = ds.elastic_torques(rod, material, "cable")
    c_rev = ds.elastic_torques(rod.reversed(), material, "cable")
    np.testing.assert_allclose(c_rev[::-1], c, atol=_couple_tol(c, rod, material))


@given(
    nodes=smooth_nodes(),
    material=materials,
    model=models,
    rot=rotations,
    gravity=hnp.arrays(np.float64, 3, elements=st.floats(-20, 20)),
)
def test_folded_rhs_rotates_with_rod_and_gravity(nodes, material, model, rot, gravity) -> None:
    """g^i(Q x, Q gravity) = Q g^i(x, gravity): the balance does not know where 'down' is."""
    rod = ds.Rod(nodes)
    moved = rod.transformed(rot)
    c1 = ds.elastic_torques(rod, material, model)
    g1 = folded_rhs(rod, c1, piece_weights(rod, material, gravity))
    g2 = folded_rhs(
        moved,
        ds.elastic_torques(moved, material, model),
        piece_weights(moved, material, rot @ gravity),
    )
    tol = _couple_tol(c1, rod, material) + _couple_tol(c1, moved, material)
    np.testing.assert_allclose(g2, g1 @ rot.T, atol=tol + 1e-9 * float(np.abs(g1).max()))


@given(nodes=smooth_nodes(), material=materials)
def test_weights_sum_to_total_weight(nodes, material) -> None:
    rod = ds.Rod(nodes)
    w = piece_weights(rod, material, (0.0, 0.0, -9.81))
    total = material.mass_per_length * rod.lengths.sum() * -9.81
    assert w[:, 2].sum() == pytest.approx(total, rel=1e-12, abs=1e-300)
    beyond = weight_beyond(w)
    np.testing.assert_allclose(beyond[0] + w[0], w.sum(axis=0), rtol=1e-12, atol=1e-300)
    np.testing.assert_array_equal(beyond[-1], 0.0)


@given(nodes=smooth_nodes(max_pieces=20))
def test_float32_and_integer_input_are_computed_in_float64(nodes) -> None:
    x32 = nodes.astype(np.float32)
    rod = ds.Rod(x32)
    assert rod.nodes.dtype == np.float64
    np.testing.assert_array_equal(rod.nodes, x32.astype(np.float64))
    c = ds.elastic_torques(rod, ds.Material(1e-3, 1e-3), "cable")
    assert c.dtype == np.float64
