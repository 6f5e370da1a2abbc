import dataclasses

import pytest

from assist import VARIANTS, AssistConfig


def test_defaults_resolve_from_paper_variant():
    cfg = AssistConfig()
    assert cfg.variant == "paper"
    assert cfg.max_confidence == 1.0 and cfg.normal_only is False and cfg.spacing_m == 0.0
    assert cfg.components == 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        cfg.window = 10


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_every_variant_fills_every_preset(name):
    cfg = AssistConfig(variant=name)
    for key, value in VARIANTS[name].items():
        assert getattr(cfg, key) == value


def test_explicit_keys_win_over_the_variant():
    cfg = AssistConfig(variant="remedies", max_confidence=0.8, components=2)
    assert cfg.max_confidence == 0.8 and cfg.components == 2
    assert cfg.normal_only is True  # still from the variant


def test_replace_variant_reapplies_presets():
    cfg = AssistConfig().replace(variant="capped")
    assert cfg.max_confidence == VARIANTS["capped"]["max_confidence"] < 1.0
    assert cfg.replace(window=40).max_confidence == cfg.max_confidence


def test_from_dict_round_trip_and_int_to_float():
    cfg = AssistConfig.from_dict({"kernel": "rbf", "gamma": 2, "window": 60, "components": "auto",
                                  "confidence": "c3", "variant": "normal"})
    assert cfg.gamma == 2.0 and isinstance(cfg.gamma, float)
    assert cfg.normal_only is True and cfg.components == "auto"
    assert AssistConfig.from_dict(cfg.to_dict()) == cfg


@pytest.mark.parametrize("table, key", [
    ({"windw": 10}, "windw"),
    ({"kernel": "linear"}, "kernel"),
    ({"window": 2}, "window"),
    ({"window": 10.5}, "window"),
    ({"components": 0}, "components"),
    ({"components": "many"}, "components"),
    ({"components": 50, "window": 50}, "components"),
    ({"gamma": 0}, "gamma"),
    ({"gamma": float("nan")}, "gamma"),
    ({"confidence": "c2"}, "confidence"),
    ({"fixed_confidence": 1.5}, "fixed_confidence"),
    ({"max_confidence": -0.1}, "max_confidence"),
    ({"normal_only": 1}, "normal_only"),
    ({"spacing_m": -1}, "spacing_m"),
    ({"variant": "magic"}, "variant"),
    ({"route": "explicit", "kernel": "rbf"}, "route"),
    ({"degree": True}, "degree"),
])
def test_from_dict_names_the_bad_key(table, key):
    with pytest.raises(ValueError, match=key):
        AssistConfig.from_dict(table)


def test_from_dict_rejects_non_tables():
    with pytest.raises(ValueError, match="assistance"):
        AssistConfig.from_dict([("window", 3)])
