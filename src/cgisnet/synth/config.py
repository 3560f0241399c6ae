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
    scans_per_scene: int = 3
    """Most scans of a train room (scan 00 plus rescans with moved furniture, other lighting and
    another trajectory); with `train_scans_mean` None, every train room has exactly this many."""
    train_scans_mean: float | None = 2.1
    """Mean scans per train room (ScanNet's train split: 1,201 scans of 565 rooms, 2.1): each train
    room's count, 1 .. `scans_per_scene`, is drawn from (seed, room) and the split's total is then
    made round(mean × train rooms). Capped at `scans_per_scene`; None: `scans_per_scene` each."""
    scans_per_eval_scene: int = 1
    """Scans of each val and test room. 1 (the default) is ScanNetPR's test split: one scan per
    room, so the protocol (correct = the query's own scan within 3 m) never meets a rescan. More
    than 1 puts rescans into val and test, a different and harder question (a retrieval from a
    rescan of the same room counts as wrong); `world.json` records it as `eval_rescans`."""
    seed: int = 0
    """Seed of everything; scene s and scan k draw from seeds derived from (seed, s, k)."""
    room_types: tuple[str, ...] = tuple(ROOM_TYPES)
    """Room types to draw from (cycled so every type recurs)."""
    styles_per_room_type: int = 6
    """Colour schemes per room type: rooms of one type and scheme share every colour (like the
    offices of one building) and differ only in size, arrangement and small things."""
    rooms_per_style: int = 2
    """Rooms of a type dealt one scheme before the next scheme is used (the k-th room of a type
    gets scheme (k // rooms_per_style) % styles_per_room_type): 2 gives even a small world
    look-alike pairs; 1 gives every room its own scheme until the schemes run out."""
    room_colour_jitter: float = 0.04
    """Per room, each scheme colour is scaled by a factor in 1 ± this (per channel): paint of
    another batch, a faded sofa. 0: rooms of one scheme have identical colours."""
    room_size_spread: float = 0.15
    """Per room, both floor dimensions are scaled by one log-normal factor of this σ (clipped to
    [0.7, 1.6]) on top of the room type's size ranges: a few larger rooms, whose scans span more
    3 m places (ScanNetPR's test scans have 1 to 8 database entries). 0: the ranges only."""
    furniture_size_jitter: float = 0.12
    """Per object, its footprint is scaled by a factor in 1 ± this (width and depth apart) and
    its height by 1 ± half of it, on top of the size ranges each furniture model draws from
    (doors, windows and other wall-mounted things keep their sizes). 0: the models' ranges only."""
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
    frames_per_scan: int = 1650
    """Mean nominal frames per scan at 30 fps (1,650 = 55 s, about ScanNet's mean: 2.5 million
    frames in 1,513 scans); the info file's frame counts. With the default walk this gives about
    35 keyframes per scan (ScanNetPR's test split: 36)."""
    scan_length_spread: float = 0.7
    """Each scan's length is `frames_per_scan` × a log-normal factor of this σ (mean 1),
    clipped to [0.2, 4] × `frames_per_scan`: ScanNet's scans range from a few seconds to minutes
    (ScanNetPR's test scans hold 6 to 136 keyframes). 0: every scan `frames_per_scan` long."""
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
    depth_edge_px: int = 2
    """Width of the band along depth edges (object silhouettes) where half the pixels read 0,
    as structured-light sensors lose depth there. 1: the edge pixels only."""
    depth_dark_dropout: float = 0.4
    """Probability that a pixel on a black surface reads 0 (falling linearly to 0 at an albedo
    luminance of 0.25): dark and absorbing materials return too little light."""
    depth_shiny_dropout: float = 0.6
    """Probability that a pixel on a screen (monitor, television: glossy, dark) reads 0."""
    depth_far_dropout: float = 0.3
    """Probability that a pixel reads 0 at `depth_max_m`, growing linearly from 0 at 3 m: the
    signal weakens with distance."""
    color_noise_std: float = 2.0
    """Colour noise standard deviation, grey levels."""
    jpeg_quality: int = 90
    """JPEG quality of colour frames."""
    walk_speed_m_s: float = 0.35
    """Mean walking speed of the operator."""
    walk_speed_spread: float = 0.25
    """Per scan, the walking speed is scaled by a log-normal factor of this σ (some operators
    hurry, some creep). 0: every scan at `walk_speed_m_s`."""
    camera_height_m: tuple[float, float] = (1.15, 1.65)
    """Range the hand-held camera's mean height is drawn from, per scan (it wanders ±6 cm)."""
    camera_pitch_deg: float = -15.0
    """Mean downward pitch the operator holds (half of it; the other half looks at targets)."""
    camera_pitch_spread_deg: float = 6.0
    """Per scan, the held pitch is shifted by a normal of this σ (an operator who looks at the
    floor, one who looks level). 0: every scan at `camera_pitch_deg`."""
    look_around: float = 0.5
    """Per scan, how much the operator pauses and looks around: the pauses' count and the sweep's
    amplitude (60° by default) are scaled by a factor drawn in 1 ± this. 0: the same for all."""
    invalid_pose_fraction: float = 0.01
    """Fraction of frames with lost tracking (-inf poses), in short bursts."""
    rescan_move_m: float = 0.25
    """Typical displacement of a movable object between scans."""
    light_gain_spread: float = 0.2
    """Per scan, the lights' overall strength is scaled by a log-normal factor of this σ (dim
    evening, bright noon). 0: the base range of lighting only."""
    colour_temperature_spread: float = 1.0
    """Per scan, extra warm (tungsten) to cool (daylight, fluorescent) tint of the light: red
    and blue move by up to ± this × 0.15 against green. 0: the base ±7 % only."""
    extra_lamps: int = 2
    """Per scan, 0 .. this many extra lamps (floor and desk lamps, a lit hallway) at random
    positions, besides the ceiling lights and the daylight."""
    exposure_spread: float = 0.15
    """Per scan, the camera's auto exposure is scaled by a log-normal factor of this σ; it
    changes the images and the mesh colours alike (ScanNet's mesh is fused from the images)."""
    white_balance_spread: float = 0.05
    """Per scan, the camera's white balance: red and blue gains move by a log-normal factor of
    this σ against green (images and mesh colours)."""
    exposure_drift: float = 0.05
    """Within a scan, the exposure drifts slowly (σ of its log over ~5 s), images only, on top
    of the base ±3 % flicker."""
    white_balance_drift: float = 0.02
    """Within a scan, the red and blue gains drift slowly (σ of their logs), images only."""
    rescan_offset_m: float = 2.0
    """Each scan's world frame is the room's turned by a random angle about z and shifted by up
    to this much (ScanNet's scans of one scene are not aligned)."""
    workers: int = 1
    """Processes generating scans in parallel (output does not depend on it)."""
    unannotated_fraction: float = 0.03
    """Fraction of objects (never walls or floor) left out of the aggregation, as in ScanNet."""

    def __post_init__(self) -> None:
        from cgisnet.synth.config_checks import check_synth_config

        check_synth_config(self)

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
        d["camera_height_m"] = list(self.camera_height_m)
        del d["workers"]
        return d


def _camera(
    base: Intrinsics, width: int, height: int, fx: float | None, fy: float | None
) -> Intrinsics:
    k = base.scaled(width, height)
    return Intrinsics(fx or k.fx, fy or k.fy, k.cx, k.cy, width, height)
