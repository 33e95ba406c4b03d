"""The compiled kernels (ds2f_opt/_jit.py): compiled code agrees with its Python source, the
numerics that replaced LAPACK calls are as accurate, and import stays light."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ds2f_opt import sections, so3
from ds2f_opt._jit import kernel
from ds2f_opt.solvers import svd


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _tangents(kind: str, n: int, rng: np.random.Generator) -> np.ndarray:
    if kind == "random":
        return _unit(rng.normal(size=(n, 3)))
    if kind == "nearly straight":  # spread 1e-7 rad: eigenvalues (~1e-13, n, n)
        return _unit(np.tile(rng.normal(size=3), (n, 1)) + 1e-7 * rng.normal(size=(n, 3)))
    return np.tile(_unit(rng.normal(size=3)), (n, 1))  # straight: (0, n, n), a double pair


def test_import_does_not_load_numba() -> None:
    code = "import sys, ds2f_opt; assert 'numba' not in sys.modules, 'numba imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("kind", ["random", "nearly straight", "straight"])
def test_run_eigen_decomposition_matches_lapack(kind: str) -> None:
    """Jacobi rotations on Σ (I - t tᵀ): V diag(λ) Vᵀ reproduces it and λ equals LAPACK's to
    rounding of the matrix (~1e-15 of its norm n), also for straight runs (λ = 0, n, n)."""
    rng = np.random.default_rng(3)
    t = _tangents(kind, 60, rng)
    first, stop = np.array([0, 7, 30]), np.array([7, 30, 60])
    info, sums, w, v = sections.run_sums(t, t, first, stop)
    for r, (a, b) in enumerate(zip(first, stop, strict=True)):
        seg = t[a:b]
        expected = (b - a) * np.eye(3) - seg.T @ seg
        np.testing.assert_allclose(info[r], expected, atol=1e-13 * (b - a))
        np.testing.assert_allclose(sums[r], seg.sum(axis=0), atol=1e-13 * (b - a))
    np.testing.assert_allclose(
        np.einsum("rji,rjk->rik", v, v), np.broadcast_to(np.eye(3), v.shape), atol=1e-14
    )
    np.testing.assert_allclose(np.einsum("rij,rj,rkj->rik", v, w, v), info, atol=1e-13 * 60)
    assert np.all(np.diff(w, axis=1) >= 0)
    np.testing.assert_allclose(w, np.linalg.eigh(info)[0], atol=1e-13 * 60)


def test_parallel_window_keeps_its_residual_at_rounding() -> None:
    """Three exactly parallel pieces balanced by a force: the window's normal matrix is
    singular (rank 2, regularised by a 1e-13 ridge), and the residual must stay at rounding,
    amplified by at most the ridge's 1/1e-13 on eps·|b| along the pieces: <= 1e-12 of the
    scale (measured 1e-13 over 200 draws; the closed-form inverse measured 1e-3 there, lost to
    cancellation of its determinant)."""
    rng = np.random.default_rng(4)
    for _ in range(50):
        edges = np.tile(0.02 * _unit(rng.normal(size=3)), (3, 1))
        force = rng.normal(size=3)
        rhs = np.cross(edges, force)
        forces, rows = svd.window_fit(edges, rhs)
        assert np.abs(rows).max() <= 1e-12 * np.abs(rhs).max()
        # The determined part of G (normal to the pieces) is the force's.
        t = edges[0] / np.linalg.norm(edges[0])
        normal = forces[0] - (forces[0] @ t) * t
        np.testing.assert_allclose(
            normal, force - (force @ t) * t, atol=1e-10 * np.linalg.norm(force)
        )


def test_compiled_kernels_agree_with_their_python_source() -> None:
    """The same code run by the interpreter and compiled gives the same numbers."""
    rng = np.random.default_rng(5)
    n = 25
    edges = 0.02 * _unit(rng.normal(size=(n, 3)))
    lengths = np.linalg.norm(edges, axis=1)
    rhs = rng.normal(size=(n, 3)) * 1e-3
    q, cos, scale = svd._piece_terms(edges / lengths[:, None], lengths, rhs)
    q_py, cos_py, scale_py = svd._piece_terms.py_func(edges / lengths[:, None], lengths, rhs)
    np.testing.assert_allclose(q, q_py, rtol=1e-13)
    np.testing.assert_allclose(cos, cos_py, rtol=1e-13)
    assert scale == pytest.approx(scale_py, rel=1e-14)
    compiled = svd._window_fit(edges, lengths, rhs, q, 3)
    python = svd._window_fit.py_func(edges, lengths, rhs, q, 3)
    for a, b in zip(compiled, python, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-18)
    res = compiled[2]
    for h in (0, 1, 3, 20):
        tol_c = svd._adaptive_tol(res, h, float(np.median(res)), 20.0, 1e-9, True)
        tol_p = svd._adaptive_tol.py_func(res, h, float(np.median(res)), 20.0, 1e-9, True)
        np.testing.assert_array_equal(tol_c[0], tol_p[0])
        assert tol_c[1] == tol_p[1]
    frames = Rotation.random(40, random_state=6).as_matrix()
    np.testing.assert_allclose(
        so3._joint_rotvecs(frames), so3._joint_rotvecs.py_func(frames), atol=1e-15
    )


def test_joint_rotation_vectors_match_scipy_up_to_pi() -> None:
    """Relative rotations of random frames (angles up to π, both branches of the kernel)."""
    frames = Rotation.random(500, random_state=7).as_matrix()
    rel = np.einsum("nki,nkj->nij", frames[:-1], frames[1:])
    expected = Rotation.from_matrix(rel).as_rotvec()
    got = so3.joint_rotation_vectors(frames)
    angle = np.linalg.norm(expected, axis=1)
    assert np.any(angle > np.pi / 2) and np.any(angle < np.pi / 2)
    ok = angle < np.pi - 1e-6  # at π the axis sign is arbitrary
    np.testing.assert_allclose(got[ok], expected[ok], atol=1e-12)


def test_kernel_without_a_cache_location_still_compiles() -> None:
    """A function with no source file (no cache locator) is compiled for the process."""
    namespace: dict[str, object] = {}
    exec("def twice(x):\n    return 2.0 * x\n", namespace)
    twice = kernel(namespace["twice"])  # type: ignore[arg-type]
    assert twice(1.5) == 3.0
    assert twice.py_func is namespace["twice"]  # type: ignore[attr-defined]


def _runs_by_definition(passing: np.ndarray, n: int, size: int) -> list[tuple[int, int]]:
    """Pieces covered by exactly one chain of passing windows, grouped by chain."""
    chains, w = [], 0
    while w < passing.size:
        if passing[w]:
            start = w
            while w < passing.size and passing[w]:
                w += 1
            chains.append(set(range(start, w - 1 + size)))
        else:
            w += 1
    out = []
    for k, chain in enumerate(chains):
        others = set().union(*(c for j, c in enumerate(chains) if j != k))
        own = sorted(chain - others)
        if own:
            out.append((own[0], own[-1]))
    return out


@pytest.mark.parametrize("size", [3, 4])
def test_classify_windows_matches_its_definition(size: int) -> None:
    """2000 random window masks (every density): runs are the pieces of one chain only."""
    rng = np.random.default_rng(8)
    for _ in range(2000):
        n = int(rng.integers(size, 40))
        passing = rng.random(n - size + 1) < rng.random()
        assert svd.classify_windows(passing, n, size) == _runs_by_definition(passing, n, size)
