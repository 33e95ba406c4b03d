"""Quick configurations of every study, end to end on MuJoCo ground truth.

The studies share one equilibrium cache per test session (the scenes are simulated once);
the reproducibility test simulates them again from a cold cache.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from ds2f_opt.lab.__main__ import main
from ds2f_opt.lab.experiment import run_experiment

#: Columns that hold wall-clock timings (excluded from the reproducibility comparison).
TIME_COLUMNS = {"time_s"}


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open() as fh:
        return list(csv.DictReader(fh))


def without_times(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k not in TIME_COLUMNS} for r in rows]


@pytest.fixture(scope="session")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("study-cache")


@pytest.fixture(scope="session")
def multicontact(cache: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("multicontact")
    return run_experiment("multicontact", quick=True, workers=1, out=out, cache=cache)


def test_multicontact_quick_writes_tables_figures_and_run_record(multicontact: Path):
    out = multicontact
    for name in ("rows.csv", "contacts.csv", "scenarios.csv", "tables.md", "timings.md"):
        assert (out / name).is_file(), name
    for png in ("f1_vs_noise.png", "error_vs_noise.png", "f1_vs_k.png", "error_vs_k.png"):
        size = (out / png).stat().st_size
        assert 5_000 < size < 200_000, (png, size)
    assert not (out / "time_vs_n.png").exists()  # one piece count in the quick study
    assert (out / "summary.csv").is_file()
    run = json.loads((out / "run.json").read_text())
    assert run["seed"] == 20261213 and run["version"] == "0.1.0" and run["quick"]
    assert (out / "config.toml").read_text().startswith("# Multi-contact comparison study")
    rows = read_rows(out / "rows.csv")
    scenarios = read_rows(out / "scenarios.csv")
    # 2 scenarios × σ {0, 0.5} × (svd: 3 settings + convex-group: 3 settings)
    assert len(scenarios) == 2
    assert len(rows) == 2 * 2 * 6
    assert run["estimates"] == len(rows)
    tables = (out / "tables.md").read_text()
    assert "Input: frames." in tables and "| svd | 0 |" in tables and "convex-group" in tables


def test_multicontact_quick_noise_free_shapes_with_frames_are_exact(multicontact: Path):
    # Noise-free simulator shapes with the simulator's frames, contacts 4+ pieces apart: the
    # balance holds to ~1e-9 (DESIGN.md section 7), so every contact is found one-to-one on its
    # piece or a neighbour with a force error far below 1e-4.
    crows = read_rows(multicontact / "contacts.csv")
    exact = [r for r in crows if r["sigma_mm"] == "0.0" and r["setting"] == "frames"]
    assert exact and all(r["matched"] == "1" for r in exact)
    assert max(float(r["rel_err"]) for r in exact) < 1e-4
    rows = read_rows(multicontact / "rows.csv")
    assert all(
        r["fp"] == "0" and r["clamp_fn"] == "0"
        for r in rows
        if r["sigma_mm"] == "0.0" and r["setting"] == "frames"
    )


def _same_code(a: Path, b: Path) -> bool:
    """Whether two runs used the same estimator and simulator source (other engineers may
    edit them while the suite runs; then the caches are rightly invalidated)."""
    ra = json.loads((a / "run.json").read_text())
    rb = json.loads((b / "run.json").read_text())
    keys = ("estimator_fingerprint", "sim_fingerprint")
    return all(ra[k] == rb[k] for k in keys)


def test_rerun_resumes_from_cache_with_identical_numbers(multicontact: Path, cache: Path, tmp_path):
    out = run_experiment(
        "multicontact", quick=True, workers=1, out=tmp_path, cache=cache, figures=False
    )
    assert not list(out.glob("*.png"))
    run = json.loads((out / "run.json").read_text())
    if not _same_code(out, multicontact):
        # the source changed since the first run: nothing stale may be reused
        assert run["estimates_from_cache"] == 0
        return
    assert run["equilibria_from_cache"] == run["scenarios"]
    assert run["estimates_from_cache"] == run["estimates"]
    # cached estimates keep their recorded times: the rows are identical, times included
    assert read_rows(out / "rows.csv") == read_rows(multicontact / "rows.csv")
    assert read_rows(out / "contacts.csv") == read_rows(multicontact / "contacts.csv")


def test_cold_cache_reproduces_numbers_exactly(multicontact: Path, tmp_path):
    out = run_experiment(
        "multicontact",
        quick=True,
        workers=1,
        out=tmp_path / "out",
        cache=tmp_path / "cold",
        figures=False,
    )
    run = json.loads((out / "run.json").read_text())
    assert run["equilibria_from_cache"] == 0 and run["estimates_from_cache"] == 0
    if not _same_code(out, multicontact):
        pytest.skip("estimator or simulator source changed during the test session")
    assert without_times(read_rows(out / "rows.csv")) == without_times(
        read_rows(multicontact / "rows.csv")
    )
    assert read_rows(out / "contacts.csv") == read_rows(multicontact / "contacts.csv")


@pytest.mark.slow
def test_process_pool_gives_the_same_rows(multicontact: Path, cache: Path, tmp_path):
    # slow: two spawned workers each import numpy, scipy, CVXPY (~5-10 s on the shared machine)
    out = run_experiment(
        "multicontact",
        quick=True,
        workers=2,
        out=tmp_path,
        cache=cache,
        recompute=True,
        figures=False,
    )
    run = json.loads((out / "run.json").read_text())
    assert run["estimates_from_cache"] == 0  # really recomputed in the workers
    if not _same_code(out, multicontact):
        pytest.skip("estimator or simulator source changed during the test session")
    assert without_times(read_rows(out / "rows.csv")) == without_times(
        read_rows(multicontact / "rows.csv")
    )


def test_dask_local_cluster_gives_the_same_rows(multicontact: Path, cache: Path, tmp_path):
    distributed = pytest.importorskip("distributed")
    # a real scheduler and worker talking TCP on loopback, the worker in this process
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=1,
        processes=False,
        protocol="tcp://",
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        out = run_experiment(
            "multicontact",
            quick=True,
            scheduler=cluster.scheduler_address,
            out=tmp_path,
            cache=cache,
            recompute=True,
            figures=False,
        )
    run = json.loads((out / "run.json").read_text())
    assert run["scheduler"].startswith("tcp://127.0.0.1:")
    assert run["estimates_from_cache"] == 0
    if not _same_code(out, multicontact):
        pytest.skip("estimator or simulator source changed during the test session")
    assert without_times(read_rows(out / "rows.csv")) == without_times(
        read_rows(multicontact / "rows.csv")
    )


@pytest.mark.parametrize("study", ["p1", "p2"])
def test_paper_studies_quick(study: str, cache: Path, tmp_path):
    out = run_experiment(study, quick=True, workers=1, out=tmp_path, cache=cache)
    rows = read_rows(out / "rows.csv")
    crows = read_rows(out / "contacts.csv")
    steps = {r["step"] for r in rows}
    assert len(steps) >= 2
    # svd with the simulator's frames on exact shapes: the paper's sim setting recovers every
    # load (relative error ~1e-9, DESIGN.md section 7)
    frames = [r for r in crows if r["setting"] == "frames"]
    assert len(frames) == len(steps) and all(r["matched"] == "1" for r in frames)
    assert max(float(r["rel_err"]) for r in frames) < 1e-4
    assert max(float(r["pos_mm"]) for r in frames) < 1.0
    # the paper's table rule (largest estimated force) picks the matched contact here, and
    # reports its error in N and radians next to the labelled relative error and degrees
    for r in rows:
        if r["setting"] == "frames":
            assert r["paper_rel"] == r["rel_err_mean"]
            assert float(r["paper_angle_rad"]) == pytest.approx(
                np.radians(float(r["paper_angle_deg"])), rel=1e-12
            )
    pngs = sorted(out.glob(f"{study}_*.png"))
    assert len(pngs) == 3  # svd × {frames, positions/solve, positions/zero}
    assert all(5_000 < p.stat().st_size < 200_000 for p in pngs)
    tables = (out / "tables.md").read_text()
    assert "rel. L2 (mean)" in tables and "paper: abs. N" in tables


def test_module_command_runs_a_study(cache: Path, tmp_path, capsys):
    assert (
        main(["p2", "--quick", "--workers", "1", "--out", str(tmp_path), "--cache", str(cache)])
        == 0
    )
    assert capsys.readouterr().out.strip() == f"results written to {tmp_path}"
    assert (tmp_path / "tables.md").is_file()


def test_scale_quick(cache: Path, tmp_path):
    out = run_experiment("scale", quick=True, workers=1, out=tmp_path, cache=cache, figures=False)
    run = json.loads((out / "run.json").read_text())
    rows = read_rows(out / "rows.csv")
    assert run["scenarios"] == 2 and run["seed"] == 7
    # svd only in the quick version: σ {0, 0.5} × {frames, positions/solve}
    assert len(rows) == 2 * 4 and {r["method"] for r in rows} == {"svd"}
    exact = [r for r in rows if r["sigma_mm"] == "0.0" and r["setting"] == "frames"]
    assert all(r["tp"] == "1" and r["fn"] == "0" for r in exact)


def test_interrupted_run_resumes_what_is_missing(multicontact: Path, cache: Path, tmp_path):
    # An interrupted run leaves some equilibria and estimates cached and others not: copy the
    # session cache and drop one equilibrium and three estimates, as a kill would have.
    import shutil

    part = tmp_path / "cache"
    shutil.copytree(cache, part)
    run0 = json.loads((multicontact / "run.json").read_text())
    eq = sorted((part / "equilibria").glob("*.npz"))
    scen_keys = {r["key"] for r in read_rows(multicontact / "scenarios.csv")}
    victim = next(p for p in eq if p.stem[:12] in scen_keys)
    victim.unlink()
    est = sorted((part / "estimates").rglob(f"*-{run0['estimator_fingerprint']}.json"))
    # (the session cache also holds the other studies' scenes)
    others = [p for p in est if p.parent.name[:12] in scen_keys and p.parent.name != victim.stem]
    for p in others[:3]:
        p.unlink()
    out = run_experiment(
        "multicontact", quick=True, workers=1, out=tmp_path / "out", cache=part, figures=False
    )
    run = json.loads((out / "run.json").read_text())
    if not _same_code(out, multicontact):
        pytest.skip("estimator or simulator source changed during the test session")
    assert run["equilibria_from_cache"] == run["scenarios"] - 1
    # estimates are keyed by the scenario (whose equilibrium is deterministic): the re-simulated
    # scenario keeps its cached estimates, only the three dropped ones are recomputed
    assert run["estimates_from_cache"] == run["estimates"] - 3
    assert without_times(read_rows(out / "rows.csv")) == without_times(
        read_rows(multicontact / "rows.csv")
    )
