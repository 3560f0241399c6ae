"""A hand-held scanning trajectory through a furnished room.

The operator walks between random free spots (shortest paths on a clearance grid, so they never
walk through furniture), sometimes returns to an earlier spot (revisits), slows down and looks
around now and then, holds the camera at 1.2-1.7 m with a gentle downward pitch and turns it
toward the walls and furniture. Everything is sampled at 30 fps and smoothed, so motion is
continuous; a few short bursts of frames lose tracking (their poses become -inf, as in ScanNet).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from cgisnet.synth.primitives import NUM_SHELL_PARTS
from cgisnet.synth.room_layout import RoomLayout

FPS = 30.0
GRID_M = 0.1


def free_space(layout: RoomLayout, wall_margin_m: float = 0.45, object_margin_m: float = 0.3):
    """(free (nx, ny) bool, clearance (nx, ny) metres) on a 10 cm grid: where the operator can
    stand. Margins shrink if the room is too cramped; only the largest connected region is kept."""
    table = layout.part_table()
    size = layout.size_m
    nx, ny = int(size[0] / GRID_M), int(size[1] / GRID_M)
    cx, cy = np.meshgrid(
        (np.arange(nx) + 0.5) * GRID_M, (np.arange(ny) + 0.5) * GRID_M, indexing="ij"
    )
    blocked = np.zeros((nx, ny), bool)
    for q in range(NUM_SHELL_PARTS, len(table["half"])):
        bottom = table["center"][q][2] - table["half"][q][2]
        if bottom > 1.9:  # ceiling lights
            continue
        dx, dy = cx - table["center"][q][0], cy - table["center"][q][1]
        c, s = table["cos"][q], table["sin"][q]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        blocked |= (np.abs(lx) <= table["half"][q][0]) & (np.abs(ly) <= table["half"][q][1])
    clearance = ndimage.distance_transform_edt(~blocked) * GRID_M
    to_wall = np.minimum(np.minimum(cx, size[0] - cx), np.minimum(cy, size[1] - cy))
    for shrink in (1.0, 0.75, 0.5, 0.3, 0.15):
        free = (clearance > object_margin_m * shrink) & (to_wall > wall_margin_m * shrink)
        labels, n = ndimage.label(free)
        if n:
            sizes = ndimage.sum(free, labels, index=np.arange(1, n + 1))
            free = labels == 1 + int(np.argmax(sizes))
            if free.sum() >= 4:
                return free, np.minimum(clearance, to_wall)
    raise ValueError(f"room {layout.room_type} {size} has no free floor for a trajectory")


def _grid_graph(free: np.ndarray):
    nx, ny = free.shape
    idx = np.arange(nx * ny).reshape(nx, ny)
    rows, cols, weights = [], [], []
    for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
        i0, i1, j0, j1 = max(0, -di), nx - max(0, di), max(0, -dj), ny - max(0, dj)
        a, b = idx[i0:i1, j0:j1], idx[i0 + di : i1 + di, j0 + dj : j1 + dj]
        ok = free.ravel()[a.ravel()] & free.ravel()[b.ravel()]
        rows.append(a.ravel()[ok])
        cols.append(b.ravel()[ok])
        weights.append(np.full(ok.sum(), np.hypot(di, dj) * GRID_M))
    r, c, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(weights)
    return coo_matrix((w, (r, c)), shape=(nx * ny, nx * ny)).tocsr()


def _route(layout: RoomLayout, rng: np.random.Generator, length_m: float):
    """A polyline (K, 2) of at least `length_m` through free space, and its waypoint targets."""
    free, clearance = free_space(layout)
    graph = _grid_graph(free)
    cells = np.flatnonzero(free)
    weight = clearance.ravel()[cells] + 0.2
    weight /= weight.sum()
    ny = free.shape[1]
    centre = lambda i: (np.array([i // ny, i % ny]) + 0.5) * GRID_M  # noqa: E731
    current = int(rng.choice(cells, p=weight))
    visited, points, total = [current], [centre(current)], 0.0
    for _ in range(60):
        if total >= length_m:
            break
        if len(visited) > 3 and rng.random() < 0.2:  # go back to an earlier spot
            target = visited[int(rng.integers(len(visited) - 2))]
        else:
            target = int(rng.choice(cells, p=weight))
        if target == current:
            continue
        dist, pred = dijkstra(graph, directed=False, indices=current, return_predecessors=True)
        if not np.isfinite(dist[target]):
            continue
        path = [target]
        while path[-1] != current:
            path.append(int(pred[path[-1]]))
        points.extend(centre(i) for i in path[-2::-1])
        total += float(dist[target])
        visited.append(target)
        current = target
    if total < 0.5 * length_m and len(points) < 3:  # a room too small to walk: wander in place
        points = [
            points[0] + 0.15 * np.array([np.cos(t), np.sin(t)]) for t in np.linspace(0, 6, 12)
        ]
    return np.array(points)


def smooth_noise(rng: np.random.Generator, n: int, sigma_frames: float) -> np.ndarray:
    """Unit-variance noise, Gaussian-correlated over `sigma_frames`."""
    x = ndimage.gaussian_filter1d(
        rng.normal(size=n + int(6 * sigma_frames)), sigma_frames, mode="wrap"
    )
    x = x[:n]
    return (x - x.mean()) / max(x.std(), 1e-9)


def _resample(points: np.ndarray, step_m: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.arange(0.0, s[-1] + 1e-9, step_m)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], 1)


def camera_poses(
    xyz: np.ndarray, yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray
) -> np.ndarray:
    """(F, 4, 4) camera-to-world poses (camera x right, y down, z forward; world z up)."""
    cp = np.cos(pitch)
    forward = np.stack([cp * np.cos(yaw), cp * np.sin(yaw), np.sin(pitch)], 1)
    right = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros_like(yaw)], 1)
    down = np.cross(forward, right)
    cr, sr = np.cos(roll)[:, None], np.sin(roll)[:, None]
    right, down = cr * right + sr * down, -sr * right + cr * down
    poses = np.tile(np.eye(4), (len(xyz), 1, 1))
    poses[:, :3, 0], poses[:, :3, 1], poses[:, :3, 2], poses[:, :3, 3] = right, down, forward, xyz
    return poses


def plan_trajectory(
    layout: RoomLayout,
    rng: np.random.Generator,
    num_frames: int,
    speed_m_s: float = 0.35,
    invalid_fraction: float = 0.01,
    height_m: tuple[float, float] = (1.32, 1.55),
    pitch_deg: float = -15.0,
    look_around: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Room-frame camera-to-world poses (F, 4, 4) at 30 fps and a validity mask (F,). The
    operator holds the camera at a mean height drawn from `height_m`, pitched `pitch_deg` (half
    of it; the other half looks at the targets), and pauses to look around `look_around` times as
    often and as widely as the default (one pause per 12 s, ±60°)."""
    duration = num_frames / FPS
    path = _resample(_route(layout, rng, speed_m_s * duration), 0.02)
    path = ndimage.gaussian_filter1d(path, 8.0, axis=0, mode="nearest")
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s_path = np.concatenate([[0.0], np.cumsum(seg)])
    # Walking speed: varies smoothly, with a few slow look-around pauses.
    speed = np.exp(0.35 * smooth_noise(rng, num_frames, 20.0))
    pauses = np.zeros(num_frames)
    for _ in range(max(1, int(duration * look_around / 12))):
        centre, width = rng.uniform(0, num_frames), rng.uniform(1.0, 2.5) * FPS
        pauses += np.exp(-0.5 * ((np.arange(num_frames) - centre) / (width / 2)) ** 2)
    pauses = np.clip(pauses, 0, 1)
    speed *= 1.0 - 0.9 * pauses
    s = np.concatenate([[0.0], np.cumsum(speed[:-1])])
    s *= min(s_path[-1], speed_m_s * duration) / max(s[-1], 1e-9)
    xy = np.stack([np.interp(s, s_path, path[:, 0]), np.interp(s, s_path, path[:, 1])], 1)
    low, high = min(1.2, height_m[0] - 0.12), max(1.7, height_m[1] + 0.15)
    height = np.clip(rng.uniform(*height_m) + 0.06 * smooth_noise(rng, num_frames, 60.0), low, high)
    look_yaw, look_pitch = _look_at(layout, rng, xy, height)
    sweep = np.sin(2 * np.pi * np.arange(num_frames) / (rng.uniform(2.5, 4.0) * FPS))
    yaw = look_yaw + np.deg2rad(15) * smooth_noise(rng, num_frames, 30.0)
    yaw += np.deg2rad(60 * look_around) * pauses * sweep  # looking around while standing
    yaw = ndimage.gaussian_filter1d(yaw, 4.0, mode="nearest")
    pitch = (
        0.5 * look_pitch
        + 0.5 * np.deg2rad(pitch_deg)
        + np.deg2rad(6) * smooth_noise(rng, num_frames, 40.0)
    )
    pitch = np.clip(pitch, np.deg2rad(-45), np.deg2rad(10))
    roll = np.deg2rad(2.5) * smooth_noise(rng, num_frames, 30.0)
    shake = ndimage.gaussian_filter1d(rng.normal(0, 0.004, (num_frames, 3)), 2.0, axis=0)
    xyz = np.concatenate([xy, height[:, None]], 1) + shake
    poses = camera_poses(xyz, yaw, pitch + shake[:, 0] * 0.5, roll)
    return poses, _tracking_mask(rng, num_frames, invalid_fraction)


