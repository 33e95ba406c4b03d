"""The optional dependencies of ds2f_opt and the install extras that provide them.

``pip install ds2f-opt`` installs the estimators only; the simulator (MuJoCo) comes with the
``sim`` extra, the experiment runner's parallel execution, progress bars and figures with
``lab``, both with ``all``.  Every use of an optional module imports it through
:func:`require`, so that a missing one is one clear error naming the extra to install.
"""

from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["EXTRAS", "MissingExtraError", "as_missing_extra", "extra_for", "require"]

#: Top-level optional module -> the extra that installs it.
EXTRAS = {
    "mujoco": "sim",
    "matplotlib": "lab",
    "tqdm": "lab",
    "dask": "lab",
    "distributed": "lab",
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra that provides it."""


def extra_for(module: str) -> str | None:
    """The extra that installs ``module`` (a dotted name), or None for a required module."""
    return EXTRAS.get(module.split(".")[0])


def _message(module: str, extra: str) -> str:
    top = module.split(".")[0]
    return f"this needs {top}, which is not installed: pip install 'ds2f-opt[{extra}]'"


def require(module: str) -> ModuleType:
    """Import ``module``; raise :class:`MissingExtraError` naming its extra if it is missing."""
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as exc:
        err = as_missing_extra(exc)
        if err is None:
            raise
        raise err from exc


def as_missing_extra(exc: ImportError) -> MissingExtraError | None:
    """``exc`` as a :class:`MissingExtraError` when it is about an optional module, else None."""
    if isinstance(exc, MissingExtraError):
        return exc
    if not isinstance(exc, ModuleNotFoundError) or not exc.name:
        return None
    extra = extra_for(exc.name)
    if extra is None:
        return None
    return MissingExtraError(_message(exc.name, extra), name=exc.name)
