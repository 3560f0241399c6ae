"""Typed readers of the build's artifacts: what they return, and errors naming file and field."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cgisnet.io.artifacts import EVAL_FORMAT, MANIFEST_FORMAT, GroundTruth, PlaceTuples
from cgisnet.io.errors import FormatError, InputError, MissingInputError
from cgisnet.io.layout import BuildLayout, RunLayout, keyframe_id
from cgisnet.io.manifest import Manifest
from cgisnet.io.scan_record import read_scan_record


def keyframe(scan="scene0000_00", frame=15, split="test"):
    return {
        "id": keyframe_id(scan, frame), "split": split, "scene": scan[:9], "scan": scan,
        "frame": frame, "index": 0, "cloud": BuildLayout.cloud_rel(scan, frame),
        "centroid_world": [1, 2, 3], "camera_centre": [0, 0, 0], "pose": np.eye(4).tolist(),
        "num_points": 10, "recipe": "official",
    }  # fmt: skip


def write_manifest(root, **fields):
    doc = {"format": MANIFEST_FORMAT, "config": {"grid_m": 0.05}, "splits": {"test": ["s"]},
           "keyframes": [keyframe()], "eval": {"test": "eval/test.json"}, **fields}  # fmt: skip
    (root / "manifest.json").write_text(json.dumps(doc))
    return doc


def test_manifest_reader(tmp_path):
    write_manifest(tmp_path)
    m = Manifest.read(tmp_path)
    assert Manifest.read(tmp_path / "manifest.json").dataset_id == m.dataset_id
    (kf,) = m.split_keyframes("test")
    assert kf.id == "scene0000_00/15" and kf.frame == 15 and kf.pose.shape == (4, 4)
    assert kf.centroid_world.dtype == np.float64 and m.grid_m == 0.05
    assert m.cloud_path(kf) == tmp_path / "clouds/scene0000_00/000015.ply"
    assert m.require_split("test") == [kf]
    with pytest.raises(InputError, match="split 'val' is not in this build"):
        m.require_split("val")
    with pytest.raises(FormatError, match=r"manifest.json: tuples.test"):
        m.tuples("test")
    with pytest.raises(MissingInputError, match=r"eval/test\.json: no such file"):
        m.ground_truth("test")


@pytest.mark.parametrize(
    "edit, where",
    [
        (lambda d: d.update(format="other"), "format"),
        (lambda d: d.update(keyframes={}), "keyframes"),
        (lambda d: d["keyframes"][0].pop("pose"), r"keyframes\[0\].pose"),
        (lambda d: d["keyframes"][0].update(pose=[1, 2]), r"keyframes\[0\]"),
    ],
)
def test_malformed_manifest_names_the_field(tmp_path, edit, where):
    doc = write_manifest(tmp_path)
    edit(doc)
    (tmp_path / "manifest.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError, match=f"manifest.json: {where}"):
        Manifest.read(tmp_path)


def test_missing_manifest_and_truncated_json(tmp_path):
    with pytest.raises(MissingInputError, match="not a `cgisnet build` output folder"):
        Manifest.read(tmp_path)
    (tmp_path / "manifest.json").write_text('{"format": "cgisnet.build.man')
    with pytest.raises(FormatError, match="valid JSON"):
        Manifest.read(tmp_path)


def test_ground_truth_and_records(tmp_path):
    doc = {"format": EVAL_FORMAT, "split": "test", "database_m": 3.0, "success_m": 2.5,
           "database": ["a/0"], "queries": [{"id": "a/15", "matches": ["a/0"]}]}  # fmt: skip
    truth = GroundTruth.from_doc(doc)
    assert truth.database == ("a/0",) and truth.queries[0].matches == ("a/0",)
    assert truth.success_m == 2.5
    doc["queries"] = [{"id": "a/15"}]
    with pytest.raises(FormatError, match=r"queries\[0\]"):
        GroundTruth.from_doc(doc, "eval/test.json")
    with pytest.raises(FormatError, match="format"):
        PlaceTuples.from_doc({"format": "x"})
    (tmp_path / "r.json").write_text(json.dumps({"format": "cgisnet.build.keyframes/1"}))
    assert read_scan_record(tmp_path / "r.json")["format"] == "cgisnet.build.keyframes/1"


def test_layouts():
    b = BuildLayout.of("out/manifest.json")
    assert (
        b.root.as_posix() == "out" and b.scan_record("s").as_posix() == "out/scans/s/keyframes.json"
    )
    assert b.partial_clouds_dir("s").name == ".s.partial"
    r = RunLayout(b.root)
    assert (r.last.name, r.best.name, r.config.name) == ("last.pt", "best.pt", "config.json")
    assert r.epoch_checkpoint(7).name == "epoch_0007.pt"
