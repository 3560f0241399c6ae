"""A vectorised ray caster for a room of oriented boxes: per pixel the nearest surface's depth and part.

Every pixel's ray first meets the room shell (the inside of an axis-aligned box, analytically), then
each furniture box is slab-tested against the pixels of its projected bounding rectangle only (a
box's image lies inside the projection of its corners), all of them at once in numpy. Boxes that
straddle the camera plane are clipped to the near plane first; `cast_bruteforce` tests every pixel against every box in
one broadcast and is the reference the tests compare with.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgisnet.geometry import Intrinsics
from cgisnet.synth.primitives import (
    NUM_SHELL_PARTS,
    apply_rotation,
    box_face,
    face_normals,
    gather,
    rotate_to_world,
    to_local,
)
from cgisnet.synth.texture import Lighting, shade

_NEAR_M = 1e-3
_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], np.float64)
# The 12 box edges: corner pairs differing in one coordinate (corner index bits = x, y, z).
_EDGES = np.array([(i, i | bit) for bit in (1, 2, 4) for i in range(8) if not i & bit])


@dataclass(frozen=True)
class Hits:
    """What each pixel's ray hits first."""

    z_m: np.ndarray
    """(H, W) float32 depth along the optical axis (the ray parameter: rays have unit z)."""
    part: np.ndarray
    """(H, W) int64 part id (0..5 = room shell)."""
    dirs: np.ndarray
    """(H, W, 3) float32 room-frame ray directions (unit z in the camera frame)."""


def camera_rays(intrinsics: Intrinsics) -> np.ndarray:
    """(H, W, 3) float32 camera-frame ray directions through pixel centres, z = 1."""
    v, u = np.mgrid[0 : intrinsics.height, 0 : intrinsics.width].astype(np.float32)
    x = (u - intrinsics.cx) / intrinsics.fx
    y = (v - intrinsics.cy) / intrinsics.fy
    return np.stack([x, y, np.ones_like(x)], axis=-1).astype(np.float32)


def _shell(table: dict[str, np.ndarray], origin: np.ndarray, d: np.ndarray):
    """Exit distance of rays from inside the room box, and the shell part they hit."""
    size = table["room_size"]
    t, positive = [], []
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            pos = d[..., k] > 0
            bound = np.where(pos, np.float32(size[k] - origin[k]), np.float32(-origin[k]))
            t.append(np.where(d[..., k] != 0, bound / d[..., k], np.float32(np.inf)))
            positive.append(pos)
    x_wins = (t[0] <= t[1]) & (t[0] <= t[2])
    y_wins = ~x_wins & (t[1] <= t[2])
    axis = np.where(x_wins, 0, np.where(y_wins, 1, 2))
    z = np.minimum(np.minimum(t[0], t[1]), t[2])
    side = np.where(x_wins, positive[0], np.where(y_wins, positive[1], positive[2]))
    return z.astype(np.float32), (2 * axis + side).astype(np.int64)


def _slab(d: np.ndarray, origin_local: np.ndarray, half: np.ndarray, yaw: float) -> np.ndarray:
    """Entry distance of rays (…, 3) from `origin_local` into a box, or +inf where they miss."""
    c, s = np.float32(np.cos(yaw)), np.float32(np.sin(yaw))
    dl = (c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2])
    t_near = np.full(d.shape[:-1], -np.inf, np.float32)
    t_far = np.full(d.shape[:-1], np.inf, np.float32)
    with np.errstate(divide="ignore", invalid="ignore"):
        for k in range(3):
            inv = np.float32(1.0) / dl[k]
            t1 = (np.float32(-half[k] - origin_local[k])) * inv
            t2 = (np.float32(half[k] - origin_local[k])) * inv
            np.maximum(t_near, np.minimum(t1, t2), out=t_near)
            np.minimum(t_far, np.maximum(t1, t2), out=t_far)
    return np.where((t_near <= t_far) & (t_near > _NEAR_M), t_near, np.float32(np.inf))


def _local_origin(table: dict[str, np.ndarray], q: int, origin: np.ndarray) -> np.ndarray:
    return to_local(table, np.array([q]), origin[None])[0]


