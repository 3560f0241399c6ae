"""What fuzzing the project's own formats found (docs/reliability.md), one hand-made input each:
the build's JSON artifacts, the manifest, the per-scan records and the place database. Each
input used to escape as a raw TypeError / ValueError / OverflowError / KeyError / RecursionError /
MemoryError traceback, or to be accepted silently (NaN poses, negative radii); each is now a
FormatError naming the file."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import fuzz_seeds
import numpy as np
import pytest

from cgisnet.io.artifacts import GroundTruth, PlaceTuples, segmentation_clouds
from cgisnet.io.errors import FormatError
from cgisnet.io.jsonio import read_json
from cgisnet.io.manifest import Manifest
from cgisnet.io.scan_record import read_scan_record
from cgisnet.retrieval.database import PlaceDatabase


@pytest.fixture(scope="module")
def build_seed(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("build_seed")
    fuzz_seeds.build_folder(folder)
    return folder / "build"


@pytest.fixture
def build(build_seed, tmp_path) -> Path:
    """A copy of the seed build to break."""
    return Path(shutil.copytree(build_seed, tmp_path / "build"))


def edit(path: Path, *steps, raw: str | None = None) -> None:
    """Set (or delete, value=DELETE) one value of a JSON file; `raw` replaces it by raw text."""
    *keys, value = steps
    doc = json.loads(path.read_text())
    node = doc
    for k in keys[:-1]:
        node = node[k]
    if value is DELETE:
        del node[keys[-1]]
    else:
        node[keys[-1]] = "\x00RAW\x00" if raw is not None else value
    text = json.dumps(doc)
    path.write_text(text.replace('"\\u0000RAW\\u0000"', raw) if raw is not None else text)


DELETE = object()


def refused(path: Path, call) -> FormatError:
    with pytest.raises(FormatError) as err:
        call()
    assert str(path) in str(err.value) or path.name in str(err.value)
    return err.value


# ------------------------------------------------------------------ jsonio.read_json


@pytest.mark.parametrize(
    "text", ['{"a": ' + "1" * 5000 + "}", "[" * 100_000 + "]" * 100_000], ids=["digits", "deep"]
)
def test_json_python_refuses_to_parse_is_a_format_error(tmp_path, text):
    path = tmp_path / "doc.json"
    path.write_text(text)
    refused(path, lambda: read_json(path))


# ------------------------------------------------------------------ eval/<split>.json

EVAL_CASES = {
    "database_m garbage": (("database_m", "garbage"), None),
    "database_m list": (("database_m", []), None),
    "database_m negative": (("database_m", -1), None),
    "success_m nan": (("success_m", 0), "NaN"),
    "success_m inf": (("success_m", 0), "1e999"),
    "query without id": (("queries", 0, "id", DELETE), None),
    "query id object": (("queries", 0, "id", {"a": 1}), None),
    "match not a string": (("queries", 0, "matches", 0, [1]), None),
}


@pytest.mark.parametrize("case", EVAL_CASES)
def test_ground_truth_refuses_bad_fields(build, case):
    steps, raw = EVAL_CASES[case]
    path = build / "eval" / "val.json"
    edit(path, *steps, raw=raw)
    refused(path, lambda: GroundTruth.read(path))


# ------------------------------------------------------------------ tuples/<split>.json

S = "scene0000_00"
TUPLE_CASES = {
    "negatives entry null": (("scans", S, "negatives", 2, None), None),
    "negatives entry string": (("scans", S, "negatives", 0, "garbage"), None),
    "index overflow": (("scans", S, "positives", 1, 0, 0), "1e999"),
    "index a list": (("scans", S, "positives", 1, 0, [[0.0]]), None),
    "frames not a list": (("scans", S, "frames", 0), "NaN"),
    "frame a string": (("scans", S, "frames", 2, "../x"), None),
    "frame negative": (("scans", S, "frames", 0, -5), None),
    "negatives not a list": (("scans", S, "negatives", 0), "Infinity"),
    "scan_order unhashable": (("scan_order", 1, [1]), None),
    "scan_order a number": (("scan_order", 3), None),
    "positive_m inf": (("positive_m", 0), "Infinity"),
    "negative_m -inf": (("negative_m", 0), "-Infinity"),
}


@pytest.mark.parametrize("case", TUPLE_CASES)
def test_tuples_refuse_bad_fields(build, case):
    steps, raw = TUPLE_CASES[case]
    path = build / "tuples" / "train.json"
    edit(path, *steps, raw=raw)
    refused(path, lambda: PlaceTuples.read(path))


# ------------------------------------------------------------------ segmentation/<split>.json

SEGMENTATION_CASES = {
    "num_points inf": (("clouds", 4, "num_points", 0), "Infinity"),
    "frame -inf": (("clouds", 1, "frame", 0), "-Infinity"),
    "num_points negative": (("clouds", 2, "num_points", -1), None),
    "id a list": (("clouds", 0, "id", [1, 2]), None),
}


@pytest.mark.parametrize("case", SEGMENTATION_CASES)
def test_segmentation_clouds_refuse_bad_fields(build, case):
    steps, raw = SEGMENTATION_CASES[case]
    path = build / "segmentation" / "train.json"
    edit(path, *steps, raw=raw)
    refused(path, lambda: segmentation_clouds(read_json(path), path))


# ------------------------------------------------------------------ manifest.json

MANIFEST_CASES = {
    "splits entry a number": (("splits", "train", 0), "-1e999"),
    "splits a list": (("splits", [1]), None),
    "tuples entry a list": (("tuples", "train", [[0.0, 0.0]]), None),
    "segmentation a number": (("segmentation", 0), "Infinity"),
    "eval a string": (("eval", "eval/val.json"), None),
    "pose nan": (("keyframes", 2, "pose", 1, 1, 0), "NaN"),
    "centroid inf": (("keyframes", 0, "centroid_world", 0, 0), "1e999"),
    "frame overflow": (("keyframes", 0, "frame", 0), "1e999"),
    "frame negative": (("keyframes", 1, "frame", -1), None),
    "num_points a string": (("keyframes", 1, "num_points", "12"), None),
    "scan an object": (("keyframes", 0, "scan", {"a": 1}), None),
    "duplicate keyframe": (("keyframes", 1, "id", "scene0000_00/0"), None),
    "summary a list": (("summary", [1]), None),
    "grid_m negative": (("config", "grid_m", -0.04), None),
}


@pytest.mark.parametrize("case", MANIFEST_CASES)
def test_manifest_refuses_bad_fields(build, case):
    steps, raw = MANIFEST_CASES[case]
    path = build / "manifest.json"
    edit(path, *steps, raw=raw)

    def read_everything():
        manifest = Manifest.read(build)
        for split in manifest.splits:
            manifest.require_split(split)
            manifest.ground_truth(split)
            manifest.tuples(split)
            manifest.segmentation_clouds(split)
        return manifest.grid_m

    refused(path, read_everything)


# ------------------------------------------------------------------ scans/<scan>/keyframes.json

RECORD_CASES = {
    "keyframe without recipe": (("keyframes", 0, "recipe", DELETE), None),
    "keyframe without pose": (("keyframes", 1, "pose", DELETE), None),
    "pose nan": (("keyframes", 0, "pose", 2, 2, 0), "NaN"),
    "centroid a number": (("keyframes", 0, "centroid_world", 0.5), None),
    "centroid an object": (("keyframes", 2, "centroid_world", 2, {"a": 1}), None),
    "keyframe a number": (("keyframes", 1, -1), None),
    "frame without num_points": (("frames", 0, "num_points", DELETE), None),
    "frames a number": (("frames", 0), "Infinity"),
    "cloud a number": (("keyframes", 2, "cloud", 0), "NaN"),
    "skipped a number": (("skipped", 1e308), None),
    "candidates a number": (("candidates", 2**31), None),
    "frame negative": (("keyframes", 0, "frame", -1), None),
}


@pytest.mark.parametrize("case", RECORD_CASES)
def test_scan_records_refuse_what_the_manifest_cannot_be_made_from(build, case):
    steps, raw = RECORD_CASES[case]
    path = build / "scans" / S / "keyframes.json"
    edit(path, *steps, raw=raw)
    refused(path, lambda: read_scan_record(path))


def test_a_valid_record_reads(build):
    record = read_scan_record(build / "scans" / S / "keyframes.json")
    assert record["scan"] == S and len(record["keyframes"]) == 3


# ------------------------------------------------------------------ the place database


@pytest.fixture
def database(tmp_path) -> Path:
    fuzz_seeds.place_database(tmp_path)
    return tmp_path / "db"


def resign(folder: Path, name: str) -> None:
    manifest = json.loads((folder / "database.json").read_text())
    data = (folder / name).read_bytes()
    manifest["files"][name] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
    (folder / "database.json").write_text(json.dumps(manifest))


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("search_parameters", 1e308),
        ("search_parameters", "bogus=3"),
        ("dim", True),
        ("count", -1),
        ("dim", 0),
        ("factory", None),
    ],
)
def test_database_manifest_fields_are_checked(database, key, value):
    edit(database / "database.json", key, value)
    refused(database / "database.json", lambda: PlaceDatabase.load(database))


FUZZ_BAD_ALLOC = (1, 91)
"""(seed, index) of the fuzz input of `database_index` that made faiss throw std::bad_alloc
under the harness's memory limit (a vector length of 2^63 + 96 plus three flipped bits)."""


