"""A room of a given type: its size, surfaces and furnished layout."""

from __future__ import annotations

import dataclasses

import numpy as np

from cgisnet.synth.builders import BUILDERS, WALL_BUILDERS
from cgisnet.synth.furniture import Groups, Style
from cgisnet.synth.placement import (
    DOOR_ZONE_HEIGHT,
    PlacedObject,
    Placer,
    against_wall,
    group_extents,
    largest_top_part,
    relative_pose,
    support_height,
    wall_frame,
)
from cgisnet.synth.room_layout import RoomLayout
from cgisnet.synth.rooms import ROOM_TYPES, Item, RoomType
from cgisnet.synth.texture import KIND_TILES

_TRIES = 40


def scale_groups(groups: Groups, factor: np.ndarray) -> Groups:
    """The groups with every part's centre and half size scaled by `factor` (3,), object frame
    (origin on the floor: a scaled object still stands on it)."""
    return [
        (
            raw,
            [dataclasses.replace(q, center=q.center * factor, half=q.half * factor) for q in parts],
        )
        for raw, parts in groups
    ]


class _Builder:
    def __init__(
        self,
        room: RoomType,
        rng: np.random.Generator,
        size: np.ndarray,
        style_seed: int,
        colour_jitter: float = 0.0,
        size_jitter: float = 0.0,
        variation_seed: int = 0,
    ):
        self.room, self.rng, self.size = room, rng, size
        self.style = Style(rng, room.prefer, style_seed, colour_jitter, variation_seed)
        self.size_jitter = size_jitter
        self.vary = np.random.default_rng([variation_seed, 0x512E])
        self.placer = Placer(size)
        self.objects: list[PlacedObject] = []
        self.on_rects: dict[int, list[np.ndarray]] = {}
        self.index = 0

    def add(
        self, groups: Groups, name: str, position, yaw: float, mode: str, wall: int = -1
    ) -> PlacedObject:
        first = None
        for raw, parts in groups:
            obj = PlacedObject(
                6 + len(self.objects),
                raw,
                parts,
                np.asarray(position, float),
                float(yaw),
                name,
                mode,
                -1,
                wall,
            )
            first = first or obj
            obj.group = first.object_id
            self.objects.append(obj)
        return first

    def anchors(self, name: str) -> list[PlacedObject]:
        return [o for o in self.objects if o.builder == name and o.group == o.object_id]

    # ---- placement rules: each tries random poses and returns True on success -------------
    def place(self, item: Item, anchor: PlacedObject | None = None, index: int = 0) -> bool:
        rule = item.place.split(":")[0]
        self.index = index
        for _ in range(_TRIES):
            build = WALL_BUILDERS.get(item.builder) or BUILDERS[item.builder]
            groups = build(self.rng, self.style)
            if self.size_jitter > 0 and item.builder not in WALL_BUILDERS:
                j = self.size_jitter
                factor = self.vary.uniform([1 - j, 1 - j, 1 - j / 2], [1 + j, 1 + j, 1 + j / 2])
                groups = scale_groups(groups, factor)
            ext = group_extents(groups)
            pose = getattr(self, "_" + rule)(item.builder, ext, anchor)
            if pose is not None:
                position, yaw, mode, wall = pose
                self.add(groups, item.builder, position, yaw, mode, wall)
                return True
        return False

    def _floor(self, name, position, yaw, ext, wall=-1):
        if not self.placer.floor_free(position, yaw, ext):
            return None
        if wall >= 0:
            along = self._along(wall, position)
            if not self.placer.wall_free(wall, along + ext[0], along + ext[1], 0.0, ext[5], 0.02):
                return None
            self.placer.wall_rects[wall].append((along + ext[0], along + ext[1], 0.0, ext[5]))
        self.placer.occupy(position, yaw, ext)
        return position, yaw, "floor", wall

    def _along(self, wall: int, position) -> float:
        p0, _, yaw, _ = wall_frame(self.size, wall)
        return float((position[:2] - p0) @ np.array([np.cos(yaw), np.sin(yaw)]))

    def _wall(self, name, ext, anchor, corner: bool = False):
        wall = int(self.rng.integers(4))
        length = wall_frame(self.size, wall)[3]
        w = ext[1] - ext[0]
        if w > length - 0.1:
            return None
        along = (
            (w / 2 + 0.02 if self.rng.random() < 0.5 else length - w / 2 - 0.02)
            if corner
            else self.rng.uniform(w / 2 + 0.05, length - w / 2 - 0.05)
        )
        position, yaw = against_wall(self.size, wall, along, ext)
        return self._floor(name, position, yaw, ext, wall)

    def _corner(self, name, ext, anchor):
        return self._wall(name, ext, anchor, corner=True)

    def _center(self, name, ext, anchor):
        position = np.array([*self.rng.uniform([0.5, 0.5], self.size[:2] - 0.5), 0.0])
        if name == "ceiling_light":  # spread out: at least 1 m from other lights
            lights = [o.position[:2] for o in self.objects if o.builder == name]
            if any(np.linalg.norm(position[:2] - p) < 1.0 for p in lights):
                return None
            return np.array([position[0], position[1], self.size[2]]), 0.0, "ceiling", -1
        to_centre = self.size[:2] / 2 - position[:2]
        yaw = (
            np.round((np.arctan2(to_centre[1], to_centre[0]) - np.pi / 2) / (np.pi / 2)) * np.pi / 2
        )
        return self._floor(name, position, float(yaw + self.rng.normal(0, 0.03)), ext)

    def _mount(self, name, ext, anchor, along=None, z=None):
        wall = int(self.rng.integers(4)) if anchor is None else anchor.wall
        length = wall_frame(self.size, wall)[3]
        if ext[1] - ext[0] > length - 0.3:
            return None
        along = self.rng.uniform(0.15 - ext[0], length - 0.15 - ext[1]) if along is None else along
        position, yaw = against_wall(self.size, wall, along, np.array([0, 0, 0, 0, 0, 0.0]), 0.0)
        lo, hi = ext[4], ext[5]
        if not self.placer.wall_free(wall, along + ext[0], along + ext[1], lo - 0.02, hi + 0.02):
            return None
        if not self.placer.below(position, yaw, ext, lo):
            return None
        self.placer.wall_rects[wall].append((along + ext[0], along + ext[1], lo, hi))
        if name == "door":
            zone = np.array([ext[0] - 0.1, ext[1] + 0.1, 0.0, 1.0, 0.0, 0.0])
            self.placer.occupy(position, yaw, zone, DOOR_ZONE_HEIGHT)
        elif lo < 1.0:  # radiators: nothing may stand in front of them
            self.placer.occupy(position, yaw, ext)
        return position, yaw, "wall", wall

    def _beside(self, name, ext, anchor):
        window_ext = group_extents(
            [(o.raw_category, o.parts) for o in self.objects if o.group == anchor.group]
        )
        side = 1 if self.index % 2 == 0 else -1
        along = self._along(anchor.wall, anchor.position)
        along += (window_ext[1] - ext[0] + 0.03) if side > 0 else (window_ext[0] - ext[1] - 0.03)
        return self._mount(name, ext, anchor, along)

    def _under(self, name, ext, anchor):
        return self._mount(name, ext, anchor, self._along(anchor.wall, anchor.position))

    def _front(self, name, ext, anchor):
        a = group_extents([(anchor.raw_category, anchor.parts)])
        x = self.rng.uniform(-0.15, 0.15) * (a[1] - a[0])
        position, yaw = relative_pose(
            anchor, np.array([x, a[3] + 0.05 + ext[3]]), np.pi + self.rng.normal(0, 0.2)
        )
        return self._floor(name, position, yaw, ext)

    def _side(self, name, ext, anchor):
        a = group_extents([(anchor.raw_category, anchor.parts)])
        s = self.rng.choice([-1, 1])
        x = s * (a[1] + 0.03 - ext[0]) if s > 0 else (a[0] - 0.03 - ext[1])
        position, yaw = relative_pose(anchor, np.array([x, a[2] - ext[2]]), 0.0)
        return self._floor(name, position, yaw, ext, anchor.wall)

    def _around(self, name, ext, anchor):
        a = group_extents([(anchor.raw_category, anchor.parts)])
        side = int(self.rng.integers(4))
        gap = 0.05 + ext[3]
        if side < 2:  # long sides ±y
            x, y = (
                self.rng.uniform(a[0] + 0.25, a[1] - 0.25),
                (a[3] + gap) if side == 0 else (a[2] - gap),
            )
            turn = np.pi if side == 0 else 0.0
        else:
            x, y = (
                (a[1] + gap) if side == 2 else (a[0] - gap),
                self.rng.uniform(a[2] + 0.2, a[3] - 0.2),
            )
            turn = np.pi / 2 if side == 2 else -np.pi / 2
        position, yaw = relative_pose(anchor, np.array([x, y]), turn + self.rng.normal(0, 0.15))
        return self._floor(name, position, yaw, ext)

    def _on(self, name, ext, anchor):
        top = largest_top_part(anchor)
        room = top.half[:2] - np.array([(ext[1] - ext[0]) / 2, (ext[3] - ext[2]) / 2])
        if np.any(room < 0):
            return None
        xy = top.center[:2] + self.rng.uniform(-room, room)
        rects = self.on_rects.setdefault(anchor.object_id, [])
        me = np.array([xy[0] + ext[0], xy[0] + ext[1], xy[1] + ext[2], xy[1] + ext[3]])
        if any(me[0] < r[1] and r[0] < me[1] and me[2] < r[3] and r[2] < me[3] for r in rects):
            return None
        rects.append(me)
        position, yaw = relative_pose(anchor, xy, 0.0)
        position[2] = support_height(anchor, xy)
        return position, yaw, "on", -1


