"""The one colour function of the world: albedo × procedural texture × lighting.

Both the renderer (per pixel) and the mesh writer (per vertex) call `shade`, so a crop of a scan's
mesh has the colours of its images. Textures are functions of a point's coordinates in its part's
own box frame (so a moved chair keeps its texture) and of the face it lies on; lighting is a function
of room-frame position and normal, and changes per scan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgisnet.synth.catalogue import BOOK_COLOURS, PICTURE_COLOURS

KIND_PLAIN, KIND_WOOD, KIND_TILES, KIND_FABRIC, KIND_FOLDS = 0, 1, 2, 3, 4
KIND_BOOKS, KIND_PICTURE, KIND_GLASS, KIND_SCREEN = 5, 6, 7, 8
EMISSIVE_KINDS = (KIND_GLASS,)


@dataclass(frozen=True)
class Material:
    """How one box part looks."""

    albedo: tuple[float, float, float]
    """Base colour, RGB in [0, 1]."""
    kind: int = KIND_PLAIN
    """Texture pattern (one of the KIND_* constants)."""
    accent: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Second colour of the pattern (grout, grain, frame, shelf back)."""
    freq_per_m: float = 3.0
    """Pattern frequency, cycles per metre."""
    amp: float = 0.06
    """Pattern strength (relative brightness variation)."""
    seed: int = 0
    """Seed of the pattern's noise (< 2**24)."""


@dataclass(frozen=True)
class Lighting:
    """One scan's lighting (rescans of a room are lit differently)."""

    gain: float
    """Overall exposure."""
    tint: tuple[float, float, float]
    """Colour temperature as RGB multipliers."""
    ambient: float
    """Light reaching every surface."""
    sun_dir: tuple[float, float, float]
    """Unit direction daylight travels (from the windows into the room)."""
    sun: float
    """Daylight strength (also the brightness of window glass)."""
    lamp_pos_m: np.ndarray
    """(K, 3) ceiling lamp positions, room frame."""
    lamp_power: np.ndarray
    """(K,) lamp strengths (0 = off)."""
    lamp_falloff_m: float = 2.5
    """Distance at which a lamp's light has halved."""


def hash2(ix: np.ndarray, iy: np.ndarray, seed: np.ndarray | int) -> np.ndarray:
    """A float32 in [0, 1) per integer lattice point (ix, iy) and seed; platform independent."""
    # Through int64 first: float -> uint32 of a negative value is undefined behaviour.
    h = np.asarray(ix).astype(np.int64).astype(np.uint32) * np.uint32(0x8DA6B343)
    h ^= np.asarray(iy).astype(np.int64).astype(np.uint32) * np.uint32(0xD8163841)
    h ^= np.asarray(seed).astype(np.uint32) * np.uint32(0xCB1AB31F)
    h ^= h >> np.uint32(15)
    h *= np.uint32(0x2C1B3C6D)
    h ^= h >> np.uint32(12)
    h *= np.uint32(0x297A2D39)
    h ^= h >> np.uint32(15)
    return (h >> np.uint32(8)).astype(np.float32) * np.float32(1.0 / (1 << 24))


_LATTICE_BITS = 8
_LATTICE = hash2(
    np.arange(1 << (2 * _LATTICE_BITS)) >> _LATTICE_BITS,
    np.arange(1 << (2 * _LATTICE_BITS)) & ((1 << _LATTICE_BITS) - 1),
    0x51ED,
)
"""A 256 × 256 table of lattice values: value noise gathers from it instead of hashing."""


