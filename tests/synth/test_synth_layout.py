"""Room layouts, rescans and hand-held trajectories."""

from __future__ import annotations

import numpy as np
import pytest

from cgisnet.synth.catalogue import CATEGORIES
from cgisnet.synth.layout import generate_layout
from cgisnet.synth.primitives import NUM_SHELL_PARTS, to_local
from cgisnet.synth.rescan import rescan_layout
from cgisnet.synth.rooms import ROOM_TYPES
from cgisnet.synth.trajectory import plan_trajectory

KEY_OBJECTS = {
    "bedroom": "bed", "office": "desk", "kitchen": "kitchen counter", "bathroom": "toilet",
    "living room": "couch", "corridor": "door", "conference room": "dining table",
    "classroom": "desk",
}  # fmt: skip


def _interior_points(table, q: int, step: float = 0.04, margin: float = 0.01) -> np.ndarray:
    h = np.maximum(table["half"][q].astype(np.float64) - margin, 0)
    axes = [np.linspace(-a, a, max(2, int(2 * a / step) + 1)) for a in h]
    local = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    c, s = np.cos(table["yaw"][q]), np.sin(table["yaw"][q])
    world = np.stack(
        [c * local[:, 0] - s * local[:, 1], s * local[:, 0] + c * local[:, 1], local[:, 2]], 1
    )
    return world + table["center"][q]


@pytest.mark.parametrize("room_type", sorted(ROOM_TYPES))
def test_layouts_are_valid(room_type):
    for seed in range(3):
        layout = generate_layout(room_type, np.random.default_rng(seed))
        again = generate_layout(room_type, np.random.default_rng(seed))
        table, table2 = layout.part_table(), again.part_table()
        for key in ("center", "half", "yaw", "albedo", "seed"):
            np.testing.assert_array_equal(table[key], table2[key])  # deterministic
        cats = [c for c in layout.categories() if c is not None]
        assert set(cats) <= set(CATEGORIES)
        assert KEY_OBJECTS[room_type] in cats and "door" in cats
        size = layout.size_m
        lo = table["center"][NUM_SHELL_PARTS:] - table["half"][NUM_SHELL_PARTS:]
        assert np.all(
            table["center"][NUM_SHELL_PARTS:, 2] - table["half"][NUM_SHELL_PARTS:, 2] >= -1e-4
        )
        assert np.all(np.abs(lo[:, 2]) < size[2])
        group = {o.object_id: o.group for o in layout.objects}
        owner = np.array([group.get(int(i), -1) for i in table["object"]])
        for q in range(NUM_SHELL_PARTS, len(table["half"])):
            pts = _interior_points(table, q)
            assert np.all((pts > -1e-3) & (pts < size + 1e-3)), f"part {q} leaves the room"
            # No box reaches inside a box of another object group.
            others = np.nonzero((owner != owner[q]) & (np.arange(len(owner)) >= NUM_SHELL_PARTS))[0]
            for r in others:
                local = to_local(table, np.full(len(pts), r), pts.astype(np.float32))
                inside = np.all(np.abs(local) < table["half"][r] - 0.005, axis=1)
                assert not inside.any(), f"{layout.categories()[owner[q]]} intersects part {r}"


def test_rescans_move_only_movable_objects():
    moved_any = False
    for seed in range(4):
        layout = generate_layout("conference room", np.random.default_rng(seed))
        rescan, changes = rescan_layout(layout, np.random.default_rng(100 + seed))
        before = {o.object_id: o for o in layout.objects}
        for o in rescan.objects:
            b = before[o.object_id]
            if not CATEGORIES[before[o.group].raw_category].movable:
                np.testing.assert_array_equal(o.position, b.position)
                assert o.yaw == b.yaw
            elif not np.array_equal(o.position, b.position):
                moved_any = True
        assert len(changes) >= sum(
            o.object_id not in {r.object_id for r in rescan.objects} for o in layout.objects
        )
        assert layout.size_m is rescan.size_m  # the room itself never changes
    assert moved_any


