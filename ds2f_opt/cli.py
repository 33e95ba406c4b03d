"""``ds2f-opt``: a thin command line over the ds2f_opt API.

Subcommands::

    ds2f-opt estimate FILE [material] [--method svd|convex|fit] [--pieces N] [--smooth M] ...
    ds2f-opt identify FILE [FILE ...] --mass-per-length MU --bend-stiffness GUESS [--unknowns ...]
    ds2f-opt simulate [--scene clamped|dangling] --force PIECE FX FY FZ ... --out gt.npz
    ds2f-opt demo [--out demo.png]
    ds2f-opt experiment NAME [--quick] [--workers N] [--out DIR] [--update-docs] | --list
    ds2f-opt live [--headless --steps N --frames DIR]
    ds2f-opt compile

Exit codes: 0 success; 1 an estimation did not succeed or an equilibrium did not settle; 2 bad
usage or input, or a missing optional dependency (one line on stderr, no traceback).  Heavy
modules (MuJoCo, matplotlib, tqdm, Dask, cvxpy) are imported only by the subcommands that
need them.  See ``docs/cli.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NoReturn, TextIO

import numpy as np

from . import io as dio
from .estimate import estimate
from .extras import as_missing_extra, require
from .problem import SMOOTH
from .registry import names as method_names
from .results import Estimate, EstimationWarning, format_vector
from .rod import Material, Rod
from .stream import Estimator

__all__ = ["EXIT_BAD_INPUT", "EXIT_NOT_SUCCESSFUL", "EXIT_OK", "build_parser", "main"]

EXIT_OK = 0
EXIT_NOT_SUCCESSFUL = 1
EXIT_BAD_INPUT = 2

PROG = "ds2f-opt"


class UsageError(ValueError):
    """Bad command-line usage (exit 2)."""


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's help ends with its default: ``(default: ...)``, unless it states one.

    Flags show ``(default: off)``; options whose help already says ``default`` keep their own
    wording (used where the default is not a plain value, e.g. "the method's").
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if not action.option_strings or action.default is argparse.SUPPRESS:
            return text
        if "default" in text:
            return text
        if action.nargs == 0:
            return f"{text} (default: {'on' if action.default else 'off'})"
        return f"{text} (default: %(default)s)"


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line on stderr and exit code 2, and whose help
    shows every option's default."""

    def __init__(self, *args: Any, formatter_class: Any = _HelpFormatter, **kwargs: Any) -> None:
        super().__init__(*args, formatter_class=formatter_class, **kwargs)

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{PROG}: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(EXIT_BAD_INPUT)


# --------------------------------------------------------------------------------------------
# Argument parsing
# --------------------------------------------------------------------------------------------
def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from exc
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {v}")
    return v


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from exc
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return v


def _option_value(text: str) -> tuple[str, Any]:
    if "=" not in text:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    key, raw = text.split("=", 1)
    try:
        value: Any = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    return key.strip().replace("-", "_"), value


def _add_points(p: argparse.ArgumentParser) -> None:
    """How point files are read and turned into nodes (``estimate`` and ``identify``)."""
    p.add_argument(
        "--units", choices=sorted(dio.UNITS), default="m", help="length unit of the files"
    )
    p.add_argument(
        "--key",
        default=None,
        help="array name in an .npz / key in a JSON object (default: points, nodes, positions or "
        "the only one)",
    )
    p.add_argument(
        "--pieces",
        type=_positive_int,
        default=None,
        metavar="N",
        help="resample to N equal pieces, end points kept (default: no resampling)",
    )
    p.add_argument(
        "--order",
        choices=dio.ORDERS,
        default="auto",
        help="point order: auto (keep an ordered list, order a cloud or shuffled rows along "
        "the wire), given (trust the rows), sort (always order)",
    )
    p.add_argument(
        "--length",
        type=_finite,
        default=None,
        metavar="L",
        help="the wire's length in m: an error when the points' length is off by more than "
        "1.5x (e.g. the wrong --units) (default: not checked)",
    )


