"""`RoomLayout`: a furnished room (its size, shell materials and placed objects) as `layout`
generates it and the renderer, the annotations and the rescans read it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgisnet.synth.placement import PlacedObject
from cgisnet.synth.primitives import compile_parts
from cgisnet.synth.texture import Material

SHELL_CATEGORIES = ("wall", "wall", "wall", "wall", "floor", "ceiling")


@dataclass
class RoomLayout:
    """A furnished room, room frame: x in [0, Lx], y in [0, Ly], z in [0, H]."""

    room_type: str
    """Name in `rooms.ROOM_TYPES`."""
    size_m: np.ndarray
    """(3,) Lx, Ly, H."""
    shell: list[Material]
    """Materials of the 6 shell parts."""
    objects: list[PlacedObject]
    """Everything else, object ids 6, 7, …"""

    def part_table(self) -> dict[str, np.ndarray]:
        items = [(o.object_id, o.position, o.yaw, o.parts) for o in self.objects]
        return compile_parts(self.size_m, self.shell, items)

    def categories(self) -> list[str | None]:
        """Raw category by object id (shell first; None for ids of objects a rescan removed)."""
        out: list[str | None] = [*SHELL_CATEGORIES]
        out += [None] * (max((o.object_id + 1 for o in self.objects), default=6) - len(out))
        for o in self.objects:
            out[o.object_id] = o.raw_category
        return out

    def lamp_positions(self) -> np.ndarray:
        pos = [o.position - (0, 0, 0.2) for o in self.objects if o.builder == "ceiling_light"]
        return np.array(pos).reshape(-1, 3)

    def window_walls(self) -> list[int]:
        return [o.wall for o in self.objects if o.builder == "window"]
