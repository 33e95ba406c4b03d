"""Aggregated scores of a study's rows, and the CSV and markdown tables they are written as."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..metrics import DetectionCounts

__all__ = [
    "HEADERS",
    "SCORE_COLUMNS",
    "aggregate",
    "aggregate_contacts",
    "distinct",
    "finite",
    "format_number",
    "markdown_table",
    "max_or_nan",
    "mean_or_nan",
    "median_or_nan",
    "write_csv",
]


def finite(xs: Iterable[Any]) -> list[float]:
    """The finite numbers among ``xs`` (empty strings and None skipped)."""
    out = []
    for x in xs:
        if x is None or x == "":
            continue
        v = float(x)
        if math.isfinite(v):
            out.append(v)
    return out


def mean_or_nan(xs: Sequence[float]) -> float:
    """Mean, NaN for no values."""
    return float(np.mean(xs)) if len(xs) else math.nan


def max_or_nan(xs: Sequence[float]) -> float:
    """Maximum, NaN for no values."""
    return float(np.max(xs)) if len(xs) else math.nan


def median_or_nan(xs: Sequence[float]) -> float:
    """Median, NaN for no values."""
    return float(np.median(xs)) if len(xs) else math.nan


def _percentile(xs: Sequence[float], q: float) -> float:
    return float(np.percentile(xs, q)) if len(xs) else math.nan


def _sort_key(values: Sequence[Any]) -> tuple[tuple[str, Any], ...]:
    """Sort mixed-type group values: by type name, then value."""
    return tuple((str(type(x)), x) for x in values)


def distinct(rows: Sequence[Mapping[str, Any]], key: str) -> list[Any]:
    """The distinct values of column ``key``, sorted."""
    return sorted({r.get(key) for r in rows}, key=lambda x: (str(type(x)), x))


def _groups(
    rows: Iterable[Mapping[str, Any]], by: Sequence[str]
) -> dict[tuple[Any, ...], list[Mapping[str, Any]]]:
    out: dict[tuple[Any, ...], list[Mapping[str, Any]]] = {}
    for r in rows:
        out.setdefault(tuple(r.get(k) for k in by), []).append(r)
    return out


def _error_columns(matched: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    """Force errors of matched contacts: medians (and the 90th percentile of the relative)."""
    rel = finite(r.get("rel_err") for r in matched)
    return {
        "rel_med": median_or_nan(rel),
        "rel_p90": _percentile(rel, 90),
        "angle_med": median_or_nan(finite(r.get("angle_deg") for r in matched)),
        "pos_med_mm": median_or_nan(finite(r.get("pos_mm") for r in matched)),
    }


def _tangent_columns(matched: Sequence[Mapping[str, Any]]) -> dict[str, float]:
    return {
        "along_med": median_or_nan(finite(r.get("along_N") for r in matched)),
        "across_med": median_or_nan(finite(r.get("across_N") for r in matched)),
    }


def aggregate(
    rows: Sequence[Mapping[str, Any]],
    contact_rows: Sequence[Mapping[str, Any]],
    by: Sequence[str],
) -> list[dict[str, Any]]:
    """Scores per group of rows: micro-averaged detection, force errors of matched contacts.

    Parameters
    ----------
    rows, contact_rows : sequences of dict
        From :func:`ds2f_opt.lab.runner.evaluate_scenario`.
    by : sequence of str
        Grouping columns (e.g. ``["method", "setting", "sigma_mm"]``).

    Returns
    -------
    list of dict
        One per group, sorted by the group values: ``frames``, ``P``, ``R``, ``F1`` (external
        contacts), ``clamp_F1``, ``success`` (fraction), ``rel_med``/``rel_p90`` (relative L2
        force error of matched contacts), ``angle_med`` (deg), ``pos_med_mm``,
        ``pos_med_pieces``, ``along_med``/``across_med`` (N), ``time_med_ms``.
    """
    groups = _groups(rows, by)
    cgroups = _groups(contact_rows, by)
    out = []
    for key in sorted(groups, key=_sort_key):
        g = groups[key]
        c = DetectionCounts()
        cc = DetectionCounts()
        for r in g:
            c = c + DetectionCounts(int(r["tp"]), int(r["fp"]), int(r["fn"]))
            cc = cc + DetectionCounts(int(r["clamp_tp"]), int(r["clamp_fp"]), int(r["clamp_fn"]))
        m = [r for r in cgroups.get(key, []) if int(r["matched"])]
        out.append(
            {
                **dict(zip(by, key, strict=True)),
                "frames": len(g),
                "contacts": c.tp + c.fn,
                "P": c.precision,
                "R": c.recall,
                "F1": c.f1,
                "clamp_F1": cc.f1,
                "success": float(np.mean([int(r["success"]) for r in g])),
                **_error_columns(m),
                "pos_med_pieces": median_or_nan(finite(r.get("pos_pieces") for r in m)),
                **_tangent_columns(m),
                "time_med_ms": 1e3 * median_or_nan(finite(r.get("time_s") for r in g)),
            }
        )
    return out


def aggregate_contacts(
    contact_rows: Sequence[Mapping[str, Any]], by: Sequence[str]
) -> list[dict[str, Any]]:
    """Per group of true contacts: count, recall ``R`` (matched fraction) and force errors."""
    groups = _groups(contact_rows, by)
    out = []
    for key in sorted(groups, key=_sort_key):
        g = groups[key]
        m = [r for r in g if int(r["matched"])]
        out.append(
            {
                **dict(zip(by, key, strict=True)),
                "contacts": len(g),
                "R": len(m) / len(g),
                **_error_columns(m),
                **_tangent_columns(m),
            }
        )
    return out


def format_number(v: Any) -> str:
    """A table cell: numbers to 3 significant digits, NaN as ``–``."""
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "–"
        if v == 0:
            return "0"
        if abs(v) >= 100:
            return f"{v:.0f}"
        if abs(v) >= 1:
            return f"{v:.3g}"
        return f"{v:.3f}" if abs(v) >= 0.01 else f"{v:.2g}"
    return str(v)


def markdown_table(
    rows: Sequence[Mapping[str, Any]],
    columns: Sequence[str],
    headers: Mapping[str, str] | None = None,
) -> str:
    """A GitHub markdown table of ``columns`` of ``rows`` (numbers to 3 significant digits)."""
    headers = headers or {}
    head = "| " + " | ".join(headers.get(c, c) for c in columns) + " |"
    sep = "|" + "|".join("---" for _ in columns) + "|"
    body = ["| " + " | ".join(format_number(r.get(c, "")) for c in columns) + " |" for r in rows]
    return "\n".join([head, sep, *body])


def _csv_value(v: Any) -> Any:
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    if isinstance(v, np.generic):
        return _csv_value(v.item())
    return v


def write_csv(path: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Write dict rows to CSV (union of keys, in first-seen order; floats with repr)."""
    cols: list[str] = []
    for r in rows:
        for k in r:
            if k not in cols:
                cols.append(k)
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: _csv_value(r.get(k, "")) for k in cols})


#: Column headers of the markdown tables.
HEADERS = {
    "method": "method",
    "setting": "input",
    "sigma_mm": "σ (mm)",
    "frames": "frames",
    "contacts": "contacts",
    "P": "precision",
    "R": "recall",
    "F1": "F1",
    "clamp_F1": "clamp F1",
    "success": "success",
    "rel_med": "rel. L2 err (median)",
    "rel_p90": "rel. L2 err (p90)",
    "angle_med": "angle (°, median)",
    "pos_med_mm": "position (mm, median)",
    "pos_med_pieces": "position (pieces, median)",
    "along_med": "err ∥ tangent (N)",
    "across_med": "err ⊥ tangent (N)",
    "time_med_ms": "time/frame (ms, median)",
    "K": "K",
    "n": "n",
    "kind": "scene",
    "step": "step",
}

#: The score columns of most tables.
SCORE_COLUMNS = (
    "frames",
    "contacts",
    "P",
    "R",
    "F1",
    "rel_med",
    "rel_p90",
    "angle_med",
    "pos_med_mm",
)
