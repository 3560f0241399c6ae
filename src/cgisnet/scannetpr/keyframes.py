"""Keyframe selection (docs/paper.md E.3, choice 2).

Candidates are taken in frame order. The first usable candidate is a keyframe; a later one is a
keyframe iff, compared with the last *kept* keyframe, its cloud's world centroid moved more than
`keyframe_centroid_m`, or its camera centre moved more than `keyframe_camera_m`, or (when
`keyframe_rotation_deg` is set) the camera turned more than that many degrees. Every decision keeps
the measured shifts and the criteria that fired, so a reader can see why a frame was kept.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cgisnet.scannetpr.config import BuildConfig

NOT_MOVED = "near_last_keyframe"
"""Why a usable candidate is not a keyframe (the skip reasons of unusable ones: `frames`)."""


@dataclass
class Decision:
    """What happened to one candidate frame."""

    frame: int
    """Frame id (the exported frame number)."""
    keyframe: bool
    """True if the frame became a keyframe."""
    reason: str
    """Kept: '+'-joined criteria that fired ('first', 'centroid', 'camera', 'rotation').
    Not kept: 'near_last_keyframe', 'invalid_pose', 'corrupt_frame' or 'empty_crop'."""
    centroid_shift_m: float | None = None
    """World-centroid distance to the last keyframe (None for the first keyframe or a skip)."""
    camera_shift_m: float | None = None
    """Camera-centre distance to the last keyframe."""
    rotation_deg: float | None = None
    """Rotation angle to the last keyframe's camera, degrees."""
    detail: str = ""
    """For a skipped frame: what exactly was wrong (e.g. the error message of a corrupt file)."""
    centroid_world: np.ndarray | None = None
    """World centroid of the candidate's cloud (usable candidates), so the rule can be re-checked."""
    camera_centre: np.ndarray | None = None
    """Camera centre of the candidate (usable candidates)."""

    def to_json(self) -> dict:
        out = {"frame": self.frame, "keyframe": self.keyframe, "reason": self.reason}
        for name in (
            "centroid_shift_m",
            "camera_shift_m",
            "rotation_deg",
            "centroid_world",
            "camera_centre",
        ):
            value = getattr(self, name)
            if value is not None:
                out[name] = value
        if self.detail:
            out["detail"] = self.detail
        return out


def rotation_angle_deg(r_a: np.ndarray, r_b: np.ndarray) -> float:
    """Angle (degrees) of the relative rotation between two 3 × 3 rotation matrices."""
    cos = (np.trace(np.asarray(r_a).T @ np.asarray(r_b)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


@dataclass
class KeyframeSelector:
    """Streaming form of the rule: feed candidates in frame order with `consider`."""

    cfg: BuildConfig
    kept: list[int] = field(default_factory=list)
    _last_centroid: np.ndarray | None = None
    _last_pose: np.ndarray | None = None

    def consider(self, frame: int, pose: np.ndarray, centroid_world: np.ndarray) -> Decision:
        """Decide on a usable candidate (valid pose, non-empty cloud)."""
        pose = np.asarray(pose, np.float64)
        centroid_world = np.asarray(centroid_world, np.float64)
        where = {"centroid_world": centroid_world, "camera_centre": pose[:3, 3]}
        if self._last_pose is None:
            self._keep(frame, pose, centroid_world)
            return Decision(frame, True, "first", **where)
        dc = float(np.linalg.norm(centroid_world - self._last_centroid))
        dt = float(np.linalg.norm(pose[:3, 3] - self._last_pose[:3, 3]))
        rot = rotation_angle_deg(self._last_pose[:3, :3], pose[:3, :3])
        fired = []
        if dc > self.cfg.keyframe_centroid_m:
            fired.append("centroid")
        if dt > self.cfg.keyframe_camera_m:
            fired.append("camera")
        if self.cfg.keyframe_rotation_deg is not None and rot > self.cfg.keyframe_rotation_deg:
            fired.append("rotation")
        if fired:
            self._keep(frame, pose, centroid_world)
        reason = "+".join(fired) if fired else NOT_MOVED
        return Decision(frame, bool(fired), reason, dc, dt, rot, **where)

    def _keep(self, frame: int, pose: np.ndarray, centroid_world: np.ndarray) -> None:
        self.kept.append(frame)
        self._last_pose = pose
        self._last_centroid = centroid_world


def select_keyframes(
    frames: list[int], poses: np.ndarray, centroids_world: np.ndarray, cfg: BuildConfig
) -> list[Decision]:
    """The rule over whole arrays of usable candidates (frame order)."""
    selector = KeyframeSelector(cfg)
    return [
        selector.consider(f, p, c) for f, p, c in zip(frames, poses, centroids_world, strict=True)
    ]


def candidate_frames(frame_ids: list[int], frame_step: int) -> list[int]:
    """Candidate frame ids: the existing ids that are multiples of `frame_step`, ascending.

    Using the ids that exist (rather than range(0, n, step)) keeps 2 FPS on exports written with
    a frame skip and never asks for a frame that is not there.
    """
    return sorted(i for i in frame_ids if i % frame_step == 0)
