"""Stage-2 tuple sampling (docs/paper.md D.1, choice 4) on tuples documents made by the builder."""

from __future__ import annotations

import numpy as np
import pytest

from cgisnet.data.tuple_config import OFFICIAL_SIZE_QUOTA, TupleConfig
from cgisnet.data.tuples import TupleSampler
from cgisnet.io.artifacts import PlaceTuples
from cgisnet.io.errors import FormatError
from cgisnet.scannetpr.tuples import ScanKeyframes, tuples_document


def make_doc(num_scenes: int = 4, scans_per_scene: int = 2, seed: int = 0) -> PlaceTuples:
    """Keyframes walking along a line per scan (0.8 m apart), so each has near (< 2 m) and far
    (> 4 m) keyframes of its own scan; the first scan of scene 0 is short (few positives)."""
    rng = np.random.default_rng(seed)
    scans = []
    for sc in range(num_scenes):
        for k in range(scans_per_scene):
            n = 3 if (sc, k) == (0, 0) else 8
            steps = np.zeros((n, 3))
            steps[:, 0] = np.arange(n) * 0.8 * (3.0 if (sc, k) == (0, 0) else 1.0)
            steps[:, 1] = rng.normal(0, 0.05, n)
            scans.append(
                ScanKeyframes(
                    f"scene{sc:04d}_{k:02d}", f"scene{sc:04d}", list(range(0, 15 * n, 15)), steps
                )
            )
    return PlaceTuples.from_doc(tuples_document("train", scans, 2.0, 4.0))


def draws(sampler: TupleSampler, epochs: int = 3):
    return [t for e in range(epochs) for t in sampler.epoch_tuples(e)]


def test_positives_negatives_and_intended_other_negative():
    doc = make_doc()
    s = TupleSampler(doc, TupleConfig(seed=3))
    tuples = draws(s)
    assert tuples
    for t in tuples:
        a = t.anchor
        assert len(t.positives) == 2 and len(set(t.positives)) == 2
        assert set(t.positives) <= set(s.positives[a].tolist())
        assert len(t.negatives) == 6 and len(set(t.negatives)) == 6
        same = [n for n in t.negatives if s.scan_of[n] == s.scan_of[a]]
        if len(s.negatives[a]):
            # exactly one same-scan negative, taken from the anchor's > 4 m list
            assert len(same) == 1 and same[0] in s.negatives[a]
            assert t.negatives[0] == same[0]
        else:
            assert same == []
        cross = [n for n in t.negatives if s.scan_of[n] != s.scan_of[a]]
        assert all(s.scene_of[n] != s.scene_of[a] for n in cross)  # never a rescan of the room
        banned = {int(s.scene_of[a])} | {int(s.scene_of[n]) for n in t.negatives}
        assert int(s.scene_of[t.other_negative]) not in banned
        assert t.members()[0] == a and len(t.members()) == 10


def test_rescan_negatives_come_from_other_scans_of_the_anchors_scene():
    s = TupleSampler(make_doc(scans_per_scene=3), TupleConfig(rescan_negatives=2, seed=2))
    for t in draws(s):
        a = t.anchor
        assert len(t.negatives) == 6 and len(set(t.negatives)) == 6
        rescan = [
            n
            for n in t.negatives
            if s.scene_of[n] == s.scene_of[a] and s.scan_of[n] != s.scan_of[a]
        ]
        assert len(rescan) == 2
        rest = [n for n in t.negatives if s.scene_of[n] != s.scene_of[a]]
        assert len(rest) == 6 - 2 - int(len(s.negatives[a]) > 0)
        banned = {int(s.scene_of[n]) for n in t.negatives}
        assert int(s.scene_of[t.other_negative]) not in banned
    # a scene with a single scan has no rescans: its tuples fill up from other scenes
    single = TupleSampler(make_doc(scans_per_scene=1), TupleConfig(rescan_negatives=2))
    for t in draws(single, 1):
        assert len(t.negatives) == 6
        assert all(
            single.scan_of[n] == single.scan_of[t.anchor]
            or single.scene_of[n] != single.scene_of[t.anchor]
            for n in t.negatives
        )
    with pytest.raises(ValueError, match="rescan_negatives"):
        TupleConfig(rescan_negatives=6)


def test_official_other_negative_reproduces_the_bug():
    s = TupleSampler(make_doc(), TupleConfig(other_negative="official", seed=1))
    tuples = draws(s, 6)
    assert all(s.scene_of[t.other_negative] == s.scene_of[t.anchor] for t in tuples)
    # the same scene includes the anchor's own scan (even a positive or the anchor itself)
    assert any(s.scan_of[t.other_negative] == s.scan_of[t.anchor] for t in tuples)
    assert any(t.other_negative in t.positives or t.other_negative == t.anchor for t in tuples)


