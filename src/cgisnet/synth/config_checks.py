"""The checks of `SynthConfig`'s values (finite, in range, no bool for a number, consistent)."""

from __future__ import annotations

import math

from cgisnet.io.bounds import MAX_THREADS, check_between, check_grid, check_seed
from cgisnet.io.config import check_values
from cgisnet.synth.config import FORMATS, SynthConfig
from cgisnet.synth.rooms import ROOM_TYPES


def check_synth_config(self: SynthConfig) -> None:
    """Every field of `SynthConfig` in range (ValueError naming it): its `__post_init__`."""
    if self.scenes < 1 or self.scans_per_scene < 1 or self.scans_per_scene > 100:
        raise ValueError("need scenes >= 1 and 1 <= scans_per_scene <= 100")
    if not 1 <= self.scans_per_eval_scene <= 100:
        raise ValueError(
            f"scans_per_eval_scene must be in 1 .. 100 (scan ids are sceneXXXX_YY), got "
            f"{self.scans_per_eval_scene}"
        )
    if self.train_scans_mean is not None and not (
        math.isfinite(self.train_scans_mean) and self.train_scans_mean >= 1
    ):
        raise ValueError(
            f"train_scans_mean must be >= 1 (every room has scan 00) or None, got "
            f"{self.train_scans_mean}"
        )
    if self.rooms_per_style < 1:
        raise ValueError(f"rooms_per_style must be >= 1, got {self.rooms_per_style}")
    for name in (
        "room_colour_jitter",
        "furniture_size_jitter",
        "room_size_spread",
        "scan_length_spread",
        "walk_speed_spread",
        "camera_pitch_spread_deg",
        "look_around",
        "light_gain_spread",
        "colour_temperature_spread",
        "exposure_spread",
        "white_balance_spread",
        "exposure_drift",
        "white_balance_drift",
        "depth_noise_per_m2",
        "depth_hole_fraction",
    ):
        value = getattr(self, name)
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    for name in ("room_colour_jitter", "furniture_size_jitter", "look_around"):
        if getattr(self, name) >= 1:
            raise ValueError(f"{name} must be < 1 (a factor 1 ± it), got {getattr(self, name)}")
    for name in ("depth_dark_dropout", "depth_shiny_dropout", "depth_far_dropout"):
        if not 0 <= getattr(self, name) <= 1:
            raise ValueError(f"{name} is a probability in [0, 1], got {getattr(self, name)}")
    if self.depth_edge_px < 1:
        raise ValueError(f"depth_edge_px must be >= 1, got {self.depth_edge_px}")
    if not 0 <= self.extra_lamps <= 8:
        raise ValueError(f"extra_lamps must be in 0 .. 8, got {self.extra_lamps}")
    lo, hi = self.camera_height_m
    if not 0.3 <= lo <= hi <= 2.2:
        raise ValueError(
            f"camera_height_m must be a range (low, high) within 0.3 .. 2.2 m, got "
            f"{self.camera_height_m}"
        )
    if not -60 <= self.camera_pitch_deg <= 20:
        raise ValueError(f"camera_pitch_deg must be in -60 .. 20, got {self.camera_pitch_deg}")
    if self.walk_speed_m_s <= 0:
        raise ValueError(f"walk_speed_m_s must be > 0, got {self.walk_speed_m_s}")
    if self.scenes > 10000:
        raise ValueError("scan ids are scene%04d_%02d: at most 10000 scenes")
    if self.format not in FORMATS:
        raise ValueError(f"format must be one of {FORMATS}, got {self.format!r}")
    if self.styles_per_room_type < 1:
        raise ValueError("styles_per_room_type must be >= 1")
    if self.frames_per_scan < 1 or self.export_frame_skip < 1:
        raise ValueError("frames_per_scan and export_frame_skip must be >= 1")
    unknown = [t for t in self.room_types if t not in ROOM_TYPES]
    if unknown or not self.room_types:
        raise ValueError(f"unknown room types {unknown}; known: {sorted(ROOM_TYPES)}")
    if not (
        0 <= self.train_fraction
        and 0 <= self.val_fraction
        and self.train_fraction + self.val_fraction <= 1
    ):
        raise ValueError("split fractions must be >= 0 and sum to at most 1")
    for name in ("color_width", "color_height", "depth_width", "depth_height"):
        if getattr(self, name) < 8:
            raise ValueError(f"{name} must be at least 8 pixels")
    _check_ranges(self)


def _check_ranges(self) -> None:
    """Finite values (no bool for a count) in the ranges a world can be made with."""
    check_values(self)
    check_seed("seed", self.seed)
    check_between("workers", self.workers, 1, MAX_THREADS)
    for name in ("color_width", "color_height", "depth_width", "depth_height"):
        check_between(name, getattr(self, name), 8, 8192)
    for name in ("color_fx_px", "color_fy_px", "depth_fx_px", "depth_fy_px"):
        if getattr(self, name) is not None:
            check_between(name, getattr(self, name), 1e-3, 1e6)
    for name in (
        "frames_per_scan",
        "export_frame_skip",
        "styles_per_room_type",
        "rooms_per_style",
    ):
        check_between(name, getattr(self, name), 1, 10**6)
    for name in ("mesh_spacing_m", "low_mesh_spacing_m", "segment_size_m"):
        check_grid(name, getattr(self, name))
    if not 0 < self.depth_min_m < self.depth_max_m <= 100:
        raise ValueError("need 0 < depth_min_m < depth_max_m <= 100")
    check_between("color_noise_std", self.color_noise_std, 0, 255)
    check_between("jpeg_quality", self.jpeg_quality, 1, 100)
    check_between("invalid_pose_fraction", self.invalid_pose_fraction, 0, 1)
    check_between("rescan_move_m", self.rescan_move_m, 0, 100)
    check_between("walk_speed_m_s", self.walk_speed_m_s, 1e-3, 10)
