"""SIFT + BoW: retrieval on images whose answer is known, tf-idf against a plain loop, the
vocabulary's reproducibility, its file (round trip, corrupt / foreign / truncated), the command."""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import sys

import cv2
import numpy as np
import pytest

from cgisnet.io.errors import ConfigError, FormatError, InputError, MissingInputError
from cgisnet.methods.sift_bow.config import PRESETS, SiftBowConfig
from cgisnet.methods.sift_bow.describer import SiftBowDescriptor, bow_vector, load_sift_bow
from cgisnet.methods.sift_bow.files import FORMAT, read_vocabulary, save_vocabulary
from cgisnet.methods.sift_bow.vocabulary import (
    Vocabulary,
    assign_words,
    choose_images,
    inverse_document_frequency,
    learn_vocabulary,
    raw_sift,
    root_sift,
    sift_descriptors,
    word_index,
)

CFG = SiftBowConfig(
    image_width=0,  # the images as they are
    image_height=0,
    vocabulary_size=64,
    max_images=0,
    descriptors_per_image=100,
    max_descriptors=10_000,
    kmeans_iterations=10,
)


def textured(seed: int, h: int = 240, w: int = 320) -> np.ndarray:
    """A seeded RGB image of random filled rectangles and ellipses: plenty of SIFT keypoints,
    and different seeds share no content."""
    rng = np.random.default_rng(seed)
    img = np.full((h, w, 3), rng.integers(0, 256, 3), np.uint8)
    for _ in range(60):
        colour = tuple(int(v) for v in rng.integers(0, 256, 3))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        a, b = int(rng.integers(5, 60)), int(rng.integers(5, 60))
        if rng.random() < 0.5:
            cv2.rectangle(img, (x, y), (x + a, y + b), colour, -1)
        else:
            cv2.ellipse(img, (x, y), (a // 2 + 2, b // 2 + 2), float(rng.integers(0, 180)), 0,
                        360, colour, -1)  # fmt: skip
    return img


@pytest.fixture(scope="module")
def vocabulary() -> Vocabulary:
    """Learnt on ten training images that none of the tests' database images share."""
    return learn_vocabulary([textured(100 + s) for s in range(10)], CFG, progress=False)


@pytest.fixture(scope="module")
def describer(vocabulary: Vocabulary) -> SiftBowDescriptor:
    return SiftBowDescriptor(vocabulary)


# ---------------------------------------------------------------- retrieval with a known answer


def test_each_image_retrieves_itself(describer: SiftBowDescriptor) -> None:
    images = [textured(s) for s in range(6)]
    db = describer.describe(images)
    assert db.shape == (6, 64) and db.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(db, axis=1), 1.0, rtol=1e-5)
    again = describer.describe([images[3]])
    np.testing.assert_array_equal(again[0], db[3])
    assert (np.argmax(db @ db.T, axis=1) == np.arange(6)).all()


def test_a_shifted_crop_ranks_its_image_first(describer: SiftBowDescriptor) -> None:
    canvases = [textured(s, 280, 380) for s in range(6)]
    db = describer.describe([c[:240, :320] for c in canvases])
    queries = describer.describe([c[12:252, 20:340] for c in canvases])  # 12 px down, 20 right
    scores = queries @ db.T
    assert (np.argmax(scores, axis=1) == np.arange(6)).all()
    others = scores[~np.eye(6, dtype=bool)].reshape(6, 5)
    assert (np.diag(scores) > others.max(axis=1) + 0.1).all()  # by a clear margin


# ---------------------------------------------------------------- tf-idf against a plain loop


def ref_tf_idf(desc: np.ndarray, centroids: np.ndarray, df: np.ndarray, n: int) -> np.ndarray:
    """t_i = (n_id / n_d) log(N / n_i) by loops (n_i = 0 read as 1), then L2-normalised."""
    k = len(centroids)
    counts = [0] * k
    for d in np.asarray(desc, np.float64):
        dist = [float(((d - c) ** 2).sum()) for c in np.asarray(centroids, np.float64)]
        counts[dist.index(min(dist))] += 1
    n_d = sum(counts)
    t = [counts[i] / n_d * math.log(n / max(int(df[i]), 1)) for i in range(k)]
    norm = math.sqrt(sum(v * v for v in t))
    return np.array([v / norm for v in t])


