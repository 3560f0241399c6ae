"""The registration package: a moved copy of a cloud registered back, no pose for bad input,
re-ranking as a permutation, the keypoint store, the pose bookkeeping and the learnt threshold."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cgisnet.io.errors import FormatError
from cgisnet.methods.rerank_metrics import NO_THRESHOLD, learn_threshold
from cgisnet.registration.cloud import prepare_cloud, prepare_clouds
from cgisnet.registration.config import RegistrationConfig
from cgisnet.registration.estimate import apply, kabsch
from cgisnet.registration.pose import cloud_to_world, pose_error, query_camera_pose
from cgisnet.registration.register import Registration, register
from cgisnet.registration.rerank import rerank, rerank_order
from cgisnet.registration.store import load_clouds, save_clouds

from .scenes import as_keyframe, look_at, room_points


@pytest.fixture(scope="module")
def room():
    pts, colours = room_points()
    return pts, colours


def _moved(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.eye(4)
    t[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.6).as_matrix()
    t[:3, 3] = rng.normal(size=3) * 0.5
    return t


@pytest.mark.parametrize("estimator", ["ransac", "spectral"])
@pytest.mark.parametrize("seed", [0, 1])
def test_moved_copy_is_registered_back(room, estimator, seed):
    cloud = as_keyframe(*room, look_at([2.6, 2.4, 1.5], [0.8, 0.8, 0.6]))
    move = _moved(seed)
    cfg = RegistrationConfig(estimator=estimator)
    query = prepare_cloud(apply(move, cloud.xyz.astype(np.float64)), cloud.rgb, cfg)
    target = prepare_cloud(cloud.xyz, cloud.rgb, cfg)
    reg = register(query, target, cfg)
    assert reg.ok and reg.reason is None
    t_err, r_err = pose_error(reg.transform, np.linalg.inv(move))
    assert t_err < 1e-3 and r_err < 0.1, (t_err, r_err)
    assert reg.overlap > 0.9 and reg.score >= 6


def test_two_views_of_one_room_give_the_camera_pose(room):
    """Two keyframes of one room: the query's camera pose comes out in the world frame."""
    pts, colours = room
    pose_q = look_at([2.6, 2.4, 1.5], [0.8, 0.8, 0.6])
    pose_db = look_at([2.8, 1.6, 1.4], [0.6, 1.0, 0.5])
    q, db = as_keyframe(pts, colours, pose_q), as_keyframe(pts, colours, pose_db)
    cfg = RegistrationConfig()
    rq, rdb = prepare_clouds([q, db], cfg)
    reg = register(rq, rdb, cfg)
    assert reg.ok
    pose = query_camera_pose(pose_db, db.centroid_camera, reg.transform, q.centroid_camera)
    t_err, r_err = pose_error(pose, pose_q)
    assert t_err < 0.05 and r_err < 1.0, (t_err, r_err)


def test_too_few_points_is_no_pose(room):
    cfg = RegistrationConfig()
    cloud = as_keyframe(*room, look_at([2.6, 2.4, 1.5], [0.8, 0.8, 0.6]))
    tiny = prepare_cloud(cloud.xyz[:40], cloud.rgb[:40], cfg)
    reg = register(tiny, prepare_cloud(cloud.xyz, cloud.rgb, cfg), cfg)
    assert not reg.ok and reg.transform is None and reg.score == 0.0
    assert reg.reason.startswith("too few points")


def test_no_overlap_is_no_pose(room):
    """A query of a place the database cloud does not show gets no pose, not a made-up one."""
    cfg = RegistrationConfig()
    pts, colours = room
    cloud = as_keyframe(pts, colours, look_at([2.6, 2.4, 1.5], [0.8, 0.8, 0.6]))
    rng = np.random.default_rng(3)
    blob = rng.normal(size=(3000, 3)) * 0.05  # a small ball
    ball = prepare_cloud(np.concatenate([blob, blob + np.array([0.6, 0, 0])]), None, cfg)
    reg = register(ball, prepare_cloud(cloud.xyz, cloud.rgb, cfg), cfg)
    assert not reg.ok and reg.reason


