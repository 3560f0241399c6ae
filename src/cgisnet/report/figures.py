"""Pictures of keyframe clouds: the top-1 retrieval figure (matplotlib) and thumbnails (PNG).

Both draw every point as a small square splat into a z-buffer (numpy), so nearer points hide
farther ones like in a rendered view; the figure lays the images out with matplotlib's Agg canvas.

Clouds are the builder's PLYs (x y z float32 camera frame, zero-meaned; red green blue uchar;
label int32). When the file records the subtracted camera-frame centroid, the cloud is shown as
the camera saw it (perspective, image y down); otherwise as an orthographic view along the camera
axis.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from PIL import Image

from cgisnet.io.atomic import atomic_save_png
from cgisnet.io.cloud import read_cloud_ply

log = logging.getLogger(__name__)

SUCCESS_RGB = (0.10, 0.65, 0.20)
FAILURE_RGB = (0.85, 0.10, 0.10)


def view_coordinates(
    xyz: np.ndarray, centroid_camera: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(u, v, depth, shrink) per point, image-like (u right, v down).

    `shrink` is how much a metre shrinks on screen at that point: its depth in a perspective view,
    1 in an orthographic one (so a splat of `spacing / shrink` covers one point's share).
    """
    xyz = np.asarray(xyz, np.float64)
    if centroid_camera is not None and len(xyz):
        cam = xyz + np.asarray(centroid_camera, np.float64)
        if np.mean(cam[:, 2] > 0.1) > 0.9:  # a real camera view: points in front of the camera
            z = np.maximum(cam[:, 2], 0.1)
            return cam[:, 0] / z, cam[:, 1] / z, cam[:, 2], z
    return xyz[:, 0], xyz[:, 1], xyz[:, 2], np.ones(len(xyz))


def _fit(
    u: np.ndarray, v: np.ndarray, width: int, height: int, margin: int = 2
) -> tuple[np.ndarray, np.ndarray, float]:
    """Pixel columns/rows of (u, v) fitted and centred into width × height (aspect kept), scale."""
    lo = np.array([u.min(), v.min()])
    extent = np.array([u.max() - lo[0], v.max() - lo[1]])
    room = np.array([width - 1 - 2 * margin, height - 1 - 2 * margin], np.float64)
    scale = float(np.min(room / np.maximum(extent, 1e-9)))
    off = (np.array([width - 1, height - 1]) - scale * extent) / 2.0
    cols = np.round((u - lo[0]) * scale + off[0]).astype(np.int64)
    rows = np.round((v - lo[1]) * scale + off[1]).astype(np.int64)
    return np.clip(cols, 0, width - 1), np.clip(rows, 0, height - 1), scale


def cloud_raster(
    xyz: np.ndarray,
    rgb: np.ndarray,
    size_px: int | tuple[int, int] = 96,
    centroid_camera: np.ndarray | None = None,
    background: int = 255,
    splat_px: int | None = None,
    spacing_m: float = 0.04,
    max_splat_px: int = 8,
) -> np.ndarray:
    """(height, width, 3) uint8 image of a cloud: a z-buffer of square point splats.

    `size_px` is the side of a square image or (height, width). Splats are `splat_px` wide, or
    (None) as wide as `spacing_m` (the cloud's grid) appears at the point's depth, 1..max_splat_px.
    """
    height, width = (size_px, size_px) if np.isscalar(size_px) else size_px
    img = np.full((height, width, 3), background, np.uint8)
    if len(xyz) == 0:
        return img
    u, v, depth, shrink = view_coordinates(xyz, centroid_camera)
    cols, rows, scale = _fit(u, v, width, height)
    if splat_px is None:
        size = np.clip(np.ceil(spacing_m * scale / shrink), 1, max_splat_px).astype(np.int64)
    else:
        size = np.full(len(u), int(splat_px), np.int64)
    span = np.arange(int(size.max()))
    dr, dc = (a.ravel() for a in np.meshgrid(span, span, indexing="ij"))
    inside = (dr[None] < size[:, None]) & (dc[None] < size[:, None])  # (N, S*S)
    point, slot = np.nonzero(inside)
    half = size[point] // 2
    r = np.clip(rows[point] - half + dr[slot], 0, height - 1)
    c = np.clip(cols[point] - half + dc[slot], 0, width - 1)
    order = np.argsort(depth[point], kind="stable")  # nearest first; np.unique keeps the first
    _, first = np.unique(r[order] * width + c[order], return_index=True)
    keep = order[first]
    img[r[keep], c[keep]] = np.asarray(rgb, np.uint8)[point[keep]]
    return img


def write_thumbnail(ply_path: str | Path, png_path: str | Path, size_px: int = 96) -> Path:
    """Render a cloud PLY to a PNG thumbnail."""
    cloud = read_cloud_ply(ply_path)
    img = cloud_raster(cloud.xyz, cloud.rgb, size_px, cloud.centroid_camera)
    png_path = Path(png_path)
    png_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = png_path.with_name(f".{png_path.name}.tmp")
    Image.fromarray(img).save(tmp, format="PNG")
    tmp.replace(png_path)
    return png_path


@dataclass(frozen=True)
class RetrievalPair:
    """One row of the top-1 figure."""

    query_ply: Path
    retrieved_ply: Path
    success: bool
    query_id: str = ""
    retrieved_id: str = ""
    centroid_m: float | None = None
    """Centroid distance between the two (None when they are from different scans)."""


def _draw_cloud(ax, ply: Path, size_px: tuple[int, int]) -> None:
    """The cloud as splats in a z-buffer (every point, nearest on top), shown with imshow."""
    cloud = read_cloud_ply(ply)
    img = cloud_raster(cloud.xyz, cloud.rgb, size_px, cloud.centroid_camera)
    ax.imshow(img, interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])


def _frame(ax, colour, width: float = 4.0) -> None:
    for spine in ax.spines.values():
        spine.set_edgecolor(colour)
        spine.set_linewidth(width)


def top1_figure(
    pairs: Sequence[RetrievalPair],
    path: str | Path,
    size_px: tuple[int, int] = (240, 320),
    title: str = "",
) -> Path:
    """Query and top-1 retrieved cloud side by side, one row per pair, framed green/red."""
    if not pairs:
        raise ValueError("top1_figure needs at least one pair")
    fig = Figure(figsize=(7.0, 3.2 * len(pairs)), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(len(pairs), 2, squeeze=False)
    for row, p in enumerate(pairs):
        left, right = axes[row]
        _draw_cloud(left, p.query_ply, size_px)
        _draw_cloud(right, p.retrieved_ply, size_px)
        _frame(left, "0.6", 1.0)
        colour = SUCCESS_RGB if p.success else FAILURE_RGB
        _frame(right, colour)
        left.set_title(f"query {p.query_id}", fontsize=9)
        where = "other scan" if p.centroid_m is None else f"{p.centroid_m:.2f} m"
        verdict = "success" if p.success else "failure"
        right.set_title(f"top-1 {p.retrieved_id}: {verdict} ({where})", fontsize=9, color=colour)
    if title:
        fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    return atomic_save_png(fig, path)