def test_tf_idf_matches_a_plain_loop_on_a_hand_made_vocabulary() -> None:
    rng = np.random.default_rng(3)
    centroids = rng.uniform(0, 200, (5, 128)).astype(np.float32)
    df = np.array([1, 4, 0, 2, 3])  # word 2 never seen in training: idf log N
    n = 4  # word 1 in every training image: idf 0
    picks = np.array([0, 0, 1, 2, 3, 3, 3, 4, 0, 2])
    desc = centroids[picks] + rng.normal(0, 5, (len(picks), 128)).astype(np.float32)
    idf = inverse_document_frequency(df, n)
    np.testing.assert_allclose(idf, [math.log(4), 0.0, math.log(4), math.log(2), math.log(4 / 3)])
    words = assign_words(word_index(centroids), desc)
    np.testing.assert_array_equal(words, picks)
    np.testing.assert_allclose(bow_vector(words, idf), ref_tf_idf(desc, centroids, df, n),
                               rtol=1e-12)  # fmt: skip
    assert not bow_vector(np.array([1, 1]), idf).any()  # only idf-0 words: the zero vector


def test_a_descriptor_is_the_loop_formula_on_its_sift_words(
    describer: SiftBowDescriptor, vocabulary: Vocabulary
) -> None:
    image = textured(7)
    desc = sift_descriptors(image, vocabulary.config)
    expected = ref_tf_idf(desc, vocabulary.centroids, vocabulary.document_frequency,
                          vocabulary.n_documents)  # fmt: skip
    np.testing.assert_allclose(describer.describe([image])[0], expected, atol=1e-6)


def test_idf_counts_the_training_images_holding_each_word(vocabulary: Vocabulary) -> None:
    df = np.zeros(CFG.vocabulary_size, np.int64)
    centroids = vocabulary.centroids.astype(np.float64)
    for s in range(10):
        desc = sift_descriptors(textured(100 + s), CFG).astype(np.float64)
        nearest = ((desc[:, None, :] - centroids[None]) ** 2).sum(axis=2).argmin(axis=1)
        for word in set(nearest.tolist()):
            df[word] += 1
    np.testing.assert_array_equal(vocabulary.document_frequency, df)
    assert vocabulary.n_documents == 10
    np.testing.assert_allclose(vocabulary.idf, np.log(10 / np.maximum(df, 1)))
    p = vocabulary.provenance
    assert p["images"] == 10 and p["images_without_keypoints"] == 0 and p["seed"] == CFG.seed
    assert CFG.vocabulary_size <= p["descriptors_kmeans"] <= min(p["descriptors"], 10 * 100)


# ---------------------------------------------------------------- reproducibility and batching


def test_vocabulary_learning_is_reproducible_for_a_seed(vocabulary: Vocabulary) -> None:
    images = [textured(100 + s) for s in range(10)]
    same = learn_vocabulary(images, CFG, progress=False)
    np.testing.assert_array_equal(same.centroids, vocabulary.centroids)
    np.testing.assert_array_equal(same.document_frequency, vocabulary.document_frequency)
    other = learn_vocabulary(images, dataclasses.replace(CFG, seed=1), progress=False)
    assert not np.allclose(other.centroids, vocabulary.centroids)


def test_describe_does_not_depend_on_batching_or_order(describer: SiftBowDescriptor) -> None:
    images = [textured(s) for s in range(5)]
    together = describer.describe(images)
    one_by_one = np.concatenate([describer.describe([im]) for im in images])
    reverse = describer.describe(images[::-1])[::-1]
    np.testing.assert_array_equal(together, one_by_one)
    np.testing.assert_array_equal(together, reverse)


def test_images_are_resized_to_the_configured_size() -> None:
    image = textured(4)
    double = np.repeat(np.repeat(image, 2, axis=0), 2, axis=1)  # area-averaging gives it back
    cfg = dataclasses.replace(CFG, image_width=320, image_height=240)
    np.testing.assert_array_equal(sift_descriptors(double, cfg), sift_descriptors(image, cfg))
    native = sift_descriptors(double, CFG)  # 0 x 0: the image's own size
    assert not np.array_equal(native.shape, sift_descriptors(image, CFG).shape)


def test_root_sift_is_the_square_root_of_the_l1_normalised_sift() -> None:
    raw = raw_sift(textured(2), CFG)[:20].astype(np.float64)
    expected = np.array([[math.sqrt(v / sum(row)) for v in row] for row in raw])
    np.testing.assert_allclose(root_sift(raw), expected, rtol=1e-6)
    cfg = dataclasses.replace(CFG, root_sift=True)
    np.testing.assert_allclose(sift_descriptors(textured(2), cfg)[:20], expected, rtol=1e-6)


