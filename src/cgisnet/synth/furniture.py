"""Object builders (tables, seating, beds; storage and fixtures are in `storage.py`): each
returns one or more labelled groups of boxes in the object's frame.

Object frame: origin at the centre of the footprint on the floor, x = width, y = depth with the
front facing +y, z up. A builder returns `[(raw_category, parts), ...]`: the first group is the
object itself, later ones are separate objects that travel with it (books on a bookshelf, the sink
of a counter run). Sizes are drawn from ranges typical of real furniture.
"""

from __future__ import annotations

import zlib

import numpy as np

from cgisnet.synth.catalogue import COLOUR_FAMILIES
from cgisnet.synth.primitives import Part
from cgisnet.synth.texture import (
    KIND_FABRIC,
    KIND_PLAIN,
    KIND_WOOD,
    Material,
)

Groups = list[tuple[str, list[Part]]]


class Style:
    """A colour scheme: one colour per (family, role), shared by every object using it, drawn from
    the world-wide family (optionally a room type's preferred subset).

    The colour of a (family, role) is a function of `style_seed` alone, not of the order objects
    ask for it, so two rooms of one scheme (offices of one building) have the same colours however
    differently they are furnished. `rng` only draws per-instance texture seeds.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        prefer: dict[str, tuple[int, ...]] | None = None,
        style_seed: int = 0,
        jitter: float = 0.0,
        jitter_seed: int = 0,
    ):
        self.rng = rng
        self.prefer = prefer or {}
        self.style_seed = style_seed
        self.jitter, self.jitter_seed = jitter, jitter_seed
        """Per room, each colour times a factor in 1 ± `jitter` per channel, drawn from
        (`jitter_seed`, family, role): another batch of paint, a faded cover."""
        self._chosen: dict[tuple[str, str], np.ndarray] = {}

    def colour(self, family: str, role: str = "") -> tuple[float, float, float]:
        key = (family, role)
        if key not in self._chosen:
            pick = np.random.default_rng(
                [self.style_seed, zlib.crc32(family.encode()), zlib.crc32(role.encode())]
            )
            options = self.prefer.get(family, tuple(range(len(COLOUR_FAMILIES[family]))))
            base = np.array(COLOUR_FAMILIES[family][int(pick.choice(options))])
            # Small variation: close to the family colour, never a unique signature.
            colour = base * pick.uniform(0.95, 1.05, 3)
            if self.jitter > 0:
                room = np.random.default_rng(
                    [self.jitter_seed, zlib.crc32(family.encode()), zlib.crc32(role.encode())]
                )
                colour = colour * room.uniform(1 - self.jitter, 1 + self.jitter, 3)
            self._chosen[key] = np.clip(colour, 0, 1)
        return tuple(float(x) for x in self._chosen[key])

    def material(
        self,
        family: str,
        kind: int = KIND_PLAIN,
        role: str = "",
        accent: str | None = None,
        freq_per_m: float = 3.0,
        amp: float = 0.05,
    ) -> Material:
        accent_rgb = (
            self.colour(accent, role)
            if accent
            else tuple(0.6 * c for c in self.colour(family, role))
        )
        return Material(
            self.colour(family, role),
            kind,
            accent_rgb,
            freq_per_m,
            amp,
            int(self.rng.integers(1 << 24)),
        )


def box(x: float, y: float, z0: float, w: float, d: float, h: float, mat: Material) -> Part:
    """A part from its footprint centre (x, y), bottom height z0 and full sizes."""
    return Part(np.array([x, y, z0 + h / 2]), np.array([w / 2, d / 2, h / 2]), mat)


def _legs(w: float, d: float, h: float, t: float, inset: float, mat: Material) -> list[Part]:
    xs, ys = (
        (-w / 2 + inset + t / 2, w / 2 - inset - t / 2),
        (-d / 2 + inset + t / 2, d / 2 - inset - t / 2),
    )
    return [box(x, y, 0, t, t, h, mat) for x in xs for y in ys]


def table(rng, st: Style, raw="table", size=((1.2, 1.8), (0.7, 1.0), (0.72, 0.76))) -> Groups:
    w, d, h = (rng.uniform(*r) for r in size)
    top = st.material("wood", KIND_WOOD, "table", freq_per_m=2.0, amp=0.08)
    legs = st.material("metal", role="legs")
    return [(raw, [box(0, 0, h - 0.04, w, d, 0.04, top), *_legs(w, d, h - 0.04, 0.05, 0.05, legs)])]


def coffee_table(rng, st: Style) -> Groups:
    return table(rng, st, "coffee table", ((0.8, 1.2), (0.45, 0.65), (0.4, 0.48)))


def dining_table(rng, st: Style) -> Groups:
    return table(rng, st, "dining table", ((1.4, 2.6), (0.85, 1.1), (0.72, 0.76)))


def desk(rng, st: Style) -> Groups:
    w, d, h = rng.uniform(1.1, 1.6), rng.uniform(0.6, 0.8), rng.uniform(0.72, 0.76)
    top = st.material("laminate", KIND_PLAIN, "desk", amp=0.03)
    side = st.material("laminate", KIND_PLAIN, "desk_side", amp=0.03)
    parts = [box(0, 0, h - 0.03, w, d, 0.03, top)]
    parts += [box(s * (w / 2 - 0.015), 0, 0, 0.03, d, h - 0.03, side) for s in (-1, 1)]
    if rng.random() < 0.6:  # a drawer block under one side
        parts.append(box(w / 2 - 0.25, 0, 0, 0.4, d - 0.06, h - 0.1, side))
    return [("desk", parts)]


def chair(rng, st: Style) -> Groups:
    w, d = rng.uniform(0.42, 0.5), rng.uniform(0.42, 0.5)
    seat_h, back_h = rng.uniform(0.43, 0.47), rng.uniform(0.82, 0.95)
    fabric = st.material("fabric", KIND_FABRIC, "chair", freq_per_m=6.0, amp=0.06)
    frame = st.material("wood", KIND_WOOD, "chair_frame", freq_per_m=3.0)
    parts = [
        box(0, 0, seat_h - 0.05, w, d, 0.05, fabric),
        *_legs(w, d, seat_h - 0.05, 0.035, 0.01, frame),
    ]
    parts.append(box(0, -d / 2 + 0.02, seat_h, w, 0.04, back_h - seat_h, fabric))
    return [("chair", parts)]


def office_chair(rng, st: Style) -> Groups:
    w = rng.uniform(0.48, 0.56)
    seat_h = rng.uniform(0.45, 0.52)
    fabric = st.material("fabric", KIND_FABRIC, "office_chair", freq_per_m=8.0, amp=0.05)
    metal = st.material("metal", role="office_chair")
    parts = [
        box(0, 0, seat_h - 0.08, w, w, 0.08, fabric),
        box(0, 0, 0.08, 0.06, 0.06, seat_h - 0.16, metal),
        box(0, 0, 0.02, 0.62, 0.06, 0.06, metal),
        box(0, 0, 0.02, 0.06, 0.62, 0.06, metal),
        box(0, -w / 2 + 0.03, seat_h + 0.05, w * 0.9, 0.06, rng.uniform(0.45, 0.6), fabric),
    ]
    return [("office chair", parts)]


def stool(rng, st: Style) -> Groups:
    w, h = rng.uniform(0.32, 0.4), rng.uniform(0.6, 0.75)
    seat = st.material("wood", KIND_WOOD, "stool")
    legs = st.material("metal", role="stool")
    return [
        ("stool", [box(0, 0, h - 0.04, w, w, 0.04, seat), *_legs(w, w, h - 0.04, 0.03, 0.02, legs)])
    ]


def _sofa(rng, st: Style, raw: str, width: tuple[float, float]) -> Groups:
    w, d = rng.uniform(*width), rng.uniform(0.8, 0.95)
    fabric = st.material("sofa", KIND_FABRIC, "sofa", freq_per_m=5.0, amp=0.06)
    back_h, arm = rng.uniform(0.75, 0.9), 0.16
    parts = [
        box(0, 0.08, 0, w - 2 * arm, d - 0.16, 0.43, fabric),
        box(0, -d / 2 + 0.09, 0, w, 0.18, back_h, fabric),
        *(box(s * (w / 2 - arm / 2), 0.09, 0, arm, d - 0.18, 0.6, fabric) for s in (-1, 1)),
    ]
    return [(raw, parts)]


def couch(rng, st: Style) -> Groups:
    return _sofa(rng, st, "couch", (1.7, 2.4))


def armchair(rng, st: Style) -> Groups:
    return _sofa(rng, st, "armchair", (0.8, 0.95))


def bed(rng, st: Style) -> Groups:
    w = rng.choice([0.95, 1.4, 1.6, 1.8]) + rng.uniform(-0.03, 0.03)
    d = rng.uniform(1.95, 2.1)
    frame = st.material("wood", KIND_WOOD, "bed")
    sheet = st.material("bedding", KIND_FABRIC, "bed", freq_per_m=4.0, amp=0.04)
    parts = [
        box(0, 0, 0, w, d, 0.3, frame),
        box(0, 0.02, 0.3, w - 0.04, d - 0.08, 0.22, sheet),
        box(0, -d / 2 + 0.03, 0, w + 0.04, 0.06, rng.uniform(0.9, 1.1), frame),
    ]
    pillow = st.material("bedding", KIND_FABRIC, "pillow", freq_per_m=4.0, amp=0.04)
    n = 1 if w < 1.2 else 2
    xs = [0.0] if n == 1 else [-w / 4, w / 4]
    pillows = [
        ("pillow", [box(x, -d / 2 + 0.3, 0.52, min(0.6, w / n - 0.1), 0.38, 0.12, pillow)])
        for x in xs
    ]
    return [("bed", parts), *pillows]
