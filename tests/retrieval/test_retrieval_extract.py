"""Describing a split of a built tiny world (the one descriptor loop), extraction into a
descriptors file, and that file."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.errors import FormatError, InputError, MissingInputError
from cgisnet.io.manifest import Manifest
from cgisnet.methods.histogram import HistogramDescriptor
from cgisnet.methods.random import RandomDescriptor
from cgisnet.retrieval.describe import describe_keyframes
from cgisnet.retrieval.descriptor_file import aligned_to, load_descriptors, save_descriptors
from cgisnet.retrieval.extract import extract_split


@pytest.fixture(scope="module")
def built(tiny_build):
    return tiny_build


def describe_split(dataset, split, describer, batch_size=16):
    """(keys, descriptors, seconds) of a split through the one descriptor loop."""
    manifest = Manifest.read(dataset)
    keyframes = manifest.require_split(split)
    x, seconds = describe_keyframes(describer, manifest, keyframes, batch_size, progress=False)
    return [kf.id for kf in keyframes], x, seconds


def test_keys_in_manifest_order_and_descriptors_of_their_clouds(built, tmp_path):
    keys, x, seconds = describe_split(built, "test", HistogramDescriptor())
    manifest = Manifest.read(built).doc
    test_kfs = [kf for kf in manifest["keyframes"] if kf["split"] == "test"]
    assert keys == [kf["id"] for kf in test_kfs] and len(keys) >= 3
    assert x.shape == (len(keys), HistogramDescriptor().dim) and x.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-6)
    assert seconds >= 0.0
    # each row describes that keyframe's own PLY
    last = read_cloud_ply(built / test_kfs[-1]["cloud"])
    assert np.array_equal(HistogramDescriptor().describe([last])[0], x[-1])
    done = extract_split(built, "test", HistogramDescriptor(), tmp_path / "t.npz",
                         database=tmp_path / "db", progress=False)  # fmt: skip
    assert done.keys == keys and np.array_equal(done.descriptors, x)
    assert np.array_equal(load_descriptors(tmp_path / "t.npz").descriptors, x)
    assert done.database_size == len(Manifest.read(built).ground_truth("test").database)


@pytest.mark.parametrize(
    "describer", [HistogramDescriptor(), RandomDescriptor()], ids=lambda d: d.name
)
def test_deterministic_and_batch_size_free(built, describer):
    k1, x1, _ = describe_split(built / "manifest.json", "val", describer, 16)
    k2, x2, _ = describe_split(built, "val", describer, 1)
    k3, x3, _ = describe_split(built, "val", describer, 3)
    assert k1 == k2 == k3
    assert np.array_equal(x1, x2) and np.array_equal(x1, x3)


def test_descriptor_file_round_trip_without_pickles(built, tmp_path):
    keys, x, per_cloud = describe_split(built, "test", RandomDescriptor())
    path = save_descriptors(
        tmp_path / "d.npz",
        keys,
        x,
        method="random",
        config={"a": 1},
        split="test",
        seconds_per_cloud=per_cloud,
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.npz"]  # no temp file left behind
    with np.load(path, allow_pickle=False) as raw:
        assert raw["keys"].dtype.kind == "U" and raw["descriptors"].dtype == np.float32
        assert list(raw["keys"]) == keys and np.array_equal(raw["descriptors"], x)
    back = load_descriptors(path)
    assert (back.method, back.split, back.config) == ("random", "test", {"a": 1})
    assert back.seconds_per_cloud == pytest.approx(per_cloud)
    reordered = aligned_to(back, keys[::-1], path)
    assert np.array_equal(reordered, x[::-1])
    with pytest.raises(FormatError, match="1 missing"):
        aligned_to(back, [*keys, "scene9999_00/0"], path)


def test_bad_descriptor_files(tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(FormatError, match=r"bad\.npz"):
        load_descriptors(bad)
    np.savez(tmp_path / "nokeys.npz", descriptors=np.zeros((2, 3), np.float32))
    with pytest.raises(FormatError, match="keys"):
        load_descriptors(tmp_path / "nokeys.npz")
    np.savez(tmp_path / "f64.npz", keys=np.array(["a", "b"]), descriptors=np.zeros((2, 3)))
    with pytest.raises(FormatError, match="float32"):
        load_descriptors(tmp_path / "f64.npz")


def test_missing_split_manifest_and_cloud_are_clear_errors(built, tmp_path):
    with pytest.raises(InputError, match=r"split 'nope' is not in this build \(splits: .*test"):
        Manifest.read(built).require_split("nope")
    with pytest.raises(MissingInputError, match=r"manifest\.json: no such file"):
        Manifest.read(tmp_path / "not_a_build")
    broken = tmp_path / "broken"
    shutil.copytree(built, broken)
    kf = Manifest.read(broken).require_split("test")[1]
    Manifest.read(broken).cloud_path(kf).unlink()
    with pytest.raises(FormatError, match=rf"{kf.frame:06d}\.ply.*{kf.id}.*missing"):
        describe_split(broken, "test", HistogramDescriptor())


class WrongShape:
    name, dim = "wrong", 4

    def describe(self, clouds, keys=None):
        return np.ones((len(clouds), 3), np.float32)

    def config(self):
        return {}


def test_a_describer_breaking_the_contract_is_named(built):
    with pytest.raises(ValueError, match="'wrong' returned shape"):
        describe_split(built, "test", WrongShape())
