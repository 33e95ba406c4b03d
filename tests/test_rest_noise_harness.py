"""The scoring and the scene design of experiments/rest_noise.py (issue 14's MuJoCo acceptance
harness) on hand-made cases: no simulation, no estimate."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

EXPERIMENT = Path(__file__).resolve().parents[1] / "experiments" / "rest_noise.py"


@pytest.fixture(scope="module")
def rn():
    spec = importlib.util.spec_from_file_location("rest_noise", EXPERIMENT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["rest_noise"] = module
    spec.loader.exec_module(module)
    return module


def contact(first: int, last: int, force: tuple[float, float, float], clamp: bool = False):
    return SimpleNamespace(first_piece=first, last_piece=last, force=np.array(force), clamp=clamp)


def test_score_contacts_invented_matched_and_split(rn) -> None:
    """True contacts on pieces 8 and 20.  Estimated: a clamp and a 0.01 N section (neither
    counts), a section 2 pieces from 8 (matched, 10% error), a section 6 pieces from both
    (invented), and two sections next to 20 (one matched, the other a false positive but
    not invented)."""
    f8, f20 = (0.3, 0.0, 0.0), (0.0, 0.2, 0.0)
    contacts = [
        contact(0, 0, (5.0, 0.0, 0.0), clamp=True),
        contact(27, 27, (0.01, 0.0, 0.0)),
        contact(10, 10, (0.33, 0.0, 0.0)),
        contact(14, 14, (0.0, 0.0, 0.05)),
        contact(19, 19, (0.0, 0.2, 0.0)),
        contact(21, 22, (0.0, 0.0, 0.1)),
    ]
    s = rn.score_contacts(contacts, [8, 20], [f8, f20])
    assert (s.tp, s.fp, s.fn) == (2, 2, 0)
    assert s.invented == 1 and s.largest_invented == pytest.approx(0.05)
    assert s.found == [True, True]
    assert s.errors == pytest.approx([0.1, 0.0])  # 20 matched to the exact section 19
    assert s.angles == pytest.approx([0.0, 0.0], abs=1e-6)


def test_score_contacts_outside_the_window_is_missed_and_invented(rn) -> None:
    s = rn.score_contacts([contact(11, 12, (0.0, 0.3, 0.0))], [8], [(0.0, 0.3, 0.0)])
    assert (s.tp, s.fp, s.fn, s.invented) == (0, 1, 1, 1)
    assert s.found == [False] and s.errors == []
    none = rn.score_contacts(
        [contact(5, 5, (0.0, 0.5, 0.0)), contact(28, 28, (7.6, 0.0, 0.0))], [], [], n=32
    )
    assert (none.tp, none.fp, none.fn, none.invented) == (0, 2, 0, 2)
    assert none.invented_near_clamp == 1 and none.largest_invented == pytest.approx(7.6)


def test_cases_follow_the_design_and_pair_straight_with_curved(rn) -> None:
    for k, (curved, straight) in {1: ("curved1", "straight1"), 2: ("curved2", "straight2")}.items():
        for i in range(20):
            spec_c, loads_c = rn.case(curved, i)
            spec_s, loads_s = rn.case(straight, i)
            assert loads_c == loads_s and len(loads_c) == k
            assert 1.0 <= spec_c.rest_curvature <= 3.0 and spec_s.rest_curvature == 0.0
            assert spec_c.n_pieces == 32 and spec_c.clamp_pieces == (0, 31)
            pieces = [ld.piece for ld in loads_c]
            assert all(4 <= p <= 27 for p in pieces)
            assert k == 1 or pieces[1] - pieces[0] >= 5
            assert all(0.1 <= np.linalg.norm(ld.force) for ld in loads_c)
    assert rn.case("curved0", 3)[1] == []


def test_noise_on_clamp_nodes_by_default_only(rn) -> None:
    gt = SimpleNamespace(nodes=np.zeros((33, 3)), clamp_pieces=np.array([0, 31]))
    camera = rn.noisy_nodes(gt, 5e-4, np.random.default_rng(0))
    assert np.all(camera != 0.0)
    exact = rn.noisy_nodes(gt, 5e-4, np.random.default_rng(0), exact_clamp_nodes=True)
    assert np.all(exact[[0, 1, 31, 32]] == 0.0) and np.all(exact[2:31] == camera[2:31])
