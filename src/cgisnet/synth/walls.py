"""Wall-mounted things: doors, windows, pictures, curtains, radiators, mirrors, towels, boards.

Frame of a wall item: x along the wall, y out of the wall into the room (the wall surface is
y = 0), z = height above the floor; parts sit at y >= 0. Builders return the same
`[(raw_category, parts), ...]` groups as `furniture.py`.
"""

from __future__ import annotations

from cgisnet.synth.furniture import Groups, Style, box
from cgisnet.synth.texture import (
    KIND_FABRIC,
    KIND_FOLDS,
    KIND_GLASS,
    KIND_PICTURE,
    KIND_WOOD,
    Material,
)


def _frame(w: float, z0: float, h: float, t: float, depth: float, mat) -> list:
    """Four bars around a w × h opening whose bottom is at z0."""
    return [
        box(-w / 2 - t / 2, depth / 2, z0 - t, t, depth, h + 2 * t, mat),
        box(w / 2 + t / 2, depth / 2, z0 - t, t, depth, h + 2 * t, mat),
        box(0, depth / 2, z0 + h, w, depth, t, mat),
        box(0, depth / 2, z0 - t, w, depth, t, mat),
    ]


def door(rng, st: Style) -> Groups:
    w, h = rng.uniform(0.8, 0.95), rng.uniform(2.0, 2.1)
    panel = st.material("door", KIND_WOOD, "door", freq_per_m=1.5, amp=0.04)
    frame = st.material("frame", role="door_frame", amp=0.02)
    parts = [
        box(0, 0.02, 0, w, 0.04, h, panel),
        box(w / 2 - 0.08, 0.06, 1.0, 0.1, 0.04, 0.03, frame),
    ]
    # Jambs and header of the door frame (no bottom bar: the floor is there).
    parts += [box(s * (w / 2 + 0.03), 0.03, 0, 0.06, 0.06, h + 0.06, frame) for s in (-1, 1)]
    parts.append(box(0, 0.03, h, w, 0.06, 0.06, frame))
    return [("door", parts)]


def window(rng, st: Style) -> Groups:
    w, h = rng.uniform(0.8, 1.8), rng.uniform(1.0, 1.4)
    z0 = rng.uniform(0.8, 1.0)
    glass = st.material("glass", KIND_GLASS, "window", freq_per_m=1.0, amp=0.1)
    frame = st.material("frame", role="window_frame", amp=0.02)
    parts = [box(0, 0.01, z0, w, 0.02, h, glass), *_frame(w, z0, h, 0.05, 0.05, frame)]
    if w > 1.2:
        parts.append(box(0, 0.025, z0, 0.04, 0.05, h, frame))
    parts.append(box(0, 0.07, z0 - 0.09, w + 0.14, 0.14, 0.04, frame))
    return [("window", parts)]


def picture(rng, st: Style) -> Groups:
    w, h = rng.uniform(0.3, 1.0), rng.uniform(0.3, 0.8)
    z0 = rng.uniform(1.2, 1.9 - h / 2)
    # Each painting its own mix of a few shared colours; the frame colour is the scene's.
    frame = st.colour("frame", "picture")
    mat = Material(
        frame, KIND_PICTURE, frame, float(rng.uniform(2, 5)), 0.0, int(rng.integers(1 << 24))
    )
    return [("picture", [box(0, 0.0125, z0, w, 0.025, h, mat)])]


def curtain(rng, st: Style, height: tuple[float, float] = (0.3, 2.3)) -> Groups:
    """A drawn-back curtain panel (`height` = bottom, top)."""
    w = rng.uniform(0.3, 0.5)
    mat = st.material("curtain", KIND_FOLDS, "curtain", freq_per_m=rng.uniform(5, 8), amp=0.06)
    return [("curtain", [box(0, 0.08, height[0], w, 0.06, height[1] - height[0], mat)])]


def radiator(rng, st: Style) -> Groups:
    w = rng.uniform(0.6, 1.2)
    mat = st.material("white", KIND_FOLDS, "radiator", freq_per_m=25.0, amp=0.05)
    return [("radiator", [box(0, 0.06, 0.12, w, 0.1, rng.uniform(0.45, 0.6), mat)])]


def mirror(rng, st: Style) -> Groups:
    w, h = rng.uniform(0.5, 0.8), rng.uniform(0.6, 0.9)
    mat = st.material("glass", KIND_FABRIC, "mirror", freq_per_m=2.0, amp=0.03)
    return [("mirror", [box(0, 0.01, 1.1, w, 0.02, h, mat)])]


def towel(rng, st: Style) -> Groups:
    mat = st.material("towel", KIND_FABRIC, "towel", freq_per_m=10.0, amp=0.08)
    return [
        ("towel", [box(0, 0.03, 0.9, rng.uniform(0.35, 0.55), 0.04, rng.uniform(0.5, 0.8), mat)])
    ]


def whiteboard(rng, st: Style) -> Groups:
    w = rng.uniform(1.2, 2.0)
    mat = st.material("white", KIND_FABRIC, "whiteboard", freq_per_m=2.0, amp=0.02)
    return [("whiteboard", [box(0, 0.015, 0.9, w, 0.03, w * 0.6, mat)])]
