"""Running a study's tasks: one scenario (its equilibrium and all its estimates) is one task.

Tasks run in this process (``workers=1``), in a local process pool (spawned workers, one BLAS
thread each) or on a Dask distributed cluster (``scheduler=ADDRESS``; the workers need
``ds2f_opt`` installed and write to the cache path they are given, so give the cluster a
shared directory or accept one cache per machine).
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..metrics import score_estimate, true_contacts
from ..results import Contact, Estimate, EstimationWarning, Status
from ..rod import FloatArray, Rod
from .cache import (
    estimate_path,
    estimator_fingerprint,
    ground_truth,
    read_record,
    sim_fingerprint,
    write_record,
)
from .design import Scenario, seeded_rng, text_word
from .evals import EvalSpec, build_evals
from .observe import observe
from .scoring import contact_rows, score_row

__all__ = [
    "Task",
    "TaskResult",
    "build_tasks",
    "estimate_from_record",
    "estimate_record",
    "evaluate_scenario",
    "run_estimate",
    "run_tasks",
]


# --- estimate records (what the cache holds per estimate) -----------------------------------


def estimate_record(est: Estimate, elapsed: float) -> dict[str, Any]:
    """The JSON record of an estimate: status, time and contacts (what scoring needs)."""
    return {
        "success": bool(est.success),
        "status": est.status.code,
        "message": est.status.message[:300],
        "time_s": elapsed,
        "contacts": [
            {
                "first": c.first_piece,
                "last": c.last_piece,
                "point": c.point.tolist(),
                "force": c.force.tolist(),
                "torque": c.torque.tolist(),
                "clamp": c.clamp,
                "at_node": c.at_node,
                "at_end": c.at_end,
                "tangential_weak": c.tangential_weak,
            }
            for c in est.contacts
        ],
        "n_disturbed": int(np.count_nonzero(est.disturbed)),
    }


def estimate_from_record(rec: Mapping[str, Any], n: int) -> Estimate:
    """An :class:`Estimate` with the record's contacts and status (``method="cached"``)."""
    contacts = [
        Contact(
            c["first"],
            c["last"],
            c["point"],
            c["force"],
            c["torque"],
            at_end=c["at_end"],
            clamp=c["clamp"],
            at_node=c["at_node"],
            tangential_weak=c["tangential_weak"],
        )
        for c in rec["contacts"]
    ]
    return Estimate(
        contacts=tuple(contacts),
        disturbed=np.zeros(n, dtype=bool),
        internal_forces=np.zeros((n, 3)),
        status=Status(rec["status"], rec["message"]),
        method="cached",
    )


def _failed_record(message: str, elapsed: float, n: int) -> dict[str, Any]:
    return {
        "success": False,
        "status": "exception",
        "message": message[:300],
        "time_s": elapsed,
        "contacts": [],
        "n_disturbed": n,
    }


def run_estimate(gt: Any, rod: Rod, ev: EvalSpec) -> dict[str, Any]:
    """Estimate from ``rod`` with the evaluation's method; the record (a failure is a record)."""
    from ..estimate import estimate

    kwargs: dict[str, Any] = ev.method.kwargs
    if ev.input == "positions":
        kwargs["twist"] = ev.twist
    if ev.method.pass_noise and ev.noise_mm > 0:
        kwargs["noise"] = ev.noise_mm * 1e-3
    kwargs["clamps"] = [int(c) for c in np.atleast_1d(gt.clamp_pieces)]
    t0 = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # The record keeps the status; thousands of estimates need no warning each.
            warnings.simplefilter("ignore", EstimationWarning)
            est = estimate(
                rod,
                gt.material,
                method=ev.method.method,
                gravity=tuple(np.asarray(gt.gravity)),
                **kwargs,
            )
    except Exception as exc:  # a failure on one case is a result (options were validated)
        return _failed_record(f"{type(exc).__name__}: {exc}", time.perf_counter() - t0, rod.n)
    return estimate_record(est, time.perf_counter() - t0)