def _pixel_rects(table: dict[str, np.ndarray], pose: np.ndarray, intr: Intrinsics) -> np.ndarray:
    """(B, 4) int pixel rectangles [u0, u1, v0, v1) that may see each furniture box (empty when
    u1 <= u0 or v1 <= v0): the bounding rectangle of the projection of the box clipped to the
    half-space in front of the camera (corners in front plus edge crossings of the near plane)."""
    centers = table["center"][NUM_SHELL_PARTS:].astype(np.float64)
    half = table["half"][NUM_SHELL_PARTS:].astype(np.float64)
    c = table["cos"][NUM_SHELL_PARTS:, None].astype(np.float64)
    s = table["sin"][NUM_SHELL_PARTS:, None].astype(np.float64)
    lx, ly, lz = (_CORNERS[None] * half[:, None]).transpose(2, 0, 1)
    world = np.stack([c * lx - s * ly, s * lx + c * ly, lz], -1) + centers[:, None]
    cam = apply_rotation(pose[:3, :3].T, world - pose[:3, 3])  # (B, 8, 3)
    a, b = cam[:, _EDGES[:, 0]], cam[:, _EDGES[:, 1]]  # (B, 12, 3)
    za, zb = a[..., 2:3], b[..., 2:3]
    with np.errstate(divide="ignore", invalid="ignore"):
        crossing = a + (_NEAR_M - za) / (zb - za) * (b - a)
    crossing_ok = (za > _NEAR_M) != (zb > _NEAR_M)
    pts = np.concatenate([cam, crossing], axis=1)  # (B, 20, 3)
    ok = np.concatenate([cam[..., 2] > _NEAR_M, crossing_ok[..., 0]], axis=1)
    z = np.where(ok, pts[..., 2], 1.0)
    u = np.where(ok, intr.fx * pts[..., 0] / z + intr.cx, np.nan)
    v = np.where(ok, intr.fy * pts[..., 1] / z + intr.cy, np.nan)
    seen = ok.any(axis=1)
    rects = np.zeros((len(centers), 4), np.int64)
    with np.errstate(invalid="ignore"):
        lo_u, hi_u = np.nanmin(u[seen], 1), np.nanmax(u[seen], 1)
        lo_v, hi_v = np.nanmin(v[seen], 1), np.nanmax(v[seen], 1)
    big = 1e6  # rays nearly parallel to the image plane project far away: clip before int
    rects[seen, 0] = np.floor(np.clip(lo_u, -big, big)) - 1
    rects[seen, 1] = np.ceil(np.clip(hi_u, -big, big)) + 2
    rects[seen, 2] = np.floor(np.clip(lo_v, -big, big)) - 1
    rects[seen, 3] = np.ceil(np.clip(hi_v, -big, big)) + 2
    rects[:, :2] = np.clip(rects[:, :2], 0, intr.width)
    rects[:, 2:] = np.clip(rects[:, 2:], 0, intr.height)
    return rects


def cast(
    table: dict[str, np.ndarray], pose: np.ndarray, intr: Intrinsics, rays: np.ndarray
) -> Hits:
    """Nearest hit per pixel for a camera at room-frame camera-to-world `pose`."""
    origin = pose[:3, 3]
    d = apply_rotation(pose[:3, :3], rays)
    z, part = _shell(table, origin, d)
    rects = _pixel_rects(table, pose, intr)
    for b in np.nonzero((rects[:, 1] > rects[:, 0]) & (rects[:, 3] > rects[:, 2]))[0]:
        u0, u1, v0, v1 = rects[b]
        q = NUM_SHELL_PARTS + b
        t = _slab(
            d[v0:v1, u0:u1], _local_origin(table, q, origin), table["half"][q], table["yaw"][q]
        )
        zs, ps = z[v0:v1, u0:u1], part[v0:v1, u0:u1]
        closer = t < zs
        zs[closer] = t[closer]
        ps[closer] = q
    return Hits(z, part, d)


def cast_bruteforce(
    table: dict[str, np.ndarray], pose: np.ndarray, intr: Intrinsics, rays: np.ndarray
) -> Hits:
    """Reference: every pixel against every box in one broadcast (slow, small images only)."""
    origin = pose[:3, 3]
    d = apply_rotation(pose[:3, :3], rays).reshape(-1, 3)
    z, part = _shell(table, origin, d)
    boxes = np.arange(NUM_SHELL_PARTS, len(table["half"]))
    if len(boxes):
        ol = to_local(table, boxes, np.tile(origin, (len(boxes), 1)))
        yaw = table["yaw"][boxes]
        c, s = np.cos(yaw).astype(np.float32), np.sin(yaw).astype(np.float32)
        dl = np.stack(
            [
                c * d[:, None, 0] + s * d[:, None, 1],
                -s * d[:, None, 0] + c * d[:, None, 1],
                np.broadcast_to(d[:, None, 2], (len(d), len(boxes))),
            ],
            -1,
        )
        half = table["half"][boxes].astype(np.float32)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half - ol.astype(np.float32)) / dl
            t2 = (half - ol.astype(np.float32)) / dl
        t_near = np.minimum(t1, t2).max(-1)
        t_far = np.maximum(t1, t2).min(-1)
        t = np.where((t_near <= t_far) & (t_near > _NEAR_M), t_near, np.inf)
        best = np.argmin(t, axis=1)
        tb = t[np.arange(len(d)), best]
        closer = tb < z
        z = np.where(closer, tb, z).astype(np.float32)
        part = np.where(closer, boxes[best], part)
    shape = rays.shape[:2]
    return Hits(z.reshape(shape), part.reshape(shape), d.reshape(*shape, 3))


def surface_points(
    table: dict[str, np.ndarray], pose: np.ndarray, hits: Hits
) -> tuple[np.ndarray, ...]:
    """Flattened hit points: `(part, local, axis, positive, world, normal_world)` (see
    `primitives.box_face` for axis/positive)."""
    d = hits.dirs.reshape(-1, 3)
    world = pose[:3, 3].astype(np.float32) + d * hits.z_m.reshape(-1, 1)
    part = hits.part.reshape(-1)
    local = to_local(table, part, world)
    axis, positive = box_face(local, gather(table, "half", part))
    shell = part < NUM_SHELL_PARTS
    axis[shell] = part[shell] // 2
    positive[shell] = part[shell] % 2 == 0
    normal_world = rotate_to_world(table, part, face_normals(axis, positive))
    return part, local, axis, positive, world, normal_world


def render_color(
    table: dict[str, np.ndarray],
    light: Lighting,
    pose: np.ndarray,
    hits: Hits,
) -> np.ndarray:
    """(H, W, 3) float32 noiseless colour in [0, 1] of the surfaces `hits` (cast from `pose`)."""
    rgb = shade(table, light, *surface_points(table, pose, hits))
    return rgb.reshape(*hits.z_m.shape, 3)
