"""Aggregation of a study's rows."""

from __future__ import annotations

import math

import pytest

from ds2f_opt.lab.tables import aggregate


def test_aggregate_micro_averages_and_errors_of_matched_contacts():
    def row(method, tp, fp, fn, t):
        return {
            "method": method,
            "tp": tp,
            "fp": fp,
            "fn": fn,
            "clamp_tp": 2,
            "clamp_fp": 0,
            "clamp_fn": 0,
            "success": 1,
            "time_s": t,
        }

    rows = [row("a", 1, 0, 1, 0.001), row("a", 2, 2, 0, 0.003), row("b", 0, 0, 1, 0.002)]
    crows = [
        {"method": "a", "matched": 1, "rel_err": 0.1, "angle_deg": 1.0, "pos_mm": 2.0},
        {"method": "a", "matched": 1, "rel_err": 0.3, "angle_deg": 3.0, "pos_mm": 4.0},
        {"method": "a", "matched": 0},
        {"method": "b", "matched": 0},
    ]
    out = {r["method"]: r for r in aggregate(rows, crows, ["method"])}
    a = out["a"]
    assert (a["frames"], a["contacts"]) == (2, 4)
    assert a["P"] == pytest.approx(3 / 5)
    assert a["R"] == pytest.approx(3 / 4)
    assert a["F1"] == pytest.approx(2 * 0.6 * 0.75 / 1.35)
    assert a["rel_med"] == pytest.approx(0.2)
    assert a["angle_med"] == pytest.approx(2.0)
    assert a["time_med_ms"] == pytest.approx(2.0)
    assert a["clamp_F1"] == 1.0
    b = out["b"]
    assert b["R"] == 0.0 and b["F1"] == 0.0 and math.isnan(b["rel_med"])
