"""A method named on a command line, evaluated: `cgisnet evaluate`, the pipeline's evaluation step.

`evaluate_method` describes a split with the method a `--method` names (`registry.load_describer`)
and applies the paper's protocol; `evaluate_saved` applies it to descriptors `cgisnet extract`
saved. Both write `results.json`, recording the method spec and, for a checkpoint or vocabulary
file, its digest.
"""

from __future__ import annotations

from pathlib import Path

from cgisnet.io.config import config_to_dict
from cgisnet.io.errors import CgisnetError
from cgisnet.io.hashing import file_sha256
from cgisnet.methods.registry import is_checkpoint_spec, load_describer
from cgisnet.retrieval.descriptor_file import aligned_to, load_descriptors
from cgisnet.retrieval.evaluate import (
    EvaluateConfig,
    EvaluationSplit,
    ProtocolConfig,
    evaluate_split,
)
from cgisnet.retrieval.results import read_results


def evaluate_method(
    dataset: str | Path,
    split: str,
    spec: str | Path,
    out: str | Path,
    cfg: EvaluateConfig | None = None,
    device: str = "auto",
    name: str | None = None,
    progress: bool = True,
    reuse: bool = False,
) -> dict:
    """The results document of method `spec` on `split` of `dataset`, written to `out`
    (`cfg`: the protocol and batch size, default `EvaluateConfig()`). With `reuse`, an `out`
    already holding this evaluation (`current_results`) is returned as it is."""
    cfg = EvaluateConfig() if cfg is None else cfg
    if reuse and (done := current_results(out, spec, dataset, split, cfg)) is not None:
        return done
    describer = load_describer(spec, device)
    text = str(spec)
    return evaluate_split(
        dataset,
        split,
        describer,
        out,
        cfg.protocol,
        cfg.batch_size,
        name=name,
        config={"method_spec": text},
        checkpoint=text if is_checkpoint_spec(text) else None,
        progress=progress,
    )


def evaluate_saved(
    dataset: str | Path,
    split: str,
    descriptors: str | Path,
    out: str | Path,
    protocol: ProtocolConfig | None = None,
    spec: str | Path | None = None,
    name: str | None = None,
) -> dict:
    """The results document of descriptors saved by `cgisnet extract` (`descriptors`) on `split`;
    `spec` names the method when the file does not."""
    split_data = EvaluationSplit.open(dataset, split)
    saved = load_descriptors(descriptors)
    x = aligned_to(saved, [kf.id for kf in split_data.keyframes], descriptors)
    config = {**saved.config, "descriptors": str(descriptors)}
    method_spec = config.get("method_spec", spec)
    checkpoint = method_spec if method_spec and is_checkpoint_spec(method_spec) else None
    seconds = saved.seconds_per_cloud * len(x)
    protocol = ProtocolConfig() if protocol is None else protocol
    return split_data.evaluate(x, seconds, name or saved.method, out, protocol, config, checkpoint)


def current_results(
    out: str | Path, spec: str | Path, dataset: str | Path, split: str, cfg: EvaluateConfig
) -> dict | None:
    """The results document at `out` if it is this evaluation, up to date: same method spec
    (for a file, the same bytes), split, build folder and protocol, written after the build's
    manifest; else None."""
    out, text = Path(out), str(spec)
    if not out.is_file():
        return None
    try:
        done = read_results(out)
    except CgisnetError:
        return None
    manifest = Path(dataset) / "manifest.json"
    checkpoint = done.get("checkpoint") or {}
    same = (
        done.get("config", {}).get("method_spec") == text
        and done.get("dataset", {}).get("split") == split
        and Path(str(done.get("dataset", {}).get("root"))).resolve() == Path(dataset).resolve()
        and all(
            (done.get("protocol") or {}).get(k) == v
            for k, v in config_to_dict(cfg.protocol).items()
        )
        and manifest.is_file()
        and out.stat().st_mtime_ns >= manifest.stat().st_mtime_ns
    )
    if same and is_checkpoint_spec(text):
        same = checkpoint.get("sha256") == file_sha256(text)
    return done if same else None
