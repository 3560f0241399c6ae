"""Configuration of the synthetic world."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from cgisnet.geometry import Intrinsics
from cgisnet.synth.rooms import ROOM_TYPES

FORMATS = ("export", "sens", "both")

# ScanNet's typical depth calibration (640 × 480); its colour camera (1170.19 px at 1296 × 968) has
# the same field of view, so both cameras here are this one scaled to their image sizes.
SCANNET_DEPTH = Intrinsics(577.870605, 577.870605, 319.5, 239.5, 640, 480)


@dataclass(frozen=True)
class SynthConfig:
    """Everything that decides a synthetic world; the same config and seed give the same bytes."""

    scenes: int = 10
    """Number of scenes (rooms)."""
    scans_per_scene: int = 2
    """Scans of each scene (scan 00 plus rescans with moved furniture and other lighting)."""
    seed: int = 0
    """Seed of everything; scene s and scan k draw from seeds derived from (seed, s, k)."""
    room_types: tuple[str, ...] = tuple(ROOM_TYPES)
    """Room types to draw from (cycled so every type recurs)."""
    styles_per_room_type: int = 2
    """Colour schemes per room type: rooms of one type and scheme share every colour (like the
    offices of one building) and differ only in size, arrangement and small things."""
    color_width: int = 320
    """Colour image width, pixels (ScanNet: 1296)."""
    color_height: int = 240
    """Colour image height, pixels (ScanNet: 968)."""
    depth_width: int = 320
    """Depth image width, pixels (ScanNet: 640)."""
    depth_height: int = 240
    """Depth image height, pixels (ScanNet: 480)."""
    color_fx_px: float | None = None
    """Colour focal length x, pixels (None: ScanNet's, scaled to the width)."""
    color_fy_px: float | None = None
    """Colour focal length y, pixels (None: ScanNet's, scaled to the height)."""
    depth_fx_px: float | None = None
    """Depth focal length x, pixels (None: ScanNet's, scaled to the width)."""
    depth_fy_px: float | None = None
    """Depth focal length y, pixels (None: ScanNet's, scaled to the height)."""
    frames_per_scan: int = 900
    """Nominal frames per scan at 30 fps (900 = 30 s); the info file's frame counts."""
    export_frame_skip: int = 15
    """The export writes every n-th frame (file names keep the original index), like SensReader's
    export with frame_skip; `.sens` files hold every frame."""
    format: str = "export"
    """`export` (color/ depth/ pose/ intrinsic/), `sens` (the raw `<scan>.sens`) or `both`."""
    train_fraction: float = 0.6
    """Fraction of scenes in the train split (splits are by scene)."""
    val_fraction: float = 0.2
    """Fraction of scenes in the val split; the rest is test (no annotations, `scans_test/`)."""
    mesh_spacing_m: float = 0.02
    """Vertex spacing of the high-resolution mesh `_vh_clean.ply`."""
    low_mesh_spacing_m: float = 0.05
    """Vertex spacing of the decimated mesh `_vh_clean_2.ply` (and the labels PLY)."""
    segment_size_m: float = 0.5
    """Size of the over-segmentation patches (segs.json)."""
    depth_noise_per_m2: float = 0.0015
    """Depth noise standard deviation per squared metre of depth (σ = k·z²)."""
    depth_min_m: float = 0.3
    """Nearer surfaces read 0 (no depth)."""
    depth_max_m: float = 5.0
    """Farther surfaces read 0 (no depth)."""
    depth_hole_fraction: float = 0.005
    """Fraction of 4 × 4-pixel cells with no depth."""
    color_noise_std: float = 2.0
    """Colour noise standard deviation, grey levels."""
    jpeg_quality: int = 90
    """JPEG quality of colour frames."""
    walk_speed_m_s: float = 0.35
    """Mean walking speed of the operator."""
    invalid_pose_fraction: float = 0.01
    """Fraction of frames with lost tracking (-inf poses), in short bursts."""
    rescan_move_m: float = 0.25
    """Typical displacement of a movable object between scans."""
    rescan_offset_m: float = 2.0
    """Each scan's world frame is the room's turned by a random angle about z and shifted by up
    to this much (ScanNet's scans of one scene are not aligned)."""
    workers: int = 1
    """Processes generating scans in parallel (output does not depend on it)."""
    unannotated_fraction: float = 0.03
    """Fraction of objects (never walls or floor) left out of the aggregation, as in ScanNet."""

    def __post_init__(self) -> None:
        if self.scenes < 1 or self.scans_per_scene < 1 or self.scans_per_scene > 100:
            raise ValueError("need scenes >= 1 and 1 <= scans_per_scene <= 100")
        if self.scenes > 10000:
            raise ValueError("scan ids are scene%04d_%02d: at most 10000 scenes")
        if self.format not in FORMATS:
            raise ValueError(f"format must be one of {FORMATS}, got {self.format!r}")
        if self.styles_per_room_type < 1:
            raise ValueError("styles_per_room_type must be >= 1")
        if self.frames_per_scan < 1 or self.export_frame_skip < 1:
            raise ValueError("frames_per_scan and export_frame_skip must be >= 1")
        unknown = [t for t in self.room_types if t not in ROOM_TYPES]
        if unknown or not self.room_types:
            raise ValueError(f"unknown room types {unknown}; known: {sorted(ROOM_TYPES)}")
        if not (
            0 <= self.train_fraction
            and 0 <= self.val_fraction
            and self.train_fraction + self.val_fraction <= 1
        ):
            raise ValueError("split fractions must be >= 0 and sum to at most 1")
        for name in ("color_width", "color_height", "depth_width", "depth_height"):
            if getattr(self, name) < 8:
                raise ValueError(f"{name} must be at least 8 pixels")

    @property
    def color_intrinsics(self) -> Intrinsics:
        return _camera(
            SCANNET_DEPTH, self.color_width, self.color_height, self.color_fx_px, self.color_fy_px
        )

    @property
    def depth_intrinsics(self) -> Intrinsics:
        return _camera(
            SCANNET_DEPTH, self.depth_width, self.depth_height, self.depth_fx_px, self.depth_fy_px
        )

    def to_dict(self) -> dict:
        """The fields that decide the world (all but `workers`, which only changes the speed)."""
        d = dataclasses.asdict(self)
        d["room_types"] = list(self.room_types)
        del d["workers"]
        return d


def _camera(
    base: Intrinsics, width: int, height: int, fx: float | None, fy: float | None
) -> Intrinsics:
    k = base.scaled(width, height)
    return Intrinsics(fx or k.fx, fy or k.fy, k.cx, k.cy, width, height)


def parse_size(text: str) -> tuple[int, int]:
    """`"320x240"` → (320, 240)."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as e:
        raise ValueError(f"image size must look like 320x240, got {text!r}") from e
    return w, h


def tiny_config(**overrides) -> SynthConfig:
    """A world for tests: 3 scenes (one per split) × 2 scans of 150 nominal frames (every 10th
    exported), 96 × 72 colour, 64 × 48 depth, 5 cm / 10 cm meshes; a few seconds to generate."""
    base = SynthConfig(
        scenes=3,
        scans_per_scene=2,
        color_width=96,
        color_height=72,
        depth_width=64,
        depth_height=48,
        frames_per_scan=150,
        export_frame_skip=10,
        mesh_spacing_m=0.05,
        low_mesh_spacing_m=0.1,
        walk_speed_m_s=0.6,
        invalid_pose_fraction=0.08,
    )
    return dataclasses.replace(base, **overrides)


PRESETS: dict[str, SynthConfig] = {"default": SynthConfig(), "tiny": tiny_config()}
"""`cgisnet synth` starts from `default`; `tiny` is the tests' few-second world."""