def _add_material(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group(
        "material (either stiffnesses or a round section; default: from --truth)"
    )
    g.add_argument(
        "--bend-stiffness", type=_finite, metavar="EI", help="EI in N·m² (default: from --truth)"
    )
    g.add_argument("--twist-stiffness", type=_finite, metavar="GJ", help="GJ in N·m² (default: EI)")
    g.add_argument("--mass-per-length", type=_finite, metavar="MU", help="kg/m (default: 0)")
    g.add_argument("--radius", type=_finite, metavar="R", help="section radius in m (no default)")
    g.add_argument("--youngs-modulus", type=_finite, metavar="E", help="E in Pa (no default)")
    g.add_argument("--shear-modulus", type=_finite, metavar="G", help="G in Pa (no default)")
    g.add_argument("--density", type=_finite, metavar="RHO", help="kg/m³ (default: 0)")


def _add_estimator(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("estimator")
    g.add_argument(
        "--method",
        choices=method_names(),
        default="svd",
        help="estimation method: svd (the paper's, exact shapes), convex (close contacts), "
        "fit (noisy measured shapes)",
    )
    g.add_argument(
        "--model", choices=("cable", "der"), default="cable", help="elastic model of the couples"
    )
    g.add_argument(
        "--twist",
        choices=("solve", "zero"),
        default=None,
        help="positions only: solve the twist or assume none, the paper's (default: solve)",
    )
    g.add_argument(
        "--position",
        choices=("zero_torque", "midpoint"),
        default=None,
        help="point/torque mode of the contacts (default: the method's)",
    )
    g.add_argument(
        "--noise",
        type=_finite,
        default=None,
        metavar="SIGMA",
        help="node noise σ in m (always metres, whatever --units), passed to the method, "
        "which decides what to do with it (default: none, estimated where a method needs it)",
    )
    g.add_argument(
        "--clamps",
        nargs="+",
        default=None,
        metavar="PIECE",
        help="pieces held by clamps: indices of the estimated rod, or 'ends' (default: from "
        "--truth, else none)",
    )
    g.add_argument(
        "--gravity",
        nargs=3,
        type=_finite,
        default=None,
        metavar=("GX", "GY", "GZ"),
        help="m/s² (default: from --truth, else 0 0 -9.81)",
    )
    g.add_argument(
        "--option",
        action="append",
        type=_option_value,
        default=[],
        metavar="KEY=VALUE",
        help="a method option, e.g. tol_c2=1e-4; repeatable (default: none)",
    )


def _add_estimate(sub: Any) -> None:
    p = sub.add_parser(
        "estimate",
        help="estimate the forces from a point file",
        description="Estimate the external forces on a wire from an ordered "
        "list of 3D points (or a sequence of them, frame by frame).",
    )
    p.add_argument("file", type=Path, help=".npy, .npz, .csv, .txt or .json points")
    p.add_argument(
        "--truth",
        type=Path,
        default=None,
        metavar="GT.npz",
        help="ground truth written by 'ds2f-opt simulate': material, gravity and "
        "clamps default to it; true loads are compared and drawn (default: none)",
    )
    _add_points(p)
    p.add_argument(
        "--smooth",
        choices=SMOOTH.choices,
        default=SMOOTH.default,
        help="the method's smoothing of noisy nodes (its 'smooth' option): auto lets the "
        "method decide (svd and convex smooth when --noise is given; fit fits the raw nodes "
        "and smooths only its start)",
    )
    p.add_argument(
        "--smooth-weight",
        type=_finite,
        default=None,
        metavar="W",
        help="the smoother's weight (option smooth_weight of svd and convex): bending λ, "
        "energy m_p in N (default: chosen from the noise)",
    )
    p.add_argument(
        "--fuse",
        nargs="?",
        type=_positive_int,
        const=True,
        default=False,
        metavar="K",
        help="a sequence of a static or slowly moving wire: average consecutive frames in "
        "which the wire did not move (a chi-square test against the noise), at most K "
        "(default without K: 64); the method sees noise σ/√k (default: off)",
    )
    _add_material(p)
    _add_estimator(p)
    g = p.add_argument_group("output")
    g.add_argument("--json", action="store_true", help="print Estimate.to_dict() as JSON")
    g.add_argument(
        "--output",
        "-o",
        type=Path,
        default=None,
        help="write the JSON (lines, for a sequence) to this file (default: stdout)",
    )
    g.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="OUT.png",
        help="draw the wire and the forces, a sequence's last frame (default: no plot)",
    )
    g.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_estimate)


def _add_identify(sub: Any) -> None:
    p = sub.add_parser(
        "identify",
        help="identify the stiffness (and rest shape) from point files of one wire",
        description="Identify a wire's bending stiffness (and twist stiffness, rest shape) "
        "from one or more observed shapes under known loads (gravity with a known mass per "
        "length) and clamps: ds2f_opt.identify (module ds2f_opt.identification).",
    )
    p.add_argument(
        "files", type=Path, nargs="+", metavar="FILE", help="point files, one shape each"
    )
    _add_points(p)
    g = p.add_argument_group("material (the known values and the starting guesses)")
    g.add_argument(
        "--bend-stiffness", type=_finite, metavar="EI", required=True, help="EI guess, N·m²"
    )
    g.add_argument("--twist-stiffness", type=_finite, metavar="GJ", help="GJ, N·m² (default: EI)")
    g.add_argument("--mass-per-length", type=_finite, metavar="MU", help="kg/m (default: 0)")
    g = p.add_argument_group("identification")
    g.add_argument(
        "--gravity",
        nargs=3,
        type=_finite,
        default=(0.0, 0.0, -9.81),
        metavar=("GX", "GY", "GZ"),
        help="m/s²",
    )
    g.add_argument(
        "--clamps",
        nargs="+",
        default=["ends"],
        metavar="PIECE",
        help="clamped pieces: indices or 'ends'",
    )
    g.add_argument(
        "--unknowns",
        nargs="+",
        default=["bend_stiffness"],
        choices=("bend_stiffness", "twist_stiffness", "rest"),
        help="what to identify",
    )
    g.add_argument(
        "--noise",
        type=_finite,
        default=None,
        metavar="SIGMA",
        help="node noise σ in m (default: estimated from the residual)",
    )
    g.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="OUT",
        help="write Identification.to_dict() as JSON to this file (default: none)",
    )
    p.set_defaults(func=cmd_identify)


def _add_wire(p: argparse.ArgumentParser, force_help: str) -> None:
    """The simulated wire: ``--scene``, ``--pieces`` and its loads ``--force``."""
    p.add_argument("--scene", choices=("clamped", "dangling"), default="clamped", help="scene kind")
    p.add_argument(
        "--pieces", type=_positive_int, default=32, metavar="N", help="pieces of the wire"
    )
    p.add_argument(
        "--force",
        nargs=4,
        action="append",
        default=[],
        type=_finite,
        metavar=("PIECE", "FX", "FY", "FZ"),
        help=force_help,
    )


