"""Oriented boxes (rotated about z only) and their surface meshes.

A room is the inside of an axis-aligned box (its six faces are the shell parts 0..5: walls at x=0,
x=Lx, y=0, y=Ly, the floor and the ceiling) plus furniture boxes (parts 6..). All parts of a scene
live in one `PartTable`: a dict of arrays indexed by part id, which the renderer, the colour
function and the mesher share.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgisnet.synth.texture import Material

NUM_SHELL_PARTS = 6


@dataclass
class Part:
    """One box of an object, in the object's frame (x = width, y = depth, front = +y, z up)."""

    center: np.ndarray
    """(3,) box centre, object frame, metres."""
    half: np.ndarray
    """(3,) half extents, metres."""
    material: Material
    """Its look."""


def rotation_z(yaw: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations about +z by `yaw` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )


def apply_rotation(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """`v @ r.T` for vectors v (..., 3) and a 3 × 3 rotation r, without BLAS (whose threads only
    add overhead for such thin products, and oversubscribe the cores of parallel workers)."""
    r = r.astype(v.dtype, copy=False)
    return v[..., 0:1] * r[:, 0] + v[..., 1:2] * r[:, 1] + v[..., 2:3] * r[:, 2]


def compile_parts(
    room_size_m: np.ndarray,
    shell_materials: list[Material],
    objects: list[tuple[int, np.ndarray, float, list[Part]]],
) -> dict[str, np.ndarray]:
    """The part table of a room: shell parts 0..5 then every object's boxes in room frame.

    `objects` holds `(object_id, position (3,), yaw, parts)`; shell part i belongs to object i.
    Shell parts get the room's centre and half size, so texture coordinates are room-centred.
    """
    size = np.asarray(room_size_m, dtype=np.float64)
    centers = [np.tile(size / 2, (NUM_SHELL_PARTS, 1))]
    halves = [np.tile(size / 2, (NUM_SHELL_PARTS, 1))]
    yaws = [np.zeros(NUM_SHELL_PARTS)]
    owners = [np.arange(NUM_SHELL_PARTS)]
    materials = list(shell_materials)
    for object_id, position, yaw, parts in objects:
        if not parts:
            continue
        local = np.array([p.center for p in parts], dtype=np.float64)
        centers.append(local @ rotation_z(np.float64(yaw)).T + position)
        halves.append(np.array([p.half for p in parts], dtype=np.float64))
        yaws.append(np.full(len(parts), yaw))
        owners.append(np.full(len(parts), object_id))
        materials.extend(p.material for p in parts)
    yaw = np.concatenate(yaws)
    return {
        "center": np.concatenate(centers).astype(np.float32),
        "half": np.concatenate(halves).astype(np.float32),
        "yaw": yaw,
        "cos": np.cos(yaw).astype(np.float32),
        "sin": np.sin(yaw).astype(np.float32),
        "object": np.concatenate(owners).astype(np.int64),
        "albedo": np.array([m.albedo for m in materials], dtype=np.float32),
        "accent": np.array([m.accent for m in materials], dtype=np.float32),
        "kind": np.array([m.kind for m in materials], dtype=np.int64),
        "freq": np.array([m.freq_per_m for m in materials], dtype=np.float32),
        "amp": np.array([m.amp for m in materials], dtype=np.float32),
        "seed": np.array([m.seed for m in materials], dtype=np.uint32),
        "room_size": size,
    }


def gather(table: dict[str, np.ndarray], key: str, part: np.ndarray) -> np.ndarray:
    """`table[key][part]` (np.take is several times faster than fancy indexing on rows)."""
    return np.take(table[key], part, axis=0)


def to_local(table: dict[str, np.ndarray], part: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Room-frame points → their parts' box-centred frames (shell parts: room-centred)."""
    d = world - gather(table, "center", part)
    c, s = table["cos"][part], table["sin"][part]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], 1)


