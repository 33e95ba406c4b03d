"""The method contract: declared options, capabilities and the registry of estimation methods.

Every estimation method is a :class:`Method`: a name, the options it accepts (each an
:class:`Option` with its type, default and admissible values), its :class:`Capabilities`, and
``solve(problem) -> Estimate``.  :meth:`Method.parse_options` is the one validation path of all
methods' options: an unknown name or a value of the wrong type is a ``TypeError`` (as Python
raises for a bad keyword argument), an inadmissible value a ``ValueError``; both name the
method, the option and what was expected.

The built-in methods live in :mod:`ds2f_opt.solvers` (one module or package each, defining
``METHOD``); :func:`get` imports a method's module on first use, so ``import ds2f_opt`` stays
light.  Methods that build on another method (the fit starts from svd or convex) reach it
through :func:`get`, never through :func:`ds2f_opt.estimate`.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import numbers
import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NoReturn, Protocol

import numpy as np

if TYPE_CHECKING:
    from .problem import Problem
    from .results import Estimate

__all__ = [
    "Capabilities",
    "Method",
    "Option",
    "Options",
    "Stateless",
    "Stream",
    "choice",
    "flag",
    "get",
    "integer",
    "methods",
    "names",
    "number",
    "value",
]

#: The built-in methods and the module defining each one's ``METHOD``.
_MODULES: dict[str, str] = {
    "svd": "ds2f_opt.solvers.svd",
    "convex": "ds2f_opt.solvers.convex",
    "fit": "ds2f_opt.solvers.fit",
}


def _type_name(kinds: tuple[str, ...]) -> str:
    return " or ".join(kinds)


def _is_bool(v: Any) -> bool:
    return isinstance(v, bool | np.bool_)


def _is_integer(v: Any) -> bool:
    if type(v) is int:  # the common case, without the ABC check
        return True
    return isinstance(v, numbers.Integral) and not _is_bool(v)


def _is_number(v: Any) -> bool:
    if type(v) is float or type(v) is int:
        return True
    return isinstance(v, numbers.Real) and not _is_bool(v)


_TYPE_CHECKS: dict[str, Callable[[Any], bool]] = {
    "bool": _is_bool,
    "int": _is_integer,
    "float": _is_number,
    "str": lambda v: isinstance(v, str),
    "mapping": lambda v: isinstance(v, Mapping),
    "sequence": lambda v: isinstance(v, list | tuple | range | np.ndarray),
    "array": lambda v: isinstance(v, list | tuple | np.ndarray),
    "any": lambda v: True,
}


@dataclass(frozen=True)
class Option:
    """One declared option of a method.

    Attributes
    ----------
    name : str
    default : Any
        The value when the option is not given (``None`` is always admissible for an option
        whose default is ``None``).
    doc : str
        One line: what it does, with units.
    kinds : tuple of str
        Accepted types, among ``"bool"``, ``"int"``, ``"float"`` (any real number but a bool),
        ``"str"``, ``"mapping"``, ``"sequence"``, ``"array"`` and ``"any"``.
    choices : tuple, optional
        Admissible values (strings compare exactly).
    low, high : float, optional
        Bounds of a number; ``low_open``/``high_open`` make them strict.
    convert : callable, optional
        Final normalisation of an admissible value (may raise ``ValueError``).
    """

    name: str
    default: Any
    doc: str
    kinds: tuple[str, ...] = ("any",)
    choices: tuple[Any, ...] | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    convert: Callable[[Any], Any] | None = None

    def validate(self, value: Any, method: str) -> Any:
        """The admissible, normalised ``value``; ``TypeError``/``ValueError`` otherwise."""
        if value is None and self.default is None:
            return None
        where = f"{method}: option {self.name!r}"
        if not any(_TYPE_CHECKS[k](value) for k in self.kinds):
            raise TypeError(
                f"{where} must be {_type_name(self.kinds)}, got {type(value).__name__} {value!r}"
            )
        if isinstance(value, str):
            if self.choices is not None and value not in self.choices:
                raise ValueError(f"{where} must be one of {list(self.choices)}, got {value!r}")
        elif _is_number(value) and ("float" in self.kinds or "int" in self.kinds):
            if self.low is not None or self.high is not None:
                v = float(value)
                bad = not math.isfinite(v)
                if self.low is not None:
                    bad |= v <= self.low if self.low_open else v < self.low
                if self.high is not None:
                    bad |= v >= self.high if self.high_open else v > self.high
                if bad:
                    raise ValueError(f"{where} must be {self.range_text()}, got {value!r}")
            value = int(value) if _is_integer(value) and "int" in self.kinds else float(value)
        elif _is_bool(value) and "bool" in self.kinds:
            value = bool(value)
        if self.convert is not None:
            value = self.convert(value)
        return value

    def range_text(self) -> str:
        """The admissible range as text, e.g. ``"> 0"`` or ``"in [0, 1]"``."""
        lo, hi = self.low, self.high
        if lo is not None and hi is not None:
            return (
                f"in {'(' if self.low_open else '['}{lo:g}, {hi:g}{')' if self.high_open else ']'}"
            )
        if lo is not None:
            return f"{'>' if self.low_open else '>='} {lo:g}"
        return f"{'<' if self.high_open else '<='} {hi:g}"

    def describe(self) -> str:
        """``name = default``, the admissible values and the doc line."""
        what = _type_name(self.kinds)
        if self.choices is not None:
            what = " | ".join(repr(c) for c in self.choices)
        elif self.low is not None or self.high is not None:
            what = f"{what} {self.range_text()}"
        return f"{self.name} = {self.default!r}  ({what}): {self.doc}"


def number(
    name: str,
    default: float | None,
    doc: str,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> Option:
    """A real-number option (bool excluded), optionally bounded; returned as float."""
    return Option(
        name,
        default,
        doc,
        ("float",),
        low=low,
        high=high,
        low_open=low_open,
        high_open=high_open,
    )


def integer(
    name: str, default: int | None, doc: str, *, low: int | None = None, high: int | None = None
) -> Option:
    """An integer option (bool excluded), optionally bounded; returned as int."""
    return Option(name, default, doc, ("int",), low=low, high=high)


def flag(name: str, default: bool, doc: str) -> Option:
    """A boolean option (``True``/``False``, numpy bools included)."""
    return Option(name, default, doc, ("bool",))


def choice(name: str, default: Any, choices: tuple[Any, ...], doc: str) -> Option:
    """A string option with a fixed set of values."""
    return Option(name, default, doc, ("str",), choices=choices)


def value(
    name: str,
    default: Any,
    doc: str,
    *,
    kinds: tuple[str, ...] = ("any",),
    convert: Callable[[Any], Any] | None = None,
) -> Option:
    """An option of other kinds (arrays, mappings, estimates), normalised by ``convert``."""
    return Option(name, default, doc, kinds, convert=convert)


class Options(dict[str, Any]):
    """A method's validated options: a read-only mapping with attribute access.

    A ``dict`` underneath (item access is as fast as a dict's, which matters inside a
    0.2 ms estimate); every mutating method raises ``TypeError``.
    """

    __slots__ = ()

    def __getattr__(self, key: str) -> Any:
        try:
            return self[key]
        except KeyError:
            raise AttributeError(key) from None

    def _read_only(self, *args: Any, **kwargs: Any) -> NoReturn:
        raise TypeError("Options are read-only; use .replace(...)")

    __setitem__ = __delitem__ = __setattr__ = __ior__ = _read_only  # type: ignore[assignment]
    update = pop = popitem = clear = setdefault = _read_only  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"Options({dict.__repr__(self)})"

    def __hash__(self) -> int:  # type: ignore[override]
        return id(self)

    def __reduce__(self) -> tuple[type[Options], tuple[dict[str, Any]]]:
        return (Options, (dict(self),))

    def to_dict(self) -> dict[str, Any]:
        """The values as a new plain dict."""
        return dict(self)

    def replace(self, **changes: Any) -> Options:
        """A copy with some values replaced (not re-validated: for the method's own use)."""
        return Options({**self, **changes})


@dataclass(frozen=True)
class Capabilities:
    """What a method can do and what it needs.

    Attributes
    ----------
    torques : bool
        Accepts ``torques=`` (couples from elsewhere, e.g. a simulator's).
    frames : bool
        Uses the rod's frames when given (the twist is then known).
    needs_clamps : bool
        Requires ``clamps=``.
    models : tuple of str
        Elastic models it supports (``model=``).
    noisy_input : {"smooths", "models"}
        What it does with ``noise=σ`` on raw measured nodes: ``"smooths"``: it smooths the
        shape itself (clamp nodes held) before the balance equations; ``"models"``: it fits the
        raw nodes with a noise model and never differentiates them.
    multiple_contacts : bool
        Separates contacts closer than the paper's three undisturbed pieces.
    uncertainty : bool
        Reports standard errors (``Contact.force_std``) and a goodness of fit.
    rest : tuple of str
        The inputs with which it honours ``rest=`` (a curved rest shape), by the problem's
        twist mode: ``"given"`` (frames given), ``"zero"`` (``twist="zero"``), ``"solve"``
        (positions only, twist solved).  Other inputs with ``rest=`` are a ``ValueError``.
    """

    torques: bool
    frames: bool
    needs_clamps: bool
    models: tuple[str, ...]
    noisy_input: str
    multiple_contacts: bool
    uncertainty: bool
    rest: tuple[str, ...] = ()


class Stream(Protocol):
    """A method's state over the frames of one wire (:meth:`Method.open_stream`).

    ``update(problem)`` estimates one frame; the problem carries the method's validated
    options (``problem.options``) and the frame's rod, always of the same number of pieces
    (a wire of another size opens another stream).  What the stream keeps between frames (a
    previous fit to start from, a built program) is its own business; its estimates are
    those of ``Method.solve`` up to what a warm start may change.
    """

    def update(self, problem: Problem) -> Estimate:
        """Estimate the contacts of the next frame."""
        ...


class Stateless:
    """The default stream: every frame solved on its own (``solve(problem)``).

    Parameters
    ----------
    solve : callable
        ``solve(problem) -> Estimate`` (a method's :attr:`Method.solve`).
    """

    __slots__ = ("_solve",)

    def __init__(self, solve: Callable[[Problem], Estimate]) -> None:
        self._solve = solve

    def update(self, problem: Problem) -> Estimate:
        """``solve(problem)``."""
        return self._solve(problem)


@dataclass(frozen=True)
class Method:
    """An estimation method: its declared options, capabilities and solver.

    Attributes
    ----------
    name : str
    summary : str
        One line for listings.
    options : tuple of Option
    capabilities : Capabilities
    solve : callable
        ``solve(problem) -> Estimate``; the problem carries the validated options
        (``problem.options``).
    check : callable, optional
        Cross-option validation and normalisation: ``check(values: dict) -> dict``, called
        after every option was validated on its own.
    stream : callable, optional
        ``stream(options) -> Stream``: the method's state over the frames of one wire (its
        warm-start rule, e.g. the previous fit as the next one's start, or a program built
        once and re-solved).  ``None``: frames are independent (:class:`Stateless`).
    stream_options : mapping, optional
        Defaults of a stream's options that differ from :attr:`defaults` (what
        :meth:`parse_stream_options` starts from); an option the caller gives wins.
    """

    name: str
    summary: str
    options: tuple[Option, ...]
    capabilities: Capabilities
    solve: Callable[[Problem], Estimate]
    check: Callable[[dict[str, Any]], dict[str, Any]] | None = None
    stream: Callable[[Options], Stream] | None = None
    stream_options: Mapping[str, Any] = dataclasses.field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        names = [o.name for o in self.options]
        if len(set(names)) != len(names):
            raise ValueError(f"{self.name}: options declared twice in {names}")
        undeclared = sorted(set(self.stream_options) - set(names))
        if undeclared:
            raise ValueError(f"{self.name}: stream_options {undeclared} are not declared options")
        defaults = {o.name: o.validate(o.default, self.name) for o in self.options}
        if self.check is not None:
            defaults = self.check(defaults)
        object.__setattr__(self, "_defaults", Options(defaults))
        object.__setattr__(self, "_by_name", {o.name: o for o in self.options})

    @property
    def option_names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.options)

    @property
    def defaults(self) -> Options:
        """The validated default options."""
        return self._defaults  # type: ignore[attr-defined,no-any-return]

    def parse_options(self, given: Mapping[str, Any]) -> Options:
        """Validate keyword options against the declarations (the one path of all methods).

        Raises
        ------
        TypeError
            An unknown option name, or a value of the wrong type.
        ValueError
            An inadmissible value.
        """
        if not given:
            return self.defaults
        by_name = self._by_name  # type: ignore[attr-defined]
        unknown = sorted(k for k in given if k not in by_name)
        if unknown:
            raise TypeError(
                f"method {self.name!r} got unknown option(s) {unknown}; "
                f"its options are {sorted(self.option_names)}"
            )
        values = self.defaults.to_dict()
        for key, v in given.items():
            values[key] = by_name[key].validate(v, self.name)
        if self.check is not None:
            values = self.check(values)
        return Options(values)

    def parse_stream_options(self, given: Mapping[str, Any]) -> Options:
        """:meth:`parse_options` for a stream: :attr:`stream_options` fill in the options
        the caller does not give (the same errors)."""
        return self.parse_options({**self.stream_options, **given})

    def run(self, problem: Problem, **options: Any) -> Estimate:
        """Solve ``problem`` with this method and ``options`` (validated here).

        The way one method calls another: the problem's own options are replaced.
        """
        return self.solve(dataclasses.replace(problem, options=self.parse_options(options)))

    def open_stream(self, options: Options) -> Stream:
        """A new :class:`Stream` of this method for one wire, with validated ``options``
        (:meth:`parse_options`): the method's own (:attr:`stream`) or :class:`Stateless`."""
        if self.stream is None:
            return Stateless(self.solve)
        return self.stream(options)

    def describe(self) -> str:
        """A few lines: summary, capabilities and options with their defaults."""
        caps = dataclasses.asdict(self.capabilities)
        lines = [
            f"{self.name}: {self.summary}",
            "  capabilities: " + ", ".join(f"{k}={v}" for k, v in caps.items()),
        ]
        lines += ["  " + o.describe() for o in self.options]
        return "\n".join(lines)


def names() -> tuple[str, ...]:
    """Names of the registered methods."""
    return tuple(_MODULES)


def get(name: str) -> Method:
    """The registered method ``name`` (its module is imported on first use).

    Raises
    ------
    TypeError
        ``name`` is not a string.
    ValueError
        No method of that name.
    """
    if not isinstance(name, str):
        raise TypeError(f"method must be a string, got {type(name).__name__}")
    if name not in _MODULES:
        raise ValueError(f"method must be one of {sorted(_MODULES)}, got {name!r}")
    path = _MODULES[name]
    module = sys.modules.get(path) or importlib.import_module(path)  # the import's fast path
    method: Method = module.METHOD
    return method


def methods() -> dict[str, Method]:
    """Every registered method by name: its capabilities (``.capabilities``), its options
    (``.options``, ``.defaults``) and ``.describe()`` for a readable listing."""
    return {name: get(name) for name in _MODULES}