def _add_simulate(sub: Any) -> None:
    p = sub.add_parser(
        "simulate",
        help="simulate a loaded wire in MuJoCo and save it",
        description="Build a MuJoCo scene, apply forces, settle to static "
        "equilibrium and save the ground truth (.npz) and the points.  Exits 1 if the "
        "equilibrium did not settle within --max-steps (the files are still written).",
    )
    _add_wire(p, "a force in N on a piece; repeatable (default: none)")
    p.add_argument(
        "--fraction",
        type=_finite,
        default=0.5,
        help="point of application along the piece, 0..1",
    )
    p.add_argument(
        "--out", type=Path, default=Path("ground_truth.npz"), help="ground-truth file (.npz)"
    )
    p.add_argument(
        "--points",
        type=Path,
        default=None,
        help="also write the node positions (.csv, .npy, .npz, .json; default: no points file)",
    )
    p.add_argument(
        "--units", choices=sorted(dio.UNITS), default="m", help="unit of the points file"
    )
    p.add_argument(
        "--noise",
        type=_finite,
        default=0.0,
        metavar="SIGMA",
        help="Gaussian noise σ in m added to the written points, except the clamp pieces' "
        "nodes (their poses are known)",
    )
    p.add_argument("--seed", type=int, default=0, help="noise seed")
    p.add_argument(
        "--tol",
        type=_finite,
        default=None,
        help="settled when max|qvel| < TOL in rad/s (default: ds2f_opt.sim.simulate's, 1e-8)",
    )
    p.add_argument(
        "--max-steps",
        type=_positive_int,
        default=20000,
        metavar="N",
        help="step budget of the settling",
    )
    p.set_defaults(func=cmd_simulate)


def _add_demo(sub: Any) -> None:
    p = sub.add_parser(
        "demo",
        help="simulate a pushed wire and estimate the push",
        description="Clamped 32-piece wire pushed near its middle: simulate, "
        "settle, estimate the force from the shape and draw it.",
    )
    p.add_argument("--out", type=Path, default=Path("out/demo.png"), help="PNG to write")
    p.add_argument("--piece", type=int, default=15, help="loaded piece")
    p.add_argument(
        "--noise",
        type=_finite,
        default=5e-4,
        metavar="SIGMA",
        help="also estimate from nodes with this noise (m) by the fit; 0: off",
    )
    p.add_argument(
        "--force",
        nargs=3,
        type=_finite,
        default=(0.0, 0.5, -0.3),
        metavar=("FX", "FY", "FZ"),
        help="force in N",
    )
    p.set_defaults(func=cmd_demo)


def _add_compile(sub: Any) -> None:
    p = sub.add_parser(
        "compile",
        help="compile the estimators' kernels now (once after an install)",
        description="Compile every compiled kernel of the estimators into numba's disk cache "
        "and wait for it (~30-40 s of one core, once per install; ~1 s when done already), "
        "so that the first estimate of every later process loads compiled code instead of "
        "running interpreted while a background process compiles.",
    )
    p.set_defaults(func=cmd_compile)


def cmd_compile(args: argparse.Namespace, out: TextIO) -> int:
    from . import _jit

    code, seconds = _jit.compile_kernels()
    if code != 0:
        sys.stderr.write(f"{PROG}: error: the compiling process exited with code {code}\n")
        return EXIT_NOT_SUCCESSFUL
    out.write(f"kernels compiled into the disk cache ({seconds:.1f} s)\n")
    return EXIT_OK


def _studies_epilog() -> str:
    from .lab.config import studies

    lines = [f"  {name:14} {title}" for name, title in studies().items()]
    return "available studies (ds2f_opt/lab/studies/):\n" + "\n".join(lines)


