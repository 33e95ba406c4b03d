"""A study's report: the markdown tables and figures of a sweep or of the paper's P1/P2.

A report function takes the config, the rows and contact rows and the output directory, writes
its figures (and, for P1/P2, per-step CSV files and ``steps.md``) and returns the markdown of
``tables.md`` and of the timing table.  :func:`update_results_doc` puts a study's tables into
its generated block of ``docs/results.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .tables import (
    HEADERS,
    SCORE_COLUMNS,
    aggregate,
    aggregate_contacts,
    distinct,
    finite,
    format_number,
    markdown_table,
    max_or_nan,
    mean_or_nan,
    write_csv,
)

__all__ = ["REPORTS", "relink", "report_kind", "report_paper", "report_sweep", "update_results_doc"]

Rows = Sequence[Mapping[str, Any]]


def _figure(enabled: bool, fn: Callable[..., Path], *args: Any, **kwargs: Any) -> Path | None:
    """Call a plot function, or skip it (``figures=False``)."""
    return fn(*args, **kwargs) if enabled else None


def _figure_links(figs: Sequence[Path | None]) -> str:
    return "\n".join(f"![{p.stem}]({p.name})" for p in figs if p is not None)


# --- sweeps ----------------------------------------------------------------------------------


def _noise_section(title: str, min_force: float, by_sigma: Rows) -> list[str]:
    """Scores by method, input and noise: one table per input setting."""
    parts = [
        f"### {title}: scores by method, input and noise\n",
        "Detection: one-to-one matching, an estimated section matches a true contact on it or "
        "on a neighbouring piece; clamp sections scored separately; sections below "
        f"{min_force} N ignored. "
        "Force errors over matched contacts only.\n",
    ]
    cols = ["method", "sigma_mm", *SCORE_COLUMNS, "pos_med_pieces", "along_med", "across_med"]
    for setting in distinct(by_sigma, "setting"):
        parts.append(f"\nInput: {setting}.\n")
        sel = [r for r in by_sigma if r["setting"] == setting]
        parts.append(markdown_table(sel, [*cols, "clamp_F1"], HEADERS))
    return parts


#: Breakdowns of a sweep at the lowest noise: column, what it is, extra table columns.
_BREAKDOWNS = (
    ("K", "number of contacts K", ()),
    ("n", "piece count n", ()),
    ("kind", "scene", ("clamp_F1",)),
)


def _tangential_section(title: str, sig0: float, crows: Rows) -> list[str]:
    """Errors of nearly tangential loads (≤ 20° from the tangent) against the others."""
    tang = [
        {
            **r,
            "_load": "≤ 20° from tangent"
            if r["tangent_angle_deg"] <= 20.0
            else "> 20° from tangent",
        }
        for r in crows
    ]
    if len(distinct(tang, "_load")) <= 1:
        return []
    by_t = aggregate_contacts(tang, ["method", "setting", "_load"])
    cols = ["contacts", "R", "rel_med", "angle_med", "along_med", "across_med"]
    return [
        f"\n### {title}: nearly tangential loads (σ = {format_number(sig0)} mm)\n",
        markdown_table(
            by_t, ["method", "setting", "_load", *cols], {**HEADERS, "_load": "load direction"}
        ),
    ]


def _f1_and_error_figures(
    enabled: bool, table: Rows, x: str, name: str, xlabel: str, out: Path
) -> list[Path | None]:
    """``f1_vs_NAME.png`` and ``error_vs_NAME.png``: F1 and the median error against ``x``."""
    from .figures import metric_vs

    return [
        _figure(enabled, metric_vs, table, x, "F1", out / f"f1_vs_{name}.png", xlabel=xlabel),
        _figure(
            enabled,
            metric_vs,
            table,
            x,
            "rel_med",
            out / f"error_vs_{name}.png",
            xlabel=xlabel,
            ylabel="relative L2 force error (median)",
            log=True,
        ),
    ]


def report_sweep(
    cfg: Mapping[str, Any],
    rows: list[dict[str, Any]],
    crows: list[dict[str, Any]],
    out: Path,
    figures: bool = True,
) -> tuple[str, str]:
    """A random design's report: scores by noise, K, n, scene and load direction; figures.

    ``report.focus`` names the methods of the tables by K, n, scene and load direction (all if
    unset; the noise tables have all).
    """
    from .figures import metric_vs

    title = cfg.get("title", cfg["name"])
    focus_labels = cfg.get("report", {}).get("focus")

    def focus(r: Mapping[str, Any]) -> bool:
        return focus_labels is None or r["method"] in focus_labels

    min_force = float(cfg.get("evaluation", {}).get("min_force", 0.0))
    by_sigma = aggregate(rows, crows, ["method", "setting", "sigma_mm"])
    parts = _noise_section(title, min_force, by_sigma)
    figs = []
    if len(distinct(rows, "sigma_mm")) > 1:
        figs += _f1_and_error_figures(
            figures, by_sigma, "sigma_mm", "noise", "node noise σ (mm)", out
        )
    sig0 = min(distinct(rows, "sigma_mm"))
    sel = [r for r in rows if r["sigma_mm"] == sig0 and focus(r)]
    csel = [r for r in crows if r["sigma_mm"] == sig0 and focus(r)]
    for col, what, extra in _BREAKDOWNS:
        if len(distinct(rows, col)) <= 1:
            continue
        table = aggregate(sel, csel, ["method", "setting", col])
        parts.append(f"\n### {title}: scores by {what} (σ = {format_number(sig0)} mm)\n")
        parts.append(
            markdown_table(table, ["method", "setting", col, *SCORE_COLUMNS, *extra], HEADERS)
        )
        if col == "K":
            figs += _f1_and_error_figures(figures, table, "K", "k", "contacts K", out)
    parts += _tangential_section(title, sig0, csel)
    by_n_time = aggregate(rows, crows, ["method", "setting", "n"])
    timing = markdown_table(by_n_time, ["method", "setting", "n", "frames", "time_med_ms"], HEADERS)
    figs.append(
        _figure(
            figures and len(distinct(rows, "n")) > 1,
            metric_vs,
            by_n_time,
            "n",
            "time_med_ms",
            out / "time_vs_n.png",
            xlabel="pieces n",
            ylabel="time per frame (ms, median)",
            log=True,
        )
    )
    return "\n".join(parts) + "\n\n" + _figure_links(figs) + "\n", timing


# --- the paper's P1 and P2 -------------------------------------------------------------------

_PAPER_HEADERS = {
    **HEADERS,
    "detected": "detected",
    "spurious": "spurious/frame",
    "rel_mean": "rel. L2 (mean)",
    "rel_max": "rel. L2 (max)",
    "angle_mean": "angle ° (mean)",
    "angle_max": "angle ° (max)",
    "pos_mean": "pos. mm (mean)",
    "pos_max": "pos. mm (max)",
    "paper_abs": "paper: abs. N",
    "paper_rad": "paper: angle rad",
    "rel_err": "rel. L2",
    "angle_deg": "angle (°)",
    "pos_mm": "position (mm)",
    "magnitude": "|f| (N)",
    "piece": "piece",
    "fraction": "fraction",
}
_SERIES = ("kind", "n", "method", "setting", "sigma_mm")
_SUMMARY_COLUMNS = (
    *_SERIES,
    "frames",
    "detected",
    "spurious",
    "rel_mean",
    "rel_max",
    "angle_mean",
    "angle_max",
    "pos_mean",
    "pos_max",
    "paper_abs",
    "paper_rad",
)
_STEP_COLUMNS = ("step", "piece", "fraction", "magnitude", "rel_err", "angle_deg", "pos_mm")


def _series_key(r: Mapping[str, Any]) -> tuple[Any, ...]:
    return tuple(r[k] for k in _SERIES)


def _mean_max(name: str, values: list[float]) -> dict[str, float]:
    return {f"{name}_mean": mean_or_nan(values), f"{name}_max": max_or_nan(values)}


def _series_summary(key: tuple[Any, ...], sel: Rows, csel: Rows) -> dict[str, Any]:
    """One summary row of a series: detection, spurious sections, error means and maxima."""
    m = [r for r in csel if int(r["matched"])]
    return {
        **dict(zip(_SERIES, key, strict=True)),
        "frames": len(sel),
        "detected": sum(int(r["matched"]) for r in csel) / max(len(csel), 1),
        "spurious": float(np.mean([int(r["fp"]) for r in sel])),
        **_mean_max("rel", finite(r.get("rel_err") for r in m)),
        **_mean_max("angle", finite(r.get("angle_deg") for r in m)),
        **_mean_max("pos", finite(r.get("pos_mm") for r in m)),
        "paper_abs": mean_or_nan(finite(r.get("paper_abs_N") for r in sel)),
        "paper_rad": mean_or_nan(finite(r.get("paper_angle_rad") for r in sel)),
    }


def _step_rows(csel: Rows) -> list[dict[str, Any]]:
    """The per-step errors of a series (NaN where the load was not detected)."""
    return [{k: r.get(k, math.nan) for k in _STEP_COLUMNS} for r in csel]


def _paper_intro(title: str) -> str:
    return (
        f"### {title}\n\n"
        "Errors of the matched estimated contact (one-to-one, on the loaded piece or a "
        "neighbour): relative L2 force error, angle difference (°), position difference (mm). "
        "The last two columns follow the paper's table as its authors computed it: largest "
        "estimated force against the actual one, absolute error in N and angle in radians. "
        "Per-step errors: [steps.md](steps.md).\n"
    )


def report_paper(
    cfg: Mapping[str, Any],
    rows: list[dict[str, Any]],
    crows: list[dict[str, Any]],
    out: Path,
    figures: bool = True,
) -> tuple[str, str]:
    """P1/P2: a summary table per series, per-step tables and one paper-style plot per series.

    A series is one (scene kind, n, method, setting, σ); its steps are the frames.
    """
    from .figures import paper_p1, paper_p2

    design = cfg["scenes"]["design"]
    title = cfg.get("title", cfg["name"])
    plot = paper_p1 if design == "p1" else paper_p2
    keys = sorted({_series_key(r) for r in rows}, key=lambda k: tuple(map(str, k)))
    summary, figs, steps_md = [], [], []
    for key in keys:
        kind, n, method, setting, sigma = key
        sel = [r for r in rows if _series_key(r) == key]
        csel = sorted((r for r in crows if _series_key(r) == key), key=lambda r: r["step"])
        summary.append(_series_summary(key, sel, csel))
        tag = f"{kind}_n{n}_{method}_{setting.replace('/', '-')}_s{format_number(sigma)}"
        tag = tag.replace(".", "p")
        sigma_text = format_number(sigma)
        label = f"{design.upper()} ({kind}, {n} pieces): {method}, {setting}, σ = {sigma_text} mm"
        figs.append(_figure(figures, plot, csel, out / f"{design}_{tag}.png", title=label))
        per = _step_rows(csel)
        write_csv(out / f"{design}_{tag}.csv", per)
        steps_md.append(f"\n#### {label}\n")
        steps_md.append(markdown_table(per, _STEP_COLUMNS, _PAPER_HEADERS))
    (out / "steps.md").write_text(
        f"### {title}: errors per step (– = not detected)\n" + "\n".join(steps_md) + "\n"
    )
    tables = _paper_intro(title) + "\n" + markdown_table(summary, _SUMMARY_COLUMNS, _PAPER_HEADERS)
    timing_rows = aggregate(rows, crows, ["kind", "method", "setting", "sigma_mm"])
    timing = markdown_table(
        timing_rows, ["kind", "method", "setting", "sigma_mm", "frames", "time_med_ms"], HEADERS
    )
    return tables + "\n\n" + _figure_links(figs) + "\n", timing


Report = Callable[
    [Mapping[str, Any], list[dict[str, Any]], list[dict[str, Any]], Path, bool], tuple[str, str]
]
#: Report functions by ``report.kind``.
REPORTS: dict[str, Report] = {"sweep": report_sweep, "p1": report_paper, "p2": report_paper}


def report_kind(cfg: Mapping[str, Any]) -> str:
    """``report.kind``; default ``"sweep"`` for the random design, else the design's name."""
    design = cfg["scenes"].get("design", "random")
    return str(cfg.get("report", {}).get("kind", "sweep" if design == "random" else design))


# --- docs/results.md -------------------------------------------------------------------------


def update_results_doc(name: str, body: str, doc: Path) -> None:
    """Replace the generated block of study ``name`` in ``docs/results.md`` (or append it)."""
    begin, end = f"<!-- BEGIN GENERATED {name} -->", f"<!-- END GENERATED {name} -->"
    text = doc.read_text() if doc.is_file() else "# Results\n"
    block = f"{begin}\n{body.strip()}\n{end}"
    if begin in text and end in text:
        pre, rest = text.split(begin, 1)
        _, post = rest.split(end, 1)
        text = pre + block + post
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    doc.write_text(text)


def relink(md: str, rel: str) -> str:
    """Point the figure links of a study's tables.md at ``rel/`` (for docs/results.md)."""
    return md.replace("](", f"]({rel}/")
