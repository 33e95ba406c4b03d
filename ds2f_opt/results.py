"""Result types shared by ``estimate()`` and every method: frozen dataclasses, status, warnings.

An :class:`Estimate` holds every disturbed section as a :class:`Contact` (clamps included), the
internal forces and a :class:`Status`.  ``status.success`` means one thing for every method:
the estimate can be used (``status.code`` is :attr:`StatusCode.OK`).  :func:`ds2f_opt.estimate`
raises an :class:`EstimationWarning` for an estimate that is not a success and a
:class:`WeakEstimateWarning` for a successful one with weakly determined parts, so that a
script notices without inspecting the status.

Units: SI throughout (m, N, N·m, rad, s); :meth:`Estimate.to_dict` states them under
``"units"`` and :meth:`Estimate.from_dict` reads that dictionary back.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from enum import StrEnum
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "Contact",
    "Estimate",
    "EstimationWarning",
    "Status",
    "StatusCode",
    "WeakEstimateWarning",
    "format_vector",
]


class EstimationWarning(UserWarning):
    """An estimate that is not a success (``status.success`` is False): read its status."""


class WeakEstimateWarning(EstimationWarning):
    """A successful estimate with weakly determined parts (e.g. forces along a nearly
    straight run, which the shape hardly shows)."""


class StatusCode(StrEnum):
    """Outcome of an estimation, shared by every method (compares equal to its string)."""

    #: The estimate can be used.
    OK = "ok"
    #: The shape does not determine the forces (e.g. a straight taut wire).
    UNOBSERVABLE = "unobservable"
    #: The solver reported an inaccurate solution, or the data do not fit the stated noise.
    INACCURATE = "inaccurate"
    #: An iterative solve or search did not converge.
    NOT_CONVERGED = "not_converged"
    #: The numerical solver failed.
    SOLVER_FAILED = "solver_failed"
    #: No undisturbed section was found, so no force follows from the balance equations.
    NO_UNDISTURBED_SECTION = "no_undisturbed_section"
    #: The method raised (recorded by the experiment runner, never returned by a method).
    EXCEPTION = "exception"


def _jsonable(value: Any) -> Any:
    """Convert numpy values and containers to plain JSON types (non-finite floats to None)."""
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return _jsonable(value.item())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if hasattr(value, "to_dict"):
        return value.to_dict()
    return value


def _is_frozen(value: Any, dtype: type = np.float64) -> bool:
    """A read-only ``dtype`` array that no writable array shares memory with (no copy needed)."""
    if type(value) is not np.ndarray or value.dtype != dtype or value.flags.writeable:
        return False
    base = value.base
    return base is None or (type(base) is np.ndarray and not base.flags.writeable)


def _frozen_array(value: Any, shape: tuple[int, ...] | None = None) -> NDArray[np.float64]:
    """A read-only float64 copy of ``value`` (``value`` itself when it is already frozen)."""
    if _is_frozen(value) and (shape is None or value.shape == shape):
        return value
    arr = np.array(value, dtype=np.float64, copy=True)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"expected shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Status:
    """Outcome of an estimation.

    Attributes
    ----------
    code : StatusCode
        Machine-readable outcome (a string is converted; an unknown one is a ``ValueError``).
    message : str
        Human-readable detail.
    """

    code: StatusCode = StatusCode.OK
    message: str = ""

    def __post_init__(self) -> None:
        if type(self.code) is not StatusCode:
            try:
                object.__setattr__(self, "code", StatusCode(self.code))
            except ValueError:
                codes = [c.value for c in StatusCode]
                raise ValueError(f"status code must be one of {codes}, got {self.code!r}") from None
        if not isinstance(self.message, str):
            raise TypeError(f"status message must be a str, got {type(self.message).__name__}")

    @property
    def success(self) -> bool:
        """Whether the estimate can be used: ``code`` is :attr:`StatusCode.OK`."""
        return self.code is StatusCode.OK

    def to_dict(self) -> dict[str, Any]:
        return {"success": self.success, "code": self.code.value, "message": self.message}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Status:
        """The status of :meth:`to_dict` (``success`` follows from the code)."""
        return cls(d["code"], d.get("message", ""))


_CONTACT_SCALARS: tuple[tuple[str, type], ...] = (
    ("first_piece", int),
    ("last_piece", int),
    ("at_end", bool),
    ("clamp", bool),
    ("at_node", bool),
    ("tangential_weak", bool),
    ("multiple", bool),
    ("residual", float),
    ("conditioning", float),
)
_CONTACT_VECTORS = ("point", "force", "torque", "tangent", "force_std")


@dataclass(frozen=True, eq=False)
class Contact:
    """One disturbed section and the load the world applies to it.

    Attributes
    ----------
    first_piece, last_piece : int
        Inclusive piece range of the disturbed section.
    point : ndarray, shape (3,)
        Point of application of ``force`` (m), per the position mode.
    force : ndarray, shape (3,)
        Resultant external force on the section (N), world frame; for a clamp, its reaction.
    torque : ndarray, shape (3,)
        External couple on the section about ``point`` (N·m).
    at_end : bool
        The section touches a rod end (piece 0 or piece n-1).
    clamp : bool
        The section contains a piece named in ``clamps=``.
    at_node : bool
        The force was found as a jump between two adjacent undisturbed runs with no disturbed
        piece between them: it acts at node ``x_{last_piece}`` (``first_piece = last_piece - 1``);
        or at a rod's end node ``x_0`` / ``x_n`` (``at_end``, ``first_piece = last_piece`` the
        end piece).
    residual : float
        Relative balance residual of the undisturbed sections bounding this one.
    conditioning : float
        Smallest singular value of the bounding sections' stacked ``[e^i]_×`` over the
        largest (1 = well conditioned, 0 = a straight run that hides forces along it).
    tangential_weak : bool
        The force component along the local tangent is poorly determined (nearly straight
        neighbouring runs or a large standard error along the tangent).
    tangent : ndarray, shape (3,)
        Unit tangent of the rod at the section (mean of its pieces' tangents).
    force_std : ndarray, shape (3,) or None
        Standard error of each force component (N) where the method provides one.
    multiple : bool
        The section is wider than one load needs (more than one piece besides its clamp
        pieces, or a clamp section with a further piece): it may hold several contacts that
        the three-piece rule cannot separate (the paper's "at least 3 undisturbed pieces
        between disturbances"; contacts next to a clamp); ``force`` is their resultant.
    significance : float or None
        For methods that model the noise (``fit``): the probability that data without a
        contact here would show a force at least this strong, anywhere along the wire (the
        p-value of the Wald statistic ``fᵀ Cov(f)⁻¹ f`` against χ² with 3 degrees of freedom,
        times the number of candidate pieces, capped at 1).  Small = the data demand the
        contact.  ``None`` for clamps and methods without a noise model.
    """

    first_piece: int
    last_piece: int
    point: NDArray[np.float64]
    force: NDArray[np.float64]
    torque: NDArray[np.float64]
    at_end: bool = False
    clamp: bool = False
    at_node: bool = False
    residual: float = 0.0
    conditioning: float = 1.0
    tangential_weak: bool = False
    tangent: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    force_std: NDArray[np.float64] | None = None
    multiple: bool = False
    significance: float | None = None

    def __post_init__(self) -> None:
        # Normalise types (ints, bools, floats, read-only float64 3-vectors); values that
        # already have them are kept as they are (estimators build many contacts per call).
        put = object.__setattr__
        for name, kind in _CONTACT_SCALARS:
            value = getattr(self, name)
            if type(value) is not kind:
                put(self, name, kind(value))
        for name in _CONTACT_VECTORS:
            value = getattr(self, name)
            if name == "force_std" and value is None:
                continue
            if not (_is_frozen(value) and value.shape == (3,)):
                put(self, name, _frozen_array(value, (3,)))
        if self.significance is not None and type(self.significance) is not float:
            put(self, "significance", float(self.significance))

    @classmethod
    def from_rows(
        cls,
        point: NDArray[np.float64],
        force: NDArray[np.float64],
        torque: NDArray[np.float64],
        tangent: NDArray[np.float64],
        first_piece: int,
        last_piece: int,
        at_end: bool,
        clamp: bool,
        at_node: bool,
        residual: float,
        conditioning: float,
        tangential_weak: bool,
        multiple: bool,
        force_std: NDArray[np.float64] | None = None,
    ) -> Contact:
        """A contact of values that already are what ``__init__`` makes of them: read-only
        (3,) views of an estimator's own read-only array (``_is_frozen``) and Python
        ``int``, ``bool`` and ``float`` scalars (no copies, no checks, no conversions: the
        estimators' fast path; ``force_std`` is checked and kept as ``__init__`` does; no
        significance)."""
        obj = object.__new__(cls)
        obj.__dict__.update(
            first_piece=first_piece,
            last_piece=last_piece,
            point=point,
            force=force,
            torque=torque,
            at_end=at_end,
            clamp=clamp,
            at_node=at_node,
            residual=residual,
            conditioning=conditioning,
            tangential_weak=tangential_weak,
            tangent=tangent,
            force_std=None if force_std is None else _frozen_array(force_std, (3,)),
            multiple=multiple,
            significance=None,
        )
        return obj

    @property
    def pieces(self) -> range:
        """The pieces of the section."""
        return range(self.first_piece, self.last_piece + 1)

    @property
    def magnitude(self) -> float:
        """``|force|`` in N."""
        return float(np.linalg.norm(self.force))

    @property
    def tangential_force(self) -> float:
        """Component of the force along the local tangent (N)."""
        return float(self.force @ self.tangent)

    @property
    def kind(self) -> str:
        """``"clamp"``, ``"node"`` (a force at a node), ``"end"`` (at a rod end) or
        ``"contact"``."""
        if self.clamp:
            return "clamp"
        return "node" if self.at_node else ("end" if self.at_end else "contact")

    def __repr__(self) -> str:
        f = ", ".join(f"{x:+.4g}" for x in self.force)
        return (
            f"Contact({self.kind}, pieces {self.first_piece}-{self.last_piece}, "
            f"force ({f}) N, |f| {self.magnitude:.4g} N)"
        )

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dictionary (SI units: m, N, N·m) with ``magnitude`` added."""
        out = {f.name: _jsonable(getattr(self, f.name)) for f in fields(self)}
        out["magnitude"] = self.magnitude
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Contact:
        """The contact of :meth:`to_dict` (derived entries such as ``magnitude`` ignored)."""
        names = {f.name for f in fields(cls)}
        kw = {k: v for k, v in d.items() if k in names}
        for k in ("residual", "conditioning"):  # non-finite floats were written as null
            if k in kw and kw[k] is None:
                kw[k] = math.nan
        return cls(**kw)


@dataclass(frozen=True, eq=False)
class Estimate:
    """Forces along a rod estimated from its shape.

    Attributes
    ----------
    contacts : tuple of Contact
        Every disturbed section, clamps included, in order along the rod.
    disturbed : ndarray of bool, shape (n,)
        Pieces classified disturbed.
    internal_forces : ndarray, shape (n, 3)
        Folded internal force ``G^i`` beyond each piece (N); on disturbed pieces, the value of
        the undisturbed run that follows (the force beyond the section).
    status : Status
    method : str
        The estimation method.
    twist : str
        How twist was handled: ``"given"`` (frames or torques given), ``"solve"`` or ``"zero"``.
    twist_angles : ndarray, shape (n-1,) or None
        Solved twist angle at each joint (rad), positions-only ``twist="solve"``.
    diagnostics : Mapping
        Method-specific scalars (residuals, solver status, solve time, iterations, ...).
    warm_start : Any
        Method-specific state from which the next frame of the same wire can start (e.g. the
        fit's :class:`~ds2f_opt.solvers.fit.FitState`); not serialised by :meth:`to_dict`.
    """

    contacts: tuple[Contact, ...]
    disturbed: NDArray[np.bool_]
    internal_forces: NDArray[np.float64]
    status: Status
    method: str
    twist: str = "given"
    twist_angles: NDArray[np.float64] | None = None
    diagnostics: Mapping[str, Any] = field(default_factory=dict)
    warm_start: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "contacts", tuple(self.contacts))
        d = self.disturbed
        if not _is_frozen(d, np.bool_):
            d = np.array(d, dtype=bool, copy=True)
            d.setflags(write=False)
        object.__setattr__(self, "disturbed", d)
        object.__setattr__(self, "internal_forces", _frozen_array(self.internal_forces))
        if self.twist_angles is not None:
            object.__setattr__(self, "twist_angles", _frozen_array(self.twist_angles))
        object.__setattr__(self, "diagnostics", dict(self.diagnostics))

    @classmethod
    def from_parts(
        cls,
        contacts: tuple[Contact, ...],
        disturbed: NDArray[np.bool_],
        internal_forces: NDArray[np.float64],
        status: Status,
        method: str,
        twist: str,
        diagnostics: dict[str, Any],
    ) -> Estimate:
        """An estimate of parts that already are what ``__init__`` makes of them: a tuple
        of contacts, read-only bool and float64 arrays that no writable array shares
        (``_is_frozen``), and a new diagnostics dict the estimate takes over (no copies, no
        checks: the estimators' fast path; no twist angles, no warm start)."""
        obj = object.__new__(cls)
        obj.__dict__.update(
            contacts=contacts,
            disturbed=disturbed,
            internal_forces=internal_forces,
            status=status,
            method=method,
            twist=twist,
            twist_angles=None,
            diagnostics=diagnostics,
            warm_start=None,
        )
        return obj

    @property
    def success(self) -> bool:
        """Whether the estimate can be used (``status.success``)."""
        return self.status.success

    @property
    def external_contacts(self) -> tuple[Contact, ...]:
        """Contacts that are not clamps."""
        return tuple(c for c in self.contacts if not c.clamp)

    @property
    def n(self) -> int:
        """Number of pieces of the rod."""
        return int(self.disturbed.shape[0])

    def __repr__(self) -> str:
        ext = len(self.external_contacts)
        status = self.status.code.value
        if not self.success and self.status.message:
            status += f": {self.status.message[:60]}"
        return (
            f"Estimate(method={self.method!r}, pieces={self.n}, twist={self.twist!r}, "
            f"status={status!r}, {len(self.contacts)} sections ({ext} external))"
        )

    def summary(self) -> str:
        """A readable table: method, status and every section's point, force and couple."""
        status = "yes" if self.success else f"NO ({self.status.code.value}: {self.status.message})"
        head = f"method {self.method}   pieces {self.n}   twist {self.twist}   success {status}"
        t = self.diagnostics.get("time_s")
        if isinstance(t, float):
            head += f"   time {t * 1e3:.2f} ms"
        lines = [head]
        if self.contacts:
            lines.append(
                f"  {'section':>9}  {'kind':<8}  {'point (m)':<30}  {'force (N)':<30}"
                f"  {'|f| (N)':>8}  torque (N·m)"
            )
        for c in self.contacts:
            sec = f"{c.first_piece}-{c.last_piece}"
            flag = "  (weak along tangent)" if c.tangential_weak and not c.clamp else ""
            point, force = format_vector(c.point), format_vector(c.force)
            lines.append(
                f"  {sec:>9}  {c.kind:<8}  {point:<30}  {force:<30}"
                f"  {c.magnitude:8.4f}  {format_vector(c.torque, '{:+.2e}')}{flag}"
            )
        return "\n".join(lines)

    def to_dict(self) -> dict[str, Any]:
        """A JSON-serialisable dictionary of the whole estimate, with its ``units``."""
        return {
            "method": self.method,
            "success": self.success,
            "status": self.status.to_dict(),
            "twist": self.twist,
            "contacts": [c.to_dict() for c in self.contacts],
            "disturbed": self.disturbed.tolist(),
            "internal_forces": _jsonable(self.internal_forces),
            "twist_angles": _jsonable(self.twist_angles),
            "diagnostics": _jsonable(self.diagnostics),
            "units": dict(UNITS),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Estimate:
        """The estimate of :meth:`to_dict` (e.g. read back from JSON).

        Raises
        ------
        ValueError
            ``d`` states units other than this package's SI units.
        """
        units = d.get("units", UNITS)
        if dict(units) != UNITS:
            raise ValueError(f"expected the units {UNITS}, got {dict(units)}")
        angles = d.get("twist_angles")
        return cls(
            contacts=tuple(Contact.from_dict(c) for c in d["contacts"]),
            disturbed=np.asarray(d["disturbed"], dtype=bool),
            internal_forces=np.asarray(d["internal_forces"], dtype=np.float64).reshape(-1, 3),
            status=Status.from_dict(d["status"]),
            method=str(d["method"]),
            twist=str(d.get("twist", "given")),
            twist_angles=None if angles is None else np.asarray(angles, dtype=np.float64),
            diagnostics=dict(d.get("diagnostics", {})),
        )


#: Units of the quantities in :meth:`Estimate.to_dict` (every length, force and couple is SI).
UNITS: dict[str, str] = {
    "point": "m",
    "force": "N",
    "torque": "N·m",
    "force_std": "N",
    "tangent": "1",
    "significance": "1",
    "internal_forces": "N",
    "twist_angles": "rad",
    "time_s": "s",
}


def format_vector(v: Any, fmt: str = "{:+.4f}") -> str:
    """``(x, y, z)`` with each component formatted by ``fmt``."""
    return "(" + ", ".join(fmt.format(float(x)) for x in np.asarray(v).ravel()) + ")"