class _EpilogFormatter(_HelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Defaults on every option, and the description and epilog as written (the study list)."""


def _add_experiment(sub: Any) -> None:
    p = sub.add_parser(
        "experiment",
        help="run a study of the estimators on simulated ground truth",
        description="Run a study (ds2f_opt.lab.run_experiment): a packaged study by name or\n"
        "a study config (.toml).  Outputs go to --out DIR (default ./results/NAME); the\n"
        "checkout's docs/results/NAME and docs/results.md only with --update-docs.",
        epilog=_studies_epilog(),
        formatter_class=_EpilogFormatter,
    )
    p.add_argument("name", nargs="?", help="study name (see below) or a .toml path")
    p.add_argument("--list", action="store_true", help="list the available studies and exit")
    p.add_argument("--quick", action="store_true", help="the study's small, fast version")
    p.add_argument(
        "--workers",
        type=_positive_int,
        default=None,
        help="local processes; 1 runs in this process (default: all cores)",
    )
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="ADDRESS",
        help="Dask distributed scheduler address, e.g. tcp://host:8786 (default: local processes)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output directory (default: ./results/NAME under the current directory)",
    )
    p.add_argument(
        "--update-docs",
        action="store_true",
        help="write to the source checkout's docs/results/NAME and rewrite the study's block "
        "of docs/results.md (a source checkout only; not with --out or --quick)",
    )
    p.add_argument("--no-figures", action="store_true", help="write the tables only, no PNGs")
    p.add_argument(
        "--cache",
        type=Path,
        default=None,
        metavar="DIR",
        help="cache of equilibria and estimates (default: $DS2F_OPT_CACHE, else the "
        "checkout's .cache/, else ~/.cache/ds2f_opt)",
    )
    p.add_argument(
        "--recompute", action="store_true", help="re-run every estimate (not the equilibria)"
    )
    p.set_defaults(func=cmd_experiment)


def _add_live(sub: Any) -> None:
    p = sub.add_parser(
        "live",
        help="interactive simulation with live force arrows",
        description="MuJoCo viewer: pull the wire with the mouse (double-click "
        "a piece, Ctrl + right drag); estimated external (green) and clamp "
        "(red) forces are drawn as it moves.  --headless renders a scripted "
        "push offscreen instead.",
    )
    _add_wire(
        p,
        "a force in N on a piece, applied in every step (headless: ramped up); repeatable "
        "(default: none in the viewer; headless: 0.4 0.2 -0.3 on the middle piece)",
    )
    p.add_argument("--method", choices=method_names(), default="svd", help="estimation method")
    p.add_argument(
        "--frames-given",
        action="store_true",
        help="estimate with the simulator's frames (twist known)",
    )
    p.add_argument(
        "--every",
        type=_positive_int,
        default=10,
        metavar="K",
        help="estimate every K simulation steps",
    )
    p.add_argument("--headless", action="store_true", help="offscreen scripted push")
    p.add_argument("--steps", type=_positive_int, default=600, help="headless: steps to run")
    p.add_argument(
        "--frames",
        type=Path,
        default=None,
        metavar="DIR",
        help="headless: write PNG frames here (required with --headless; no default)",
    )
    p.add_argument(
        "--frame-every",
        type=_positive_int,
        default=100,
        metavar="K",
        help="headless: a frame every K steps",
    )
    p.add_argument(
        "--size",
        nargs=2,
        type=_positive_int,
        default=(640, 480),
        metavar=("W", "H"),
        help="headless: frame size in pixels",
    )
    p.set_defaults(func=cmd_live)


def build_parser() -> argparse.ArgumentParser:
    """The ``ds2f-opt`` argument parser."""
    from .version import __version__

    parser = _Parser(prog=PROG, description="Forces along a wire from its 3D shape.")
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    adders = (_add_estimate, _add_identify, _add_simulate, _add_demo, _add_experiment, _add_live)
    for add in (*adders, _add_compile):
        add(sub)
    return parser


# --------------------------------------------------------------------------------------------
# Shared helpers
# --------------------------------------------------------------------------------------------
def _material(args: argparse.Namespace, truth: Any | None) -> Material:
    stiff = (args.bend_stiffness, args.twist_stiffness)
    section = (args.radius, args.youngs_modulus, args.shear_modulus)
    if any(v is not None for v in stiff) and any(v is not None for v in section):
        raise UsageError(
            "give either --bend-stiffness/--twist-stiffness or "
            "--radius/--youngs-modulus/--shear-modulus, not both"
        )
    if any(v is not None for v in stiff):
        if args.bend_stiffness is None:
            raise UsageError("--bend-stiffness EI is required with --twist-stiffness")
        gj = args.twist_stiffness if args.twist_stiffness is not None else args.bend_stiffness
        return Material(args.bend_stiffness, gj, args.mass_per_length or 0.0)
    if any(v is not None for v in section):
        if args.radius is None or args.youngs_modulus is None:
            raise UsageError("--radius and --youngs-modulus are required for a round section")
        g_mod = args.shear_modulus
        if g_mod is None:
            raise UsageError("--shear-modulus G is required for a round section")
        return Material.round(args.radius, args.youngs_modulus, g_mod, args.density or 0.0)
    if truth is not None:
        return truth.material
    raise UsageError(
        "no material: give --bend-stiffness EI [--twist-stiffness GJ "
        "--mass-per-length MU], or --radius/--youngs-modulus/--shear-modulus, "
        "or --truth GT.npz"
    )


def _clamps(spec: Sequence[str] | None, n: int, truth: Any | None) -> tuple[int, ...] | None:
    if spec is None:
        if truth is None:
            return None
        n_gt = int(np.asarray(truth.nodes).shape[0] - 1)
        pieces = [int(c) for c in np.atleast_1d(truth.clamp_pieces)]
        if n_gt == n:
            return tuple(pieces)
        # Resampled: map each clamp to the piece at the same place along the rod.
        return tuple(sorted({min(n - 1, int((c + 0.5) * n / n_gt)) for c in pieces}))
    out: set[int] = set()
    for item in spec:
        if item == "ends":
            out.update((0, n - 1))
            continue
        try:
            c = int(item)
        except ValueError as exc:
            raise UsageError(f"--clamps takes piece indices or 'ends', got {item!r}") from exc
        if not -n <= c < n:
            raise UsageError(f"--clamps: piece {c} is outside the rod's {n} pieces")
        out.add(c % n)
    return tuple(sorted(out))


def _load_truth(path: Path | None) -> Any | None:
    if path is None:
        return None
    if not path.exists():
        raise FileNotFoundError(f"no such file: {path}")
    from .sim import GroundTruth

    return GroundTruth.load(path)


def _prepare_nodes(
    points: np.ndarray,
    args: argparse.Namespace,
    truth: Any | None,
    *,
    start: np.ndarray | None = None,
    name: str = "points",
) -> tuple[np.ndarray, tuple[int, ...] | None]:
    """The rod's nodes from one frame of points (ordered, resampled, checked) and its clamps."""
    nodes = dio.prepare_points(
        points, args.pieces, order=args.order, expected_length=args.length, start=start, name=name
    )
    return nodes, _clamps(args.clamps, nodes.shape[0] - 1, truth)


def _true_loads(truth: Any | None) -> tuple[np.ndarray, np.ndarray]:
    if truth is None:
        return np.zeros((0, 3)), np.zeros((0, 3))
    return (
        np.asarray(truth.load_points, dtype=float).reshape(-1, 3),
        np.asarray(truth.load_forces, dtype=float).reshape(-1, 3),
    )


def format_estimate(
    est: Estimate, *, true_points: np.ndarray | None = None, true_forces: np.ndarray | None = None
) -> str:
    """:meth:`Estimate.summary`, and the true loads compared with it when given."""
    lines = [est.summary()]
    if true_points is not None and true_forces is not None and len(true_forces):
        lines.append("true loads:")
        ext = est.external_contacts
        for p, f in zip(true_points, true_forces, strict=True):
            line = (
                f"  point {format_vector(p)}  force {format_vector(f)}  "
                f"|f| {np.linalg.norm(f):.4f} N"
            )
            if ext and est.success:
                near = min(ext, key=lambda c: float(np.linalg.norm(c.point - p)))
                err = float(np.linalg.norm(near.force - f) / max(np.linalg.norm(f), 1e-12))
                line += (
                    f"  -> estimated {format_vector(near.force)}  error {100 * err:.2f}%  "
                    f"point off {1e3 * float(np.linalg.norm(near.point - p)):.1f} mm"
                )
            lines.append(line)
    return "\n".join(lines)


def _estimate_kwargs(
    args: argparse.Namespace, clamps: tuple[int, ...] | None, truth: Any | None
) -> dict[str, Any]:
    gravity = args.gravity
    if gravity is None:
        gravity = (
            tuple(np.asarray(truth.gravity, dtype=float))
            if truth is not None
            else (0.0, 0.0, -9.81)
        )
    kw: dict[str, Any] = {
        "method": args.method,
        "gravity": gravity,
        "model": args.model,
        "noise": args.noise,
        "clamps": clamps,
    }
    if args.smooth != SMOOTH.default:
        kw["smooth"] = args.smooth
    if args.smooth_weight is not None:
        kw["smooth_weight"] = args.smooth_weight
    if args.twist is not None:
        kw["twist"] = args.twist
    if args.position is not None:
        kw["position"] = args.position
    for key, value in args.option:
        if key in kw or key in ("torques", "rod", "material"):
            raise UsageError(f"--option {key}=... clashes with a dedicated flag")
        kw[key] = value
    return kw


# --------------------------------------------------------------------------------------------
# estimate
# --------------------------------------------------------------------------------------------
def _progress(frames: range, quiet: bool) -> Any:
    """A progress bar over the frames of a sequence (tqdm, the ``lab`` extra), if installed."""
    try:
        from tqdm import tqdm
    except ImportError:  # the estimators alone are installed: no bar
        return frames
    return tqdm(frames, desc="estimating", unit="frame", file=sys.stderr, disable=quiet or None)


def cmd_estimate(args: argparse.Namespace, out: TextIO) -> int:
    """``ds2f-opt estimate``."""
    truth = _load_truth(args.truth)
    points = dio.load_points(
        args.file, units=args.units, key=args.key, ordered=args.order == "given"
    )
    material = _material(args, truth)
    if args.noise is not None and args.noise < 0:
        raise UsageError(f"--noise must be >= 0 (m), got {args.noise}")
    if args.plot is not None and args.plot.suffix.lower() not in (".png", ".pdf", ".svg"):
        raise UsageError(f"--plot must end in .png, .pdf or .svg, got {args.plot.name!r}")
    frames = points[None] if points.ndim == 2 else points
    sequence = points.ndim == 3
    results: list[tuple[np.ndarray, Estimate]] = []
    sink: TextIO = out
    fh = None
    if args.output is not None:
        args.output.parent.mkdir(parents=True, exist_ok=True)
        fh = args.output.open("w")
        sink = fh
    try:
        iterator: Any = range(frames.shape[0])
        if sequence:
            iterator = _progress(iterator, args.quiet)
        start = None
        # A sequence runs through one Estimator (warm starts, --fuse); frames whose clamps
        # differ (another piece count) get a new one.
        tracker: Estimator | None = None
        tracker_clamps: tuple[int, ...] | None = None
        for t in iterator:
            name = f"{args.file.name} frame {t}" if sequence else args.file.name
            nodes, clamps = _prepare_nodes(frames[t], args, truth, start=start, name=name)
            start = nodes[0]
            kw = _estimate_kwargs(args, clamps, truth)
            if not sequence:
                est = estimate(Rod(nodes), material, **kw)
            else:
                if tracker is None or clamps != tracker_clamps:
                    tracker, tracker_clamps = Estimator(material, fuse=args.fuse, **kw), clamps
                est = tracker.update(Rod(nodes))
            results.append((nodes, est))
            if sequence:
                sink.write(json.dumps({"frame": t, **est.to_dict()}) + "\n")
        if not sequence:
            nodes, est = results[0]
            if args.json or fh is not None:
                sink.write(json.dumps(est.to_dict(), indent=None if fh else 2) + "\n")
            if not args.json:
                tp, tf = _true_loads(truth)
                out.write(format_estimate(est, true_points=tp, true_forces=tf) + "\n")
    finally:
        if fh is not None:
            fh.close()
    if sequence and not args.json:
        ok = sum(e.success for _, e in results)
        where = args.output if args.output is not None else "stdout"
        sys.stderr.write(
            f"{ok}/{len(results)} frames estimated successfully (JSON lines on {where})\n"
        )
    if args.plot is not None:
        from .plot import save_forces

        nodes, est = results[-1]
        tp, tf = _true_loads(truth)
        path = save_forces(
            args.plot,
            nodes,
            est,
            actual_points=tp if len(tp) else None,
            actual_forces=tf if len(tf) else None,
        )
        sys.stderr.write(f"plot written to {path}\n")
    return EXIT_OK if all(e.success for _, e in results) else EXIT_NOT_SUCCESSFUL


# --------------------------------------------------------------------------------------------
# identify
# --------------------------------------------------------------------------------------------
def cmd_identify(args: argparse.Namespace, out: TextIO) -> int:
    """``ds2f-opt identify``."""
    from .identification import identify

    rods = []
    for path in args.files:
        points = dio.load_points(
            path, units=args.units, key=args.key, ordered=args.order == "given"
        )
        if points.ndim != 2:
            raise UsageError(f"{path.name}: identify takes one shape per file, got a sequence")
        nodes = dio.prepare_points(
            points, args.pieces, order=args.order, expected_length=args.length, name=path.name
        )
        rods.append(Rod(nodes))
    n = rods[0].n
    if any(r.n != n for r in rods):
        got = ", ".join(f"{p.name}: {r.n}" for p, r in zip(args.files, rods, strict=True))
        raise UsageError(f"every file must have the same pieces (use --pieces N), got {got}")
    clamps = _clamps(args.clamps, n, None)
    gj = args.twist_stiffness if args.twist_stiffness is not None else args.bend_stiffness
    mat = Material(args.bend_stiffness, gj, args.mass_per_length or 0.0)
    ident = identify(
        rods,
        mat,
        gravity=tuple(args.gravity),
        clamps=clamps,
        unknowns=tuple(args.unknowns),
        noise=args.noise,
    )
    out.write(ident.summary() + "\n")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(ident.to_dict(), indent=2) + "\n")
        sys.stderr.write(f"identification written to {args.json}\n")
    return EXIT_OK if ident.success else EXIT_NOT_SUCCESSFUL


