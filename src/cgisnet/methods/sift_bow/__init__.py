"""SIFT + BoW on the keyframe images, the paper's first image baseline (docs/baselines.md).

`config` (settings, presets), `vocabulary` (SIFT, k-means words, idf), `files` (the `.npz`
vocabulary file), `describer` (tf-idf descriptors), `train` (`cgisnet train-bow`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cgisnet.methods.method import Method, PaperRow
from cgisnet.methods.sift_bow.config import PRESETS, SiftBowConfig
from cgisnet.methods.sift_bow.files import FORMAT
from cgisnet.methods.sift_bow.vocabulary import opencv

VOCABULARY_FILE = "vocabulary.npz"


def _load_file(path: Path, device: Any = None):
    from cgisnet.methods.sift_bow.describer import load_sift_bow

    return load_sift_bow(path)


def _train(
    dataset_dir: str | Path,
    out_dir: str | Path,
    cfg: SiftBowConfig,
    device: str = "auto",
    resume: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """The vocabulary of the train split's images in `out_dir/vocabulary.npz`; with `resume`, one
    learnt before with the same settings from the same build is kept."""
    import logging

    from cgisnet.methods.sift_bow.train import summary_line, train_vocabulary

    out = Path(out_dir) / VOCABULARY_FILE
    vocabulary, learnt = train_vocabulary(
        Path(dataset_dir), out, cfg, "train", progress=progress, reuse=resume
    )
    line = summary_line(vocabulary, "train", out) + ("" if learnt else " (kept)")
    logging.getLogger(__name__).info("%s", line)
    return {"summary_line": line, "learnt": learnt}


METHOD = Method(
    name="sift_bow",
    title="SIFT + BoW",
    kinds=(FORMAT,),
    file_suffix=".npz",
    load_file=_load_file,
    config_cls=SiftBowConfig,
    presets=PRESETS,
    default_preset="default",
    train=_train,
    artifact=VOCABULARY_FILE,
    reads=lambda cfg: "images",
    paper_rows=(PaperRow("sift_bow", "SIFT + BoW", "RGB images", (16.16, 21.17, 24.38)),),
    check_available=opencv,
)
"""`cgisnet train-bow`; `--method VOCABULARY.npz`."""