def test_images_are_drawn_reproducibly_from_the_split() -> None:
    cfg = dataclasses.replace(CFG, max_images=5)
    chosen = choose_images(40, cfg)
    assert len(chosen) == 5 and len(set(chosen.tolist())) == 5 and (np.diff(chosen) > 0).all()
    np.testing.assert_array_equal(chosen, choose_images(40, cfg))
    np.testing.assert_array_equal(choose_images(4, cfg), np.arange(4))  # fewer than the cap


# ---------------------------------------------------------------- images without keypoints, errors


def test_a_flat_image_has_the_zero_vector_counted_and_warned(
    vocabulary: Vocabulary, caplog: pytest.LogCaptureFixture
) -> None:
    describer = SiftBowDescriptor(vocabulary)
    grey = np.full((240, 320, 3), 128, np.uint8)
    with caplog.at_level(logging.WARNING):
        x = describer.describe([textured(0), grey], ["a/1", "b/2"])
    assert not x[1].any() and np.isclose(np.linalg.norm(x[0]), 1.0)
    assert describer.images_without_words == 1
    assert "'b/2' has no keypoint" in caplog.text
    with_flat = learn_vocabulary([grey, *[textured(100 + s) for s in range(3)]],
                                 dataclasses.replace(CFG, vocabulary_size=16), progress=False)  # fmt: skip
    assert with_flat.provenance["images_without_keypoints"] == 1 and with_flat.n_documents == 3


def test_bad_inputs_are_clear_errors(describer: SiftBowDescriptor) -> None:
    with pytest.raises(InputError, match=r"image 'k/1'.*uint8 RGB"):
        describer.describe([np.zeros((10, 10), np.uint8)], ["k/1"])
    with pytest.raises(InputError, match="fewer than vocabulary_size 1000"):
        learn_vocabulary([textured(1)], dataclasses.replace(CFG, vocabulary_size=1000),
                         progress=False)  # fmt: skip
    for bad in ({"vocabulary_size": 1}, {"image_width": 640, "image_height": 0},
                {"max_descriptors": 10}, {"seed": -1}):  # fmt: skip
        with pytest.raises(ValueError):
            SiftBowConfig(**bad)


def test_without_opencv_the_error_says_what_to_install(
    vocabulary: Vocabulary, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "cv2", None)  # `import cv2` now raises ImportError
    with pytest.raises(ConfigError, match=r"pip install 'cgisnet\[baselines\]'"):
        SiftBowDescriptor(vocabulary)


# ---------------------------------------------------------------- the vocabulary file


def test_save_and_load_give_identical_descriptors(vocabulary: Vocabulary, tmp_path) -> None:
    from cgisnet.methods.registry import load_describer
    from cgisnet.retrieval.describer import describer_input

    path = save_vocabulary(tmp_path / "bow.npz", vocabulary)
    assert [p.name for p in tmp_path.iterdir()] == ["bow.npz"]  # no temp file left behind
    loaded = load_describer(path)
    assert isinstance(loaded, SiftBowDescriptor) and describer_input(loaded) == "images"
    images = [textured(s) for s in range(3)]
    np.testing.assert_array_equal(loaded.describe(images),
                                  SiftBowDescriptor(vocabulary).describe(images))  # fmt: skip
    config = loaded.config()
    assert config["method"] == "SIFT + BoW" and config["dim"] == 64
    assert config["vocabulary_size"] == 64 and config["root_sift"] is False
    assert config["vocabulary"]["file"] == path.as_posix()
    assert config["vocabulary"]["images"] == 10 and config["vocabulary"]["n_documents"] == 10
    json.dumps(config)  # recorded in results.json


def arrays_of(vocabulary: Vocabulary, tmp_path) -> dict:
    with np.load(save_vocabulary(tmp_path / "good.npz", vocabulary)) as npz:
        return {name: npz[name] for name in npz.files}


def broken(tmp_path, arrays: dict, **changes) -> str:
    path = tmp_path / "broken.npz"
    new = {k: v for k, v in {**arrays, **changes}.items() if v is not None}
    np.savez(path, **new)
    return path


