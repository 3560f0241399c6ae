"""What changes between scans of one scene: movable furniture, the lighting, and the scan's own
world frame (ScanNet's rescans of a room are not aligned with each other)."""

from __future__ import annotations

import copy

import numpy as np

from cgisnet.synth.catalogue import CATEGORIES
from cgisnet.synth.placement import Placer, group_extents, wall_frame
from cgisnet.synth.primitives import rotation_z
from cgisnet.synth.room_layout import RoomLayout
from cgisnet.synth.texture import Lighting


def rescan_layout(
    layout: RoomLayout, rng: np.random.Generator, move_m: float = 0.25, remove_prob: float = 0.1
) -> tuple[RoomLayout, list[str]]:
    """The same room on another day: movable objects shifted and turned (or taken away); the
    rest unchanged. Returns the new layout and a description of what changed."""
    objects = copy.deepcopy(layout.objects)
    placer = Placer(layout.size_m)
    changes, removed = [], set()
    for o in objects:
        if o.group != o.object_id or not CATEGORIES[o.raw_category].movable:
            continue
        members = [m for m in objects if m.group == o.group]
        ext = group_extents([(m.raw_category, m.parts) for m in members])
        if o.mode == "on":
            o.position = o.position + np.array([*rng.normal(0, 0.04, 2), 0.0])
            o.yaw += float(rng.normal(0, 0.2))
            continue
        if o.mode != "floor":
            continue
        if rng.random() < remove_prob and o.builder in (
            "chair",
            "office_chair",
            "stool",
            "cardboard_box",
            "trash_can",
        ):
            removed.update(m.object_id for m in members)
            changes.append(f"removed {o.raw_category} {o.object_id}")
            continue
        placer.height[:] = 0
        for m in objects:
            if m.mode == "floor" and m.group != o.group and m.object_id not in removed:
                placer.occupy(m.position, m.yaw, group_extents([(m.raw_category, m.parts)]))
        for _ in range(12):
            position = o.position + np.array([*rng.normal(0, move_m, 2), 0.0])
            yaw = o.yaw + float(rng.normal(0, 0.45))
            if placer.floor_free(position, yaw, ext, 0.02):
                for m in members:
                    m.position, m.yaw = position, yaw
                changes.append(f"moved {o.raw_category} {o.object_id}")
                break
    kept = [o for o in objects if o.object_id not in removed]
    return RoomLayout(layout.room_type, layout.size_m, layout.shell, kept), changes


def draw_lighting(layout: RoomLayout, rng: np.random.Generator) -> Lighting:
    """One scan's lighting: exposure, colour temperature, daylight through the windows, lamps."""
    temperature = rng.uniform(-1, 1)
    walls = layout.window_walls()
    if walls:
        n = wall_frame(layout.size_m, walls[int(rng.integers(len(walls)))])[1]
        sun_dir = np.array([n[0], n[1], -rng.uniform(0.3, 0.8)])
    else:
        sun_dir = np.array([*rng.normal(size=2), -1.0])
    sun_dir /= np.linalg.norm(sun_dir)
    daylight = rng.uniform(0.0, 0.45) if walls else 0.0
    lamps = layout.lamp_positions()
    power = rng.uniform(0.25, 0.6, len(lamps)) * (rng.random(len(lamps)) > 0.15 * (daylight > 0.2))
    return Lighting(
        gain=float(rng.uniform(0.78, 0.95)),
        tint=(1.0 + 0.07 * temperature, 1.0, 1.0 - 0.09 * temperature),
        ambient=float(rng.uniform(0.32, 0.45)),
        sun_dir=tuple(sun_dir.tolist()),
        sun=float(daylight),
        lamp_pos_m=lamps,
        lamp_power=power,
    )


def scan_transform(rng: np.random.Generator, offset_m: float) -> np.ndarray:
    """Room frame → this scan's world frame: a turn about z and a horizontal shift."""
    t = np.eye(4)
    t[:3, :3] = rotation_z(np.float64(rng.uniform(-np.pi, np.pi)))
    t[:2, 3] = rng.uniform(-offset_m, offset_m, 2)
    return t
