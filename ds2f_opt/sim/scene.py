"""Scene description for the MuJoCo cable simulations (no MuJoCo import here).

:class:`SceneSpec` describes the wire, its material and where it is clamped; :class:`Load` an
external force (and couple) on one piece; :class:`SettleAids` the numerical aids used to reach
static equilibrium quickly (DESIGN.md section 7: they change the dynamics, not the statics).
:func:`initial_nodes` gives the stress-free-start geometry (the composite's vertex list) and
:func:`scene_xml` the MJCF string.

Two scenes (DESIGN.md section 7, the paper's section "Simulation Experiments"):

``kind="clamped"``
    The authors' simulated scene: a 0.5 m wire whose end pieces 0 and n-1 are clamped with
    their nodes ``x_0`` and ``x_n`` 0.3 m apart horizontally.  The start is a U hanging below
    the clamps (both clamp pieces vertical), default 32 pieces of 15.6 mm.
``kind="dangling"``
    The paper's text scene: the wire is clamped at two interior pieces whose outer nodes are
    0.5 m apart along the wire and 0.3 m apart horizontally, the clamp pieces horizontal; the
    excess wire beyond both clamps hangs free under gravity.

Either scene can be curved at rest (``rest_curvature > 0``): the composite's vertices are then a
random smooth rest shape (:func:`rest_nodes`), compiled with ``flat="false"``, and the wire
starts from the clamp configuration above (docs/method.md section 9).

Default material (documented choice): radius 3 mm, E = 3e7 Pa, G = 1e7 Pa (E/3: an
incompressible polymer jacket, ν = 0.5), density 2000 kg/m³, i.e. EI = 1.9e-3 N·m²,
GJ = 1.3e-3 N·m² and 0.057 kg/m (0.28 N for 0.5 m of wire).  Measured on the clamped 32-piece
scene with one load at mid-span (piece 15), relative to the unloaded equilibrium: the largest
change of a turning angle is 0.040–0.056 rad at 0.3 N and 0.15–0.49 rad at 1.5 N (depending
on the direction), the largest turning angle stays below 0.6 rad (no folding).  Stiffer (E =
5e7) gave only 0.03–0.04 rad at 0.3 N.  A load pushing the U's bottom straight up by more
than about 0.7 N flips the loop up towards the clamps' level (nodes move by 0.18–0.27 m): a
large but valid equilibrium, still without self-contact (non-adjacent nodes stay >= 4 cm
apart; the geoms do not collide, so the wire could not detect one anyway).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import brentq

from ..rod import FloatArray, Material

__all__ = [
    "INTEGRATORS",
    "KINDS",
    "Load",
    "SceneSpec",
    "SettleAids",
    "initial_nodes",
    "piece_body_name",
    "rest_nodes",
    "scene_xml",
]

SceneKind = Literal["clamped", "dangling"]
KINDS: tuple[str, ...] = ("clamped", "dangling")
INTEGRATORS: tuple[str, ...] = ("Euler", "RK4", "implicit", "implicitfast")

#: Weld parameters of the clamps.  MuJoCo's default solimp is soft (the clamp piece turns by
#: 0.03 rad); DESIGN.md section 7's "0.99 0.999 0.001" / "0.002 1" holds it to ~1.5e-3 rad, but
#: the timeconst 0.002 is raised by MuJoCo to 2 * timestep, so the clamp compliance and the
#: equilibrium then depend on the timestep (1.3e-4 m between dt = 2e-3 and 1e-3, measured).
#: The maximal impedance 0.9999 and an explicit timeconst of 0.004 s (= 2 * the default
#: timestep) hold the clamp pieces to ~1e-4 rad / 2e-5 m under 0.5 N loads and make the
#: equilibrium independent of the timestep (<= 2e-3 s) to 1e-12 m and of the armature to 1e-5 m.
CLAMP_SOLIMP = "0.9999 0.9999 0.001"
CLAMP_SOLREF = "0.004 1"
#: Default total length of the dangling scene's wire: the 0.5 m span plus 13 pieces of
#: 15.625 mm (0.203 m) beyond each clamp, 58 pieces in all.
DANGLING_LENGTH = 0.5 + 2 * 13 * 0.015625


def _real(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a real number, got {value!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {v}")
    return v


def _positive(value: Any, name: str, *, allow_zero: bool = False) -> float:
    v = _real(value, name)
    if v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {v}")
    return v


def _vector3(value: ArrayLike, name: str) -> tuple[float, float, float]:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be a 3-vector of reals, got {value!r}") from exc
    if arr.shape != (3,):
        raise ValueError(f"{name} must have shape (3,), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class SceneSpec:
    """A wire clamped in a MuJoCo scene.

    Parameters
    ----------
    kind : {"clamped", "dangling"}
        Scene layout (module docstring).
    n_pieces : int
        Total number of pieces ``n`` of the wire (>= 3; the dangling scene needs >= 7).
    radius : float
        Section radius in m (cylinder geoms; the cable plugin derives I and J from it).
    youngs_modulus, shear_modulus : float
        ``E`` and ``G`` in Pa (the plugin's ``bend`` and ``twist``).
    density : float
        kg/m³ (>= 0).  Cylinder pieces, so every piece weighs ``ρ π r² ℓ g``.
    gravity : (3,) float
        m/s².
    wire_length : float, optional
        Total wire length in m; default 0.5 (clamped) or 0.75 (dangling: 0.125 m beyond
        each clamp).
    clamp_arc : float
        Dangling scene: arc length in m from the outer node of one clamp piece to the outer
        node of the other (the clamp pieces included).  The clamp pieces are the ones nearest
        to a symmetric split; :attr:`clamp_pieces` tells which.
    clamp_distance : float
        Horizontal (x) distance in m between the outer nodes of the two clamp pieces.
    clamp_angle : float, optional
        Angle (rad) of the first clamp piece below the horizontal; default π/2 (clamped:
        both clamp pieces vertical, a U below the clamps) or 0 (dangling: horizontal clamps,
        a sagging span between them).  The start is symmetric about x = 0 and lies in the xz
        plane; the clamps' outer nodes sit at ``(∓clamp_distance/2, 0, height)``.
    height : float
        z of the clamp nodes in m.
    rest_curvature : float
        RMS curvature (1/m) of a random smooth rest shape (:func:`rest_nodes`); 0 (default):
        straight at rest (the plugin's ``flat="true"``).  Curved: the composite's vertices
        are the rest shape, compiled with ``flat="false"``, and the wire is then brought into
        the clamp configuration (:func:`initial_nodes`) and settled.
    rest_seed : int
        Seed of the random rest curvature.
    """

    kind: SceneKind = "clamped"
    n_pieces: int | None = None
    radius: float = 3e-3
    youngs_modulus: float = 3e7
    shear_modulus: float = 1e7
    density: float = 2000.0
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)
    wire_length: float | None = None
    clamp_arc: float = 0.5
    clamp_distance: float = 0.3
    clamp_angle: float | None = None
    height: float = 0.0
    rest_curvature: float = 0.0
    rest_seed: int = 0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {self.kind!r}")
        n_given = (32 if self.kind == "clamped" else 58) if self.n_pieces is None else self.n_pieces
        if isinstance(n_given, bool) or not isinstance(n_given, (int, np.integer)):
            raise ValueError(f"n_pieces must be an int, got {n_given!r}")
        n = int(n_given)
        min_n = 3 if self.kind == "clamped" else 7
        if n < min_n:
            raise ValueError(f"n_pieces must be >= {min_n} for a {self.kind} scene, got {n}")
        object.__setattr__(self, "n_pieces", n)
        set_ = object.__setattr__
        set_(self, "radius", _positive(self.radius, "radius"))
        set_(self, "youngs_modulus", _positive(self.youngs_modulus, "youngs_modulus"))
        set_(self, "shear_modulus", _positive(self.shear_modulus, "shear_modulus"))
        set_(self, "density", _positive(self.density, "density", allow_zero=True))
        set_(self, "gravity", _vector3(self.gravity, "gravity"))
        default_length = 0.5 if self.kind == "clamped" else DANGLING_LENGTH
        length = default_length if self.wire_length is None else self.wire_length
        set_(self, "wire_length", _positive(length, "wire_length"))
        set_(self, "clamp_arc", _positive(self.clamp_arc, "clamp_arc"))
        set_(self, "clamp_distance", _positive(self.clamp_distance, "clamp_distance"))
        angle = (
            (math.pi / 2 if self.kind == "clamped" else 0.0)
            if self.clamp_angle is None
            else (self.clamp_angle)
        )
        set_(self, "clamp_angle", _real(angle, "clamp_angle"))
        if not -math.pi / 2 - 1e-12 <= self.clamp_angle <= math.pi / 2 + 1e-12:
            raise ValueError(f"clamp_angle must be in [-π/2, π/2] rad, got {self.clamp_angle}")
        set_(self, "height", _real(self.height, "height"))
        set_(
            self,
            "rest_curvature",
            _positive(self.rest_curvature, "rest_curvature", allow_zero=True),
        )
        if isinstance(self.rest_seed, bool) or not isinstance(self.rest_seed, (int, np.integer)):
            raise ValueError(f"rest_seed must be an int, got {self.rest_seed!r}")
        set_(self, "rest_seed", int(self.rest_seed))
        if self.radius >= 0.5 * self.piece_length:
            raise ValueError(
                f"radius must be < half the piece length {self.piece_length:.4g} m, "
                f"got {self.radius}"
            )
        span = self.span_length
        if self.clamp_distance >= span:
            raise ValueError(
                f"clamp_distance must be shorter than the clamped span {span:.4g} m, "
                f"got {self.clamp_distance}"
            )
        if self.kind == "dangling":
            a = self.clamp_pieces[0]
            if a < 1 or self.n_pieces - 2 * a < 3:
                raise ValueError(
                    f"clamp_arc {self.clamp_arc} m does not fit the {self.wire_length} m wire with "
                    f"free ends of at least one piece (clamp pieces {self.clamp_pieces})"
                )

    # --- derived geometry ------------------------------------------------------------
    @property
    def n(self) -> int:
        """Number of pieces."""
        return self.n_pieces

    @property
    def piece_length(self) -> float:
        """Length of every piece in m (uniform)."""
        assert self.wire_length is not None
        return self.wire_length / self.n_pieces

    @property
    def clamp_pieces(self) -> tuple[int, ...]:
        """Indices of the clamped pieces, ascending."""
        if self.kind == "clamped":
            return (0, self.n_pieces - 1)
        assert self.wire_length is not None
        a = math.floor((self.wire_length - self.clamp_arc) / (2.0 * self.piece_length) + 0.5)
        return (a, self.n_pieces - 1 - a)

    @property
    def span_length(self) -> float:
        """Arc length in m between the clamps' outer nodes (clamp pieces included)."""
        a, b = self.clamp_pieces
        return (b - a + 1) * self.piece_length

    @property
    def material(self) -> Material:
        """The :class:`ds2f_opt.Material` MuJoCo simulates (round section, cylinder pieces)."""
        return Material.round(
            radius=self.radius,
            youngs_modulus=self.youngs_modulus,
            shear_modulus=self.shear_modulus,
            density=self.density,
        )

    @property
    def curved_rest(self) -> bool:
        """Whether the wire is curved at rest (``rest_curvature > 0``)."""
        return self.rest_curvature > 0.0

    def to_json(self) -> str:
        """The spec as a JSON string (lossless: floats are written with repr precision).

        A straight-rest spec leaves out the rest fields (its JSON is that of the specs
        before they existed)."""
        d = asdict(self)
        if not self.curved_rest:
            del d["rest_curvature"], d["rest_seed"]
        return json.dumps(d, sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> SceneSpec:
        """Inverse of :meth:`to_json`."""
        d = json.loads(text)
        d["gravity"] = tuple(d["gravity"])
        return cls(**d)


@dataclass(frozen=True)
class Load:
    """An external force (and couple) on one piece.

    Parameters
    ----------
    piece : int
        Index of the loaded piece (checked against the scene when it is applied).
    force : (3,) float
        Force in N, world frame.
    fraction : float
        Where the force acts along the piece, ``r`` in [0, 1]: the point is
        ``p = x_i + r e^i`` (the paper's ``a^i = r e^i``), recomputed as the piece moves.
    couple : (3,) float
        External couple in N·m, world frame.
    """

    piece: int
    force: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fraction: float = 0.5
    couple: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if isinstance(self.piece, bool) or not isinstance(self.piece, (int, np.integer)):
            raise ValueError(f"piece must be an int, got {self.piece!r}")
        if int(self.piece) < 0:
            raise ValueError(f"piece must be >= 0, got {self.piece}")
        object.__setattr__(self, "piece", int(self.piece))
        object.__setattr__(self, "force", _vector3(self.force, "force"))
        object.__setattr__(self, "couple", _vector3(self.couple, "couple"))
        r = _real(self.fraction, "fraction")
        if not 0.0 <= r <= 1.0:
            raise ValueError(f"fraction must be in [0, 1], got {r}")
        object.__setattr__(self, "fraction", r)


@dataclass(frozen=True)
class SettleAids:
    """Numerical aids that speed up settling without changing the statics (DESIGN.md §7).

    Parameters
    ----------
    armature : float
        Rotor inertia added to every ball joint, kg·m² (>= 0).
    damping : float
        Viscous damping of every ball joint, N·m·s/rad (>= 0).
    timestep : float
        s (> 0).
    integrator : {"Euler", "RK4", "implicit", "implicitfast"}
    """

    armature: float = 1e-5
    damping: float = 3e-3
    timestep: float = 2e-3
    integrator: str = "implicitfast"

    def __post_init__(self) -> None:
        object.__setattr__(self, "armature", _positive(self.armature, "armature", allow_zero=True))
        object.__setattr__(self, "damping", _positive(self.damping, "damping", allow_zero=True))
        object.__setattr__(self, "timestep", _positive(self.timestep, "timestep"))
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, got {self.integrator!r}")

    def to_json(self) -> str:
        """The aids as a JSON string."""
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str) -> SettleAids:
        """Inverse of :meth:`to_json`."""
        return cls(**json.loads(text))


def _span_tangent_angles(n_span: int, chord: float, length: float, angle: float) -> FloatArray:
    """Tangent angles (rad, in the xz plane, positive up) of ``n_span`` equal pieces.

    ``ψ(u) = -(θ - β) cos(πu) - β cos(3πu)`` at ``u = k/(n-1)``: the first (clamp) piece is at
    exactly ``-θ`` (the clamp angle below horizontal), the last at ``+θ``; ψ is antisymmetric
    about the middle (both ends at the same height, mirror images) and ``β`` is solved so
    that the span's chord is ``chord``.
    """
    u = np.arange(n_span) / (n_span - 1.0)
    ell = length / n_span

    def psi(beta: float) -> FloatArray:
        return -(angle - beta) * np.cos(np.pi * u) - beta * np.cos(3 * np.pi * u)

    def chord_error(beta: float) -> float:
        return float(ell * np.cos(psi(beta)).sum() - chord)

    # Larger |β| bends the span more; bracket the root on the side that shortens the chord.
    lo, hi = -3.0, 3.0
    grid = np.linspace(lo, hi, 601)
    vals = np.array([chord_error(b) for b in grid])
    sign_change = np.nonzero(np.diff(np.sign(vals)) != 0)[0]
    if sign_change.size == 0:
        raise ValueError(
            f"no symmetric start shape with clamp angle {angle:.4g} rad spans a chord of "
            f"{chord} m with {length:.4g} m of wire"
        )
    roots = [brentq(chord_error, grid[k], grid[k + 1], xtol=1e-15, rtol=1e-15) for k in sign_change]
    # The gentlest shape whose middle hangs below the clamps (the stable side under gravity).
    half = n_span // 2
    down = [b for b in roots if np.sin(psi(b)[:half]).sum() < 0.0]
    if not down:
        raise ValueError(f"no start shape hanging below the clamps for clamp angle {angle:.4g} rad")
    beta = min(down, key=abs)
    return psi(beta)


def initial_nodes(spec: SceneSpec) -> FloatArray:
    """Node positions of the start shape (the composite's vertex list), shape (n+1, 3), m.

    Planar (xz plane), symmetric about x = 0; the clamps' outer nodes at
    ``(∓clamp_distance/2, 0, height)``.  In the dangling scene the free ends continue
    straight beyond the clamp pieces.
    """
    a, b = spec.clamp_pieces
    n_span = b - a + 1
    ell = spec.piece_length
    assert spec.clamp_angle is not None
    psi = _span_tangent_angles(n_span, spec.clamp_distance, spec.span_length, spec.clamp_angle)
    steps = ell * np.stack([np.cos(psi), np.zeros_like(psi), np.sin(psi)], axis=1)
    start = np.array([-0.5 * spec.clamp_distance, 0.0, spec.height])
    span = start + np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    before = span[0] - steps[0] * np.arange(a, 0, -1)[:, None]
    after = span[-1] + steps[-1] * np.arange(1, spec.n_pieces - b)[:, None]
    nodes = np.concatenate([before, span, after])
    # Remove the float residue of the symmetric construction (end heights, x symmetry).
    nodes[np.abs(nodes) < 1e-15] = 0.0
    return nodes


#: Fourier modes of each bending component of a random rest curvature (:func:`rest_nodes`).
REST_MODES = 3


def rest_nodes(spec: SceneSpec) -> FloatArray:
    """Nodes of the scene's rest shape, shape (n+1, 3), m (the composite's vertex list).

    Straight at rest: :func:`initial_nodes`.  Curved (``spec.rest_curvature > 0``): a random
    smooth space curve of the spec's pieces with zero rest twist.  The two bending components
    of the curvature along the arc ``s`` are sums of :data:`REST_MODES` Fourier modes,
    ``κ_a(s) = Σ_k (a_k cos(kπs/L) + b_k sin(kπs/L))`` with standard normal coefficients (seed
    ``spec.rest_seed``), scaled so that the RMS of ``|κ|`` over the joints is
    ``spec.rest_curvature``.  Frame ``j`` is frame ``j-1`` turned by
    ``Exp((0, κ_1, κ_2) ℓ)`` (a rotation about a normal: parallel transport, no twist); the
    curve starts at the origin along +x.
    """
    if not spec.curved_rest:
        return initial_nodes(spec)
    n, ell = spec.n_pieces, spec.piece_length
    assert spec.wire_length is not None
    rng = np.random.default_rng(spec.rest_seed)
    s = ell * np.arange(1, n)  # joints
    k = np.arange(1, REST_MODES + 1)[:, None] * math.pi * s[None] / spec.wire_length
    coef = rng.standard_normal((2, 2, REST_MODES))
    kappa = np.stack(
        [coef[a, 0] @ np.cos(k) + coef[a, 1] @ np.sin(k) for a in range(2)], axis=1
    )  # (n-1, 2)
    rms = float(np.sqrt(np.mean(np.sum(kappa**2, axis=1))))
    kappa *= spec.rest_curvature / rms
    frame = np.eye(3)
    x = np.zeros((n + 1, 3))
    x[1] = ell * frame[:, 0]
    for j in range(1, n):
        w = np.array([0.0, kappa[j - 1, 0] * ell, kappa[j - 1, 1] * ell])
        frame = frame @ _rotation(w)
        x[j + 1] = x[j] + ell * frame[:, 0]
    return x


def _rotation(w: FloatArray) -> FloatArray:
    """``Exp(w)`` of one rotation vector (Rodrigues)."""
    angle = float(np.linalg.norm(w))
    if angle == 0.0:
        return np.eye(3)
    k = w / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def piece_body_name(i: int, n: int) -> str:
    """MuJoCo body name of piece ``i`` of an ``n``-piece cable composite."""
    if i == 0:
        return "B_first"
    if i == n - 1:
        return "B_last"
    return f"B_{i}"


def scene_xml(
    spec: SceneSpec, aids: SettleAids | None = None, vertices: ArrayLike | None = None
) -> str:
    """The MJCF model of a scene.

    Parameters
    ----------
    spec : SceneSpec
    aids : SettleAids, optional
        Defaults to ``SettleAids()``.
    vertices : array_like, shape (n+1, 3), optional
        The composite's vertex list; default :func:`rest_nodes` (straight at rest: the start
        shape :func:`initial_nodes`, in whose poses the clamps weld the clamp pieces).  With a
        curved rest shape the vertices are the rest shape (the compiled configuration) and
        the welds' references must be set to the clamp poses after compiling
        (:class:`~ds2f_opt.sim.CableSim` does).

    Returns
    -------
    str
        MJCF: a ``<composite type="cable" initial="free">`` with the
        ``mujoco.elasticity.cable`` plugin (``flat="true"``: straight rest shape;
        ``flat="false"`` with a curved one), cylinder geoms without collisions, and one
        ``<weld>`` per clamp piece to the world.
    """
    aids = SettleAids() if aids is None else aids
    x = rest_nodes(spec) if vertices is None else np.asarray(vertices, dtype=np.float64)
    if x.shape != (spec.n_pieces + 1, 3):
        raise ValueError(f"vertices must have shape ({spec.n_pieces + 1}, 3), got {x.shape}")
    vert = " ".join(repr(float(v)) for v in x.ravel())
    welds = "\n    ".join(
        f'<weld name="clamp{k}" body1="{piece_body_name(i, spec.n_pieces)}" '
        f'solimp="{CLAMP_SOLIMP}" solref="{CLAMP_SOLREF}"/>'
        for k, i in enumerate(spec.clamp_pieces)
    )
    # A massless wire (density 0) still needs inertia to integrate: give the geoms unit
    # density and switch gravity off, so that the weights stay zero.
    massless = spec.density == 0.0
    g = "0 0 0" if massless else " ".join(repr(float(v)) for v in spec.gravity)
    density = 1.0 if massless else spec.density
    centre = [float(v) for v in x.mean(axis=0)]
    extent = float(np.ptp(x, axis=0).max())
    return f"""<mujoco model="ds2f_{spec.kind}_{spec.n_pieces}">
  <compiler autolimits="true"/>
  <extension>
    <plugin plugin="mujoco.elasticity.cable"/>
  </extension>
  <option timestep="{aids.timestep!r}" integrator="{aids.integrator}" gravity="{g}">
    <flag contact="disable"/>
  </option>
  <statistic center="{centre[0]!r} {centre[1]!r} {centre[2]!r}" extent="{extent!r}"/>
  <worldbody>
    <light pos="0 0 1.5" dir="0 0 -1" directional="true"/>
    <composite type="cable" vertex="{vert}" initial="free">
      <plugin plugin="mujoco.elasticity.cable">
        <config key="twist" value="{spec.shear_modulus!r}"/>
        <config key="bend" value="{spec.youngs_modulus!r}"/>
        <config key="vmax" value="0"/>
        <config key="flat" value="{"false" if spec.curved_rest else "true"}"/>
      </plugin>
      <joint kind="main" damping="{aids.damping!r}" armature="{aids.armature!r}"/>
      <geom type="cylinder" size="{spec.radius!r}" density="{density!r}" contype="0"
            conaffinity="0" rgba="0.8 0.3 0.1 1"/>
    </composite>
  </worldbody>
  <equality>
    {welds}
  </equality>
</mujoco>
"""