@pytest.mark.parametrize(
    ("field", "change"),
    [
        ("format", {"format": None}),
        ("format", {"format": np.array("cgisnet.descriptors/1")}),
        ("format", {"format": np.array([1, 2])}),
        ("config", {"config": np.array("{not json")}),
        ("config", {"config": np.array('{"vocabulary_size": 64, "colour": 1}')}),
        ("config", {"config": np.array('{"vocabulary_size": 1}')}),
        ("provenance", {"provenance": np.array("[]")}),
        ("centroids", {"centroids": np.zeros((63, 128), np.float32)}),
        ("centroids", {"centroids": np.full((64, 128), np.nan, np.float32)}),
        ("n_documents", {"n_documents": np.array(0)}),
        ("document_frequency", {"document_frequency": np.full(64, 11)}),
        ("document_frequency", {"document_frequency": np.zeros(64, np.float64)}),
        ("idf", {"idf": np.zeros(64)}),
        ("idf", {"idf": None}),
    ],
)
def test_a_damaged_field_is_a_format_error_naming_it(
    vocabulary: Vocabulary, tmp_path, field: str, change: dict
) -> None:
    path = broken(tmp_path, arrays_of(vocabulary, tmp_path), **change)
    with pytest.raises(FormatError) as info:
        load_sift_bow(path)
    assert info.value.field == field and str(path) in str(info.value)