# --------------------------------------------------------------------------------------------
# simulate
# --------------------------------------------------------------------------------------------
def _forces(args: argparse.Namespace) -> list[tuple[int, tuple[float, float, float]]]:
    """The ``--force PIECE FX FY FZ`` options as (piece, force), the pieces checked."""
    out = []
    for piece, fx, fy, fz in args.force:
        if piece != int(piece) or not 0 <= piece < args.pieces:
            raise UsageError(
                f"--force: PIECE must be an integer in [0, {args.pieces - 1}], got {piece:g}"
            )
        out.append((int(piece), (fx, fy, fz)))
    return out


def _settle_summary(gt: Any) -> str:
    """Settling statistics of a :class:`ds2f_opt.sim.GroundTruth`, one line."""
    parts = []
    if hasattr(gt, "converged"):
        parts.append("converged" if gt.converged else "NOT converged")
    if hasattr(gt, "steps"):
        parts.append(f"{int(gt.steps)} steps")
    if hasattr(gt, "max_qvel"):
        parts.append(f"max|qvel| {float(gt.max_qvel):.2g} (tol {float(gt.tol):.2g})")
    if hasattr(gt, "balance_residual"):
        parts.append(f"balance residual {float(gt.balance_residual):.2g}")
    if hasattr(gt, "wall_time_s"):
        parts.append(f"{float(gt.wall_time_s):.2f} s stepping")
    return ", ".join(parts) if parts else "(no settle statistics)"


