"""Keyframe clouds cut out of a scan's reconstruction: the `official` and `visible` recipes.

Both recipes end the same way (docs/paper.md E.2 steps 4-5): a sphere of `sphere_radius_m` about the centroid
of the first crop, then a `grid_m` grid (barycentre, mean colour, majority label). They differ in
the first crop, made in the camera frame (x right, y down, z forward, metres):
- `official`: the axis-aligned box of the back-projected depth map; everything inside it is kept
  (no frustum, no occlusion test: surfaces behind walls inside the box stay).
- `visible`: points inside the frustum (near..far) that project onto a pixel with valid depth and
  agree with it: |z - depth| < tol_m + tol_frac * depth. Pixels without depth drop their points.
  Without a depth map, a z-buffer of the reconstruction itself decides visibility.

Everything is pure numpy and vectorised; transforms are written out per axis (no BLAS) so the
result is bit-for-bit the same whatever the thread count or process.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cgisnet.geometry import Intrinsics, invert_pose, transform_points
from cgisnet.geometry.grid import grid_subsample
from cgisnet.scannetpr.config import BuildConfig


@dataclass
class FrameCloud:
    """The final cloud of one frame (sphere-cropped, grid-subsampled), not yet zero-meaned."""

    points_camera: np.ndarray
    """(M, 3) float32, camera frame, metres."""
    rgb: np.ndarray
    """(M, 3) uint8 mean colour per grid cell (rounded)."""
    label: np.ndarray
    """(M,) int32 majority NYU40 id (ScanNet-20 set, 0 = ignored) per grid cell."""
    centroid_camera: np.ndarray
    """(3,) float64 mean of `points_camera`."""
    centroid_world: np.ndarray
    """(3,) float64 `centroid_camera` mapped by the pose (the place position, docs/paper.md F.2)."""
    num_first_crop: int
    """Points of the reconstruction in the first crop (box or visible set)."""
    num_sphere: int
    """Points left after the sphere crop (before the grid)."""
    box_points_camera: np.ndarray | None = None
    """Official recipe: the first crop itself, (B, 3) float64 camera frame, every reconstruction
    point in the depth box in reconstruction order (what the authors' 4,096-point generator
    starts from, `baseline_clouds`, so a keyframe's box is cropped once); None for `visible`."""


def depth_aabb(
    depth_m: np.ndarray, intr: Intrinsics, max_depth_m: float | None = None
) -> tuple[np.ndarray, np.ndarray] | None:
    """Camera-frame AABB (lo, hi) of the back-projected depth map; None if no pixel has depth.

    Exactly the box of `geometry.backproject_depth(depth_m, intr)` (stride 1, zero depth dropped)
    without making the points: x = (u - cx) z / fx is monotone in z for a fixed column, so each
    column's extremes come from its smallest and largest valid depth (likewise y per row).
    """
    z = np.asarray(depth_m, np.float64)
    valid = np.isfinite(z) & (z > 0)
    if max_depth_m is not None:
        valid &= z <= max_depth_m
    if not valid.any():
        return None
    zmin = np.where(valid, z, np.inf)
    zmax = np.where(valid, z, -np.inf)
    lo, hi = np.empty(3), np.empty(3)
    # x from the columns (pixel u, reduce over rows), y from the rows (pixel v, reduce over columns)
    for axis, (reduce_over, centre, focal) in enumerate(
        ((0, intr.cx, intr.fx), (1, intr.cy, intr.fy))
    ):
        near = zmin.min(axis=reduce_over)
        far = zmax.max(axis=reduce_over)
        has = np.isfinite(near)
        pix = np.arange(len(near), dtype=np.float64)[has]
        ends = np.concatenate(
            [(pix - centre) * near[has] / focal, (pix - centre) * far[has] / focal]
        )
        lo[axis], hi[axis] = ends.min(), ends.max()
    lo[2], hi[2] = zmin.min(), zmax.max()
    return lo, hi


def box_mask(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Points inside the closed box [lo, hi] (inclusive, as Open3D's crop).

    One column at a time: ~6x faster than `np.all(..., axis=1)` on (N, 3) temporaries."""
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    inside = points[:, 0] >= lo[0]
    inside &= points[:, 0] <= hi[0]
    for k in (1, 2):
        inside &= points[:, k] >= lo[k]
        inside &= points[:, k] <= hi[k]
    return inside


def squared_distance_to(points: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """|p - centre|^2 per point, one column at a time (a sum over axis 1 of length 3 is slow)."""
    d2 = (points[:, 0] - centre[0]) ** 2
    d2 += (points[:, 1] - centre[1]) ** 2
    d2 += (points[:, 2] - centre[2]) ** 2
    return d2


def visible_mask(
    points_cam: np.ndarray,
    depth_m: np.ndarray,
    intr: Intrinsics,
    near_m: float,
    far_m: float,
    tol_m: float,
    tol_frac: float,
) -> np.ndarray:
    """Camera-frame points seen by the depth map: in the frustum and within tolerance of the depth
    at their (nearest) pixel. Points on pixels without depth are dropped."""
    z = points_cam[:, 2]
    keep = (z >= near_m) & (z <= far_m)
    idx = np.flatnonzero(keep)
    p = points_cam[idx]
    u = np.floor(intr.fx * p[:, 0] / p[:, 2] + intr.cx + 0.5)
    v = np.floor(intr.fy * p[:, 1] / p[:, 2] + intr.cy + 0.5)
    height, width = np.shape(depth_m)
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    idx, u, v, zp = (
        idx[inside],
        u[inside].astype(np.int64),
        v[inside].astype(np.int64),
        p[inside, 2],
    )
    d = np.asarray(depth_m, np.float64)[v, u]
    seen = np.isfinite(d) & (d > 0) & (np.abs(zp - d) < tol_m + tol_frac * d)
    out = np.zeros(len(points_cam), bool)
    out[idx[seen]] = True
    return out


def zbuffer_mask(
    points_cam: np.ndarray, intr: Intrinsics, near_m: float, far_m: float, tol_m: float
) -> np.ndarray:
    """Visibility without a depth map: a point is seen if it is within `tol_m` of the nearest point
    of the cloud that projects onto the same pixel (a z-buffer of the points themselves)."""
    z = points_cam[:, 2]
    idx = np.flatnonzero((z >= near_m) & (z <= far_m))
    p = points_cam[idx]
    u = np.floor(intr.fx * p[:, 0] / p[:, 2] + intr.cx + 0.5)
    v = np.floor(intr.fy * p[:, 1] / p[:, 2] + intr.cy + 0.5)
    inside = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    idx, zp = idx[inside], p[inside, 2]
    pix = v[inside].astype(np.int64) * intr.width + u[inside].astype(np.int64)
    zbuf = np.full(intr.width * intr.height, np.inf)
    np.minimum.at(zbuf, pix, zp)
    out = np.zeros(len(points_cam), bool)
    out[idx[zp - zbuf[pix] < tol_m]] = True
    return out


def first_crop_region_world(
    pose: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """World-space AABB of the camera-frame box [lo, hi] (a cheap superset for pre-filtering)."""
    corners = np.array(np.meshgrid(*zip(lo, hi, strict=True), indexing="ij")).reshape(3, -1).T
    world = transform_points(pose, corners)
    return world.min(axis=0), world.max(axis=0)


def camera_points_near_box(
    xyz_world: np.ndarray, pose: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(indices, camera-frame float64 points) of the reconstruction points that may lie in the
    camera-frame box [lo, hi]: a superset (the world AABB of the box), in reconstruction order.

    Pre-filtering in world space saves moving the whole reconstruction into the camera frame;
    masks keep the original point order, so cropping what this returns gives exactly what
    cropping the whole reconstruction would."""
    wlo, whi = first_crop_region_world(pose, lo, hi)
    cand = np.flatnonzero(box_mask(xyz_world, wlo, whi))
    return cand, transform_points(invert_pose(pose), xyz_world[cand])


def camera_points_in_box(
    xyz_world: np.ndarray, pose: np.ndarray, lo: np.ndarray, hi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(indices, camera-frame float64 points) of the reconstruction points inside the closed
    camera-frame box [lo, hi] (the official first crop), in reconstruction order."""
    cand, pts = camera_points_near_box(xyz_world, pose, lo, hi)
    keep = box_mask(pts, lo, hi)
    return cand[keep], pts[keep]


def frustum_box(intr: Intrinsics, near_m: float, far_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame AABB of the frustum (near..far, image borders at pixel edges)."""
    xs = (np.array([-0.5, intr.width - 0.5]) - intr.cx) / intr.fx
    ys = (np.array([-0.5, intr.height - 0.5]) - intr.cy) / intr.fy
    ext = [near_m, far_m]
    x = np.outer(xs, ext)
    y = np.outer(ys, ext)
    return np.array([x.min(), y.min(), near_m]), np.array([x.max(), y.max(), far_m])


def crop_frame(
    xyz_world: np.ndarray,
    rgb: np.ndarray,
    label: np.ndarray,
    pose: np.ndarray,
    depth_m: np.ndarray | None,
    intr: Intrinsics,
    cfg: BuildConfig,
) -> FrameCloud | None:
    """The final cloud of one frame by `cfg.crop`; None when nothing survives (an empty crop).

    `xyz_world` (N, 3), `rgb` (N, 3) uint8 and `label` (N,) are the scan's reconstruction; `pose`
    is camera-to-world; `depth_m` (H, W) metres (0 = missing) must match `intr`.
    """
    if cfg.crop == "official":
        if depth_m is None:
            raise ValueError("the official recipe needs a depth map")
        box = depth_aabb(depth_m, intr, cfg.depth_max_m)
        if box is None:
            return None
    else:
        box = frustum_box(intr, cfg.visible_near_m, cfg.visible_far_m)
    cand, pts = camera_points_near_box(xyz_world, pose, *box)
    if cfg.crop == "official":
        keep = box_mask(pts, *box)
    elif depth_m is not None:
        keep = visible_mask(
            pts,
            depth_m,
            intr,
            cfg.visible_near_m,
            cfg.visible_far_m,
            cfg.depth_tolerance_m,
            cfg.depth_tolerance_frac,
        )
    else:
        keep = zbuffer_mask(pts, intr, cfg.visible_near_m, cfg.visible_far_m, cfg.depth_tolerance_m)
    cand, pts = cand[keep], pts[keep]
    if len(pts) == 0:
        return None
    box_points = pts if cfg.crop == "official" else None
    c0 = pts.mean(axis=0)
    in_sphere = squared_distance_to(pts, c0) < cfg.sphere_radius_m**2
    cand, pts = cand[in_sphere], pts[in_sphere]
    if len(pts) < max(cfg.min_points, 1):
        return None
    sub, colour, sub_label = grid_subsample(pts, cfg.grid_m, rgb[cand], label[cand])
    if len(sub) < max(cfg.min_points, 1):
        return None
    centroid = sub.astype(np.float64).mean(axis=0)
    return FrameCloud(
        points_camera=sub,
        rgb=np.clip(np.rint(colour), 0, 255).astype(np.uint8),
        label=sub_label.astype(np.int32),
        centroid_camera=centroid,
        centroid_world=transform_points(pose, centroid[None])[0],
        num_first_crop=int(keep.sum()),
        num_sphere=len(pts),
        box_points_camera=box_points,
    )
