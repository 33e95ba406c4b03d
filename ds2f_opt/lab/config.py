"""Study configs: find a study by name or path, apply its ``[quick]`` overrides, check every key.

A study config is a TOML file (packaged ones: ``ds2f_opt/lab/studies/NAME.toml``) with

- ``seed``, ``name``, ``title``;
- ``[scenes]``: the ground-truth scenarios — ``design = "random"`` (a seeded random design over
  the number of contacts K, spacing, magnitudes, directions and points of application), ``"p1"``
  (the paper's P1: magnitude and direction varied at the centre) or ``"p2"`` (the paper's P2: the
  point of application moved along the wire), and ``[scenes.scene]``, the wire
  (:class:`ds2f_opt.sim.SceneSpec` keyword arguments);
- ``[evaluation]``: node noise σ (mm), inputs (``"frames"``, ``"positions"``) and twist modes;
- ``[[methods]]``: labelled estimator configurations (:class:`ds2f_opt.lab.evals.MethodSpec`);
- ``[report]``: the report kind, where the raw tables go, the focus methods;
- ``[quick]``: overrides for the tiny configuration run by the test suite.

An unknown key anywhere, in ``[quick]`` too, is a ``ValueError`` naming it and the allowed keys.
"""

from __future__ import annotations

import copy
import dataclasses
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from .paths import STUDIES_DIR

__all__ = [
    "DESIGNS",
    "INPUTS",
    "METHOD_KEYS",
    "RAW_LOCATIONS",
    "REPORT_KINDS",
    "TWISTS",
    "check_keys",
    "find_config",
    "load_config",
    "merge",
    "studies",
    "validate_config",
]

DESIGNS = ("random", "p1", "p2")
INPUTS = ("frames", "positions")
TWISTS = ("solve", "zero")
REPORT_KINDS = ("sweep", "p1", "p2")
RAW_LOCATIONS = ("out", "cache")

_TOP_KEYS = ("name", "title", "seed", "scenes", "evaluation", "methods", "report", "quick")
_QUICK_KEYS = ("scenes", "evaluation", "methods", "report")
_EVALUATION_KEYS = ("noise_mm", "inputs", "twist", "min_force", "neighbour")
_REPORT_KEYS = ("kind", "raw", "focus")
_SCENE_KEYS_COMMON = ("design", "kinds", "n_pieces", "scene")
#: Keys of ``[scenes]`` by design (besides the common ones).
_SCENE_KEYS = {
    "random": (
        "contacts",
        "repeats",
        "repeats_for_n",
        "magnitude",
        "min_gap",
        "clamp_gap",
        "end_gap",
        "tangential_fraction",
        "tangential_cone_deg",
        "off_centre_fraction",
        "off_centre_range",
    ),
    "p1": ("steps", "magnitude", "turns", "elevation_deg", "fraction", "piece"),
    "p2": ("clamp_gap", "end_gap", "stride", "force", "fractions", "first_piece", "last_piece"),
}
#: Keys of a ``[[methods]]`` table.
METHOD_KEYS = (
    "label",
    "method",
    "options",
    "smooth",
    "smooth_options",
    "inputs",
    "twist",
    "noise_mm",
    "only",
    "pass_noise",
)


def studies() -> dict[str, str]:
    """The packaged studies: name -> title."""
    out = {}
    for path in sorted(STUDIES_DIR.glob("*.toml")):
        with path.open("rb") as fh:
            out[path.stem] = str(tomllib.load(fh).get("title", path.stem))
    return out


