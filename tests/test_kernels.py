"""The compiled kernels (ds2f_opt/_jit.py): compiled code agrees with its Python source, the
numerics that replaced LAPACK calls are as accurate, import stays light, and on a cold cache
the kernels run interpreted (the same estimates, bit for bit) while one background process
compiles them into the disk cache."""

from __future__ import annotations

import ast
import importlib
import os
import subprocess
import sys
import time
import types
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import ds2f_opt as ds
from ds2f_opt import _jit, sections, so3
from ds2f_opt._jit import kernel
from ds2f_opt.solvers import svd
from ds2f_opt.statics import ClampPose, PointLoad, equilibrium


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


# --------------------------------------------------------------------------------------------
# First use on a cold cache: kernels interpreted while a background process compiles them
# --------------------------------------------------------------------------------------------


def _strip_times(d: Any) -> Any:
    """``Estimate.to_dict()`` without its wall-clock times."""
    if isinstance(d, dict):
        return {k: _strip_times(v) for k, v in d.items() if "time" not in k}
    if isinstance(d, list | tuple):
        return [_strip_times(v) for v in d]
    return d


#: Node noise of :func:`wire`'s noisy nodes (m).
NOISE = 1e-4


@pytest.fixture(scope="module")
def wire() -> tuple[ds.Rod, ds.Rod, ds.Material]:
    """A 12-piece cantilever with two 3D loads (pieces 4, 7): exact (frames) and noisy
    (:data:`NOISE`) nodes."""
    n = 12
    mat = ds.Material.round(radius=3e-3, youngs_modulus=3e7, shear_modulus=1e7, density=2000)
    th = np.radians(30.0)
    frame = np.array([[np.cos(th), 0, -np.sin(th)], [0, 1, 0], [np.sin(th), 0, np.cos(th)]])
    loads = [PointLoad(4, (0.03, 0.05, -0.03), 0.5), PointLoad(7, (-0.02, -0.04, 0.05), 0.3)]
    eq = equilibrium(
        np.full(n, 0.5 / n), mat, [ClampPose(0, np.zeros(3), frame)], loads, max_iter=100
    )
    assert eq.converged
    noisy = eq.nodes + NOISE * np.random.default_rng(9).normal(size=eq.nodes.shape)
    noisy[:2] = eq.nodes[:2]
    return ds.Rod(eq.nodes, eq.frames), ds.Rod(noisy), mat


@pytest.mark.parametrize(
    "case",
    [
        "svd frames",
        "svd frames, two clamps, midpoint",
        "svd frames, averaged windows",
        "svd positions",
        "svd positions, linear twist",
        "svd noisy, smoothed",
        "convex frames",
        "convex positions",
        "fit, contact pieces given",
        pytest.param("fit", marks=pytest.mark.slow),  # the contact search: ~5 s interpreted
    ],
)
@pytest.mark.filterwarnings("ignore::ds2f_opt.WeakEstimateWarning")
def test_estimates_are_the_same_interpreted_and_compiled(
    case: str, wire: tuple[ds.Rod, ds.Rod, ds.Material]
) -> None:
    """An estimate made with every kernel interpreted (as on a cold cache while the
    background compilation runs) is the compiled one, bit for bit: the kernels do the same
    IEEE operations in the same order either way (squares as products: numba's ``x ** 2``
    is ``x * x``, Python's a ``pow`` that rounds differently in ~0.1 % of cases; no fastmath,
    so no contraction into FMAs; libm's sin, cos and atan2 in both).  Any difference would be
    a kernel whose Python and compiled semantics differ, so the tolerance is zero."""
    rod, noisy, mat = wire
    kw: dict[str, Any] = {"clamps": (0,)}
    if case.startswith("svd frames"):
        use = rod
        if "two clamps" in case:
            kw.update(clamps=(0, rod.n - 1), position="midpoint")
        if "averaged" in case:
            kw["pooling"] = "average"
    elif case.startswith("svd positions") or case == "convex positions":
        use = ds.Rod(rod.nodes)
        if "linear" in case:
            kw["twist_method"] = "linear"
    elif case == "convex frames":
        use = rod
    else:
        use, kw["noise"] = noisy, NOISE
    if case.startswith("convex"):
        kw["method"] = "convex"
    if case.startswith("fit"):
        kw["method"] = "fit"
    if case == "fit, contact pieces given":
        kw["pieces"] = (4, 7)
    compiled = ds.estimate(use, mat, **kw)
    with _jit.interpreted():
        interpreted = ds.estimate(use, mat, **kw)
    assert _strip_times(interpreted.to_dict()) == _strip_times(compiled.to_dict())
    # And the compiled kernels answer again after the block.
    assert _strip_times(ds.estimate(use, mat, **kw).to_dict()) == _strip_times(compiled.to_dict())