def _observe_and_estimate(gt: Any, ev: EvalSpec, unit_noise: FloatArray, n: int) -> dict[str, Any]:
    """The record of one evaluation: observe (noise, smoothing), then estimate."""
    try:
        rod, smooth_s = observe(gt, ev, unit_noise)
    except ValueError as exc:  # e.g. noise folded the polyline back on itself
        return _failed_record(f"observation: {exc}", 0.0, n)
    rec = run_estimate(gt, rod, ev)
    rec["time_s"] += smooth_s
    rec["smooth_s"] = smooth_s
    return rec


# --- tasks -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    """A scenario and all its evaluations: the unit of parallel work."""

    scenario: Scenario
    evals: tuple[EvalSpec, ...]
    cache_dir: str | None
    sim_fp: str
    est_fp: str
    seed: int
    min_force: float = 0.0
    neighbour: int = 1
    recompute: bool = False


@dataclass
class TaskResult:
    """Rows of one scenario (one per evaluation, one per true contact and evaluation)."""

    index: int
    rows: list[dict[str, Any]] = field(default_factory=list)
    contact_rows: list[dict[str, Any]] = field(default_factory=list)
    sim_cached: bool = False
    estimates_cached: int = 0
    sim_time_s: float = 0.0
    estimate_time_s: float = 0.0


def _record(
    task: Task, gt: Any, ev: EvalSpec, skey: str, unit_noise: FloatArray, n: int
) -> tuple[dict[str, Any], bool]:
    """The evaluation's record from the cache (unless ``recompute``), else computed and cached.

    Returns the record and whether it came from the cache.
    """
    path = None
    if task.cache_dir is not None:
        path = estimate_path(Path(task.cache_dir), skey, ev.key(), task.est_fp)
        rec = None if task.recompute else read_record(path)
        if rec is not None:
            return rec, True
    rec = _observe_and_estimate(gt, ev, unit_noise, n)
    if path is not None:
        write_record(path, rec)
    return rec, False


def evaluate_scenario(task: Task) -> TaskResult:
    """Simulate (or load) a scenario's equilibrium and run and score all its evaluations."""
    sc = task.scenario
    cache = None if task.cache_dir is None else Path(task.cache_dir)
    t0 = time.perf_counter()
    gt, sim_cached = ground_truth(sc, cache, task.sim_fp)
    res = TaskResult(sc.index, sim_cached=sim_cached, sim_time_s=time.perf_counter() - t0)
    loads, clamps = true_contacts(gt)
    true_nodes = np.asarray(gt.nodes, dtype=np.float64)
    n = true_nodes.shape[0] - 1
    skey = sc.key(task.sim_fp)
    unit_noise = seeded_rng(task.seed, text_word(skey), 7).standard_normal(true_nodes.shape)
    scenario_cols = {
        "scenario": sc.index,
        "key": skey[:12],
        "kind": sc.kind,
        "n": sc.n_pieces,
        **dict(sc.tags),
    }
    sim_info = {
        "converged": int(bool(getattr(gt, "converged", True))),
        "sim_residual": float(getattr(gt, "balance_residual", np.nan)),
    }
    t1 = time.perf_counter()
    for ev in task.evals:
        rec, cached = _record(task, gt, ev, skey, unit_noise, n)
        res.estimates_cached += cached
        est = estimate_from_record(rec, n)
        score = score_estimate(
            est,
            loads,
            true_nodes,
            clamps=clamps,
            min_force=task.min_force,
            neighbour=task.neighbour,
        )
        cols = {
            **scenario_cols,
            "sigma_mm": ev.noise_mm,
            "setting": ev.setting,
            "method": ev.method.label,
        }
        res.rows.append(score_row(cols, rec, est, score, loads, sim_info))
        res.contact_rows += contact_rows(cols, est, score, loads, sc.loads)
    res.estimate_time_s = time.perf_counter() - t1
    return res


