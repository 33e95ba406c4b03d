"""The generated blocks of docs/results.md."""

from __future__ import annotations

from pathlib import Path

from ds2f_opt.lab.reports import update_results_doc


def test_results_doc_block_is_replaced_not_duplicated(tmp_path: Path):
    doc = tmp_path / "results.md"
    doc.write_text("# Results\n\nReading text.\n")
    update_results_doc("p1", "table one", doc)
    update_results_doc("p2", "table two", doc)
    update_results_doc("p1", "table one, rerun", doc)
    text = doc.read_text()
    assert text.count("BEGIN GENERATED p1") == 1
    assert "table one, rerun" in text and "table one\n" not in text
    assert "table two" in text and text.startswith("# Results\n\nReading text.")
