"""Descriptor extraction off a built tiny world, and the descriptors file."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from cgisnet.baselines import HistogramDescriptor, RandomDescriptor
from cgisnet.build import BuildConfig, cloud_path, load_manifest, read_cloud_ply, run_build
from cgisnet.errors import FormatError
from cgisnet.retrieval.extract import (
    DatasetError,
    aligned_to,
    extract_descriptors,
    load_descriptors,
    open_split,
    save_descriptors,
)


@pytest.fixture(scope="module")
def built(tiny_world, tmp_path_factory):
    out = tmp_path_factory.mktemp("extract_build")
    run_build(tiny_world, out, BuildConfig(), progress=False)
    return out


def test_keys_in_manifest_order_and_descriptors_of_their_clouds(built):
    keys, x, per_cloud = extract_descriptors(built, "test", HistogramDescriptor(), progress=False)
    manifest = load_manifest(built)
    test_kfs = [kf for kf in manifest["keyframes"] if kf["split"] == "test"]
    assert keys == [kf["id"] for kf in test_kfs] and len(keys) >= 3
    assert x.shape == (len(keys), HistogramDescriptor().dim) and x.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-6)
    assert per_cloud >= 0.0
    # each row describes that keyframe's own PLY
    last = read_cloud_ply(cloud_path(built, test_kfs[-1]))
    assert np.array_equal(HistogramDescriptor().describe([last])[0], x[-1])


@pytest.mark.parametrize(
    "describer", [HistogramDescriptor(), RandomDescriptor()], ids=lambda d: d.name
)
def test_deterministic_and_batch_size_free(built, describer):
    k1, x1, _ = extract_descriptors(built / "manifest.json", "val", describer, 16, False)
    k2, x2, _ = extract_descriptors(built, "val", describer, 1, False)
    k3, x3, _ = extract_descriptors(built, "val", describer, 3, False)
    assert k1 == k2 == k3
    assert np.array_equal(x1, x2) and np.array_equal(x1, x3)


def test_descriptor_file_round_trip_without_pickles(built, tmp_path):
    keys, x, per_cloud = extract_descriptors(built, "test", RandomDescriptor(), progress=False)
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
    with pytest.raises(DatasetError, match=r"split 'nope' is not in this build \(splits: .*test"):
        open_split(built, "nope")
    with pytest.raises(DatasetError, match=r"manifest\.json: no such file"):
        open_split(tmp_path / "not_a_build", "test")
    broken = tmp_path / "broken"
    shutil.copytree(built, broken)
    kf = open_split(broken, "test").keyframes[1]
    cloud_path(broken, kf).unlink()
    with pytest.raises(FormatError, match=rf"{kf['frame']:06d}\.ply.*{kf['id']}.*missing"):
        extract_descriptors(broken, "test", HistogramDescriptor(), progress=False)


class WrongShape:
    name, dim = "wrong", 4

    def describe(self, clouds, keys=None):
        return np.ones((len(clouds), 3), np.float32)

    def config(self):
        return {}


def test_a_describer_breaking_the_contract_is_named(built):
    with pytest.raises(ValueError, match="'wrong' returned shape"):
        extract_descriptors(built, "test", WrongShape(), progress=False)
