"""Slow, obviously-correct per-point references for the crop recipes (tests and benchmarks only).

Loaded by file path (tests/scannetpr/conftest.py, benchmarks/bench_build.py); never used by the build.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np


def camera_point(pose, p):
    r, t = np.asarray(pose)[:3, :3], np.asarray(pose)[:3, 3]
    return r.T @ (np.asarray(p, np.float64) - t)


def depth_box(depth_m, intr, max_depth_m=None):
    lo = [math.inf] * 3
    hi = [-math.inf] * 3
    h, w = depth_m.shape
    for v in range(h):
        for u in range(w):
            z = float(depth_m[v, u])
            if not (z > 0) or (max_depth_m is not None and z > max_depth_m):
                continue
            p = ((u - intr.cx) * z / intr.fx, (v - intr.cy) * z / intr.fy, z)
            for k in range(3):
                lo[k], hi[k] = min(lo[k], p[k]), max(hi[k], p[k])
    return None if lo[0] == math.inf else (np.array(lo), np.array(hi))


def pixel_of(p, intr):
    u = math.floor(intr.fx * p[0] / p[2] + intr.cx + 0.5)
    v = math.floor(intr.fy * p[1] / p[2] + intr.cy + 0.5)
    return u, v


def is_visible(p, depth_m, intr, near, far, tol_m, tol_frac):
    if not (near <= p[2] <= far):
        return False
    u, v = pixel_of(p, intr)
    h, w = depth_m.shape
    if not (0 <= u < w and 0 <= v < h):
        return False
    d = float(depth_m[v, u])
    return d > 0 and abs(p[2] - d) < tol_m + tol_frac * d


def zbuffer_visible(points_cam, intr, near, far, tol_m):
    nearest = {}
    pix = []
    for p in points_cam:
        if not (near <= p[2] <= far):
            pix.append(None)
            continue
        u, v = pixel_of(p, intr)
        if not (0 <= u < intr.width and 0 <= v < intr.height):
            pix.append(None)
            continue
        pix.append((u, v))
        nearest[(u, v)] = min(nearest.get((u, v), math.inf), p[2])
    return [
        q is not None and p[2] - nearest[q] < tol_m for p, q in zip(points_cam, pix, strict=True)
    ]


def grid(points, rgb, label, dl):
    origin = [math.floor(min(p[k] for p in points) / dl) * dl for k in range(3)]
    cells = {}
    for p, c, lab in zip(points, rgb, label, strict=True):
        key = tuple(math.floor((p[k] - origin[k]) / dl) for k in range(3))
        cells.setdefault(key, []).append((p, c, lab))
    out_p, out_c, out_l = [], [], []
    for key in sorted(cells):
        members = cells[key]
        out_p.append(np.mean([m[0] for m in members], axis=0))
        out_c.append(np.mean([np.asarray(m[1], float) for m in members], axis=0))
        counts = Counter(int(m[2]) for m in members)
        best = max(counts.values())
        out_l.append(min(k for k, n in counts.items() if n == best))
    return np.array(out_p), np.array(out_c), np.array(out_l)


def crop(xyz_world, rgb, label, pose, depth_m, intr, cfg):
    """Reference of `cgisnet.scannetpr.crop.crop_frame`: (points_camera, rgb, label, centroid) or None."""
    cam = [camera_point(pose, p) for p in xyz_world]
    if cfg.crop == "official":
        box = depth_box(depth_m, intr, cfg.depth_max_m)
        if box is None:
            return None
        keep = [bool(np.all(p >= box[0]) and np.all(p <= box[1])) for p in cam]
    else:
        keep = [
            is_visible(
                p,
                depth_m,
                intr,
                cfg.visible_near_m,
                cfg.visible_far_m,
                cfg.depth_tolerance_m,
                cfg.depth_tolerance_frac,
            )
            for p in cam
        ]
    sel = [i for i, k in enumerate(keep) if k]
    if not sel:
        return None
    c0 = np.mean([cam[i] for i in sel], axis=0)
    sel = [i for i in sel if np.linalg.norm(cam[i] - c0) < cfg.sphere_radius_m]
    if not sel:
        return None
    p, c, lab = grid(
        [cam[i] for i in sel], [rgb[i] for i in sel], [label[i] for i in sel], cfg.grid_m
    )
    return p, np.clip(np.rint(c), 0, 255).astype(np.uint8), lab, p.mean(axis=0)
