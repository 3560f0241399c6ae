"""ScanNet's split structure in the synthetic world (one scan per val / test room by default,
rescans in train), the option that puts rescans into val / test, the config's checks, and the
per-scan variation (deterministic, off in `PLAIN_WORLD`)."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import pytest

from cgisnet.scannet import read_split
from cgisnet.synth import generate_world, plan_world
from cgisnet.synth.config import SynthConfig
from cgisnet.synth.presets import PLAIN_WORLD, tiny_config
from cgisnet.synth.variation import scan_frames, trajectory_style


def _scans(plans, split):
    return [len(p.jobs) for p in plans if p.split == split]


def test_val_and_test_rooms_have_one_scan_by_default():
    for scenes in (3, 10, 60):
        plans = plan_world(SynthConfig(scenes=scenes))
        assert set(_scans(plans, "val")) == set(_scans(plans, "test")) == {1}
        train = _scans(plans, "train")
        assert sum(train) == round(2.1 * len(train))  # ScanNet's 2.1 scans per train room
        assert min(train) >= 1 and max(train) <= 3
        if scenes == 60:
            assert {1, 2, 3} <= set(train)  # a spread, not everyone 2


def test_train_scan_counts_are_deterministic_and_configurable():
    a = plan_world(SynthConfig(scenes=40, seed=5))
    assert [len(p.jobs) for p in a] == [
        len(p.jobs) for p in plan_world(SynthConfig(scenes=40, seed=5))
    ]
    fixed = plan_world(SynthConfig(scenes=40, scans_per_scene=2, train_scans_mean=None))
    assert set(_scans(fixed, "train")) == {2} and set(_scans(fixed, "test")) == {1}
    capped = plan_world(SynthConfig(scenes=40, scans_per_scene=1))
    assert set(_scans(capped, "train")) == {1}
    # the scan ids stay sceneXXXX_YY, numbered from 00 in every room
    for p in a:
        assert [j.scan_id for j in p.jobs] == [f"{p.scene_id}_{k:02d}" for k in range(len(p.jobs))]


def test_the_option_puts_rescans_into_val_and_test():
    plans = plan_world(SynthConfig(scenes=10, scans_per_eval_scene=3))
    assert set(_scans(plans, "val")) == set(_scans(plans, "test")) == {3}


def test_default_world_files_agree(tmp_path):
    """A generated world with the default split structure: split lists, folders and world.json
    say the same (one scan per val / test room, eval_rescans false)."""
    cfg = tiny_config(scenes=4, scans_per_scene=3, train_scans_mean=2.1, scans_per_eval_scene=1,
                      frames_per_scan=40)  # fmt: skip
    world = generate_world(cfg, tmp_path)
    doc = json.loads((tmp_path / "world.json").read_text())
    assert doc["eval_rescans"] is False and doc == json.loads(json.dumps(world))
    for split in ("train", "val", "test"):
        listed = read_split(tmp_path / f"scannetv2_{split}.txt")
        scenes = [s for s in doc["scenes"] if s["split"] == split]
        assert listed == sorted(x["scan_id"] for s in scenes for x in s["scans"])
        assert doc["splits"][split]["scans"] == len(listed)
        assert doc["splits"][split]["rooms"] == len(scenes)
        folder = tmp_path / ("scans_test" if split == "test" else "scans")
        assert all((folder / scan).is_dir() for scan in listed)
        if split != "train":
            assert all(len(s["scans"]) == 1 for s in scenes)
    assert doc["splits"]["train"]["scans"] == round(2.1 * doc["splits"]["train"]["rooms"])


def test_the_tiny_world_keeps_a_rescan_in_val_and_test(tiny_world):
    doc = json.loads((tiny_world / "world.json").read_text())
    assert doc["eval_rescans"] is True
    assert {s["split"]: len(s["scans"]) for s in doc["scenes"]} == {"train": 2, "val": 2, "test": 2}


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("scans_per_eval_scene", 0, "scans_per_eval_scene must be in 1 .. 100"),
        ("train_scans_mean", 0.5, "train_scans_mean must be >= 1"),
        ("train_scans_mean", float("nan"), "train_scans_mean must be >= 1"),
        ("rooms_per_style", 0, "rooms_per_style must be >= 1"),
        ("furniture_size_jitter", 1.0, "furniture_size_jitter must be < 1"),
        ("exposure_spread", -0.1, "exposure_spread must be a finite number >= 0"),
        ("depth_dark_dropout", 1.5, "depth_dark_dropout is a probability"),
        ("camera_height_m", (1.6, 1.2), "camera_height_m must be a range"),
        ("extra_lamps", 9, "extra_lamps must be in 0 .. 8"),
    ],
)
def test_config_checks_name_the_field(field, value, message):
    with pytest.raises(ValueError, match=message.replace(".", r"\.")):
        SynthConfig(**{field: value})


def test_per_scan_variation_is_drawn_per_scan_and_off_in_the_plain_world():
    cfg = SynthConfig()
    lengths = {scan_frames(cfg, s, k) for s in range(10) for k in range(3)}
    assert len(lengths) > 20 and min(lengths) >= 0.2 * cfg.frames_per_scan
    assert scan_frames(cfg, 3, 1) == scan_frames(dataclasses.replace(cfg, workers=2), 3, 1)
    styles = {trajectory_style(cfg, s, 0) for s in range(10)}
    assert len({st.speed for st in styles}) == 10 and len({st.pitch_deg for st in styles}) == 10
    plain = SynthConfig(**PLAIN_WORLD)
    assert {scan_frames(plain, s, 0) for s in range(10)} == {plain.frames_per_scan}
    assert {trajectory_style(plain, s, 0) for s in range(10)} == {trajectory_style(plain, 0, 0)}


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.mark.slow
def test_the_varied_world_is_deterministic_and_workers_do_not_change_it(tmp_path):
    """The default variation on (a small world): same config and seed, same bytes, with 1 or 2
    workers; and the variation reaches the files (rescans differ in length and colour)."""
    varied = {k: getattr(SynthConfig(), k) for k in PLAIN_WORLD}
    cfg = tiny_config(**varied, scenes=1, frames_per_scan=60)
    generate_world(cfg, tmp_path / "a")
    generate_world(dataclasses.replace(cfg, workers=2), tmp_path / "b")
    a, b = _files(tmp_path / "a"), _files(tmp_path / "b")
    assert a.keys() == b.keys() and [k for k in a if a[k] != b[k]] == []
    world = json.loads((tmp_path / "a" / "world.json").read_text())
    frames = [s["frames"] for s in world["scenes"][0]["scans"]]
    assert len(frames) == 2 and frames[0] != frames[1]