def test_an_index_claiming_more_memory_than_there_is_is_a_format_error(tmp_path):
    from fuzz_readers import READERS

    import fuzz

    reader, (seed, index) = READERS["database_index"], FUZZ_BAD_ALLOC
    seeds, inputs = fuzz.Seeds(tmp_path / "seeds"), tmp_path / "inputs"
    inputs.mkdir()
    _, mutation = fuzz.make_input(reader, seeds.folder(reader), seed, index)
    assert mutation.startswith("bit flips at byte.bit 119.4; bytes 00 written at offset 18")
    report = fuzz.run_reader(reader, seeds, inputs, 1, seed, start=index)
    assert report.counts["named"] == 1, report.to_dict()


@pytest.mark.parametrize(
    "line",
    ['{"a": ' + "1" * 5000 + "}", '{"a":' * 3000 + "1" + "}" * 3000],
    ids=["digits", "deep"],
)
def test_metadata_lines_python_refuses_to_parse_are_format_errors(database, line):
    path = database / "metadata.jsonl"
    lines = path.read_text().splitlines()
    lines[0] = line
    path.write_text("\n".join(lines) + "\n")
    resign(database, "metadata.jsonl")
    refused(path, lambda: PlaceDatabase.load(database))


def test_the_seed_database_loads(database):
    db = PlaceDatabase.load(database)
    assert len(db) == 12 and db.search(np.eye(8, dtype=np.float32)[:1], 2)[1].shape == (1, 2)