def generate_layout(
    room_type: str,
    rng: np.random.Generator,
    style_seed: int | None = None,
    colour_jitter: float = 0.0,
    size_jitter: float = 0.0,
    variation_seed: int = 0,
    room_size_spread: float = 0.0,
) -> RoomLayout:
    """A furnished room of type `room_type`, deterministic given `rng`'s state, coloured by the
    scheme `style_seed` (None: a scheme of its own, drawn from `rng`). With `colour_jitter` the
    room's colours differ a little from the scheme's, with `size_jitter` its furniture from the
    models' size ranges (`SynthConfig.room_colour_jitter`, `furniture_size_jitter`), both drawn
    from `variation_seed` (not from `rng`: with both 0 the room is what it was without them).
    `room_size_spread` scales both floor dimensions by one log-normal factor of that σ (clipped
    to [0.7, 1.6]; `SynthConfig.room_size_spread`), from the same seed."""
    if style_seed is None:
        style_seed = int(rng.integers(1 << 31))
    room = ROOM_TYPES[room_type]
    dims = np.array([rng.uniform(*room.size_m[0]), rng.uniform(*room.size_m[1])])
    if rng.random() < 0.5:
        dims = dims[::-1]
    if room_size_spread > 0:
        grow = np.random.default_rng([variation_seed, 0x5123]).normal() * room_size_spread
        dims = dims * float(np.clip(np.exp(grow), 0.7, 1.6))
    size = np.round(np.array([dims[0], dims[1], rng.uniform(*room.height_m)]), 3)
    b = _Builder(room, rng, size, style_seed, colour_jitter, size_jitter, variation_seed)
    wall_kind = KIND_TILES if room.wall_family == "tile_wall" else 0
    paint = b.style.material(room.wall_family, wall_kind, "walls", freq_per_m=5.0, amp=0.03)
    walls = [paint] * 4
    if rng.random() < 0.2:  # an accent wall
        walls[int(rng.integers(4))] = b.style.material(
            room.wall_family, wall_kind, "accent", freq_per_m=5.0, amp=0.03
        )
    # The floor is part of the colour scheme (rooms of one building share it).
    family, kind, freq = room.floor[
        int(np.random.default_rng([style_seed, 1]).integers(len(room.floor)))
    ]
    floor = b.style.material(family, kind, "floor", accent=family, freq_per_m=freq, amp=0.06)
    ceiling = b.style.material("ceiling", role="ceiling", amp=0.02)
    for item in room.items:
        if rng.random() >= item.prob:
            continue
        rule = item.place.split(":")
        anchors = [None] if len(rule) == 1 else b.anchors(rule[1])
        if rule[0] == "around":
            anchors = anchors[:1]
        for anchor in anchors:
            for index in range(int(rng.integers(item.count[0], item.count[1] + 1))):
                b.place(item, anchor, index)
    return RoomLayout(room_type, size, [*walls, floor, ceiling], b.objects)
