"""The ScanNetPR builder's configuration (docs/paper.md E/F, choices 1-3, 6)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, fields
from typing import Any, Literal

from cgisnet.io.bounds import MAX_COUNT, check_between, check_grid
from cgisnet.io.config import check_values

CROP_RECIPES = ("official", "visible")
SEGMENTATION_SPLITS = ("train", "val")
"""Splits whose scans also store every usable candidate frame (`segmentation_frames`)."""


@dataclass(frozen=True)
class BuildConfig:
    """Everything that changes what `cgisnet build` writes.

    Defaults reproduce the authors' generator (docs/paper.md E.2-E.4, F.1); `crop="visible"` and
    `keyframe_rotation_deg` are this project's additions (docs/paper.md choices 1, 2).
    """

    crop: Literal["official", "visible"] = "official"
    """Crop recipe: `official` = AABB of the back-projected depth (camera frame) applied to the
    high-res reconstruction, no frustum or occlusion test; `visible` = reconstruction points inside
    the frustum whose depth agrees with the frame's depth map."""
    reconstruction: Literal["high", "low"] = "high"
    """Which reconstruction to crop: `high` = `<scan>_vh_clean.ply` (the official choice), `low` =
    `<scan>_vh_clean_2.ply`."""
    frame_step: int = 15
    """Candidate frames are the exported frame ids i with i % frame_step == 0 (15 = 2 FPS of 30)."""
    keyframe_centroid_m: float = 0.7
    """A candidate becomes a keyframe if its cloud's world centroid moved more than this (metres)
    since the last kept keyframe (strict >)."""
    keyframe_camera_m: float = 0.7
    """... or if its camera centre moved more than this (metres) since the last kept keyframe."""
    keyframe_rotation_deg: float | None = None
    """... or, if set, if the camera rotated more than this (degrees) since the last kept keyframe.
    None = no rotation criterion (the official code has none)."""
    sphere_radius_m: float = 2.0
    """Keep points strictly closer than this (metres) to the centroid of the first crop."""
    grid_m: float = 0.04
    """Grid-subsampling cell size (metres): barycentre, mean colour, majority label per cell."""
    min_points: int = 1
    """A candidate whose final cloud has fewer points is skipped as `empty_crop`."""
    segmentation_frames: bool = True
    """Also store the cloud of every usable candidate frame of the train and val scans (not only
    the keyframes): stage 1 trains on them, as the official stage 1 trains on every 15th frame
    (docs/paper.md B.2, E.6). Places (tuples, evaluation) are the keyframes either way."""
    keyframe_images: bool = True
    """Also keep each keyframe's colour image (what the image baselines, SIFT + BoW and NetVLAD,
    read) as `images/<scan>/<frame:06d>.jpg`: the source's JPEG bytes unchanged, or a lossless
    `.png` of the decoded colour when the source stores no JPEG. A copy inside the build folder,
    so the build still works after the scans are moved. Only keyframes get one."""
    points4096: bool = True
    """Also make each keyframe's 4,096-point geometry-only cloud by the authors' PointNetVLAD /
    MinkLoc3D generator (`scannetpr.baseline_clouds.authors_points4096`: depth box crop of the
    reconstruction, no sphere, adaptive grid, a uniform random 4,096 seeded by the keyframe id;
    camera frame, not zero-meaned, not scaled) as `points4096/<scan>/<frame:06d>.ply`. A keyframe
    whose box holds fewer than 4,096 points gets its points padded to 4,096 with seeded duplicates
    (`points4096_padded`, counted; the authors dropped such frames, we keep the same keyframes for
    every method); only one with no point in its box gets none (counted)."""
    points8192: bool = True
    """Also make each keyframe's 8,192-point RGB cloud by indoor DH3D's rule
    (`scannetpr.baseline_clouds.dh3d_points8192`: the keyframe cloud cut to the 8,192 points
    nearest its centroid and shuffled, or padded with random duplicates; seeded by the keyframe
    id) as `points8192/<scan>/<frame:06d>.ply` (x y z + red green blue)."""
    depth_max_m: float | None = None
    """Depth beyond this (metres) is ignored when building the official AABB. None = no limit
    (Open3D's default truncation of 1000 m, i.e. effectively none, as the official code)."""
    visible_near_m: float = 0.1
    """Visible recipe: near plane of the frustum (metres, camera z)."""
    visible_far_m: float = 4.0
    """Visible recipe: far plane of the frustum (metres, camera z)."""
    depth_tolerance_m: float = 0.05
    """Visible recipe: a point is seen if |z_point - depth(pixel)| < depth_tolerance_m +
    depth_tolerance_frac * depth(pixel). Points whose pixel has no depth are dropped."""
    depth_tolerance_frac: float = 0.01
    """Visible recipe: depth-proportional part of the tolerance (1 % of the measured depth)."""
    positive_m: float = 2.0
    """Training pairs: same scan and world-centroid distance < positive_m is a positive."""
    negative_m: float = 4.0
    """Training pairs: same scan and world-centroid distance > negative_m is a negative."""
    database_m: float = 3.0
    """Evaluation database: a keyframe joins its scan's database iff it is >= database_m from every
    entry already in it (greedy, keyframe order; the first keyframe always joins)."""
    success_m: float = 3.0
    """Evaluation: a retrieval is correct iff same scan and world-centroid distance < success_m."""

    def __post_init__(self) -> None:
        if self.crop not in CROP_RECIPES:
            raise ValueError(f"crop must be one of {CROP_RECIPES}, got {self.crop!r}")
        if self.reconstruction not in ("high", "low"):
            raise ValueError(f"reconstruction must be 'high' or 'low', got {self.reconstruction!r}")
        if self.frame_step < 1:
            raise ValueError(f"frame_step must be >= 1, got {self.frame_step}")
        for name in ("sphere_radius_m", "grid_m", "visible_far_m", "positive_m", "negative_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if not 0 <= self.visible_near_m < self.visible_far_m:
            raise ValueError("need 0 <= visible_near_m < visible_far_m")
        if self.positive_m > self.negative_m:
            raise ValueError("positive_m must not exceed negative_m")
        for name in ("keyframe_images", "points4096", "points8192"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        self._check_ranges()

    def _check_ranges(self) -> None:
        """Finite values in the ranges a build can use (the lengths in metres, up to 1 km)."""
        check_values(self)
        check_grid("grid_m", self.grid_m)
        check_between("frame_step", self.frame_step, 1, MAX_COUNT)
        check_between("min_points", self.min_points, 0, MAX_COUNT)
        for name in ("keyframe_centroid_m", "keyframe_camera_m", "depth_tolerance_m"):
            check_between(name, getattr(self, name), 0, 1000)
        check_between("depth_tolerance_frac", self.depth_tolerance_frac, 0, 1)
        for name in ("sphere_radius_m", "visible_far_m", "positive_m", "negative_m"):
            check_between(name, getattr(self, name), 0, 1000)
        for name in ("database_m", "success_m", "depth_max_m"):
            value = getattr(self, name)
            if value is not None and not 0 < value <= 1000:
                raise ValueError(f"{name} must be in (0, 1000], got {value}")
        if self.keyframe_rotation_deg is not None:
            check_between("keyframe_rotation_deg", self.keyframe_rotation_deg, 0, 360)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict of every field."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> BuildConfig:
        """Inverse of `to_dict`; unknown keys are errors."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown BuildConfig keys: {unknown}")
        return cls(**data)

    def crop_dict(self) -> dict[str, Any]:
        """The fields the per-scan step depends on (pairs and database rules excluded), so changing
        the 2 m / 4 m / 3 m thresholds re-runs only the cheap split-level steps."""
        skip = {"positive_m", "negative_m", "database_m", "success_m"}
        return {k: v for k, v in self.to_dict().items() if k not in skip}


PRESETS = {"official": BuildConfig(), "visible": BuildConfig(crop="visible")}
"""The authors' generator (docs/paper.md E.2–E.4, F.1), and the true-view crop (choice 1)."""
