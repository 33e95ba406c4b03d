"""Study configs: packaged studies, [quick] overrides, errors for bad and unknown keys."""

from __future__ import annotations

import pytest

from ds2f_opt.lab.config import find_config, load_config


def test_every_study_config_loads_full_and_quick():
    for name in ("multicontact", "p1", "p2", "scale"):
        full = load_config(name)
        quick = load_config(name, quick=True)
        assert full["name"] == name
        assert isinstance(full["seed"], int)
        assert quick["_quick"] and not full["_quick"]
        # the quick overrides shrink the study but keep the seed and the wire
        assert quick["seed"] == full["seed"]
        assert quick["scenes"]["scene"] == full["scenes"]["scene"]


def test_quick_methods_are_a_subset_by_label():
    full = load_config("multicontact")
    quick = load_config("multicontact", quick=True)
    labels = [m["label"] for m in quick["methods"]]
    assert set(labels) <= {m["label"] for m in full["methods"]}
    assert labels == ["svd", "convex-group"]


def test_find_config_errors_name_the_known_studies(tmp_path):
    with pytest.raises(ValueError, match="multicontact"):
        find_config("no-such-study")
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[[methods]]\nlabel = "svd"\n')
    with pytest.raises(ValueError, match="seed"):
        load_config(bad)
    bad.write_text('seed = 1\n[scenes]\ndesign = "spiral"\n[[methods]]\nlabel = "svd"\n')
    with pytest.raises(ValueError, match="design"):
        load_config(bad)
    bad.write_text('seed = 1\n[[methods]]\nlabel = "a"\n[[methods]]\nlabel = "a"\n')
    with pytest.raises(ValueError, match="distinct"):
        load_config(bad)


_METHODS = '[[methods]]\nlabel = "svd"\n'
_P1 = 'seed = 1\n[scenes]\ndesign = "p1"\n'


@pytest.mark.parametrize(
    ("text", "key", "allowed"),
    [
        ("colour = 1\n" + _P1, "colour", "seed"),
        (_P1 + "repeats = 3\n", "repeats", "steps"),  # a random-design key in P1
        (_P1 + "[scenes.scene]\nradius = 2e-3\nradios = 1\n", "radios", "youngs_modulus"),
        (_P1 + "[evaluation]\nnoise = [0.0]\n", "noise", "noise_mm"),
        (_P1 + "[report]\nfocuss = []\n", "focuss", "focus"),
        (_P1 + "[quick]\nseeds = 2\n", "seeds", "evaluation"),
        (_P1 + "[quick.scenes]\nstep = 2\n", "step", "steps"),
        (_P1 + '[[methods]]\nlabel = "b"\noption = {}\n', "option", "options"),
    ],
)
def test_unknown_keys_anywhere_name_the_key_and_the_allowed_ones(tmp_path, text, key, allowed):
    # every table of a config is checked, the [quick] overrides too (also for a full run)
    path = tmp_path / "study.toml"
    path.write_text(text + _METHODS)
    with pytest.raises(ValueError, match=rf"unknown keys \['{key}'\]; allowed keys .*'{allowed}'"):
        load_config(path)
    path.write_text(_P1 + _METHODS)
    load_config(path)  # the same config without the unknown key loads


def test_packaged_studies_are_listed_with_titles():
    from ds2f_opt.lab.config import studies

    known = studies()
    assert {"p1", "p2", "multicontact", "scale"} <= set(known)
    assert known["p1"].startswith("P1")
    assert find_config("p1").name == "p1.toml" and find_config("p1").is_file()
