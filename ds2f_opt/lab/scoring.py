"""The output rows of one evaluation: its detection and error scores, one row per true contact."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..metrics import FrameScore, TrueContact, angle_difference, paper_table_row
from ..results import Estimate
from ..rod import FloatArray
from .design import LoadSpec
from .tables import max_or_nan, mean_or_nan

__all__ = ["contact_rows", "score_row"]


def score_row(
    cols: Mapping[str, Any],
    record: Mapping[str, Any],
    est: Estimate,
    score: FrameScore,
    loads: Sequence[TrueContact],
    sim_info: Mapping[str, Any],
) -> dict[str, Any]:
    """The row of one evaluation (``rows.csv``): detection counts, errors, the paper's columns.

    ``cols`` holds the scenario's and the evaluation's columns, ``record`` the estimate record
    and ``sim_info`` the equilibrium's settling columns; the ``paper_*`` columns are added for
    single-load scenarios.
    """
    errs = [e for e in score.errors if e is not None]
    row = {
        **cols,
        "success": int(record["success"]),
        "status": record["status"],
        "tp": score.contacts.tp,
        "fp": score.contacts.fp,
        "fn": score.contacts.fn,
        "clamp_tp": score.clamps.tp,
        "clamp_fp": score.clamps.fp,
        "clamp_fn": score.clamps.fn,
        "sections": len(record["contacts"]),
        "rel_err_mean": mean_or_nan([e.relative for e in errs]),
        "rel_err_max": max_or_nan([e.relative for e in errs]),
        "angle_deg_mean": mean_or_nan([e.angle_deg for e in errs]),
        "pos_mm_mean": mean_or_nan([1e3 * e.position_m for e in errs]),
        "time_s": record["time_s"],
        **sim_info,
    }
    if len(loads) == 1:
        pr = paper_table_row(est, loads[0].force, loads[0].point)
        row.update(
            {
                "paper_abs_N": pr.absolute_n,
                "paper_angle_rad": pr.angle_rad,
                "paper_rel": pr.relative,
                "paper_angle_deg": pr.angle_deg,
                "paper_pos_mm": pr.position_mm,
            }
        )
    return row


def _tangent_angle(force: FloatArray, tangent: FloatArray) -> float:
    """Angle (deg, 0..90) between a force and the tangent line."""
    a = angle_difference(force, tangent)
    return min(a, 180.0 - a)


def _point_force(prefix: str, point: FloatArray, force: FloatArray) -> dict[str, Any]:
    """Columns ``PREFIX_x, _y, _z`` (the point) and ``PREFIX_fx, _fy, _fz`` (the force)."""
    return {
        **{f"{prefix}_{c}": point[i] for i, c in enumerate("xyz")},
        **{f"{prefix}_f{c}": force[i] for i, c in enumerate("xyz")},
    }


def _matched_columns(err: Any, ec: Any) -> dict[str, Any]:
    """Error and estimated point and force of a matched true contact."""
    return {
        "rel_err": err.relative,
        "abs_err_N": err.absolute,
        "angle_deg": err.angle_deg,
        "pos_mm": 1e3 * err.position_m,
        "pos_pieces": err.position_pieces,
        "along_N": err.along,
        "across_N": err.across,
        "piece_offset": err.piece_offset,
        **_point_force("est", ec.point, ec.force),
    }


def contact_rows(
    cols: Mapping[str, Any],
    est: Estimate,
    score: FrameScore,
    loads: Sequence[TrueContact],
    load_specs: Sequence[LoadSpec],
) -> list[dict[str, Any]]:
    """One row per true contact (``contacts.csv``): the load, and its errors when matched.

    ``cols`` holds the scenario's and the evaluation's columns.
    """
    matched_est = {ti: est.contacts[ei] for ei, ti in score.matches if not est.contacts[ei].clamp}
    out = []
    for ti, (tc, err) in enumerate(zip(loads, score.errors, strict=True)):
        ld = load_specs[ti] if ti < len(load_specs) else None
        crow = {
            **cols,
            "contact": ti,
            "piece": tc.piece,
            "fraction": ld.fraction if ld is not None else math.nan,
            "magnitude": float(np.linalg.norm(tc.force)),
            "tangent_angle_deg": _tangent_angle(tc.force, tc.tangent),
            **_point_force("true", tc.point, tc.force),
            "matched": int(err is not None),
        }
        if err is not None:
            crow.update(_matched_columns(err, matched_est[ti]))
        out.append(crow)
    return out
