"""From a frame of a scan to a keyframe cloud: the one path, used by the builder and `cgisnet query`.

`ScanFrames.open(scan_dir, cfg)` reads what every frame is cut from (poses, the reconstruction and
its labels, the depth camera); `ScanFrames.cut(frame)` is one frame's outcome: the cropped cloud
(`crop.crop_frame`), or the reason it cannot be used (`invalid_pose`, `corrupt_frame`,
`empty_crop`) with what exactly was wrong. `stored_cloud(crop)` is the cloud as the builder
stores it: camera frame, zero-meaned.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from cgisnet.geometry import Intrinsics, is_valid_pose
from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import CgisnetError, FormatError, InputError
from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.crop import FrameCloud, crop_frame

if TYPE_CHECKING:
    from cgisnet.scannet.label_audit import LabelAudit

log = logging.getLogger(__name__)

SKIP_INVALID_POSE = "invalid_pose"
SKIP_CORRUPT_FRAME = "corrupt_frame"
SKIP_EMPTY_CROP = "empty_crop"

INPUT_ERRORS = (CgisnetError, OSError)
"""What reading a scan's files raises when the files are bad (malformed, missing, unreadable);
anything else is a bug and is not turned into a skipped frame or a failed scan."""


class ScanError(InputError):
    """A scan that cannot be used at all (no poses, no frames, no reconstruction)."""


@dataclass(frozen=True)
class FrameOutcome:
    """What one frame gave: a cloud, or why not."""

    frame: int
    pose: np.ndarray
    """(4, 4) float64 camera-to-world."""
    cloud: FrameCloud | None
    """The cropped cloud (not yet zero-meaned), None when the frame was skipped."""
    skip: str | None = None
    """`invalid_pose`, `corrupt_frame` or `empty_crop` when skipped."""
    detail: str = ""
    """For a corrupt frame, or an invalid pose read from a bad pose file: the error naming the
    file."""
    depth_m: np.ndarray | None = None
    """(H, W) metres (0 = missing) the cloud was cut with, kept so a keyframe's other clouds (the
    point baselines' `scannetpr.baseline_clouds`) are cut from the same depth without decoding it
    again; None when the frame was skipped."""


@dataclass
class ScanFrames:
    """A scan opened for cutting frames (see the module docstring)."""

    scan: object
    """The `cgisnet.scannet.Scan`."""
    cfg: BuildConfig
    poses: dict[int, np.ndarray]
    """Frame id → pose, every frame of the scan."""
    xyz: np.ndarray
    """(V, 3) float32 reconstruction vertices."""
    rgb: np.ndarray
    labels: np.ndarray
    """(V,) int32 NYU40 ids (0 without labels)."""
    has_labels: bool
    depth_camera: Intrinsics
    label_audit: LabelAudit | None = None
    """Where the labels came from and how many map to nothing."""
    nonfinite_vertices: int = 0
    """Reconstruction vertices dropped for a NaN or infinite coordinate."""

    @classmethod
    def open(
        cls, scan_dir: str | Path, cfg: BuildConfig, label_map_path: Path | None = None
    ) -> ScanFrames:
        from cgisnet.scannet import Scan  # the only package that knows ScanNet's formats

        scan = Scan(Path(scan_dir), label_map_path)
        try:
            ids, poses = scan.poses()
        except INPUT_ERRORS as exc:
            raise ScanError(f"no poses: {exc}") from exc
        if len(ids) == 0:
            raise ScanError(f"no frames in {scan_dir}")
        try:
            recon = scan.reconstruction(cfg.reconstruction, allow_nonfinite=True)  # NaNs counted
        except INPUT_ERRORS as exc:
            raise ScanError(f"no reconstruction ({cfg.reconstruction} resolution): {exc}") from exc
        if len(recon.xyz) == 0:
            raise ScanError("the reconstruction has no vertices")
        labels = np.zeros(len(recon.xyz), np.int32) if recon.nyu40 is None else recon.nyu40
        xyz, rgb = recon.xyz, recon.rgb
        finite = _finite_vertices(xyz, scan.files.mesh(cfg.reconstruction))
        if not finite.all():
            xyz, rgb, labels = xyz[finite], rgb[finite], labels[finite]
        return cls(
            scan=scan,
            cfg=cfg,
            poses={int(i): np.asarray(p, np.float64) for i, p in zip(ids, poses, strict=True)},
            xyz=np.ascontiguousarray(xyz),  # float32 as read: half the bytes per frame
            rgb=rgb,
            labels=np.asarray(labels, np.int32),
            has_labels=recon.nyu40 is not None,
            depth_camera=_depth_camera(scan),
            label_audit=recon.audit,
            nonfinite_vertices=int(len(finite) - finite.sum()),
        )

    def cut(self, frame: int) -> FrameOutcome:
        """The keyframe-style cloud of one frame, or why it is skipped."""
        pose = self.poses[frame]
        if not is_valid_pose(pose):
            detail = self.scan.unreadable_poses.get(frame, "")  # which pose file was bad, if any
            return FrameOutcome(frame, pose, None, SKIP_INVALID_POSE, detail)
        try:
            depth_m = _depth_m(self.scan, frame)
        except INPUT_ERRORS as exc:
            log.warning("scan %s frame %d skipped: %s", self.scan.scan_id, frame, exc)
            return FrameOutcome(frame, pose, None, SKIP_CORRUPT_FRAME, str(exc))
        cloud = crop_frame(
            self.xyz, self.rgb, self.labels, pose, depth_m, self.depth_camera, self.cfg
        )
        if cloud is None:
            return FrameOutcome(frame, pose, None, SKIP_EMPTY_CROP)
        return FrameOutcome(frame, pose, cloud, depth_m=depth_m)


def _finite_vertices(xyz: np.ndarray, mesh: Path) -> np.ndarray:
    """Mask of the vertices with finite coordinates (NaN ones could never be cropped; they are
    dropped here so they are counted); a mesh with none is a FormatError naming it."""
    finite = np.isfinite(xyz).all(axis=1)
    if not finite.any():
        raise FormatError(
            mesh,
            "vertex x/y/z",
            "finite coordinates",
            f"NaN or infinite in all {len(xyz)} vertices",
        )
    if not finite.all():
        log.warning(
            "%s: %d vertices with NaN or infinite coordinates dropped",
            mesh,
            len(xyz) - finite.sum(),
        )
    return finite


def stored_cloud(cloud: FrameCloud) -> Cloud:
    """The cloud as the builder stores it: camera frame, minus its centroid."""
    xyz = (cloud.points_camera.astype(np.float64) - cloud.centroid_camera).astype(np.float32)
    return Cloud(xyz=xyz, rgb=cloud.rgb, label=cloud.label, centroid_camera=cloud.centroid_camera)


def _depth_m(scan, frame: int) -> np.ndarray:
    """Depth (metres, float32, 0 = missing) of one frame at the depth camera's size (decoding no
    colour); raises on a corrupt or missing file or an image of another size (a FormatError naming
    the image: rescaling the camera to it would stretch it unevenly)."""
    return scan.depth_mm(frame).astype(np.float32) / np.float32(1000.0)


def _depth_camera(scan) -> Intrinsics:
    """The depth camera at the size of the scan's depth images (`Scan.depth_intrinsics`)."""
    try:
        return scan.depth_intrinsics
    except INPUT_ERRORS as exc:
        raise ScanError(f"no depth camera: {exc}") from exc