def _look_at(layout: RoomLayout, rng: np.random.Generator, xy: np.ndarray, height: np.ndarray):
    """Yaw and pitch (F,) that turn the camera toward a furniture item or wall spot, changing
    every few seconds (as an operator scans one thing after another), smoothly."""
    targets = [
        o.position + np.array([0.0, 0.0, 0.6]) for o in layout.objects if o.mode != "ceiling"
    ]
    rim = rng.uniform([0, 0, 0.5], layout.size_m - [0, 0, 1.0], (8, 3))
    rim[:4, 0], rim[4:, 1] = (
        rng.choice([0.0, layout.size_m[0]], 4),
        rng.choice([0.0, layout.size_m[1]], 4),
    )
    targets = np.array(targets + list(rim))
    n = len(xy)
    yaw, pitch = np.empty(n), np.empty(n)
    current = float(rng.uniform(-np.pi, np.pi))
    start = 0
    while start < n:
        stop = min(n, start + int(rng.uniform(2.5, 5.0) * FPS))
        to = targets[:, :2] - xy[start]
        dist = np.linalg.norm(to, axis=1)
        turn = np.angle(np.exp(1j * (np.arctan2(to[:, 1], to[:, 0]) - current)))
        weight = np.exp(-((turn / np.deg2rad(70)) ** 2)) * (dist > 0.8) + 1e-9
        k = int(rng.choice(len(targets), p=weight / weight.sum()))
        d = targets[k, :2] - xy[start:stop]
        yaw[start:stop] = np.arctan2(d[:, 1], d[:, 0])
        pitch[start:stop] = np.arctan2(
            targets[k, 2] - height[start:stop], np.linalg.norm(d, axis=1) + 0.3
        )
        current, start = float(yaw[stop - 1]), stop
    yaw = ndimage.gaussian_filter1d(np.unwrap(yaw), 25.0, mode="nearest")
    return yaw, ndimage.gaussian_filter1d(pitch, 25.0, mode="nearest")


def _tracking_mask(rng: np.random.Generator, num_frames: int, fraction: float) -> np.ndarray:
    """Valid-pose mask with about `fraction` of the frames lost in short bursts (never frame 0)."""
    valid = np.ones(num_frames, bool)
    budget = round(fraction * num_frames)
    while budget > 0 and num_frames > 2:
        length = min(budget, int(rng.integers(3, 31)))
        start = int(rng.integers(1, max(2, num_frames - length)))
        valid[start : start + length] = False
        budget -= length
    return valid
