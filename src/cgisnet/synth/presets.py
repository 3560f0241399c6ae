"""Presets of the synthetic world: the default, and the few-second world of the tests."""

from __future__ import annotations

import dataclasses

from cgisnet.synth.config import SynthConfig


def parse_size(text: str) -> tuple[int, int]:
    """`"320x240"` → (320, 240)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as e:
        raise ValueError(f"image size must look like 320x240, got {text!r}") from e
    return w, h


PLAIN_WORLD: dict = {
    "styles_per_room_type": 2, "room_colour_jitter": 0.0, "furniture_size_jitter": 0.0,
    "room_size_spread": 0.0,
    "scan_length_spread": 0.0, "depth_edge_px": 1, "depth_dark_dropout": 0.0,
    "depth_shiny_dropout": 0.0, "depth_far_dropout": 0.0, "walk_speed_spread": 0.0,
    "camera_height_m": (1.32, 1.55), "camera_pitch_spread_deg": 0.0, "look_around": 0.0,
    "light_gain_spread": 0.0, "colour_temperature_spread": 0.0, "extra_lamps": 0,
    "exposure_spread": 0.0, "white_balance_spread": 0.0, "exposure_drift": 0.0,
    "white_balance_drift": 0.0,
    "room_types": ("bedroom", "office", "kitchen", "bathroom", "living room", "corridor",
                   "conference room"),
}  # fmt: skip
"""The variation knobs at the values that turn them off: the generator as it was before them
(seven room types, two schemes per room type, one length, one operator, one camera; the same
bytes for the same seed). The tiny test world uses it, so the tests' expectations about its scans hold."""


def tiny_config(**overrides) -> SynthConfig:
    """A world for tests: 3 scenes (one per split) × 2 scans of 150 nominal frames (every 10th
    exported), 96 × 72 colour, 64 × 48 depth, 5 cm / 10 cm meshes, without the per-room and
    per-scan variation (`PLAIN_WORLD`); a few seconds to generate. Val and test keep a rescan
    (`scans_per_eval_scene=2`): the tests of rescans and of the builder's splits need one."""
    base = SynthConfig(
        **PLAIN_WORLD,
        scenes=3,
        scans_per_scene=2,
        train_scans_mean=None,
        scans_per_eval_scene=2,
        color_width=96,
        color_height=72,
        depth_width=64,
        depth_height=48,
        frames_per_scan=150,
        export_frame_skip=10,
        mesh_spacing_m=0.05,
        low_mesh_spacing_m=0.1,
        walk_speed_m_s=0.6,
        invalid_pose_fraction=0.08,
    )
    return dataclasses.replace(base, **overrides)


PRESETS: dict[str, SynthConfig] = {"default": SynthConfig(), "tiny": tiny_config()}
"""`cgisnet synth` starts from `default`; `tiny` is the tests' few-second world."""
