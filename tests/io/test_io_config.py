"""The one strict config loader and `--set` overrides, on the project's real nested configs."""

from __future__ import annotations

import json

import pytest

from cgisnet.io.config import (
    apply_override,
    config_from_dict,
    config_to_dict,
    field_docs,
    field_help,
    parse_value,
    resolve_config,
)
from cgisnet.io.errors import ConfigError
from cgisnet.methods.cgisnet.presets import PRESETS, PlaceConfig
from cgisnet.methods.cgisnet.stage1_presets import PRESETS as SEG_PRESETS
from cgisnet.methods.cgisnet.stage1_presets import SegmentationConfig


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_place_preset_round_trips_through_json(name):
    cfg = PRESETS[name]
    data = json.loads(json.dumps(config_to_dict(cfg)))
    assert config_from_dict(PlaceConfig, data) == cfg


@pytest.mark.parametrize("name", sorted(SEG_PRESETS))
def test_every_segmentation_preset_round_trips(name):
    cfg = SEG_PRESETS[name]
    assert config_from_dict(SegmentationConfig, config_to_dict(cfg)) == cfg


def test_set_overrides_nested_fields_with_json_values():
    cfg = resolve_config(
        PlaceConfig,
        PRESETS["demo"],
        sets=["optimiser.lr=3e-4", "head.levels=[2, 3, 4]", "loop.num_threads=1",
              "input.max_points=null", "tuples.other_negative=official", "name=my run"],
    )  # fmt: skip
    assert cfg.optimiser.lr == 3e-4 and cfg.head.levels == (2, 3, 4)
    assert cfg.loop.num_threads == 1 and cfg.input.max_points is None
    assert cfg.tuples.other_negative == "official" and cfg.name == "my run"
    assert cfg.loop.epochs == PRESETS["demo"].loop.epochs  # the rest is the preset's
    assert isinstance(resolve_config(PlaceConfig, cfg, sets=["optimiser.lr=1"]).optimiser.lr, float)


@pytest.mark.parametrize(
    "assignment, message",
    [
        ("optimiser.learning_rate=1", "optimiser has no field 'learning_rate'"),
        ("bogus=1", "the config has no field 'bogus'"),
        ("optimiser=1", "optimiser"),  # a section is not a value
        ("loss.kind=quadruplet", "loss.kind"),
        ("loop.epochs=-1", "epochs"),
        ("name", "expected KEY=VALUE"),
        ("name.x=1", "name is not a section"),
        ("optimiser.lr=fast", "optimiser.lr"),
    ],
)
def test_bad_overrides_are_clear_errors(assignment, message):
    with pytest.raises(ConfigError, match=message):
        resolve_config(PlaceConfig, PRESETS["demo"], sets=[assignment])


def test_unknown_keys_in_a_file_name_their_path(tmp_path):
    data = config_to_dict(PRESETS["default"])
    data["cache"]["directory"] = "x"
    path = tmp_path / "c.json"
    path.write_text(json.dumps({"config": data, "stage": "place"}))
    with pytest.raises(ConfigError, match=r"c.json: unknown key cache.'directory'"):
        resolve_config(PlaceConfig, PRESETS["default"], path)
    partial = tmp_path / "p.json"
    partial.write_text(json.dumps({"optimiser": {"lr": 0.5}}))  # merged key by key
    cfg = resolve_config(PlaceConfig, PRESETS["demo"], partial)
    assert cfg.optimiser.lr == 0.5 and cfg.optimiser.lr_decay == PRESETS["demo"].optimiser.lr_decay


def test_cross_field_rules_are_checked():
    with pytest.raises(ConfigError, match="cannot cache"):
        resolve_config(PlaceConfig, PRESETS["no_semantics"], sets=["cache.enabled=true"])


def test_parse_value_and_field_docs():
    assert parse_value("1e-3") == 1e-3 and parse_value("true") is True
    assert parse_value("None") is None and parse_value("abc") == "abc"
    assert parse_value("[1, 2]") == [1, 2]
    assert "Adam learning rate" in field_docs(type(PRESETS["demo"].optimiser))["lr"]
    listing = field_help(PlaceConfig)
    assert "tuples.rescan_negatives (int, default 0)" in listing
    assert "loop.num_threads" in listing and "cache.dtype" in listing
    data = apply_override(PlaceConfig, config_to_dict(PlaceConfig()), "loop.seed=4")
    assert data["loop"]["seed"] == 4


def test_field_help_shows_the_parents_defaults_and_the_presets_values():
    from cgisnet.methods.pointnetvlad.presets import PRESETS as PNV_PRESETS
    from cgisnet.methods.pointnetvlad.presets import PointNetVLADTrainConfig

    plain = field_help(PointNetVLADTrainConfig)
    # a nested section's default is its parent's default_factory value, not its class's own
    assert "loop.epochs (int, default 20)" in plain
    assert "training.tuples.num_negatives (int, default 18)" in plain
    listing = field_help(PointNetVLADTrainConfig, preset=("demo", PNV_PRESETS["demo"]))
    assert "model.num_points (int, default 4096, preset demo: 256)" in listing
    assert "loop.epochs (int, default 20, preset demo: 3)" in listing
    assert "model.gating (bool, default true)" in listing  # equal to the default: not repeated
