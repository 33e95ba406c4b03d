"""What a study evaluates: labelled estimator configurations and the settings they run in."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .config import METHOD_KEYS, check_keys

if TYPE_CHECKING:  # pragma: no cover
    from .design import Scenario

__all__ = ["EvalSpec", "MethodSpec", "build_evals"]


@dataclass(frozen=True)
class MethodSpec:
    """A labelled estimator configuration (``ds2f_opt.estimate(method=..., **options)``).

    Attributes
    ----------
    label, method : str
    options : str
        Keyword arguments of the method as canonical JSON (hashable, exact).
    smooth : str or None
        Smooth the observed nodes first with :func:`ds2f_opt.io.smooth` (``"bending"``,
        ``"energy"``), keeping the clamp pieces' nodes; ``smooth_options`` as JSON.
    inputs, twist, noise_mm : tuple or None
        Restrict the settings the method is run in (``None``: all of the study's).
    only : str
        Restrict the scenes, as JSON ``{column: [values]}`` over the scenario columns
        (``kind``, ``n``, ``K``, ...), e.g. ``only = { n = [32], K = [1, 2, 3] }``.
    pass_noise : bool
        Pass the true σ as ``noise=`` (to the smoother and the method) when σ > 0.
    """

    label: str
    method: str
    options: str = "{}"
    smooth: str | None = None
    smooth_options: str = "{}"
    inputs: tuple[str, ...] | None = None
    twist: tuple[str, ...] | None = None
    noise_mm: tuple[float, ...] | None = None
    only: str = "{}"
    pass_noise: bool = True

    @classmethod
    def from_config(cls, m: Mapping[str, Any]) -> MethodSpec:
        """The spec of a ``[[methods]]`` table (``ValueError`` for an unknown key)."""
        check_keys(m, METHOD_KEYS, f"[[methods]] {m.get('label')!r}")

        def opt(key: str, conv: Callable[[Any], Any]) -> Any:
            return None if key not in m else tuple(conv(x) for x in m[key])

        return cls(
            label=str(m["label"]),
            method=str(m.get("method", m["label"])),
            options=json.dumps(dict(m.get("options", {})), sort_keys=True),
            smooth=None if m.get("smooth") in (None, "none") else str(m["smooth"]),
            smooth_options=json.dumps(dict(m.get("smooth_options", {})), sort_keys=True),
            inputs=opt("inputs", str),
            twist=opt("twist", str),
            noise_mm=opt("noise_mm", float),
            only=json.dumps(
                {str(k): list(v) for k, v in dict(m.get("only", {})).items()}, sort_keys=True
            ),
            pass_noise=bool(m.get("pass_noise", True)),
        )

    def applies_to(self, scenario: Scenario) -> bool:
        """Whether the method runs on a scenario (its ``only`` restriction)."""
        cols = {"kind": scenario.kind, "n": scenario.n_pieces, **dict(scenario.tags)}
        for key, values in json.loads(self.only).items():
            if key not in cols:
                raise ValueError(
                    f"{self.label!r}: 'only' names {key!r}, not a scenario column {sorted(cols)}"
                )
            if cols[key] not in values:
                return False
        return True

    @property
    def kwargs(self) -> dict[str, Any]:
        """The method options as keyword arguments."""
        out: dict[str, Any] = json.loads(self.options)
        return out

    def validate(self) -> None:
        """Raise ``ValueError`` for an unknown method, option or smoother (before a study runs)."""
        from .. import registry

        if self.method not in registry.names():
            raise ValueError(
                f"method {self.method!r} of {self.label!r} is not one of {list(registry.names())}"
            )
        try:
            method = registry.get(self.method)
            # ``model`` is estimate()'s own keyword (the elastic model), not a method option.
            method.parse_options({k: v for k, v in self.kwargs.items() if k != "model"})
        except (TypeError, ValueError) as exc:
            raise ValueError(f"[[methods]] {self.label!r}: {exc}") from None
        if self.smooth not in (None, "bending", "energy"):
            raise ValueError(
                f"{self.label!r}: smooth must be 'bending' or 'energy', got {self.smooth!r}"
            )


@dataclass(frozen=True)
class EvalSpec:
    """One evaluation of a scenario: noise, input mode, twist mode and method.

    Attributes
    ----------
    noise_mm : float
        Node noise σ (mm), added to every node except those of clamp pieces.
    input : {"frames", "positions"}
        The simulator's frames (twist known) or positions only.
    twist : {"given", "solve", "zero"}
        ``"given"`` with frames.
    method : MethodSpec
    """

    noise_mm: float
    input: str
    twist: str
    method: MethodSpec

    @property
    def setting(self) -> str:
        """``"frames"``, ``"positions/solve"`` or ``"positions/zero"``."""
        return "frames" if self.input == "frames" else f"positions/{self.twist}"

    def key(self) -> str:
        """Hash of everything that determines the estimate of a given scenario."""
        blob = json.dumps(
            {
                "noise_mm": self.noise_mm,
                "input": self.input,
                "twist": self.twist,
                "method": self.method.method,
                "options": self.method.kwargs,
                "smooth": self.method.smooth,
                "smooth_options": json.loads(self.method.smooth_options),
                "pass_noise": self.method.pass_noise,
            },
            sort_keys=True,
            default=str,
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:24]


def _runs_in(m: MethodSpec, sigma: float, inp: str, tw: str) -> bool:
    """Whether method ``m`` runs at noise ``sigma`` with input ``inp`` and twist mode ``tw``."""
    if m.inputs is not None and inp not in m.inputs:
        return False
    if m.twist is not None and tw != "given" and tw not in m.twist:
        return False
    return m.noise_mm is None or float(sigma) in m.noise_mm


def build_evals(cfg: Mapping[str, Any]) -> list[EvalSpec]:
    """Every (noise, input, twist, method) evaluation of the config, in a fixed order."""
    ev = cfg.get("evaluation", {})
    methods = [MethodSpec.from_config(m) for m in cfg["methods"]]
    out = []
    for sigma in ev.get("noise_mm", [0.0]):
        for inp in ev.get("inputs", ["frames"]):
            twists = ["given"] if inp == "frames" else list(ev.get("twist", ["solve"]))
            for tw in twists:
                out += [
                    EvalSpec(float(sigma), inp, tw, m)
                    for m in methods
                    if _runs_in(m, sigma, inp, tw)
                ]
    return out