def value_noise2(x: np.ndarray, y: np.ndarray, seed: np.ndarray | int) -> np.ndarray:
    """Smooth 2-D value noise in [0, 1] (bilinear with a smoothstep fade between lattice points);
    the seed shifts the lattice, so the pattern repeats every 256 cycles."""
    fx, fy = np.floor(x), np.floor(y)
    s = np.asarray(seed).astype(np.int64)
    ix = fx.astype(np.int64) + s * 37
    iy = fy.astype(np.int64) + (s >> 8) * 101
    tx, ty = (x - fx).astype(np.float32), (y - fy).astype(np.float32)
    tx, ty = tx * tx * (3 - 2 * tx), ty * ty * (3 - 2 * ty)
    m = (1 << _LATTICE_BITS) - 1
    row0, row1 = (ix & m) << _LATTICE_BITS, ((ix + 1) & m) << _LATTICE_BITS
    col0, col1 = iy & m, (iy + 1) & m
    h00, h10 = _LATTICE[row0 | col0], _LATTICE[row1 | col0]
    h01, h11 = _LATTICE[row0 | col1], _LATTICE[row1 | col1]
    bottom = h00 + (h10 - h00) * tx
    top = h01 + (h11 - h01) * tx
    return bottom + (top - bottom) * ty