def _scene_summary(spec: Any, gt: Any) -> list[str]:
    mat = gt.material
    nodes = np.asarray(gt.nodes)
    length = float(np.linalg.norm(np.diff(nodes, axis=0), axis=1).sum())
    return [
        f"scene     {spec.kind}, {nodes.shape[0] - 1} pieces, length {length:.3f} m, "
        f"clamped pieces {list(np.atleast_1d(gt.clamp_pieces).tolist())}",
        f"material  EI {mat.bend_stiffness:.4g} N·m², GJ {mat.twist_stiffness:.4g} N·m², "
        f"{mat.mass_per_length:.4g} kg/m;  gravity {format_vector(gt.gravity, '{:+.2f}')} m/s²",
    ]


def cmd_simulate(args: argparse.Namespace, out: TextIO) -> int:
    """``ds2f-opt simulate``."""
    if args.noise < 0:
        raise UsageError(f"--noise must be >= 0 (m), got {args.noise}")
    if not 0.0 <= args.fraction <= 1.0:
        raise UsageError(f"--fraction must be in [0, 1], got {args.fraction}")
    if args.tol is not None and not args.tol > 0:
        raise UsageError(f"--tol must be > 0, got {args.tol}")
    if args.out.suffix.lower() != ".npz":
        raise UsageError(f"--out must be a .npz file, got {args.out.name!r}")
    loads_spec = _forces(args)
    require("mujoco")
    from .sim import Load, SceneSpec, simulate

    spec = SceneSpec(kind=args.scene, n_pieces=args.pieces)
    loads = [Load(piece=p, force=f, fraction=args.fraction) for p, f in loads_spec]
    t0 = time.perf_counter()
    kw: dict[str, Any] = {"max_steps": args.max_steps}
    if args.tol is not None:
        kw["tol"] = args.tol
    gt = simulate(spec, loads, **kw)
    elapsed = time.perf_counter() - t0
    for line in _scene_summary(spec, gt):
        out.write(line + "\n")
    for p, f in loads_spec:
        out.write(f"force     {format_vector(f, '{:+.3f}')} N on piece {p}\n")
    out.write(f"settled   {_settle_summary(gt)}; {elapsed:.1f} s in all\n")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    gt.save(args.out)
    out.write(f"ground truth written to {args.out}\n")
    if args.points is not None:
        pts = np.asarray(gt.nodes, dtype=float).copy()
        if args.noise > 0:
            # Clamp poses are known (DESIGN.md section 6): their nodes stay exact.
            free = np.ones(pts.shape[0], dtype=bool)
            for c in np.atleast_1d(gt.clamp_pieces):
                free[[int(c), int(c) + 1]] = False
            noise = np.random.default_rng(args.seed).normal(0.0, args.noise, pts.shape)
            pts[free] += noise[free]
        dio.save_points(args.points, pts, units=args.units)
        out.write(
            f"points written to {args.points} ({args.units}"
            f"{f', noise σ = {args.noise:g} m' if args.noise else ''})\n"
        )
        # Noisy points: the equilibrium-shape fit (DESIGN.md section 7: the window method
        # breaks from ~0.1 mm of noise, with or without smoothing).
        extra = f" --method fit --noise {args.noise:g}" if args.noise > 0 else ""
        out.write(
            f"estimate with: {PROG} estimate {args.points} --units {args.units} "
            f"--truth {args.out}{extra}\n"
        )
    if not gt.converged:
        sys.stderr.write(
            f"{PROG}: the equilibrium did not settle within {int(gt.steps)} steps (max|qvel| "
            f"{float(gt.max_qvel):.2g} > tol {float(gt.tol):.2g}); written with converged=False\n"
        )
        return EXIT_NOT_SUCCESSFUL
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# demo
# --------------------------------------------------------------------------------------------
def _demo_runs(
    gt: Any, noise: float
) -> tuple[dict[str, Estimate], dict[str, np.ndarray], tuple[int, ...]]:
    """The demo's estimates (svd positions only and with frames; the fit on noisy nodes), the
    shapes they were made from, by label, and the clamp pieces."""
    clamps = tuple(int(c) for c in np.atleast_1d(gt.clamp_pieces))
    kw = {"gravity": np.asarray(gt.gravity, dtype=float), "clamps": clamps}
    runs = {
        "positions only (svd, twist solved)": estimate(
            gt.rod(frames=False), gt.material, "svd", **kw
        ),
        "with frames (svd)": estimate(gt.rod(frames=True), gt.material, "svd", **kw),
    }
    nodes = np.asarray(gt.nodes, dtype=float)
    shapes = {label: nodes for label in runs}
    if noise > 0:
        # A camera-like measurement: noise on the free nodes (clamp poses known), then the
        # equilibrium-shape fit (the window method breaks at this noise, DESIGN.md section 7).
        noisy = nodes.copy()
        free = np.ones(noisy.shape[0], dtype=bool)
        for c in clamps:
            free[[c, c + 1]] = False
        rng = np.random.default_rng(0)
        noisy[free] += rng.normal(0.0, noise, (int(free.sum()), 3))
        label = f"{1e3 * noise:g} mm noise (fit)"
        runs[label] = estimate(Rod(noisy), gt.material, "fit", noise=noise, **kw)
        shapes[label] = noisy
    return runs, shapes, clamps