def build_tasks(
    cfg: Mapping[str, Any],
    scenarios: Sequence[Scenario],
    cache_dir: Path | None,
    *,
    recompute: bool = False,
) -> list[Task]:
    """One task per scenario with every evaluation of the config (methods validated first)."""
    evals = tuple(build_evals(cfg))
    for m in {e.method for e in evals}:
        m.validate()
    ev = cfg.get("evaluation", {})
    sim_fp, est_fp = sim_fingerprint(), estimator_fingerprint()
    return [
        Task(
            scenario=s,
            evals=tuple(e for e in evals if e.method.applies_to(s)),
            cache_dir=None if cache_dir is None else str(cache_dir),
            sim_fp=sim_fp,
            est_fp=est_fp,
            seed=int(cfg["seed"]),
            min_force=float(ev.get("min_force", 0.0)),
            neighbour=int(ev.get("neighbour", 1)),
            recompute=recompute,
        )
        for s in scenarios
    ]


# --- execution -------------------------------------------------------------------------------


@contextlib.contextmanager
def _single_threaded_blas() -> Iterator[None]:
    """Child processes inherit one BLAS thread each (the pool supplies the parallelism)."""
    names = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
    old = {k: os.environ.get(k) for k in names}
    try:
        for k in names:
            os.environ[k] = "1"
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _progress(total: int, desc: str, enabled: bool | None) -> Any:
    from ..extras import require

    tqdm = require("tqdm.auto").tqdm
    return tqdm(
        total=total, desc=desc, unit="scenario", disable=None if enabled is None else not enabled
    )


def _serial(tasks: Sequence[Task]) -> Iterator[TaskResult]:
    for t in tasks:
        yield evaluate_scenario(t)


def _process_pool(tasks: Sequence[Task], workers: int) -> Iterator[TaskResult]:
    ctx = multiprocessing.get_context("spawn")
    with (
        _single_threaded_blas(),
        cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool,
    ):
        futs = [pool.submit(evaluate_scenario, t) for t in tasks]
        try:
            for fut in cf.as_completed(futs):
                yield fut.result()
        except BaseException:
            for f in futs:
                f.cancel()
            raise


def _dask(tasks: Sequence[Task], scheduler: str) -> Iterator[TaskResult]:
    from ..extras import require

    distributed = require("distributed")
    with distributed.Client(scheduler) as client:
        futures = client.map(evaluate_scenario, list(tasks), pure=False)
        for fut in distributed.as_completed(futures):
            yield fut.result()


def run_tasks(
    tasks: Sequence[Task],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    desc: str = "study",
    progress: bool | None = None,
) -> list[TaskResult]:
    """Run tasks serially (``workers=1``), in a local process pool, or on a Dask cluster.

    Parameters
    ----------
    tasks : sequence of Task
    workers : int, optional
        Local processes (default: the number of cores); 1 runs in this process.
    scheduler : str, optional
        Address of a Dask distributed scheduler (``tcp://host:port``); overrides ``workers``.
    progress : bool, optional
        Show a tqdm bar (default: only on a terminal).

    Returns
    -------
    list of TaskResult
        In the order of the tasks.
    """
    n_workers = workers or os.cpu_count() or 1
    if scheduler is not None:
        stream = _dask(tasks, scheduler)
    elif n_workers <= 1 or len(tasks) <= 1:
        stream = _serial(tasks)
    else:
        stream = _process_pool(tasks, n_workers)
    results: dict[int, TaskResult] = {}
    bar = _progress(len(tasks), desc, progress)
    try:
        with contextlib.closing(stream):  # an interrupted sweep shuts its pool down
            for r in stream:
                results[r.index] = r
                bar.update(1)
    finally:
        bar.close()
    return [results[t.scenario.index] for t in tasks]
