"""A method named on a command line, evaluated: `cgisnet evaluate`, the pipeline's evaluation step.

`evaluate_method` describes a split with the method a `--method` names (`registry.load_describer`)
and applies the paper's protocol; `evaluate_saved` applies it to descriptors `cgisnet extract`
saved. Both write `results.json`, recording the method spec and, for a checkpoint or vocabulary
file, its digest.
"""

from __future__ import annotations

from pathlib import Path

from cgisnet.methods.registry import is_checkpoint_spec, load_describer
from cgisnet.retrieval.descriptor_file import aligned_to, load_descriptors
from cgisnet.retrieval.evaluate import (
    EvaluateConfig,
    EvaluationSplit,
    ProtocolConfig,
    evaluate_split,
)


def evaluate_method(
    dataset: str | Path,
    split: str,
    spec: str | Path,
    out: str | Path,
    cfg: EvaluateConfig | None = None,
    device: str = "auto",
    name: str | None = None,
    progress: bool = True,
) -> dict:
    """The results document of method `spec` on `split` of `dataset`, written to `out`
    (`cfg`: the protocol and batch size, default `EvaluateConfig()`)."""
    cfg = EvaluateConfig() if cfg is None else cfg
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
