"""The package's import graph runs one way, and ``import ds2f_opt`` stays light.

Layers, lowest first (a module imports only from its own layer or below):

0. rod, results, _jit, so3, linalg, extras: data types, kernels, optional dependencies;
1. elastic, mechanics, io: the elastic model, loads and balance, measured shapes;
2. registry, problem, sections, statics, identify: the method contract, the problem, sections,
   the forward model and its inversion for the material and rest shape (identification);
3. solvers.*: the methods;
4. estimate, stream, _warmup: the entry points (one frame; frame after frame; the kernels'
   background compilation);
5. metrics, plot, sim, live, lab.*: measurement, figures, simulation, experiments;
6. cli and the package itself.

Checked twice: statically (every import statement, lazy ones inside functions included) and at
run time (each module imported alone in a fresh interpreter loads no module of a higher layer).
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "ds2f_opt"

LAYERS: dict[str, int] = {
    "ds2f_opt.rod": 0,
    "ds2f_opt.results": 0,
    "ds2f_opt._jit": 0,
    "ds2f_opt.so3": 0,
    "ds2f_opt.linalg": 0,
    "ds2f_opt.extras": 0,
    "ds2f_opt.version": 0,
    "ds2f_opt.elastic": 1,
    "ds2f_opt.mechanics": 1,
    "ds2f_opt.io": 1,
    "ds2f_opt.registry": 2,
    "ds2f_opt.problem": 2,
    "ds2f_opt.sections": 2,
    "ds2f_opt.statics": 2,
    "ds2f_opt.identification": 2,
    "ds2f_opt.solvers": 3,
    "ds2f_opt.estimate": 4,
    "ds2f_opt.stream": 4,
    "ds2f_opt._warmup": 4,
    "ds2f_opt.metrics": 5,
    "ds2f_opt.plot": 5,
    "ds2f_opt.sim": 5,
    "ds2f_opt.live": 5,
    "ds2f_opt.lab": 5,
    "ds2f_opt.cli": 6,
    "ds2f_opt": 6,
}


def module_names() -> list[str]:
    out = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__main__":
            continue
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append(".".join(parts))
    return out


def layer(name: str) -> int:
    """The layer of a package module: that of its longest listed prefix."""
    parts = name.split(".")
    for k in range(len(parts), 0, -1):
        key = ".".join(parts[:k])
        if key in LAYERS:
            return LAYERS[key]
    raise KeyError(f"{name} has no layer in tests/test_layout.py")


def imported(name: str) -> set[str]:
    """Package modules named by the import statements of module ``name``."""
    path = PACKAGE.parent / Path(*name.split("."))
    path = path / "__init__.py" if path.is_dir() else path.with_suffix(".py")
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("ds2f_opt"))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            if not mod.startswith("ds2f_opt"):
                continue
            for a in node.names:  # `from . import io` names a module
                sub = f"{mod}.{a.name}"
                out.add(sub if sub in MODULES else mod)
    return out


MODULES = module_names()


def test_every_module_has_a_layer() -> None:
    for name in MODULES:
        layer(name)


@pytest.mark.parametrize("name", MODULES)
def test_imports_point_down(name: str) -> None:
    up = sorted(m for m in imported(name) if layer(m) > layer(name))
    assert not up, f"{name} (layer {layer(name)}) imports {up} from higher layers"


#: Modules ``import ds2f_opt`` loads (the entry point and what it needs), and third-party
#: packages it must not load.
ENTRY = {
    "ds2f_opt",
    "ds2f_opt.estimate",
    "ds2f_opt.stream",
    "ds2f_opt.elastic",
    "ds2f_opt.mechanics",
    "ds2f_opt.problem",
    "ds2f_opt.registry",
    "ds2f_opt.results",
    "ds2f_opt.rod",
    "ds2f_opt._jit",
    "ds2f_opt.so3",
    "ds2f_opt.io",
    "ds2f_opt.version",
}
HEAVY = ("mujoco", "cvxpy", "numba", "matplotlib", "dask", "tqdm", "clarabel", "osqp")


def _loaded(statement: str) -> list[str]:
    code = f"import sys, json; {statement}; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_import_ds2f_opt_is_light() -> None:
    loaded = _loaded("import ds2f_opt")
    ours = {m for m in loaded if m == "ds2f_opt" or m.startswith("ds2f_opt.")}
    assert ours <= ENTRY, sorted(ours - ENTRY)
    heavy = sorted(m for m in loaded if m.split(".")[0] in HEAVY)
    assert not heavy, heavy


@pytest.mark.parametrize("name", [m for m in MODULES if layer(m) < 6])
def test_no_module_loads_a_higher_layer_at_run_time(name: str) -> None:
    loaded = {m for m in _loaded(f"import {name}") if m.startswith("ds2f_opt.")}
    # The package's own __init__ loads the entry modules first, whatever is imported.
    up = sorted(m for m in loaded - ENTRY if m in MODULES and layer(m) > layer(name))
    assert not up, f"importing {name} loads {up}"
