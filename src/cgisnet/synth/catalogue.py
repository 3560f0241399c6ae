"""What the synthetic world is made of: raw categories, their NYU40 ids, and colour families.

Colour families are shared across scenes on purpose: every chair of the world draws its colour from
the same few "chair" colours, every bedroom's walls from the same few paints, so a room's colours
say little about *which* room it is (as in real buildings).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NYU40_CLASSES: tuple[str, ...] = (
    "wall", "floor", "cabinet", "bed", "chair", "sofa", "table", "door", "window", "bookshelf",
    "picture", "counter", "blinds", "desk", "shelves", "curtain", "dresser", "pillow", "mirror",
    "floor mat", "clothes", "ceiling", "books", "refridgerator", "television", "paper", "towel",
    "shower curtain", "box", "whiteboard", "person", "night stand", "toilet", "sink", "lamp",
    "bathtub", "bag", "otherstructure", "otherfurniture", "otherprop",
)  # fmt: skip
"""NYU40 class names, index i = nyu40 id i + 1 (spelled as ScanNet's tsv spells them)."""

# ScanNet's label colour palette (util.py create_color_palette), index = nyu40 id.
NYU40_PALETTE = np.array(
    [
        (0, 0, 0), (174, 199, 232), (152, 223, 138), (31, 119, 180), (255, 187, 120),
        (188, 189, 34), (140, 86, 75), (255, 152, 150), (214, 39, 40), (197, 176, 213),
        (148, 103, 189), (196, 156, 148), (23, 190, 207), (178, 76, 76), (247, 182, 210),
        (66, 188, 102), (219, 219, 141), (140, 57, 197), (202, 185, 52), (51, 176, 203),
        (200, 54, 131), (92, 193, 61), (78, 71, 183), (172, 114, 82), (255, 127, 14),
        (91, 163, 138), (153, 98, 156), (140, 153, 101), (158, 218, 229), (100, 125, 154),
        (178, 127, 135), (120, 185, 128), (146, 111, 194), (44, 160, 44), (112, 128, 144),
        (96, 207, 209), (227, 119, 194), (213, 92, 176), (94, 106, 211), (82, 84, 163),
        (100, 85, 144),
    ],
    dtype=np.uint8,
)  # fmt: skip


@dataclass(frozen=True)
class Category:
    """A raw category as an annotator would type it, and where ScanNet's tsv maps it."""

    raw: str
    """Raw category (the aggregation file's `label`)."""
    nyu40_id: int
    """NYU40 id (1..40); ids outside the ScanNet-20 set are ignored by the benchmark."""
    movable: bool = False
    """Moved between rescans (chairs, stools, small things)."""


CATEGORIES: dict[str, Category] = {
    c.raw: c
    for c in (
        Category("wall", 1),
        Category("floor", 2),
        Category("ceiling", 22),
        Category("door", 8),
        Category("window", 9),
        Category("bed", 4),
        Category("chair", 5, movable=True),
        Category("office chair", 5, movable=True),
        Category("armchair", 5, movable=True),
        Category("stool", 40, movable=True),
        Category("table", 7),
        Category("coffee table", 7, movable=True),
        Category("dining table", 7),
        Category("desk", 14),
        Category("couch", 6),
        Category("cabinet", 3),
        Category("kitchen cabinets", 3),
        Category("file cabinet", 3),
        Category("bookshelf", 10),
        Category("kitchen counter", 12),
        Category("counter", 12),
        Category("picture", 11),
        Category("curtain", 16),
        Category("refrigerator", 24),
        Category("toilet", 33),
        Category("sink", 34),
        Category("bathtub", 36),
        Category("shower curtain", 28),
        Category("nightstand", 32),
        Category("dresser", 17),
        Category("wardrobe", 39),
        Category("trash can", 39, movable=True),
        Category("tv stand", 39),
        Category("radiator", 39),
        Category("lamp", 35, movable=True),
        Category("pillow", 18, movable=True),
        Category("box", 29, movable=True),
        Category("books", 23),
        Category("mirror", 19),
        Category("towel", 27),
        Category("tv", 25),
        Category("whiteboard", 30),
        Category("monitor", 40),
    )
}
"""Every raw category the world uses (the tsv has exactly these rows)."""


def nyu40_class(nyu40_id: int) -> str:
    """NYU40 class name of an id (1..40)."""
    return NYU40_CLASSES[nyu40_id - 1]


def _rgb(*hex_colours: str) -> tuple[tuple[float, float, float], ...]:
    return tuple(
        (int(h[0:2], 16) / 255.0, int(h[2:4], 16) / 255.0, int(h[4:6], 16) / 255.0)
        for h in hex_colours
    )


COLOUR_FAMILIES: dict[str, tuple[tuple[float, float, float], ...]] = {
    "paint": _rgb("ebe8e0", "e0dbcc", "cfd0d1", "dccdb3", "c4d2dc", "cfdcc3", "e6d9c8"),
    "tile_wall": _rgb("eeeeea", "d8dde0", "cfd8cf", "e2dcd0"),
    "ceiling": _rgb("f2f1ee", "e8e6e1"),
    "wood_floor": _rgb("8c6142", "a67b52", "73503a", "b89a74", "5e4030"),
    "tile_floor": _rgb("d9d9d4", "b3aea4", "8c8c8f", "c9bca5"),
    "carpet": _rgb("666b73", "594d47", "7f7a6b", "4d5566", "6b6358"),
    "wood": _rgb("996b42", "734d2e", "bf9e73", "e6e0d6", "4d3829", "d9c7a6"),
    "laminate": _rgb("e8e8e4", "bfbfbf", "d9cdb8", "8c8c8c", "f2efe6"),
    "fabric": _rgb("1f1f21", "66696e", "29334d", "733326", "4d5940", "8c8073"),
    "sofa": _rgb("737780", "bfb39e", "2e3a59", "5e3d2b", "4f5e4a", "998a80"),
    "bedding": _rgb("f0f0eb", "b8c9db", "d9ccb3", "a6a6ab", "d9b3b3"),
    "appliance": _rgb("ebebeb", "b3b5b8", "2b2b2e"),
    "ceramic": _rgb("f5f5f0", "ebebeb"),
    "metal": _rgb("333333", "b3b3b3", "4d4d4d"),
    "curtain": _rgb("d9ccb3", "8c8c91", "732626", "334d73", "4d6647", "e6e3d9"),
    "glass": _rgb("a6c2d9", "bfd1e0", "99b3c7"),
    "door": _rgb("f0ede6", "8c6647", "b39973", "d9d9d9"),
    "frame": _rgb("f5f5f5", "262626", "8c6647"),
    "plastic": _rgb("3366a6", "a63333", "33804d", "d9b333", "595959", "e6e6e6"),
    "cardboard": _rgb("b38c59", "a67f4d", "c29e6b"),
    "screen": _rgb("141417", "1f2126"),
    "white": _rgb("f7f7f5", "f0f0f0"),
    "towel": _rgb("f0f0eb", "7399bf", "bf7373", "99b380"),
}
"""Colour families (linear-ish RGB in [0, 1]); a scene picks one colour per (family, role)."""

BOOK_COLOURS = np.array(
    _rgb("8c1a1a", "1a3366", "e6d9b3", "1a5933", "d9a633", "262626", "6b4d99", "f2f2f2"),
    dtype=np.float32,
)
"""Book spines: a shelf of books is bands of these colours."""

PICTURE_COLOURS = np.array(
    _rgb("d94d33", "3373b3", "e6c74d", "4d9966", "262633", "f2ebe0", "a65980", "73a6bf"),
    dtype=np.float32,
)
"""Paintings and posters mix a few of these."""