def rotate_to_world(table: dict[str, np.ndarray], part: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Part-frame vectors → room frame."""
    c, s = table["cos"][part], table["sin"][part]
    return np.stack([c * v[:, 0] - s * v[:, 1], s * v[:, 0] + c * v[:, 1], v[:, 2]], 1)


def box_face(local: np.ndarray, half: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normal axis (0..2) and side (True = positive) of the box face each surface point lies on
    (the face it is closest to)."""
    r0, r1, r2 = (np.abs(local[:, k]) / np.maximum(half[:, k], 1e-6) for k in range(3))
    x_wins = (r0 >= r1) & (r0 >= r2)
    y_wins = ~x_wins & (r1 >= r2)
    axis = np.where(x_wins, 0, np.where(y_wins, 1, 2))
    along = np.where(x_wins, local[:, 0], np.where(y_wins, local[:, 1], local[:, 2]))
    return axis, along > 0


def face_normals(axis: np.ndarray, positive: np.ndarray) -> np.ndarray:
    """(N, 3) float32 unit normals of faces given by axis and side."""
    n = np.zeros((len(axis), 3), np.float32)
    n[np.arange(len(axis)), axis] = np.where(positive, 1.0, -1.0)
    return n


# Tangent axes of each face axis, ordered so ta × tb = +e_axis·_HANDED[axis].
_TANGENTS = ((1, 2), (0, 2), (0, 1))
_HANDED = (1, -1, 1)


def face_grid(
    half: np.ndarray, axis: int, sign: int, spacing_m: float, outward: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """A regular vertex grid on one box face and its triangles, wound so the normal points out
    of the box (`outward`) or into it (room shell). Returns `(local (M, 3), faces (T, 3))`."""
    ta, tb = _TANGENTS[axis]
    na = max(2, int(np.ceil(2 * half[ta] / spacing_m)) + 1)
    nb = max(2, int(np.ceil(2 * half[tb] / spacing_m)) + 1)
    ga, gb = np.meshgrid(
        np.linspace(-half[ta], half[ta], na), np.linspace(-half[tb], half[tb], nb), indexing="ij"
    )
    pts = np.zeros((na * nb, 3))
    pts[:, ta], pts[:, tb] = ga.ravel(), gb.ravel()
    pts[:, axis] = sign * half[axis]
    i, j = np.meshgrid(np.arange(na - 1), np.arange(nb - 1), indexing="ij")
    v00 = (i * nb + j).ravel()
    v10, v11, v01 = v00 + nb, v00 + nb + 1, v00 + 1
    tris = np.concatenate([np.stack([v00, v10, v11], 1), np.stack([v00, v11, v01], 1)])
    normal_sign = sign * (1 if outward else -1)
    if normal_sign * _HANDED[axis] < 0:
        tris = tris[:, ::-1]
    return pts, tris


@dataclass
class SurfaceMesh:
    """A triangulated surface of a room, every vertex tagged with its part."""

    world: np.ndarray
    """(N, 3) float64 vertices, room frame."""
    local: np.ndarray
    """(N, 3) part-frame coordinates (for textures)."""
    axis: np.ndarray
    """(N,) normal axis of the face in the part frame (0..2)."""
    positive: np.ndarray
    """(N,) bool, the face's side (its part-frame normal points along +axis)."""
    normal_world: np.ndarray
    """(N, 3) room-frame unit normals."""
    part: np.ndarray
    """(N,) part id."""
    faces: np.ndarray
    """(T, 3) int32 vertex indices."""


def mesh_parts(table: dict[str, np.ndarray], spacing_m: float) -> SurfaceMesh:
    """Mesh every part at `spacing_m`, dropping faces resting on the floor and vertices buried
    inside other parts (a scanner never sees them)."""
    locals_, axes, sides, parts, tris = [], [], [], [], []
    count = 0
    for p in range(len(table["half"])):
        half = table["half"][p].astype(np.float64)
        shell = p < NUM_SHELL_PARTS
        faces = (
            [(p // 2, -1 if p % 2 == 0 else 1)]
            if shell
            else [(a, s) for a in range(3) for s in (-1, 1)]
        )
        bottom = table["center"][p][2] - half[2]
        for axis, sign in faces:
            if not shell and axis == 2 and sign < 0 and bottom < 5e-3:
                continue
            pts, t = face_grid(half, axis, sign, spacing_m, outward=not shell)
            locals_.append(pts)
            axes.append(np.full(len(pts), axis))
            # Shell faces are seen from inside: their normal points against the box side.
            sides.append(np.full(len(pts), (sign > 0) != shell))
            parts.append(np.full(len(pts), p))
            tris.append(t + count)
            count += len(pts)
    local = np.concatenate(locals_).astype(np.float32)
    axis, positive = np.concatenate(axes), np.concatenate(sides)
    part = np.concatenate(parts)
    faces = np.concatenate(tris)
    world = rotate_to_world(table, part, local) + gather(table, "center", part)
    keep = ~buried(table, world, part)
    remap = np.cumsum(keep) - 1
    faces = faces[keep[faces].all(axis=1)]
    normal_local = face_normals(axis[keep], positive[keep])
    return SurfaceMesh(
        world=world[keep],
        local=local[keep],
        axis=axis[keep],
        positive=positive[keep],
        normal_world=rotate_to_world(table, part[keep], normal_local),
        part=part[keep],
        faces=remap[faces].astype(np.int32),
    )


def buried(
    table: dict[str, np.ndarray], world: np.ndarray, part: np.ndarray, eps_m: float = 1e-3
) -> np.ndarray:
    """True for furniture vertices strictly inside another furniture part, or outside the room.

    Shell vertices are never buried (furniture stays inside the room), so only furniture vertices
    are tested, each part's against the parts whose bounding spheres reach it.
    """
    size = table["room_size"]
    out = np.any((world < -eps_m) | (world > size + eps_m), axis=1)
    boxes = np.arange(NUM_SHELL_PARTS, len(table["half"]))
    centers = table["center"][boxes].astype(np.float64)
    reach = np.linalg.norm(table["half"][boxes].astype(np.float64), axis=1)
    close = np.linalg.norm(centers[:, None] - centers[None], axis=-1) < reach[:, None] + reach[None]
    order = np.argsort(part, kind="stable")
    starts = np.searchsorted(part[order], boxes)
    ends = np.searchsorted(part[order], boxes, side="right")
    for i, q in enumerate(boxes):
        half = table["half"][q].astype(np.float64) - eps_m
        for j in np.nonzero(close[i])[0]:
            if j == i:
                continue
            idx = order[starts[j] : ends[j]]
            local = to_local(table, np.full(len(idx), q), world[idx])
            out[idx[np.all(np.abs(local) < half, axis=1)]] = True
    return out