def test_rerank_never_drops_a_candidate_and_keeps_ties_in_order():
    def r(score):
        t = None if score == 0 else np.eye(4)
        return Registration(t, score, score, 0, 0, None if t is not None else "failed")

    regs = [r(0.0), r(0.5), r(0.0), r(0.9), r(0.5)]
    order = rerank_order(regs)
    assert sorted(order) == list(range(5))
    assert order == [3, 1, 4, 0, 2]  # ties (0.5, 0.5) and failures (0, 0) keep their order


def test_rerank_puts_the_right_place_first(room):
    pts, colours = room
    cfg = RegistrationConfig()
    q = as_keyframe(pts, colours, look_at([2.6, 2.4, 1.5], [0.8, 0.8, 0.6]))
    right = as_keyframe(pts, colours, look_at([2.8, 1.6, 1.4], [0.6, 1.0, 0.5]))
    other_pts, other_colours = room_points(seed=5, offset=(0.0, 0.0, 0.0))
    low = other_pts[:, 2] < 0.3  # the floor and the furniture's feet only
    other_pts, other_colours = other_pts[low], other_colours[low]
    wrong = as_keyframe(other_pts, other_colours, look_at([2.6, 2.4, 1.5], [0.8, 0.8, 0.0]))
    rq, rr, rw = prepare_clouds([q, right, wrong], cfg)
    order, regs = rerank(rq, [rw, rr], cfg)
    assert sorted(order) == [0, 1]
    assert order[0] == 1, [g.score for g in regs]


def test_store_round_trip_and_refusals(tmp_path, room):
    cfg = RegistrationConfig()
    clouds = [as_keyframe(*room, look_at([2.6, 2.4, 1.5], [0.8, 0.8, 0.6]))]
    prepared = prepare_clouds(clouds, cfg, [(clouds[0].xyz, np.ones((len(clouds[0].xyz), 8)))])
    path = tmp_path / "registration.npz"
    save_clouds(path, ["a/0"], prepared, {"prepared": {"voxel_m": 0.1}})
    keys, back, info = load_clouds(path)
    assert keys == ["a/0"] and info["prepared"] == {"voxel_m": 0.1}
    np.testing.assert_array_equal(back[0].xyz, prepared[0].xyz)
    np.testing.assert_array_equal(back[0].net_features, prepared[0].net_features)
    np.testing.assert_allclose(back[0].centroid_camera, clouds[0].centroid_camera)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(FormatError):
        load_clouds(tmp_path / "bad.npz")
    np.savez(tmp_path / "other.npz", x=np.zeros(3))
    with pytest.raises(FormatError, match="info"):
        load_clouds(tmp_path / "other.npz")


def test_pose_bookkeeping_is_exact():
    rng = np.random.default_rng(0)
    pose_q, pose_db = _moved(1), _moved(2)
    c_q, c_db = rng.normal(size=3), rng.normal(size=3)
    # the true registration: query cloud → world → database cloud
    truth = np.linalg.inv(cloud_to_world(pose_db, c_db)) @ cloud_to_world(pose_q, c_q)
    pose = query_camera_pose(pose_db, c_db, truth, c_q)
    t_err, r_err = pose_error(pose, pose_q)
    assert t_err < 1e-9 and r_err < 1e-5


def test_kabsch_batched_matches_single():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(4, 10, 3))
    moves = np.stack([_moved(s) for s in range(4)])
    dst = np.einsum("bij,bnj->bni", moves[:, :3, :3], src) + moves[:, None, :3, 3]
    np.testing.assert_allclose(kabsch(src, dst), moves, atol=1e-9)
    np.testing.assert_allclose(kabsch(src[1], dst[1]), moves[1], atol=1e-9)


def test_threshold_is_the_lowest_score_reaching_the_precision():
    def rec(score, good):
        return {
            "top1": {
                "pose": [[1]],
                "score": score,
                "correct": good,
                "t_err_m": 0.01 if good else 5.0,
                "r_err_deg": 0.1,
            }
        }

    records = [rec(0.9, True), rec(0.8, True), rec(0.7, False), rec(0.6, True), rec(0.3, False)]
    t, precision, count = learn_threshold(records, 0.95, 0.5, 10.0)
    assert (t, precision, count) == (0.8, 1.0, 2)
    t, precision, count = learn_threshold(records, 0.7, 0.5, 10.0)
    assert t == 0.6 and precision == 0.75
    assert learn_threshold([], 0.9, 0.5, 10.0) == (NO_THRESHOLD, None, 0)