def _demo_table(gt: Any, runs: dict[str, Estimate], clamps: tuple[int, ...], out: TextIO) -> bool:
    """Print true vs estimated force (and clamp forces); whether every run found the push."""
    from .metrics import TrueContact, score_estimate

    nodes = np.asarray(gt.nodes, dtype=float)
    tp, tf = _true_loads(gt)
    tpieces = np.atleast_1d(gt.load_pieces).astype(int)
    tangents = Rod(nodes).tangents
    truth = [
        TrueContact(int(k), p, f, tangents[int(k)]) for k, p, f in zip(tpieces, tp, tf, strict=True)
    ]
    out.write(f"{'':36}  {'force (N)':<30}  {'error':>7}  {'angle':>7}  {'point off':>9}\n")
    out.write(f"{'true':36}  {format_vector(tf[0]):<30}\n")
    ok = True
    for label, est in runs.items():
        score = score_estimate(est, truth, nodes)
        err = score.errors[0]
        if err is None or not est.success:
            ok = False
            out.write(f"{label:36}  not found ({est.status.code}; {len(est.contacts)} sections)\n")
            continue
        c = est.contacts[next(i for i, ti in score.matches if ti == 0)]
        out.write(
            f"{label:36}  {format_vector(c.force):<30}  {100 * err.relative:6.2g}%  "
            f"{err.angle_deg:6.2g}°  {1e3 * err.position_m:6.2g} mm\n"
        )
    cf = np.asarray(gt.clamp_forces, dtype=float).reshape(-1, 3)
    est_clamps = [c for c in runs["positions only (svd, twist solved)"].contacts if c.clamp]
    for k, (piece, f) in enumerate(zip(clamps, cf, strict=False)):
        line = f"clamp on piece {piece}: true {format_vector(f)}"
        if k < len(est_clamps):
            line += f", estimated {format_vector(est_clamps[k].force)}"
        out.write(line + "\n")
    return ok