def tangent_pair(v: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The two components of v (N, 3) tangent to a face of normal axis `axis`, in axis order:
    (y, z) for x faces, (x, z) for y faces, (x, y) for z faces."""
    a = np.where(axis == 0, v[:, 1], v[:, 0])
    b = np.where(axis == 2, v[:, 1], v[:, 2])
    return a, b


def face_coordinates(
    local: np.ndarray, axis: np.ndarray, half: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per point on a face of axis `axis` of a box of half sizes `half`: tangent coordinates
    (a, b) in metres and the same normalised to [0, 1] over the face."""
    a, b = tangent_pair(local, axis)
    ha, hb = tangent_pair(half, axis)
    na = np.clip((a + ha) / np.maximum(2 * ha, 1e-6), 0, 1)
    nb = np.clip((b + hb) / np.maximum(2 * hb, 1e-6), 0, 1)
    return a, b, na, nb


def albedo_at(
    table: dict[str, np.ndarray],
    part: np.ndarray,
    local: np.ndarray,
    axis: np.ndarray,
    positive: np.ndarray,
) -> np.ndarray:
    """Textured albedo (N, 3) float32 of points on parts `part` with part-frame coordinates
    `local`, lying on the face of normal axis `axis` (0..2) on its `positive` side."""
    a, b, na, nb = face_coordinates(local, axis, np.take(table["half"], part, axis=0))
    kind = table["kind"][part]
    freq = table["freq"][part]
    amp = table["amp"][part][:, None]
    face = (2 * axis + positive).astype(np.uint32)
    seed = table["seed"][part] * np.uint32(7) + face
    albedo = np.take(table["albedo"], part, axis=0)
    accent = np.take(table["accent"], part, axis=0)
    fa, fb = a * freq, b * freq
    n1 = value_noise2(fa, fb, seed)[:, None]
    out = albedo * (1 + amp * (2 * n1 - 1))

    def at(k: int) -> np.ndarray:
        return np.nonzero(kind == k)[0]

    i = at(KIND_FABRIC)
    if len(i):
        grain = hash2(np.floor(a[i] * 250), np.floor(b[i] * 250), seed[i])[:, None]
        out[i] += albedo[i] * amp[i] * (grain - 0.5)
    i = at(KIND_WOOD)
    if len(i):
        w = 0.5 + 0.5 * np.sin(2 * np.pi * (fb[i] * 8 + 3.0 * n1[i, 0]))
        mix = (amp[i, 0] * 2.5 * w)[:, None]
        out[i] = albedo[i] * (1 - mix) + accent[i] * mix
    i = at(KIND_TILES)
    if len(i):
        ra, rb = fa[i] - np.floor(fa[i]), fb[i] - np.floor(fb[i])
        grout = np.minimum(np.minimum(ra, 1 - ra), np.minimum(rb, 1 - rb)) < 0.03
        tile = hash2(np.floor(fa[i]), np.floor(fb[i]), seed[i])[:, None]
        out[i] = np.where(grout[:, None], accent[i], albedo[i] * (1 + amp[i] * (2 * tile - 1)))
    i = at(KIND_FOLDS)
    if len(i):
        fold = np.sin(2 * np.pi * fa[i])[:, None]
        out[i] = albedo[i] * (0.85 + 0.15 * fold + amp[i] * (n1[i] - 0.5))
    i = at(KIND_BOOKS)
    if len(i):
        band = np.floor(fa[i])
        pick = hash2(band, band * 0 + 1, seed[i] // 7)
        colour = BOOK_COLOURS[(pick * len(BOOK_COLOURS)).astype(np.int64)]
        top = 0.55 + 0.45 * hash2(band, band * 0 + 2, seed[i] // 7)
        empty = nb[i] > top
        out[i] = np.where(empty[:, None], accent[i], colour * (0.8 + 0.3 * n1[i]))
    i = at(KIND_PICTURE)
    if len(i):
        s = (seed[i] // 7).astype(np.int64)
        c1 = PICTURE_COLOURS[s % 8]
        c2 = PICTURE_COLOURS[(s // 8 + 3) % 8]
        c3 = PICTURE_COLOURS[(s // 64 + 5) % 8]
        n2 = value_noise2(fa[i] * 2.3 + 17, fb[i] * 2.3, seed[i])[:, None]
        img = c1 * n1[i] + c2 * (1 - n1[i])
        img = np.where(n2 > 0.6, c3, img)
        border = np.minimum(np.minimum(na[i], 1 - na[i]), np.minimum(nb[i], 1 - nb[i])) < 0.05
        out[i] = np.where(border[:, None], accent[i], img)
    i = at(KIND_GLASS)
    if len(i):
        out[i] = albedo[i] * (0.85 + 0.25 * nb[i][:, None] + amp[i] * (n1[i] - 0.5))
    return np.clip(out, 0.0, 1.0).astype(np.float32)


def irradiance(light: Lighting, world: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Light (N,) reaching points `world` (room frame) with unit normals `normal`: ambient, daylight
    and ceiling lamps (Lambertian, no shadows)."""
    sun_dir = np.asarray(light.sun_dir, dtype=np.float32)
    e = np.full(len(world), light.ambient, dtype=np.float32)
    facing = normal[:, 0] * sun_dir[0] + normal[:, 1] * sun_dir[1] + normal[:, 2] * sun_dir[2]
    e += light.sun * np.maximum(0.0, -facing)
    for pos, power in zip(light.lamp_pos_m, light.lamp_power, strict=True):
        if power <= 0:
            continue
        to_lamp = pos.astype(np.float32) - world
        d2 = np.einsum("ij,ij->i", to_lamp, to_lamp)
        cos = np.einsum("ij,ij->i", to_lamp, normal) / np.sqrt(np.maximum(d2, 1e-6))
        e += power * np.maximum(cos, 0.0) / (1.0 + d2 / light.lamp_falloff_m**2)
    return e


def shade(
    table: dict[str, np.ndarray],
    light: Lighting,
    part: np.ndarray,
    local: np.ndarray,
    axis: np.ndarray,
    positive: np.ndarray,
    world: np.ndarray,
    normal_world: np.ndarray,
) -> np.ndarray:
    """Colour (N, 3) float32 in [0, 1] of surface points: textured albedo lit by `light`.
    `axis`/`positive` name the face of the part each point lies on (see `albedo_at`)."""
    albedo = albedo_at(table, part, local, axis, positive)
    e = irradiance(light, world.astype(np.float32), normal_world.astype(np.float32))
    emissive = np.isin(table["kind"][part], EMISSIVE_KINDS)
    e = np.where(emissive, 0.55 + 0.9 * light.sun, e)
    colour = albedo * e[:, None] * (light.gain * np.asarray(light.tint, dtype=np.float32))
    return np.clip(colour, 0.0, 1.0)
