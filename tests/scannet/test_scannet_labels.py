"""Label table, annotation JSON and the NYU40 → ScanNet-20 mapping, on hand-written files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from cgisnet.io.errors import FormatError
from cgisnet.scannet import (
    BENCHMARK_CLASS_NAMES,
    BENCHMARK_NYU40_IDS,
    LabelMap,
    LabelRow,
    SegGroup,
    benchmark_index,
    read_aggregation,
    read_label_map,
    read_segs,
    to_benchmark_nyu40,
    vertex_nyu40,
    write_aggregation,
    write_label_map,
    write_segs,
)

# The real header of scannetv2-labels.combined.tsv and a few real-looking rows.
TSV = (
    "id\traw_category\tcategory\tcount\tnyu40id\teigen13id\tnyuClass\tnyu40class\teigen13class\t"
    "ModelNet40\tModelNet10\tShapeNetCore55\tsynsetoffset\twnsynsetid\twnsynsetkey\tmpcat40\tmpcat40index\n"
    "1\twall\twall\t8277\t1\t12\twall\twall\tWall\t\t\t\t\tn04546855\twall.n.01\twall\t1\n"
    "2\tchair\tchair\t4646\t5\t4\tchair\tchair\tChair\tchair\tchair\tchair\t03001627\tn03001627\tchair.n.01\tchair\t3\n"
    "22\tceiling\tceiling\t806\t22\t3\tceiling\tceiling\tCeiling\t\t\t\t\tn02990373\tceiling.n.01\tceiling\t17\n"
    "3\tbooks\tbook\t1678\t23\t2\tbook\tbooks\tBooks\t\t\t\t\tn02870526\tbook.n.11\tobjects\t39\n"
    "5\tkitchen cabinets\tkitchen cabinet\t310\t3\t6\tcabinet\tcabinet\tFurniture\t\t\t\t\t\t\tcabinet\t7\n"
)  # fmt: skip


def test_benchmark_mapping():
    assert len(BENCHMARK_NYU40_IDS) == len(BENCHMARK_CLASS_NAMES) == 20
    ids = np.array([0, 1, 2, 13, 14, 22, 39, 40, 41, -1, 24])
    np.testing.assert_array_equal(to_benchmark_nyu40(ids), [0, 1, 2, 0, 14, 0, 39, 0, 0, 0, 24])
    np.testing.assert_array_equal(benchmark_index(ids), [-1, 0, 1, -1, 12, -1, 19, -1, -1, -1, 14])
    # Against a plain loop over every NYU40 id.
    all_ids = np.arange(-2, 45)
    expected = [BENCHMARK_NYU40_IDS.index(i) if i in BENCHMARK_NYU40_IDS else -1 for i in all_ids]
    np.testing.assert_array_equal(benchmark_index(all_ids), expected)
    assert benchmark_index(np.array([[1, 2], [3, 0]], np.uint16)).shape == (2, 2)
    assert BENCHMARK_CLASS_NAMES[benchmark_index(np.array([33]))[0]] == "toilet"


def test_read_label_map(tmp_path):
    path = tmp_path / "scannetv2-labels.combined.tsv"
    path.write_text(TSV)
    lm = read_label_map(path)
    assert lm.raw_to_nyu40 == {
        "wall": 1,
        "chair": 5,
        "ceiling": 22,
        "books": 23,
        "kitchen cabinets": 3,
    }
    assert lm.nyu40_of("chair") == 5
    assert lm.nyu40_of(" Kitchen Cabinets ") == 3  # case / space folded
    assert lm.nyu40_of("spaceship") == 0


def test_label_map_header_found_by_name(tmp_path):
    path = tmp_path / "l.tsv"
    path.write_text("nyu40id\tfoo\traw_category\n7\tx\ttable\n")
    assert read_label_map(path).raw_to_nyu40 == {"table": 7}


@pytest.mark.parametrize(
    ("text", "field"),
    [
        ("id\tcategory\tnyu40id\n1\twall\t1\n", "header"),
        ("id\traw_category\tnyu40id\n1\twall\n", "line 2"),
        ("id\traw_category\tnyu40id\n1\twall\tone\n", "line 2 nyu40id"),
        ("id\traw_category\tnyu40id\n1\twall\t1\n2\tx\t41\n", "line 3 nyu40id"),
        ("", "header"),
    ],
)
def test_malformed_label_map(tmp_path, text, field):
    path = tmp_path / "bad.tsv"
    path.write_text(text)
    with pytest.raises(FormatError) as e:
        read_label_map(path)
    assert e.value.field == field and "bad.tsv" in str(e.value)


def test_write_label_map_uses_scannet_header(tmp_path):
    path = tmp_path / "out.tsv"
    write_label_map(
        path,
        [
            LabelRow(1, "wall", "wall", 10, 1, "wall"),
            LabelRow(2, "sofa chair", "chair", 3, 5, "chair"),
        ],
    )
    lines = path.read_text().splitlines()
    header = lines[0].split("\t")
    assert header[:5] == ["id", "raw_category", "category", "count", "nyu40id"]
    assert header[7] == "nyu40class"  # where ScanNet's own scripts index it
    row = lines[2].split("\t")
    assert (
        len(row) == len(header) and row[1] == "sofa chair" and row[4] == "5" and row[7] == "chair"
    )
    assert read_label_map(path).raw_to_nyu40 == {"wall": 1, "sofa chair": 5}


AGGREGATION = {
    "sceneId": "scannet.scene0007_01",
    "appId": "Aggregator.v2",
    "segGroups": [
        {"id": 0, "objectId": 0, "segments": [10, 11], "label": "wall"},
        {"id": 1, "objectId": 1, "segments": [12], "label": "chair"},
        {"id": 2, "objectId": 2, "segments": [13], "label": "spaceship"},
        {"id": 3, "objectId": 3, "segments": [14, 11], "label": "ceiling"},
    ],
    "segmentsFile": "scannet.scene0007_01_vh_clean.segs.json",
}
SEGS = {
    "params": {"kThresh": "0.0001"},
    "sceneId": "scene0007_01",
    "segIndices": [10, 10, 11, 12, 13, 14, 99, 12],
}


def test_read_aggregation_and_segs(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps(AGGREGATION))
    (tmp_path / "s.json").write_text(json.dumps(SEGS))
    groups = read_aggregation(tmp_path / "a.json")
    assert groups[1] == SegGroup(id=1, object_id=1, segments=[12], label="chair")
    assert [g.label for g in groups] == ["wall", "chair", "spaceship", "ceiling"]
    segs = read_segs(tmp_path / "s.json")
    assert segs.dtype == np.int64
    np.testing.assert_array_equal(segs, SEGS["segIndices"])


@pytest.mark.parametrize(
    ("doc", "field"),
    [
        ({"sceneId": "x"}, "segGroups"),
        ({"segGroups": {"a": 1}}, "segGroups"),
        ({"segGroups": [{"id": 0, "label": "wall"}]}, "segGroups[0].segments"),
        ({"segGroups": [{"id": 0, "segments": [1]}]}, "segGroups[0].label"),
        ({"segGroups": [{"id": 0, "segments": [1.5], "label": "x"}]}, "segGroups[0].segments"),
    ],
)
def test_malformed_aggregation(tmp_path, doc, field):
    (tmp_path / "a.json").write_text(json.dumps(doc))
    with pytest.raises(FormatError) as e:
        read_aggregation(tmp_path / "a.json")
    assert e.value.field == field


def test_malformed_segs(tmp_path):
    (tmp_path / "s.json").write_text(json.dumps({"params": {}}))
    with pytest.raises(FormatError, match="segIndices"):
        read_segs(tmp_path / "s.json")
    (tmp_path / "t.json").write_text('{"segIndices": [1, 2')
    with pytest.raises(FormatError, match="JSON"):
        read_segs(tmp_path / "t.json")


def test_aggregation_and_segs_writers(tmp_path):
    groups = [SegGroup(0, 0, [3, 4], "wall"), SegGroup(1, 1, [5], "chair")]
    write_aggregation(
        tmp_path / "a.json", "scene0001_00", groups, "scene0001_00_vh_clean.segs.json"
    )
    doc = json.loads((tmp_path / "a.json").read_text())
    assert set(doc) == {"sceneId", "appId", "segGroups", "segmentsFile"}
    assert doc["segGroups"][0] == {"id": 0, "objectId": 0, "segments": [3, 4], "label": "wall"}
    assert read_aggregation(tmp_path / "a.json") == groups
    write_segs(
        tmp_path / "s.json", "scene0001_00", np.array([3, 3, 5], np.int32), {"minVertices": 20}
    )
    doc = json.loads((tmp_path / "s.json").read_text())
    assert doc == {
        "params": {"minVertices": 20},
        "sceneId": "scene0001_00",
        "segIndices": [3, 3, 5],
    }


def _reference_vertex_nyu40(seg_indices, groups, label_map, keep=None):
    out = []
    for seg in seg_indices:
        label = 0
        for g in groups:  # later groups win
            nyu = label_map.raw_to_nyu40.get(g.label, 0)
            if keep is not None and nyu not in keep:
                continue
            if seg in g.segments:
                label = nyu
        out.append(label)
    return out


def test_vertex_nyu40_against_a_loop(tmp_path):
    (tmp_path / "a.json").write_text(json.dumps(AGGREGATION))
    groups = read_aggregation(tmp_path / "a.json")
    lm = LabelMap({"wall": 1, "chair": 5, "ceiling": 22})
    segs = np.array(SEGS["segIndices"])
    got = vertex_nyu40(segs, groups, lm)
    # seg 11 is claimed by wall then ceiling: ceiling (later) wins; 13 unknown category; 99 no group
    np.testing.assert_array_equal(got, [1, 1, 22, 5, 0, 22, 0, 5])
    np.testing.assert_array_equal(got, _reference_vertex_nyu40(segs, groups, lm))
    # The official loader skips groups outside the 20-set: seg 11 stays wall.
    kept = vertex_nyu40(segs, groups, lm, keep_nyu40=BENCHMARK_NYU40_IDS)
    np.testing.assert_array_equal(kept, [1, 1, 1, 5, 0, 0, 0, 5])
    np.testing.assert_array_equal(
        kept, _reference_vertex_nyu40(segs, groups, lm, BENCHMARK_NYU40_IDS)
    )
    assert vertex_nyu40(segs, [], lm).tolist() == [0] * len(segs)


def test_vertex_nyu40_random_against_a_loop():
    rng = np.random.default_rng(0)
    names = [f"c{k}" for k in range(8)]
    lm = LabelMap({n: int(v) for n, v in zip(names, rng.integers(0, 41, 8), strict=True)})
    groups = [
        SegGroup(
            k, k, rng.choice(60, 5, replace=False).tolist(), str(rng.choice([*names, "unknown"]))
        )
        for k in range(12)
    ]
    segs = rng.integers(0, 70, 300)
    np.testing.assert_array_equal(
        vertex_nyu40(segs, groups, lm), _reference_vertex_nyu40(segs, groups, lm)
    )
