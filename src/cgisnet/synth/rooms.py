"""Room types: sizes, surfaces and the furniture each type is made of.

Rooms of one type share one template (and its preferred colours), so two bedrooms look alike
from most viewpoints; what tells them apart is the arrangement, as in real buildings.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from cgisnet.synth.texture import KIND_FABRIC, KIND_PLAIN, KIND_TILES, KIND_WOOD


@dataclass(frozen=True)
class Item:
    """One kind of object in a room template."""

    builder: str
    """Name in `furniture.BUILDERS` or `walls.WALL_BUILDERS`."""
    count: tuple[int, int]
    """Inclusive range of how many."""
    place: str
    """Placement rule: `wall`, `corner`, `center`, `mount` (on a wall), `front:<builder>`,
    `around:<builder>`, `side:<builder>`, `on:<builder>`, `beside:window`, `under:window`."""
    prob: float = 1.0
    """Probability that the room has these at all."""


@dataclass(frozen=True)
class RoomType:
    """A template for one type of room."""

    name: str
    """Our name (`world.json`)."""
    scene_type: str
    """ScanNet's `sceneType` string for the info file."""
    size_m: tuple[tuple[float, float], tuple[float, float]]
    """Ranges of the two floor dimensions (the longer one is put along x or y at random)."""
    height_m: tuple[float, float]
    """Range of the ceiling height."""
    floor: tuple[tuple[str, int, float], ...]
    """Floor options: (colour family, texture kind, pattern frequency per metre)."""
    wall_family: str = "paint"
    """Colour family of the walls."""
    prefer: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Per colour family, the subset of colours this room type uses."""
    items: tuple[Item, ...] = ()
    """What is in the room, placed in this order."""


WOOD_FLOOR = ("wood_floor", KIND_WOOD, 1.2)
TILE_FLOOR = ("tile_floor", KIND_TILES, 3.3)
SMALL_TILES = ("tile_floor", KIND_TILES, 6.5)
CARPET = ("carpet", KIND_FABRIC, 9.0)
LINO = ("tile_floor", KIND_PLAIN, 2.0)

_DOOR = Item("door", (1, 1), "mount")
_LIGHT = Item("ceiling_light", (1, 2), "center")

ROOM_TYPES: dict[str, RoomType] = {
    t.name: t
    for t in (
        RoomType(
            "bedroom", "Bedroom / Hotel", ((3.0, 4.5), (3.2, 5.0)), (2.45, 2.8), (WOOD_FLOOR, CARPET),
            prefer={"paint": (0, 1, 3, 4, 6), "wood": (0, 1, 2, 5)},
            items=(
                _DOOR, Item("window", (1, 2), "mount"), Item("bed", (1, 1), "wall"),
                Item("nightstand", (1, 2), "side:bed"), Item("wardrobe", (0, 1), "wall", 0.8),
                Item("dresser", (0, 1), "wall", 0.6), Item("desk", (0, 1), "wall", 0.5),
                Item("chair", (1, 1), "front:desk"), Item("table_lamp", (1, 1), "on:nightstand"),
                Item("curtain", (2, 2), "beside:window", 0.7), Item("picture", (0, 3), "mount"),
                Item("cardboard_box", (0, 2), "center", 0.3), Item("radiator", (1, 1), "under:window", 0.5),
                _LIGHT,
            ),
        ),
        RoomType(
            "office", "Office", ((3.5, 6.0), (3.0, 5.5)), (2.5, 3.0), (CARPET, LINO),
            prefer={"paint": (0, 2, 3), "laminate": (0, 1, 3, 4)},
            items=(
                _DOOR, Item("window", (1, 3), "mount"), Item("desk", (1, 4), "wall"),
                Item("office_chair", (1, 1), "front:desk"), Item("monitor", (1, 1), "on:desk", 0.8),
                Item("bookshelf", (0, 2), "wall"), Item("file_cabinet", (0, 2), "wall"),
                Item("table", (0, 1), "center", 0.3), Item("chair", (1, 3), "around:table"),
                Item("trash_can", (0, 2), "corner"), Item("cardboard_box", (0, 3), "corner", 0.5),
                Item("whiteboard", (0, 1), "mount", 0.4), Item("picture", (0, 2), "mount"),
                Item("radiator", (1, 2), "under:window", 0.5), _LIGHT,
            ),
        ),
        RoomType(
            "kitchen", "Kitchen", ((2.8, 4.5), (2.6, 4.2)), (2.4, 2.8), (TILE_FLOOR, LINO, SMALL_TILES),
            prefer={"paint": (0, 1, 2, 6), "laminate": (0, 2, 4)},
            items=(
                _DOOR, Item("window", (0, 1), "mount"), Item("counter_run", (1, 2), "wall"),
                Item("fridge", (1, 1), "wall"), Item("dining_table", (0, 1), "center", 0.6),
                Item("chair", (2, 4), "around:dining_table"), Item("stool", (0, 2), "wall", 0.4),
                Item("trash_can", (1, 1), "corner"), Item("cabinet", (0, 1), "wall", 0.4),
                Item("picture", (0, 1), "mount", 0.5), _LIGHT,
            ),
        ),
        RoomType(
            "bathroom", "Bathroom", ((1.8, 2.8), (2.0, 3.2)), (2.3, 2.6), (SMALL_TILES, TILE_FLOOR),
            wall_family="tile_wall",
            items=(
                _DOOR, Item("window", (0, 1), "mount", 0.5), Item("toilet", (1, 1), "wall"),
                Item("vanity", (1, 1), "wall"), Item("bathtub", (1, 1), "corner", 0.8),
                Item("mirror", (1, 1), "mount"), Item("towel", (1, 2), "mount"),
                Item("trash_can", (0, 1), "corner"), Item("ceiling_light", (1, 1), "center"),
            ),
        ),
        RoomType(
            "living room", "Living room / Lounge", ((3.8, 6.0), (3.5, 6.0)), (2.5, 2.9),
            (WOOD_FLOOR, CARPET),
            prefer={"paint": (0, 1, 3, 5, 6), "wood": (0, 1, 2, 4)},
            items=(
                _DOOR, Item("window", (1, 3), "mount"), Item("couch", (1, 1), "wall"),
                Item("coffee_table", (1, 1), "center"), Item("armchair", (0, 2), "center"),
                Item("tv_stand", (1, 1), "wall"), Item("bookshelf", (0, 2), "wall"),
                Item("cabinet", (0, 1), "wall"), Item("floor_lamp", (0, 1), "corner", 0.6),
                Item("pillow", (1, 3), "on:couch"), Item("curtain", (2, 2), "beside:window", 0.7),
                Item("picture", (1, 3), "mount"), Item("radiator", (1, 1), "under:window", 0.4),
                _LIGHT,
            ),
        ),
        RoomType(
            "corridor", "Hallway", ((1.5, 2.2), (5.0, 8.5)), (2.4, 2.8), (LINO, TILE_FLOOR, WOOD_FLOOR),
            prefer={"paint": (0, 2, 3)},
            items=(
                Item("door", (2, 4), "mount"), Item("window", (0, 1), "mount", 0.4),
                Item("cabinet", (0, 1), "wall", 0.5), Item("bookshelf", (0, 1), "wall", 0.3),
                Item("trash_can", (0, 1), "corner"), Item("picture", (1, 3), "mount"),
                Item("radiator", (0, 1), "under:window"), Item("ceiling_light", (2, 3), "center"),
            ),
        ),
        RoomType(
            "conference room", "Conference Room", ((4.0, 6.5), (3.5, 5.5)), (2.5, 3.0),
            (CARPET, LINO),
            prefer={"paint": (0, 2, 3), "wood": (0, 1, 3)},
            items=(
                _DOOR, Item("window", (1, 3), "mount"), Item("dining_table", (1, 1), "center"),
                Item("office_chair", (4, 8), "around:dining_table"),
                Item("whiteboard", (1, 1), "mount"), Item("cabinet", (0, 1), "wall", 0.5),
                Item("trash_can", (0, 1), "corner"), Item("picture", (0, 2), "mount"),
                Item("radiator", (1, 2), "under:window", 0.5), _LIGHT,
            ),
        ),
        RoomType(
            "classroom", "Classroom", ((6.5, 9.0), (5.5, 7.5)), (2.7, 3.2), (LINO, CARPET),
            prefer={"paint": (0, 2, 3, 5), "laminate": (0, 1, 2, 4)},
            items=(
                Item("door", (1, 2), "mount"), Item("window", (2, 4), "mount"),
                Item("desk", (6, 10), "center"), Item("office_chair", (1, 1), "front:desk"),
                Item("whiteboard", (1, 1), "mount"), Item("bookshelf", (0, 2), "wall"),
                Item("cabinet", (0, 2), "wall"), Item("trash_can", (1, 2), "corner"),
                Item("picture", (0, 2), "mount"), Item("radiator", (1, 3), "under:window", 0.5),
                Item("ceiling_light", (3, 4), "center"),
            ),
        ),
    )
}  # fmt: skip
"""Every room type by name (the classroom is the large one: ScanNet's scans of classrooms,
lobbies and apartments span more 3 m places than a bedroom's)."""
