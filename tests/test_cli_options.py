"""The command line's options: help texts with defaults, the experiment command, simulate's exit.

A CLI error is one line ``ds2f-opt: error: ...`` on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import io as pyio
from pathlib import Path

import pytest

from ds2f_opt import cli
from ds2f_opt.lab import paths


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _one_error_line(capsys: pytest.CaptureFixture[str], code: int, fragment: str) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == cli.EXIT_BAD_INPUT, err
    assert len(lines) == 1 and lines[0].startswith("ds2f-opt: error:"), err
    assert fragment in lines[0], err
    return lines[0]


@pytest.mark.parametrize("command", ["estimate", "simulate", "demo", "experiment", "live"])
def test_every_option_has_help_that_shows_its_default(command: str):
    p = _subparsers()[command]
    formatter = p._get_formatter()
    options = [a for a in p._actions if a.option_strings and a.default is not argparse.SUPPRESS]
    assert options
    for action in options:
        assert action.help, f"{command} {action.option_strings} has no help"
        text = formatter._expand_help(action)
        assert "default" in text, f"{command} {action.option_strings}: {text!r}"
    # the full help renders (every %(default)s expands)
    assert "--help" in p.format_help()


def test_estimate_method_help_names_the_methods_and_default():
    text = _subparsers()["estimate"].format_help()
    start = text.index("--method {", text.index("estimator:"))
    block = " ".join(text[start : text.index("--model", start)].split())
    assert "svd" in block and "fit" in block and "(default: svd)" in block


def test_experiment_lists_the_studies_in_help_and_with_list(capsys: pytest.CaptureFixture[str]):
    assert cli.main(["experiment", "--help"]) == 0
    help_text = capsys.readouterr().out
    for name in ("p1", "p2", "multicontact", "scale"):
        assert f"  {name} " in help_text
    for flag in ("--out", "--update-docs", "--no-figures", "--list"):
        assert flag in help_text
    buf = pyio.StringIO()
    assert cli.main(["experiment", "--list"], stdout=buf) == 0
    listed = [line.split()[0] for line in buf.getvalue().splitlines()]
    assert {"p1", "p2", "multicontact", "scale"} <= set(listed)
    assert "P1:" in buf.getvalue()


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (["experiment"], "NAME or --list"),
        (["experiment", "no-such-study"], "no study config named"),
        (["experiment", "p1", "--update-docs", "--out", "x"], "--out"),
        (["experiment", "p1", "--update-docs", "--quick"], "--quick"),
        (["experiment", "p1", "--workers", "0"], "--workers"),
    ],
)
def test_experiment_usage_errors_are_one_line(
    capsys: pytest.CaptureFixture[str], argv: list[str], fragment: str
):
    _one_error_line(capsys, cli.main(argv), fragment)


def test_update_docs_outside_a_source_checkout_is_a_clear_error(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
):
    monkeypatch.setattr(paths, "source_checkout", lambda: None)
    line = _one_error_line(capsys, cli.main(["experiment", "p1", "--update-docs"]), "checkout")
    assert "--out" in line


def test_default_output_is_results_under_the_current_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    from ds2f_opt.lab.experiment import output_dir

    monkeypatch.chdir(tmp_path)
    assert output_dir("p1", None, update_docs=False, quick=True) == tmp_path / "results" / "p1"
    assert output_dir("p1", Path("x"), update_docs=False, quick=False) == Path("x")
    root = paths.source_checkout()
    assert root is not None  # the tests run from a checkout
    assert output_dir("p1", None, update_docs=True, quick=False) == root / "docs/results/p1"


def test_simulate_that_does_not_settle_exits_1_saying_so(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
):
    pytest.importorskip("mujoco")
    gt = tmp_path / "gt.npz"
    buf = pyio.StringIO()
    code = cli.main(
        ["simulate", "--pieces", "8", "--max-steps", "20", "--out", str(gt)], stdout=buf
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert code == cli.EXIT_NOT_SUCCESSFUL
    assert len(err) == 1 and "did not settle within 20 steps" in err[0], err
    assert "NOT converged" in buf.getvalue()
    assert gt.is_file()  # written, with converged=False
    from ds2f_opt.sim import GroundTruth

    assert not GroundTruth.load(gt).converged