def test_skipped_anchors_are_counted_like_a_plain_loop():
    doc = make_doc()
    s = TupleSampler(doc, TupleConfig())
    expected = sum(len(p) < 2 for scan in doc.scans.values() for p in scan.positives)
    assert expected > 0
    assert s.skipped["fewer_positives"] == expected
    assert len(s) + expected == len(s.keys)
    assert sorted(t.anchor for t in s.epoch_tuples(0)) == sorted(s.anchors.tolist())


def test_seeded_per_epoch_and_step():
    s = TupleSampler(make_doc(), TupleConfig(seed=5))
    e1 = s.epoch_tuples(1)
    assert e1 == TupleSampler(make_doc(), TupleConfig(seed=5)).epoch_tuples(1)
    assert [s.tuple_at(1, i) for i in range(len(e1))] == e1
    assert s.epoch_tuples(1, limit=4) == e1[:4]
    assert e1 != s.epoch_tuples(2)
    assert e1 != TupleSampler(make_doc(), TupleConfig(seed=6)).epoch_tuples(1)


def test_size_quota_at_most_one_negative_per_bin():
    doc = make_doc(num_scenes=5)
    s0 = TupleSampler(doc, TupleConfig())
    rng = np.random.default_rng(0)
    points = {
        k: int(v)
        for k, v in zip(s0.keys, rng.choice([3000, 6000, 8000, 12000], len(s0.keys)), strict=True)
    }
    s = TupleSampler(doc, TupleConfig(size_quota=OFFICIAL_SIZE_QUOTA), num_points=points)
    for t in draws(s):
        counts = [points[s.keys[n]] for n in t.negatives]
        for lo, hi in OFFICIAL_SIZE_QUOTA:
            assert sum(lo <= c <= hi for c in counts) <= 1
        assert sum(c < 5000 for c in counts) >= 3
    with pytest.raises(ValueError, match="num_points"):
        TupleSampler(doc, TupleConfig(size_quota=OFFICIAL_SIZE_QUOTA))


def test_too_few_scenes_and_bad_documents():
    with pytest.raises(ValueError, match="at least 3"):
        TupleSampler(make_doc(num_scenes=2), TupleConfig())
    TupleSampler(make_doc(num_scenes=2), TupleConfig(other_negative="official"))
    with pytest.raises(ValueError, match="at least 2"):
        TupleSampler(make_doc(num_scenes=1), TupleConfig(other_negative="official"))
    with pytest.raises(ValueError, match="other_negative"):
        TupleConfig(other_negative="buggy")
    raw = tuples_document("train", [ScanKeyframes("s_00", "s", [0, 15], np.zeros((2, 3)))], 2, 4)
    raw["scans"]["s_00"]["positives"][0] = [99]
    with pytest.raises(FormatError, match="keyframe indices") as e:
        PlaceTuples.from_doc(raw, "tuples/train.json")
    assert "tuples/train.json" in str(e.value)


def test_the_official_rule_draws_no_rescan_and_its_same_scan_negative_is_over_4_m_away():
    """The paper's rule (no rescan negatives): a tuple's negatives never come from another scan
    of the anchor's room, and the one same-scan negative lies > 4 m from the anchor (distances
    measured here from the keyframes' positions, not taken from the sampler's lists)."""
    rng = np.random.default_rng(7)
    scans, where = [], {}
    for sc in range(4):
        for k in range(3):  # three scans of every room: plenty of rescans to (wrongly) draw from
            xyz = np.zeros((10, 3))
            xyz[:, 0] = np.arange(10) * 0.9
            xyz[:, 1] = rng.normal(0, 0.05, 10)
            scan = f"scene{sc:04d}_{k:02d}"
            frames = list(range(0, 150, 15))
            scans.append(ScanKeyframes(scan, f"scene{sc:04d}", frames, xyz))
            where.update({f"{scan}/{f}": xyz[i] for i, f in enumerate(frames)})
    doc = PlaceTuples.from_doc(tuples_document("train", scans, 2.0, 4.0))
    s = TupleSampler(doc, TupleConfig(seed=1))
    assert s.cfg.rescan_negatives == 0
    for t in draws(s, epochs=4):
        a = t.anchor
        for n in t.negatives:
            if s.scan_of[n] == s.scan_of[a]:
                assert np.linalg.norm(where[s.keys[n]] - where[s.keys[a]]) > 4.0
            else:
                assert s.keys[n].split("_")[0] != s.keys[a].split("_")[0]  # another room
