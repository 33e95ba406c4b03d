"""The experiment runner: studies of the estimators on simulated ground truth.

A study is a TOML config (packaged ones in ``ds2f_opt/lab/studies/``, listed by
:func:`studies`) of scenarios, noise and input settings and estimator configurations.  The
modules, by job:

- :mod:`~ds2f_opt.lab.config` finds, merges and checks study configs;
- :mod:`~ds2f_opt.lab.design` builds the scenarios (random, P1, P2 designs);
- :mod:`~ds2f_opt.lab.evals` the estimator configurations and settings evaluated;
- :mod:`~ds2f_opt.lab.observe` the noisy (optionally smoothed) rods the estimators see;
- :mod:`~ds2f_opt.lab.cache` cached equilibria and estimates, source fingerprints;
- :mod:`~ds2f_opt.lab.runner` tasks and their execution (process pool, Dask);
- :mod:`~ds2f_opt.lab.scoring` and :mod:`~ds2f_opt.lab.tables` rows, aggregates, CSV, markdown;
- :mod:`~ds2f_opt.lab.reports` and :mod:`~ds2f_opt.lab.figures` the reports and their figures;
- :mod:`~ds2f_opt.lab.experiment` :func:`run_experiment`, which runs a study end to end.

Run a study with ``ds2f-opt experiment NAME`` or ``python -m ds2f_opt.lab NAME``.  Simulating
needs the ``sim`` extra, parallel runs, progress bars and figures the ``lab`` extra.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # pragma: no cover
    from .config import find_config, load_config, studies
    from .experiment import run_experiment

__all__ = ["find_config", "load_config", "run_experiment", "studies"]

_LAZY = {
    "find_config": "config",
    "load_config": "config",
    "studies": "config",
    "run_experiment": "experiment",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