def find_config(name: str | Path) -> Path:
    """Path of a study config: a ``.toml`` path, or the name of a packaged study.

    Raises
    ------
    ValueError
        If no such file exists.
    """
    p = Path(name)
    candidates = [p] if p.suffix == ".toml" else [STUDIES_DIR / f"{name}.toml"]
    for c in candidates:
        if c.is_file():
            return c.resolve()
    raise ValueError(
        f"no study config named {str(name)!r}; expected one of {sorted(studies())} or a .toml path"
    )


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` merged in, table by table (deep copies, ``base`` unchanged)."""
    out = copy.deepcopy(dict(base))
    for k, v in over.items():
        if isinstance(v, Mapping) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def _apply_quick(cfg: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``cfg`` with the ``[quick]`` overrides; ``quick.methods`` may list method labels."""
    over = dict(over)
    labels = over.pop("methods", None)
    out = merge(cfg, over)
    if labels is None:
        return out
    if all(isinstance(x, str) for x in labels):
        by_label = {m.get("label"): m for m in out.get("methods", [])}
        missing = [x for x in labels if x not in by_label]
        if missing:
            raise ValueError(f"quick.methods names unknown labels {missing}")
        out["methods"] = [by_label[x] for x in labels]
    else:
        out["methods"] = labels
    return out


def load_config(name: str | Path, *, quick: bool = False) -> dict[str, Any]:
    """Read and check a study config; with ``quick``, apply its ``[quick]`` overrides.

    ``quick.methods`` may be a list of method labels (a subset of ``[[methods]]``) instead of
    a list of method tables.  Both the full and the quick configuration are checked, whichever
    is returned.  The result carries ``_path`` (the file) and ``_quick``.
    """
    path = find_config(name)
    with path.open("rb") as fh:
        cfg = tomllib.load(fh)
    cfg.setdefault("name", path.stem)
    over = cfg.pop("quick", {})
    check_keys(over, _QUICK_KEYS, "[quick]")
    quick_cfg = _apply_quick(cfg, over)
    validate_config(cfg)
    validate_config(quick_cfg, where="with [quick]")
    out = quick_cfg if quick else cfg
    out["_path"] = str(path)
    out["_quick"] = bool(quick)
    return out


def check_keys(table: Any, allowed: Iterable[str], where: str) -> None:
    """Raise ``ValueError`` naming the keys of ``table`` that are not ``allowed``."""
    if not isinstance(table, Mapping):
        raise ValueError(f"{where} must be a table, got {table!r}")
    allowed = tuple(allowed)
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; allowed keys {sorted(allowed)}")


def _scene_kwargs() -> tuple[str, ...]:
    from ..sim.scene import SceneSpec

    return tuple(
        f.name for f in dataclasses.fields(SceneSpec) if f.name not in ("kind", "n_pieces")
    )


def _validate_scenes(scenes: Any, where: str) -> None:
    if not isinstance(scenes, Mapping):
        raise ValueError(f"[scenes]{where} must be a table, got {scenes!r}")
    design = scenes.get("design", "random")
    if design not in DESIGNS:
        raise ValueError(f"scenes.design must be one of {DESIGNS}, got {design!r}")
    check_keys(
        scenes,
        (*_SCENE_KEYS_COMMON, *_SCENE_KEYS[design]),
        f"[scenes] (design {design!r}){where}",
    )
    check_keys(scenes.get("scene", {}), _scene_kwargs(), f"[scenes.scene]{where}")


def _validate_evaluation(ev: Any, where: str) -> None:
    check_keys(ev, _EVALUATION_KEYS, f"[evaluation]{where}")
    for x in ev.get("inputs", ["frames"]):
        if x not in INPUTS:
            raise ValueError(f"evaluation.inputs must be among {INPUTS}, got {x!r}")
    for x in ev.get("twist", ["solve"]):
        if x not in TWISTS:
            raise ValueError(f"evaluation.twist must be among {TWISTS}, got {x!r}")


def _validate_report(report: Any, where: str) -> None:
    check_keys(report, _REPORT_KEYS, f"[report]{where}")
    if report.get("kind", "sweep") not in REPORT_KINDS:
        raise ValueError(f"report.kind must be one of {REPORT_KINDS}, got {report['kind']!r}")
    if str(report.get("raw", "out")) not in RAW_LOCATIONS:
        raise ValueError(f"report.raw must be 'out' or 'cache', got {report['raw']!r}")


def _validate_methods(methods: Any, where: str) -> None:
    if not methods:
        raise ValueError("study config needs at least one [[methods]] table")
    for m in methods:
        check_keys(m, METHOD_KEYS, f"[[methods]] {m.get('label')!r}{where}")
    labels = [m.get("label") for m in methods]
    if len(set(labels)) != len(labels) or not all(isinstance(x, str) for x in labels):
        raise ValueError(f"[[methods]] need distinct string labels, got {labels}")


def validate_config(cfg: Mapping[str, Any], *, where: str = "") -> None:
    """Raise ``ValueError`` for a missing seed, an unknown key or value, duplicate labels.

    ``where`` is added to the messages (e.g. ``"with [quick]"``).
    """
    where = f" {where}" if where else ""
    # keys with a leading underscore are the loader's own (_path, _quick)
    check_keys(
        {k: v for k, v in cfg.items() if not k.startswith("_")}, _TOP_KEYS, f"study config{where}"
    )
    if "seed" not in cfg or not isinstance(cfg["seed"], int):
        raise ValueError(f"study config needs an integer 'seed', got {cfg.get('seed')!r}")
    _validate_scenes(cfg.get("scenes", {}), where)
    _validate_evaluation(cfg.get("evaluation", {}), where)
    _validate_report(cfg.get("report", {}), where)
    _validate_methods(cfg.get("methods", []), where)
