"""Builders of storage, appliances, bathroom fixtures, lamps and small things (same conventions
as `furniture.py`: object frame, front = +y, groups of labelled boxes)."""

from __future__ import annotations

from cgisnet.synth.furniture import Groups, Style, box
from cgisnet.synth.texture import (
    KIND_BOOKS,
    KIND_FABRIC,
    KIND_FOLDS,
    KIND_PLAIN,
    KIND_SCREEN,
    KIND_WOOD,
    Material,
)


def _case(rng, st: Style, raw: str, size, family: str, fronts: int, kind=KIND_PLAIN) -> Groups:
    """A cabinet-like body with `fronts` drawer/door panels on its front."""
    w, d, h = (rng.uniform(*r) for r in size)
    body = st.material(family, kind, raw)
    front = st.material(family, kind, raw + "_front", amp=0.03)
    parts = [box(0, 0, 0, w, d, h, body)]
    for i in range(fronts):
        z0 = 0.05 + i * (h - 0.05) / fronts
        parts.append(
            box(0, d / 2 + 0.008, z0 + 0.01, w - 0.04, 0.016, (h - 0.05) / fronts - 0.02, front)
        )
    return [(raw, parts)]


def cabinet(rng, st):
    return _case(rng, st, "cabinet", ((0.6, 1.2), (0.4, 0.55), (0.8, 1.2)), "wood", 2, KIND_WOOD)


def file_cabinet(rng, st):
    return _case(rng, st, "file cabinet", ((0.4, 0.5), (0.5, 0.65), (0.7, 1.3)), "laminate", 3)


def nightstand(rng, st):
    return _case(
        rng, st, "nightstand", ((0.4, 0.55), (0.35, 0.45), (0.5, 0.65)), "wood", 2, KIND_WOOD
    )


def dresser(rng, st):
    return _case(rng, st, "dresser", ((0.9, 1.4), (0.45, 0.55), (0.75, 1.0)), "wood", 3, KIND_WOOD)


def wardrobe(rng, st):
    return _case(rng, st, "wardrobe", ((0.9, 1.8), (0.55, 0.62), (1.9, 2.2)), "wood", 1, KIND_WOOD)


def tv_stand(rng, st):
    groups = _case(rng, st, "tv stand", ((1.2, 1.8), (0.4, 0.5), (0.45, 0.6)), "wood", 1, KIND_WOOD)
    top = float(groups[0][1][0].half[2] * 2)
    tw = rng.uniform(0.9, 1.3)
    screen = st.material("screen", KIND_SCREEN, "tv", amp=0.04)
    groups.append(
        (
            "tv",
            [
                box(0, 0, top, 0.3, 0.2, 0.05, screen),
                box(0, 0, top + 0.05, tw, 0.06, tw * 0.57, screen),
            ],
        )
    )
    return groups


def fridge(rng, st):
    return _case(rng, st, "refrigerator", ((0.6, 0.8), (0.65, 0.75), (1.7, 1.95)), "appliance", 2)


def trash_can(rng, st):
    w, h = rng.uniform(0.25, 0.35), rng.uniform(0.35, 0.6)
    return [("trash can", [box(0, 0, 0, w, w, h, st.material("plastic", role="trash"))])]


def cardboard_box(rng, st):
    w, d, h = rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.5), rng.uniform(0.2, 0.45)
    return [("box", [box(0, 0, 0, w, d, h, st.material("cardboard", amp=0.08))])]


def bookshelf(rng, st: Style) -> Groups:
    w, d, h = rng.uniform(0.7, 1.2), rng.uniform(0.3, 0.4), rng.uniform(1.5, 2.1)
    wood = st.material("wood", KIND_WOOD, "bookshelf")
    t, shelves = 0.025, int(rng.integers(4, 6))
    parts = [box(s * (w / 2 - t / 2), 0, 0, t, d, h, wood) for s in (-1, 1)]
    parts += [box(0, -d / 2 + t / 4, 0, w - 2 * t, t / 2, h, wood)]
    gap = (h - t) / shelves
    parts += [box(0, 0, i * gap, w - 2 * t, d, t, wood) for i in range(shelves + 1)]
    books = []
    for i in range(shelves):
        if rng.random() < 0.8:
            fill = rng.uniform(0.5, 0.95) * (w - 2 * t)
            x = -w / 2 + t + fill / 2 + rng.uniform(0, (w - 2 * t) - fill)
            mat = Material(
                st.colour("wood"),
                KIND_BOOKS,
                tuple(0.5 * c for c in st.colour("wood")),
                30.0,
                0.0,
                int(rng.integers(1 << 24)),
            )
            books.append(
                ("books", [box(x, 0.02, i * gap + t, fill, d - 0.06, gap - t - 0.03, mat)])
            )
    return [("bookshelf", parts), *books]


