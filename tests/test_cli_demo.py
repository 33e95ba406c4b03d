"""``ds2f-opt demo``: the README's first command (clamped wire, one push, estimate, picture)."""

from __future__ import annotations

import io as pyio
import re
from pathlib import Path

import pytest

from ds2f_opt import cli

pytest.importorskip("mujoco")


def test_demo_prints_truth_estimates_and_writes_png(tmp_path: Path) -> None:
    png = tmp_path / "demo.png"
    buf = pyio.StringIO()
    # --noise 0 skips the noisy fit row (the slow part) to keep the default suite fast.
    code = cli.main(["demo", "--out", str(png), "--noise", "0"], stdout=buf)
    out = buf.getvalue()
    assert code == 0, out
    assert "clamped, 32 pieces" in out and "converged" in out
    rows = {
        label: float(m.group(1))
        for label in ("positions only", "with frames")
        if (m := re.search(rf"^{label}.*?\)\s+([0-9.e+-]+)%", out, re.M))
    }
    # Exact shapes: the svd recovers the push to ~1e-8 relative; allow 0.1%.
    assert set(rows) == {"positions only", "with frames"}, out
    assert all(v < 0.1 for v in rows.values()), rows
    assert str(png.resolve()) in out
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
