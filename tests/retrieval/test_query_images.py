"""An image method end to end: `train-bow`, `extract --database`, then `query --image`."""

from __future__ import annotations

import pytest

from cgisnet.cli import main
from cgisnet.io.manifest import Manifest


@pytest.fixture(scope="module")
def image_database(tiny_build, tmp_path_factory):
    """A SIFT + BoW vocabulary of the tiny build's train images and a database of its test
    split."""
    out = tmp_path_factory.mktemp("query_images")
    vocabulary, database = out / "vocab.npz", out / "db"
    assert main(["train-bow", "--dataset", str(tiny_build), "--out", str(vocabulary),
                 "--preset", "tiny", "--no-progress"]) == 0  # fmt: skip
    assert main(["extract", "--dataset", str(tiny_build), "--split", "test", "--method",
                 str(vocabulary), "--out", str(out / "test.npz"), "--database", str(database),
                 "--no-progress"]) == 0  # fmt: skip
    return vocabulary, database


def test_query_image_finds_its_own_place(tiny_build, image_database, capsys):
    vocabulary, database = image_database
    manifest = Manifest.read(tiny_build)
    first = manifest.ground_truth("test").database[0]
    keyframe = next(kf for kf in manifest.keyframes if kf.id == first)
    capsys.readouterr()
    assert main(["query", "--database", str(database), "--method", str(vocabulary),
                 "--image", str(manifest.image_path(keyframe)), "-k", "2"]) == 0  # fmt: skip
    lines = capsys.readouterr().out.splitlines()
    assert "image" in lines[0]  # "query <path> (W x H image)"
    top = lines[2].split()
    assert top[0] == "1" and top[2] == first and float(top[1]) < 1e-3  # itself, at distance 0


def test_query_refuses_inputs_the_method_does_not_read(tiny_build, image_database, capsys):
    vocabulary, database = image_database
    cloud = next(iter(sorted((tiny_build / "clouds").rglob("*.ply"))))
    assert main(["query", "--database", str(database), "--method", str(vocabulary),
                 "--cloud", str(cloud)]) == 1  # fmt: skip
    assert "reads colour images: give --image" in capsys.readouterr().err