def counter_run(rng, st: Style) -> Groups:
    """Base kitchen cabinets, a counter top over them and (often) a sink set into it."""
    w = rng.uniform(1.2, 2.6)
    body = st.material("laminate", role="kitchen", amp=0.03)
    front = st.material("laminate", role="kitchen_front", amp=0.03)
    top = st.material("tile_floor", role="countertop", freq_per_m=8.0, amp=0.08)
    n = max(1, round(w / 0.6))
    cabinets = [box(0, -0.01, 0, w, 0.56, 0.86, body)]
    cabinets += [
        box(-w / 2 + (i + 0.5) * w / n, 0.278, 0.1, w / n - 0.03, 0.016, 0.72, front)
        for i in range(n)
    ]
    groups: Groups = [
        ("kitchen cabinets", cabinets),
        ("kitchen counter", [box(0, 0.0, 0.86, w + 0.02, 0.62, 0.04, top)]),
    ]
    if rng.random() < 0.7:
        steel = st.material("appliance", role="sink", amp=0.03)
        groups.append(
            (
                "sink",
                [box(rng.uniform(-w / 2 + 0.4, w / 2 - 0.4), 0.0, 0.9, 0.55, 0.42, 0.03, steel)],
            )
        )
    if rng.random() < 0.6:  # wall cabinets above, against the same wall
        groups.append(("kitchen cabinets", [box(0, -0.135, 1.45, w, 0.35, 0.7, body)]))
    return groups


def toilet(rng, st: Style) -> Groups:
    white = st.material("ceramic", amp=0.02)
    return [
        (
            "toilet",
            [box(0, 0.05, 0, 0.38, 0.5, 0.4, white), box(0, -0.2, 0.4, 0.42, 0.18, 0.38, white)],
        )
    ]


def vanity(rng, st: Style) -> Groups:
    w = rng.uniform(0.55, 1.0)
    body = _case(rng, st, "cabinet", ((w, w), (0.45, 0.48), (0.8, 0.82)), "laminate", 1)
    basin = st.material("ceramic", amp=0.02)
    return [*body, ("sink", [box(0, 0.0, 0.82, min(0.5, w - 0.05), 0.4, 0.12, basin)])]


def bathtub(rng, st: Style) -> Groups:
    w, d, h, t = rng.uniform(1.5, 1.75), rng.uniform(0.7, 0.8), rng.uniform(0.5, 0.6), 0.08
    white = st.material("ceramic", amp=0.02)
    parts = [box(0, 0, 0, w, d, 0.1, white)]
    parts += [box(s * (w / 2 - t / 2), 0, 0, t, d, h, white) for s in (-1, 1)]
    parts += [box(0, s * (d / 2 - t / 2), 0, w - 2 * t, t, h, white) for s in (-1, 1)]
    curtain = st.material("curtain", KIND_FOLDS, "shower", freq_per_m=6.0)
    return [
        ("bathtub", parts),
        ("shower curtain", [box(0, d / 2 + 0.02, 0.35, w, 0.02, 1.6, curtain)]),
    ]


def floor_lamp(rng, st: Style) -> Groups:
    metal, shade = st.material("metal", role="lamp"), st.material("white", KIND_FABRIC, "lampshade")
    return [
        (
            "lamp",
            [
                box(0, 0, 0, 0.3, 0.3, 0.03, metal),
                box(0, 0, 0.03, 0.03, 0.03, 1.4, metal),
                box(0, 0, 1.4, 0.4, 0.4, 0.3, shade),
            ],
        )
    ]


def table_lamp(rng, st: Style) -> Groups:
    metal, shade = st.material("metal", role="lamp"), st.material("white", KIND_FABRIC, "lampshade")
    return [
        ("lamp", [box(0, 0, 0, 0.12, 0.12, 0.3, metal), box(0, 0, 0.3, 0.28, 0.28, 0.22, shade)])
    ]


def monitor(rng, st: Style) -> Groups:
    screen, w = st.material("screen", KIND_SCREEN, "monitor", amp=0.03), rng.uniform(0.5, 0.65)
    return [
        (
            "monitor",
            [box(0, 0, 0, 0.2, 0.15, 0.1, screen), box(0, 0, 0.1, w, 0.04, w * 0.6, screen)],
        )
    ]


def pillow(rng, st: Style) -> Groups:
    mat = st.material("sofa", KIND_FABRIC, "cushion", freq_per_m=5.0)
    return [("pillow", [box(0, 0, 0, rng.uniform(0.35, 0.5), 0.15, rng.uniform(0.3, 0.45), mat)])]


def ceiling_light(rng, st: Style) -> Groups:
    return [
        ("lamp", [box(0, 0, -0.06, 0.45, 0.45, 0.06, st.material("white", role="light", amp=0.01))])
    ]
