"""Learning a SIFT + BoW vocabulary on a build's keyframe images (`cgisnet train-bow`)."""

from __future__ import annotations

from pathlib import Path

from cgisnet.io.errors import ConfigError, MissingInputError, OutputExistsError
from cgisnet.io.manifest import Manifest
from cgisnet.methods.sift_bow.config import SiftBowConfig
from cgisnet.methods.sift_bow.files import read_vocabulary, save_vocabulary
from cgisnet.methods.sift_bow.vocabulary import (
    Vocabulary,
    choose_images,
    learn_vocabulary,
    opencv,
)


def train_vocabulary(
    dataset: Path,
    out: Path,
    cfg: SiftBowConfig,
    split: str = "train",
    progress: bool = True,
    threads: int = 1,
    overwrite: bool = False,
    reuse: bool = False,
) -> tuple[Vocabulary, bool]:
    """Learn the vocabulary of `split`'s keyframe images of `dataset` and save it to `out`.
    Returns (vocabulary, whether it was learnt now). With `reuse`, an `out` learnt before with
    the same settings from the same build (its `dataset_id`) and split is kept as it is (the
    pipeline's re-run); otherwise an existing `out` needs `overwrite`."""
    if out.suffix != ".npz":  # `--method` recognises a vocabulary by its suffix
        raise ConfigError(f"--out {out}: a SIFT + BoW vocabulary file must end in .npz")
    manifest = Manifest.read(dataset)
    if reuse and out.is_file():
        old = read_vocabulary(out)
        p = old.provenance
        if old.config == cfg and (p.get("dataset_id"), p.get("split")) == (
            manifest.dataset_id,
            split,
        ):
            return old, False
    if (out.exists() or out.is_symlink()) and not (overwrite or reuse):
        raise OutputExistsError(f"{out}: exists (give --overwrite to replace it)")
    keyframes = manifest.require_split(split)
    chosen = [keyframes[i] for i in choose_images(len(keyframes), cfg)]
    paths = [manifest.image_path(kf) for kf in chosen]  # every image known before any work
    missing = [p for p in paths if not p.is_file()]
    if missing:
        raise MissingInputError(
            f"{len(missing)} of the {len(paths)} images listed in {manifest.layout.manifest} "
            f"are missing, e.g. {missing[0]} (re-run `cgisnet build`, which redoes such scans)"
        )
    opencv().setNumThreads(threads)  # `cgisnet --threads`: OpenCV and faiss too
    import faiss

    faiss.omp_set_num_threads(threads)
    source = {
        "dataset": manifest.root.as_posix(),
        "dataset_id": manifest.dataset_id,
        "split": split,
        "keyframes_in_split": len(keyframes),
    }
    vocabulary = learn_vocabulary(paths, cfg, progress, len(paths), source)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_vocabulary(out, vocabulary)
    return vocabulary, True


def summary_line(vocabulary: Vocabulary, split: str, out: Path) -> str:
    """One line: images, descriptors, words, seconds, where it went."""
    p = vocabulary.provenance
    without = (
        f" ({p['images_without_keypoints']} without keypoints)"
        if p["images_without_keypoints"]
        else ""
    )
    return (
        f"SIFT + BoW: {p['images']} {split} images{without}, {p['descriptors']:,} "
        f"descriptors ({p['descriptors_kmeans']:,} to k-means), "
        f"{vocabulary.config.vocabulary_size} words in {p['seconds']:.1f} s -> {out}"
    )