def _kernel_functions() -> list[tuple[str, ast.FunctionDef]]:
    out = []
    for path in sorted((Path(ds.__file__).parent).rglob("*.py")):
        tree = ast.parse(path.read_text())
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and any(
                getattr(d, "id", None) == "kernel" for d in node.decorator_list
            ):
                out.append((f"{path.name}:{node.name}", node))
    return out


def test_kernels_square_by_multiplication() -> None:
    """No ``**`` in a kernel: interpreted it is Python's ``pow``, which rounds differently
    from numba's ``x * x`` (the interpreted kernels must give the compiled numbers)."""
    kernels = _kernel_functions()
    assert len(kernels) >= 30
    powers = [
        f"{name}: {ast.unparse(sub)}"
        for name, node in kernels
        for sub in ast.walk(node)
        if isinstance(sub, ast.BinOp) and isinstance(sub.op, ast.Pow)
    ]
    assert powers == []


_MODULE = """
import math
from ds2f_opt._jit import kernel


@kernel
def twice(x):
    return 2.0 * x


@kernel
def ratio(a, b):
    return a / b


@kernel
def outer(x):
    return twice(x) + 1.0


def run():
    twice(1.0)
    outer(1.0)
"""


@pytest.fixture
def cold(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[types.ModuleType]:
    """A module of fresh kernels whose disk cache is empty (in ``tmp_path``), importable by
    new processes (``PYTHONPATH``), and this process's background state reset."""
    name = f"cold_kernels_{tmp_path.name.replace('-', '_')}"
    (tmp_path / f"{name}.py").write_text(_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    path = os.environ.get("PYTHONPATH")
    monkeypatch.setenv("PYTHONPATH", str(tmp_path) + (os.pathsep + path if path else ""))
    monkeypatch.setattr(_jit, "_background", None)
    monkeypatch.setattr(_jit, "_announced", set())
    monkeypatch.setattr(_jit, "WARMUP_MODULE", name)
    monkeypatch.setenv(_jit.BACKGROUND_COMPILE_ENV, "1")
    module = importlib.import_module(name)
    yield module
    for k in [getattr(module, n) for n in ("twice", "ratio", "outer")]:
        k = getattr(k, "_ds2f_kernel", k)
        if k in _jit._KERNELS:
            _jit._KERNELS.remove(k)
    sys.modules.pop(name, None)


class _Process:
    """A stand-in for the background process: running until ``returncode`` is set."""

    def __init__(self, args: list[str], **kw: Any) -> None:
        self.args, self.kw = args, kw
        self.returncode: int | None = None

    def wait(self, timeout: float | None = None) -> int | None:
        return self.returncode


def test_cold_kernels_run_interpreted_until_the_background_process_ends(
    cold: types.ModuleType, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """A cold cache: one process started (lowest priority, the warm-up, itself with the
    background off), one line on stderr, the kernels interpreted (no compilation here);
    once the process has ended they are compiled (loaded, here compiled: the fake process
    filled nothing) and bound; a second cold kernel starts no second process."""
    started: list[_Process] = []

    def popen(args: list[str], **kw: Any) -> _Process:
        started.append(_Process(args, **kw))
        return started[-1]

    monkeypatch.setattr(subprocess, "Popen", popen)
    k = cold.twice
    assert k(1.5) == 3.0 and type(k(1.5)) is float
    (process,) = started
    script = process.args[2]
    assert process.args[0] == sys.executable and "os.nice(19)" in script
    assert f"from {cold.__name__} import run" in script and "fcntl.flock" in script
    assert process.kw["env"][_jit.BACKGROUND_COMPILE_ENV] == "0"
    assert k._compiled is None and k._waits  # interpreted, nothing compiled
    assert cold.outer(1.0) == 3.0 and len(started) == 1
    assert capsys.readouterr().err == _jit.BACKGROUND_MESSAGE + "\n"
    process.returncode = 0
    assert k(2.0) == 4.0
    assert k._compiled is not None and cold.twice is k._compiled  # bound: the dispatcher
    assert k._compiled.signatures  # compiled here (the fake process wrote no cache)
    assert capsys.readouterr().err == _jit.COMPILE_MESSAGE + "\n"
    assert _jit.wait_for_background() == 0


def test_a_forked_child_does_not_wait_for_its_parents_process(
    cold: types.ModuleType, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The background state belongs to the process that started it: in a forked child
    (another pid) it is not running, and the child starts its own."""
    started: list[_Process] = []
    monkeypatch.setattr(
        subprocess, "Popen", lambda args, **kw: started.append(_Process(args)) or started[-1]
    )
    cold.twice(1.0)
    bg = _jit._background
    assert bg is not None and bg.running()
    monkeypatch.setattr(bg, "pid", bg.pid + 1)  # as seen from a child
    assert not bg.running() and _jit.wait_for_background() is None
    cold.ratio(1.0, 2.0)
    assert len(started) == 2


def test_no_background_process_when_the_environment_says_so(
    cold: types.ModuleType, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """DS2F_OPT_BACKGROUND_COMPILE=0 on a cold cache: no process, compiled here."""
    monkeypatch.setenv(_jit.BACKGROUND_COMPILE_ENV, "0")
    monkeypatch.setattr(subprocess, "Popen", lambda *a, **kw: pytest.fail("a process"))
    assert cold.twice(1.0) == 2.0
    assert cold.twice.signatures  # the module's name is the compiled dispatcher
    assert capsys.readouterr().err == _jit.COMPILE_MESSAGE + "\n"
    assert _jit.wait_for_background() is None


def test_a_hot_kernel_compiles_here_and_errors_are_numbas(
    cold: types.ModuleType, monkeypatch: pytest.MonkeyPatch
) -> None:
    """While the background process runs: a kernel without callees that has run
    HOT_SECONDS interpreted compiles here; a Python ZeroDivisionError (compiled: inf, numba's
    error_model="numpy") hands the call to the compiled kernel; numpy scalars give inf
    without a warning (the suite turns RuntimeWarnings into errors)."""
    monkeypatch.setattr(subprocess, "Popen", lambda args, **kw: _Process(args))
    k = cold.ratio
    assert k(np.float64(1.0), np.float64(0.0)) == np.inf  # interpreted, no warning
    assert k._compiled is None
    assert k(1.0, 0.0) == np.inf  # ZeroDivisionError interpreted: the compiled kernel
    assert k._compiled is not None
    with pytest.raises(ZeroDivisionError), _jit.interpreted():
        k(1.0, 0.0)  # forced interpretation raises instead
    monkeypatch.setattr(_jit, "HOT_SECONDS", 0.0)
    t = cold.twice
    t(1.0)
    assert t._compiled is not None  # hot after one call
    o = cold.outer  # calls a kernel: waits for the background however long it runs
    o(1.0)
    o(1.0)
    assert o._compiled is None


def test_the_background_process_fills_the_cache(
    cold: types.ModuleType, capsys: pytest.CaptureFixture[str]
) -> None:
    """A real background process on an empty cache (the fixture's module and its run()):
    the first calls are interpreted, the process ends on its own and is reaped without being
    waited for (no zombie), and the kernels then load from the disk cache it wrote,
    compiling nothing here."""
    assert cold.outer(1.0) == 3.0
    bg = _jit._background
    assert bg is not None and bg.process is not None and cold.outer._waits
    deadline = time.monotonic() + 120
    while bg.process.returncode is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert bg.process.returncode == 0
    if sys.platform.startswith("linux"):
        assert not os.path.exists(f"/proc/{bg.process.pid}")  # reaped by the waiter
    assert cold.outer(2.0) == 5.0 and cold.twice(2.0) == 4.0
    for k in (cold.outer, cold.twice):
        d = k._ds2f_kernel._compiled
        assert d is not None and d._cache_hits and not d._cache_misses
    assert capsys.readouterr().err == _jit.BACKGROUND_MESSAGE + "\n"


def test_compile_kernels_fills_the_cache_before_the_first_call(
    cold: types.ModuleType, capsys: pytest.CaptureFixture[str]
) -> None:
    """``ds2f-opt compile`` (``_jit.compile_kernels``: the warm-up in a child process, waited
    for) on an empty cache: afterwards the first calls of this process load every kernel
    from disk, compile nothing here and start no background process."""
    from ds2f_opt.cli import main

    assert main(["compile"]) == 0
    assert capsys.readouterr().out.startswith("kernels compiled into the disk cache (")
    assert cold.outer(1.0) == 3.0 and cold.twice(3.0) == 6.0
    assert _jit._background is None
    for k in (cold.outer, cold.twice):
        d = k._ds2f_kernel._compiled
        assert d is not None and d._cache_hits and not d._cache_misses
    assert capsys.readouterr().err == ""