def test_missing_foreign_and_truncated_files(vocabulary: Vocabulary, tmp_path) -> None:
    with pytest.raises(MissingInputError, match="train-bow"):
        load_sift_bow(tmp_path / "absent.npz")
    np.savez(tmp_path / "descriptors.npz", keys=np.array(["a/1"]), descriptors=np.zeros((1, 4)))
    with pytest.raises(FormatError, match=f"format: expected {FORMAT}, found missing"):
        load_sift_bow(tmp_path / "descriptors.npz")
    np.save(tmp_path / "array.npy", np.zeros(3))
    (tmp_path / "array.npz").write_bytes((tmp_path / "array.npy").read_bytes())
    with pytest.raises(FormatError, match=r"file: .*single \.npy array"):
        load_sift_bow(tmp_path / "array.npz")
    (tmp_path / "text.npz").write_text("hello")
    with pytest.raises(FormatError) as info:
        load_sift_bow(tmp_path / "text.npz")
    assert info.value.field == "file"
    np.savez(tmp_path / "pickled.npz", format=np.array([{"a": 1}], dtype=object))
    with pytest.raises(FormatError, match=r"format: .*unreadable"):
        load_sift_bow(tmp_path / "pickled.npz")  # nothing is unpickled
    data = save_vocabulary(tmp_path / "good.npz", vocabulary).read_bytes()
    for size in (0, 10, 200, len(data) // 3, len(data) // 2, len(data) - 30, len(data) - 1):
        (tmp_path / "cut.npz").write_bytes(data[:size])
        with pytest.raises(FormatError):
            load_sift_bow(tmp_path / "cut.npz")


def test_flipped_bytes_are_caught_or_harmless(vocabulary: Vocabulary, tmp_path) -> None:
    data = save_vocabulary(tmp_path / "good.npz", vocabulary).read_bytes()
    rng = np.random.default_rng(0)
    for n, at in enumerate(rng.choice(len(data), 40, replace=False)):
        damaged = bytearray(data)
        damaged[at] ^= 1 << int(rng.integers(8))
        path = tmp_path / f"flip{n}.npz"
        path.write_bytes(bytes(damaged))
        try:
            got = read_vocabulary(path)
        except FormatError:
            continue  # the zip's CRC or a field check caught it
        np.testing.assert_array_equal(got.centroids, vocabulary.centroids)
        np.testing.assert_array_equal(got.document_frequency, vocabulary.document_frequency)


# ---------------------------------------------------------------- `cgisnet train-bow`


def write_build(root, images_per_split: dict[str, list[np.ndarray | None]]):
    """A minimal build folder: manifest.json whose keyframes carry images (None: no image)."""
    from PIL import Image

    from cgisnet.io.artifacts import MANIFEST_FORMAT

    keyframes, splits = [], {}
    for split, images in images_per_split.items():
        scan = f"scene{len(splits):04d}_00"
        splits[split] = [scan]
        for frame, image in enumerate(images):
            entry = {
                "id": f"{scan}/{frame}", "split": split, "scene": scan[:9], "scan": scan,
                "frame": frame, "index": frame, "cloud": f"clouds/{scan}/{frame:06d}.ply",
                "centroid_world": [frame, 0.0, 0.0], "camera_centre": [frame, 0.0, 1.0],
                "pose": np.eye(4).tolist(), "num_points": 100, "recipe": "test",
            }  # fmt: skip
            if image is not None:
                entry["image"] = f"images/{scan}/{frame:06d}.jpg"
                (root / "images" / scan).mkdir(parents=True, exist_ok=True)
                Image.fromarray(image).save(root / entry["image"], quality=95)
            keyframes.append(entry)
    doc = {"format": MANIFEST_FORMAT, "splits": splits, "keyframes": keyframes}
    (root / "manifest.json").write_text(json.dumps(doc))
    return root


def run_cli(argv: list[str], monkeypatch: pytest.MonkeyPatch) -> int:
    from cgisnet import cli

    monkeypatch.setitem(cli.COMMANDS, "train-bow", ("cgisnet.cli.train_bow", "SIFT + BoW"))
    return cli.main(argv)


def test_train_bow_end_to_end(tmp_path, monkeypatch, capsys) -> None:
    from cgisnet.io.images import read_rgb_image
    from cgisnet.io.manifest import Manifest
    from cgisnet.methods.registry import load_describer

    build = write_build(tmp_path / "build", {
        "train": [textured(200 + s) for s in range(8)],
        "test": [textured(s) for s in range(4)],
    })  # fmt: skip
    out = tmp_path / "bow.npz"
    args = ["train-bow", "--dataset", str(build), "--out", str(out), "--preset", "tiny",
            "--set", "vocabulary_size=48", "--max-images", "6", "--no-progress"]  # fmt: skip
    assert run_cli(args, monkeypatch) == 0
    line = capsys.readouterr().out.strip()
    assert line.startswith("SIFT + BoW: 6 train images, ") and line.endswith(f"-> {out}")
    assert "48 words" in line
    describer = load_describer(out)
    assert describer.cfg == dataclasses.replace(PRESETS["tiny"], vocabulary_size=48, max_images=6)
    provenance = describer.config()["vocabulary"]
    assert provenance["split"] == "train" and provenance["images"] == 6
    assert provenance["keyframes_in_split"] == 8
    assert provenance["dataset_id"] == Manifest.read(build).dataset_id
    line = describer.config()["provenance"]
    assert line.startswith("vocabulary learnt here on build/train (6 images, ")
    assert describer.config()["settings"]["words"] == 48
    manifest = Manifest.read(build)
    images = [read_rgb_image(manifest.image_path(kf)) for kf in manifest.split_keyframes("test")]
    x = describer.describe(images)
    assert (np.argmax(x @ describer.describe(images[::-1])[::-1].T, axis=1) == np.arange(4)).all()

    assert run_cli(args, monkeypatch) == 1  # the file exists: one line, no traceback
    assert "--overwrite" in capsys.readouterr().err
    assert run_cli([*args, "--overwrite", "--set", "seed=3"], monkeypatch) == 0
    assert load_describer(out).vocabulary.config.seed == 3


def test_train_bow_refuses_a_build_without_images(tmp_path, monkeypatch, capsys) -> None:
    build = write_build(tmp_path / "build", {"train": [textured(1), None]})
    argv = ["train-bow", "--dataset", str(build), "--out", str(tmp_path / "v.npz"),
            "--preset", "tiny", "--no-progress"]  # fmt: skip
    assert run_cli(argv, monkeypatch) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "scene0000_00/1 has no colour image" in err
    assert run_cli([*argv[:4], str(tmp_path / "v.bin"), *argv[5:]], monkeypatch) == 1
    assert "must end in .npz" in capsys.readouterr().err
    write_build(build, {"train": [textured(1), textured(2)]})
    (build / "images" / "scene0000_00" / "000001.jpg").unlink()
    assert run_cli(argv, monkeypatch) == 1
    assert "1 of the 2 images listed in" in capsys.readouterr().err
    assert not (tmp_path / "v.npz").exists()


def test_train_bow_then_evaluate_on_the_tiny_build(tiny_build, tmp_path, monkeypatch, capsys):
    vocab, results = tmp_path / "bow.npz", tmp_path / "results.json"
    argv = ["train-bow", "--dataset", str(tiny_build), "--out", str(vocab), "--preset", "tiny",
            "--no-progress"]  # fmt: skip
    assert run_cli(argv, monkeypatch) == 0
    assert capsys.readouterr().out.startswith("SIFT + BoW: ")
    argv = ["evaluate", "--dataset", str(tiny_build), "--method", str(vocab), "--out",
            str(results), "--no-progress"]  # fmt: skip
    assert run_cli(argv, monkeypatch) == 0
    assert capsys.readouterr().out.startswith("SIFT + BoW on test: R@1 ")
    doc = json.loads(results.read_text())
    assert doc["method"] == "SIFT + BoW"
    assert 0.0 <= doc["recall_at_k"]["1"] <= doc["recall_at_k"]["3"] <= 1.0
