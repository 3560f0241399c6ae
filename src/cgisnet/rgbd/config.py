"""Configuration of an RGB-D import."""

from __future__ import annotations

from dataclasses import dataclass, field

from cgisnet.rgbd.fusion import FusionConfig


@dataclass(frozen=True)
class ImportConfig:
    """How a posed RGB-D sequence becomes a ScanNet-layout scan."""

    layout: str = "auto"
    """Source layout: `auto` (detect), `scannet`, `7scenes`, `tum` or `images-depth-poses`."""
    scan_id: str | None = None
    """Output scan folder name; None = `<source folder name>_00` (scene id = the part before `_00`)."""
    frame_step: int = 1
    """Import every n-th frame of the source sequence (counted before invalid frames are skipped)."""
    intrinsics: tuple[float, ...] | None = None
    """Override `(fx, fy, cx, cy)` or `(fx, fy, cx, cy, width, height)` for both cameras, pixels;
    without a size the matrix describes the depth image and is rescaled for a colour image of
    another size."""
    jpeg_quality: int = 95
    """Quality of colour images that must be re-encoded (a source JPEG is copied byte for byte)."""
    tum_max_dt_s: float = 0.02
    """TUM: largest time difference when associating colour, depth and pose, seconds."""
    fusion: FusionConfig = field(default_factory=FusionConfig)
    """How the reconstruction is fused from the imported frames."""

    def __post_init__(self) -> None:
        if self.frame_step < 1:
            raise ValueError(f"frame_step must be >= 1, got {self.frame_step}")
        if self.intrinsics is not None and len(self.intrinsics) not in (4, 6):
            raise ValueError("intrinsics must be fx,fy,cx,cy or fx,fy,cx,cy,width,height")
        if self.scan_id is not None and (
            not self.scan_id or "/" in self.scan_id or "\\" in self.scan_id
        ):
            raise ValueError(f"scan_id must be a plain folder name, got {self.scan_id!r}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")


PRESETS = {"default": ImportConfig()}
"""`cgisnet import-rgbd` starts from `default` (every field can be changed with `--set`)."""
