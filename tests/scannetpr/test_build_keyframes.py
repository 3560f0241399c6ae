"""The keyframe rule against an independent plain-loop recomputation."""

from __future__ import annotations

import math

import numpy as np

from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.keyframes import candidate_frames, rotation_angle_deg, select_keyframes


def _yaw(deg):
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def _trajectory(rng, n):
    poses, centroids = [], []
    pos = np.zeros(3)
    yaw = 0.0
    for _ in range(n):
        pos = pos + rng.normal(0, 0.25, 3)
        yaw += rng.normal(0, 12)
        p = np.eye(4)
        p[:3, :3], p[:3, 3] = _yaw(yaw), pos
        poses.append(p)
        centroids.append(pos + p[:3, :3] @ np.array([1.5, 0, 0]) + rng.normal(0, 0.1, 3))
    return np.array(poses), np.array(centroids)


def _reference(poses, centroids, cfg):
    kept = []
    for k in range(len(poses)):
        if not kept:
            kept.append(k)
            continue
        last = kept[-1]
        dc = math.dist(centroids[k], centroids[last])
        dt = math.dist(poses[k][:3, 3], poses[last][:3, 3])
        r = poses[last][:3, :3].T @ poses[k][:3, :3]
        rot = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(r) - 1) / 2))))
        rot_fires = cfg.keyframe_rotation_deg is not None and rot > cfg.keyframe_rotation_deg
        if dc > cfg.keyframe_centroid_m or dt > cfg.keyframe_camera_m or rot_fires:
            kept.append(k)
    return kept


def test_rule_matches_reference_with_and_without_rotation():
    rng = np.random.default_rng(0)
    poses, centroids = _trajectory(rng, 120)
    frames = [15 * k for k in range(120)]
    for cfg in (BuildConfig(), BuildConfig(keyframe_rotation_deg=20.0)):
        decisions = select_keyframes(frames, poses, centroids, cfg)
        kept = [k for k, d in enumerate(decisions) if d.keyframe]
        assert kept == _reference(poses, centroids, cfg)
        assert 5 < len(kept) < 120
        assert decisions[0].reason == "first"
        for d in decisions[1:]:
            if d.keyframe:
                assert set(d.reason.split("+")) <= {"centroid", "camera", "rotation"}
            else:
                assert d.reason == "near_last_keyframe"
                assert d.centroid_shift_m <= 0.7 and d.camera_shift_m <= 0.7
    with_rot = select_keyframes(frames, poses, centroids, BuildConfig(keyframe_rotation_deg=20.0))
    assert sum(d.keyframe for d in with_rot) > sum(
        d.keyframe for d in select_keyframes(frames, poses, centroids, BuildConfig())
    )
    assert any("rotation" in d.reason for d in with_rot)


def test_rotation_angle():
    assert abs(rotation_angle_deg(_yaw(10), _yaw(55)) - 45) < 1e-9
    assert rotation_angle_deg(np.eye(3), np.eye(3)) == 0.0


def test_candidates_are_existing_multiples_of_the_step():
    ids = [0, 10, 20, 30, 40, 45, 60, 75, 90, 91]
    assert candidate_frames(ids, 15) == [0, 30, 45, 60, 75, 90]
    assert candidate_frames(list(range(100, 0, -1)), 50) == [50, 100]