@pytest.mark.parametrize("room_type", sorted(ROOM_TYPES))
def test_trajectories_are_hand_held(room_type):
    layout = generate_layout(room_type, np.random.default_rng(11))
    table = layout.part_table()
    poses, valid = plan_trajectory(layout, np.random.default_rng(12), 900, invalid_fraction=0.02)
    xyz = poses[:, :3, 3]
    assert np.all((xyz[:, 2] >= 1.18) & (xyz[:, 2] <= 1.72))
    rot = poses[:, :3, :3]
    np.testing.assert_allclose(
        np.einsum("nji,njk->nik", rot, rot), np.broadcast_to(np.eye(3), rot.shape), atol=1e-9
    )
    assert np.all(np.linalg.det(rot) > 0.99)
    step = np.linalg.norm(np.diff(xyz, axis=0), axis=1) * 30
    assert step.max() < 1.2 and 0.1 < step.mean() < 0.6  # walking pace, no jumps
    forward = rot[:, :, 2]
    turn = np.arccos(np.clip(np.einsum("ij,ij->i", forward[1:], forward[:-1]), -1, 1)) * 30
    assert turn.max() < np.deg2rad(200)  # smooth turns (deg/s)
    pitch = np.degrees(np.arcsin(forward[:, 2]))
    assert pitch.min() > -60 and pitch.max() < 20 and pitch.mean() < 0  # gently looking down
    # The camera never enters furniture (its centre stays out of every box, with a margin).
    for q in range(NUM_SHELL_PARTS, len(table["half"])):
        local = to_local(table, np.full(len(xyz), q), xyz.astype(np.float32))
        assert not np.any(np.all(np.abs(local) < table["half"][q] + 0.05, axis=1)), q
    assert np.all((xyz[:, :2] > 0.1) & (xyz[:, :2] < layout.size_m[:2] - 0.1))
    # Lost tracking: the requested share, in bursts, never the first frame.
    assert valid[0] and (~valid).sum() == round(0.02 * 900)


def test_trajectories_revisit_places():
    """Most scans come back near an earlier spot after a while (loop closures exist)."""
    revisits = 0
    for k, room_type in enumerate(sorted(ROOM_TYPES)):
        layout = generate_layout(room_type, np.random.default_rng(20 + k))
        poses, _ = plan_trajectory(layout, np.random.default_rng(30 + k), 900)
        xyz = poses[::10, :3, 3]
        d = np.linalg.norm(xyz[:, None] - xyz[None], axis=-1)
        far_in_time = (
            np.abs(np.arange(len(xyz))[:, None] - np.arange(len(xyz))[None]) > 30
        )  # > 10 s
        revisits += bool(np.any(d[far_in_time] < 0.3))
    assert revisits >= 5


def test_rooms_of_one_scheme_share_colours():
    """Two offices of one colour scheme (one building) differ in layout, not in colours."""
    a = generate_layout("office", np.random.default_rng(1), style_seed=5).part_table()
    b = generate_layout("office", np.random.default_rng(2), style_seed=5).part_table()
    c = generate_layout("office", np.random.default_rng(1), style_seed=6).part_table()
    np.testing.assert_array_equal(a["albedo"][:NUM_SHELL_PARTS], b["albedo"][:NUM_SHELL_PARTS])
    assert not np.array_equal(a["room_size"], b["room_size"])
    colours = [{tuple(np.round(t["albedo"][NUM_SHELL_PARTS:], 6).tolist()[i]) for i in range(len(t["albedo"]) - NUM_SHELL_PARTS)} for t in (a, b, c)]  # fmt: skip
    assert len(colours[0] & colours[1]) > 0.5 * min(len(colours[0]), len(colours[1]))
    assert not np.array_equal(a["albedo"][:NUM_SHELL_PARTS], c["albedo"][:NUM_SHELL_PARTS])