def _demo_picture(
    gt: Any, runs: dict[str, Estimate], shapes: dict[str, np.ndarray], path: Path
) -> None:
    """One 3D panel per run: the wire, actual (black), estimated (green) and clamp (red) forces."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .plot import plot_forces

    tp, tf = _true_loads(gt)
    fig = Figure(figsize=(5.5 * len(runs), 4.8), dpi=100)
    FigureCanvasAgg(fig)
    for k, (label, est) in enumerate(runs.items()):
        ax = fig.add_subplot(1, len(runs), k + 1, projection="3d")
        plot_forces(shapes[label], est, actual_points=tp, actual_forces=tf, ax=ax, title=label)
    fig.suptitle(
        "ds2f-opt demo: clamped wire, one push (black actual, green estimated, red clamps)",
        fontsize=10,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")


def cmd_demo(args: argparse.Namespace, out: TextIO) -> int:
    """``ds2f-opt demo``: simulate, settle, estimate (positions only and with frames), draw."""
    if args.out.suffix.lower() != ".png":
        raise UsageError(f"--out must be a .png file, got {args.out.name!r}")
    if args.noise < 0:
        raise UsageError(f"--noise must be >= 0 (m), got {args.noise}")
    t_start = time.perf_counter()
    require("mujoco")
    require("matplotlib")
    from .sim import Load, SceneSpec, simulate

    n = 32
    if not 0 <= args.piece < n:
        raise UsageError(f"--piece must be in [0, {n - 1}], got {args.piece}")
    spec = SceneSpec(kind="clamped", n_pieces=n)
    load = Load(piece=args.piece, force=tuple(args.force), fraction=0.5)
    t0 = time.perf_counter()
    gt = simulate(spec, [load])
    t_sim = time.perf_counter() - t0
    for line in _scene_summary(spec, gt):
        out.write(line + "\n")
    out.write(
        f"force     {format_vector(args.force, '{:+.3f}')} N at the middle of piece {args.piece}\n"
    )
    out.write(f"settled   {_settle_summary(gt)}; {t_sim:.1f} s in all\n\n")
    runs, shapes, clamps = _demo_runs(gt, args.noise)
    ok = _demo_table(gt, runs, clamps, out)
    _demo_picture(gt, runs, shapes, args.out)
    out.write(f"\npicture written to {args.out.resolve()}\n")
    out.write(f"done in {time.perf_counter() - t_start:.1f} s\n")
    return EXIT_OK if ok else EXIT_NOT_SUCCESSFUL


# --------------------------------------------------------------------------------------------
# experiment, live
# --------------------------------------------------------------------------------------------
def cmd_experiment(args: argparse.Namespace, out: TextIO) -> int:
    """``ds2f-opt experiment NAME`` (``--list``: the available studies)."""
    from .lab.config import studies
    from .lab.experiment import run_experiment

    if args.list:
        for name, title in studies().items():
            out.write(f"{name:14} {title}\n")
        return EXIT_OK
    if args.name is None:
        raise UsageError(f"experiment needs a study NAME or --list; studies: {sorted(studies())}")
    path = run_experiment(
        args.name,
        quick=args.quick,
        scheduler=args.scheduler,
        workers=args.workers,
        out=args.out,
        cache=args.cache,
        recompute=args.recompute,
        figures=not args.no_figures,
        update_docs=args.update_docs,
    )
    out.write(f"results written to {path}\n")
    return EXIT_OK


def _live_loads(args: argparse.Namespace) -> list[Any] | None:
    """The ``--force`` loads of ``live`` (None: none given)."""
    if not args.force:
        return None
    from .sim import Load

    return [Load(piece=p, force=f) for p, f in _forces(args)]


def cmd_live(args: argparse.Namespace, out: TextIO) -> int:
    """``ds2f-opt live``."""
    from . import live

    if args.headless and args.frames is None:
        raise UsageError("--headless needs --frames DIR")
    loads = _live_loads(args)
    require("mujoco")
    common = {
        "scene": args.scene,
        "n_pieces": args.pieces,
        "method": args.method,
        "frames_given": args.frames_given,
        "every": args.every,
    }
    if args.headless:
        paths = live.run_headless(
            **common,
            steps=args.steps,
            frame_every=args.frame_every,
            frames_dir=args.frames,
            size=tuple(args.size),
            loads=loads,
        )
        out.write(f"{len(paths)} frames written to {args.frames}\n")
        return EXIT_OK
    live.run_viewer(**common, loads=loads or ())
    return EXIT_OK


# --------------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------------
def _warning_line(message: Warning | str, category: type[Warning], *_: Any, **__: Any) -> None:
    """A warning as one line on stderr (no source line)."""
    sys.stderr.write(f"{PROG}: warning: {' '.join(str(message).split())}\n")


def main(argv: Sequence[str] | None = None, *, stdout: TextIO | None = None) -> int:
    """Run ``ds2f-opt`` with ``argv`` (default ``sys.argv[1:]``); return the exit code.

    Bad usage or input (``ValueError``, ``FileNotFoundError``, other ``OSError``) and a missing
    optional dependency (named with its extra, ``pip install 'ds2f-opt[sim]'``) print one line
    ``ds2f-opt: error: ...`` on stderr and return 2, without a traceback.
    """
    out = stdout if stdout is not None else sys.stdout
    parser = build_parser()
    try:
        args = parser.parse_args(None if argv is None else list(argv))
    except SystemExit as exc:  # --help, --version, usage errors
        return int(exc.code) if isinstance(exc.code, int) else EXIT_BAD_INPUT
    try:
        with warnings.catch_warnings():
            # The estimate's status is printed (and sets the exit code): no second report.
            warnings.simplefilter("ignore", EstimationWarning)
            warnings.simplefilter("always", dio.PointsWarning)
            warnings.showwarning = _warning_line
            return int(args.func(args, out))
    except FileNotFoundError as exc:
        msg = str(exc) if exc.filename is None else f"no such file: {exc.filename}"
        sys.stderr.write(f"{PROG}: error: {msg}\n")
    except (ValueError, TypeError, OSError) as exc:
        sys.stderr.write(f"{PROG}: error: {' '.join(str(exc).split())}\n")
    except ImportError as exc:
        missing = as_missing_extra(exc)
        msg = str(missing) if missing is not None else f"a required module is missing ({exc})"
        sys.stderr.write(f"{PROG}: error: {' '.join(msg.split())}\n")
    except KeyboardInterrupt:
        sys.stderr.write(f"{PROG}: interrupted\n")
        return 130
    return EXIT_BAD_INPUT


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
