"""What differs from scan to scan besides the furniture: how long the scan is, how the operator
walks and holds the camera, how strong and how warm the light is, and the camera's exposure and
white balance (per scan, drifting slowly within it).

Every draw here comes from a generator of its own, seeded by (seed, scene, scan) and a tag, never
from the scan's main generator: with the knobs at 0 (`presets.PLAIN_WORLD`) nothing changes, and the
world has the bytes it had before these knobs existed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from cgisnet.synth.config import SynthConfig
from cgisnet.synth.texture import Lighting
from cgisnet.synth.trajectory import FPS, smooth_noise

_LENGTH, _STYLE, _LIGHT, _CAMERA, _DRIFT = 0x1E46, 0x57E1, 0x11E7, 0xCA3E, 0xD21F


def _rng(cfg: SynthConfig, scene_index: int, scan_index: int, tag: int) -> np.random.Generator:
    return np.random.default_rng([cfg.seed, scene_index, scan_index + 1, tag])


def scan_frames(cfg: SynthConfig, scene_index: int, scan_index: int) -> int:
    """Nominal frames of one scan: `frames_per_scan`, or with `scan_length_spread` σ that times a
    log-normal factor of mean 1, clipped to [0.2, 4] × `frames_per_scan` (and at least 30)."""
    if cfg.scan_length_spread == 0:
        return cfg.frames_per_scan
    sigma = cfg.scan_length_spread
    factor = np.exp(sigma * _rng(cfg, scene_index, scan_index, _LENGTH).normal() - sigma**2 / 2)
    n = round(cfg.frames_per_scan * float(np.clip(factor, 0.2, 4.0)))
    return max(min(30, cfg.frames_per_scan), n)


@dataclass(frozen=True)
class TrajectoryStyle:
    """How one operator scans: the walk and the hold of the camera."""

    speed: float = 1.0
    """Factor on `walk_speed_m_s`."""
    height_m: tuple[float, float] = (1.32, 1.55)
    """Range of the camera's mean height."""
    pitch_deg: float = -15.0
    """Held downward pitch (half of the pitch; the other half looks at targets)."""
    look_around: float = 1.0
    """Factor on the number of look-around pauses and on the sweep's amplitude (60°)."""


def trajectory_style(cfg: SynthConfig, scene_index: int, scan_index: int) -> TrajectoryStyle:
    """One scan's operator, from the config's spreads (all 0: the same operator every scan)."""
    rng = _rng(cfg, scene_index, scan_index, _STYLE)
    speed = float(np.exp(cfg.walk_speed_spread * rng.normal()))
    pitch = cfg.camera_pitch_deg + cfg.camera_pitch_spread_deg * float(rng.normal())
    look = float(rng.uniform(1 - cfg.look_around, 1 + cfg.look_around))
    height = (float(cfg.camera_height_m[0]), float(cfg.camera_height_m[1]))
    return TrajectoryStyle(speed, height, float(np.clip(pitch, -50.0, 10.0)), look)


def vary_lighting(
    light: Lighting, size_m: np.ndarray, cfg: SynthConfig, scene_index: int, scan_index: int
) -> Lighting:
    """The scan's lighting with the config's per-scan variation: overall strength, colour
    temperature, extra lamps; then the camera's exposure and white balance for the scan, which
    scale the recorded colour of every surface (images and mesh, the mesh being fused from the
    images in ScanNet). Unchanged when all those knobs are 0."""
    rng = _rng(cfg, scene_index, scan_index, _LIGHT)
    gain = light.gain * float(np.exp(cfg.light_gain_spread * rng.normal()))
    warm = 0.15 * cfg.colour_temperature_spread * float(rng.uniform(-1, 1))
    tint = np.array(light.tint) * (1 + warm, 1.0, 1 - warm)
    lamps, power = light.lamp_pos_m, light.lamp_power
    extra = int(rng.integers(0, cfg.extra_lamps + 1)) if cfg.extra_lamps else 0
    if extra:
        pos = rng.uniform([0.3, 0.3, 0.4], [size_m[0] - 0.3, size_m[1] - 0.3, 2.0], (extra, 3))
        lamps = np.concatenate([lamps.reshape(-1, 3), pos])
        power = np.concatenate([power, rng.uniform(0.15, 0.45, extra)])
    cam = _rng(cfg, scene_index, scan_index, _CAMERA)
    gain *= float(np.exp(cfg.exposure_spread * cam.normal()))
    red, blue = np.exp(cfg.white_balance_spread * cam.normal(size=2))
    tint = tint * (red, 1.0, blue)
    if (gain, tuple(tint.tolist()), extra) == (light.gain, tuple(light.tint), 0):
        return light
    return dataclasses.replace(
        light, gain=gain, tint=tuple(float(t) for t in tint), lamp_pos_m=lamps, lamp_power=power
    )


def exposure_drift(
    cfg: SynthConfig, scene_index: int, scan_index: int, base: np.ndarray
) -> np.ndarray:
    """Per-frame colour gains: `base` (F,) (the sensor's ±3 % flicker) alone when the drift knobs
    are 0, else (F, 3) with a slow drift of the exposure (~5 s) and of the red and blue gains
    (~10 s) on top. Images only: the mesh keeps the scan's mean colours."""
    if cfg.exposure_drift == 0 and cfg.white_balance_drift == 0:
        return base
    rng, n = _rng(cfg, scene_index, scan_index, _DRIFT), len(base)
    level = np.exp(cfg.exposure_drift * smooth_noise(rng, n, 5.0 * FPS))
    red = np.exp(cfg.white_balance_drift * smooth_noise(rng, n, 10.0 * FPS))
    blue = np.exp(cfg.white_balance_drift * smooth_noise(rng, n, 10.0 * FPS))
    return (base * level)[:, None] * np.stack([red, np.ones(n), blue], 1)
