"""The network stage 2 trains, and the inputs of its steps.

- `build_network`: CGiS-Net and its input pipeline from a stage-1 checkpoint (frozen encoder) or,
  for "w/o semantics", from a fresh encoder (neighbour limits calibrated on training clouds when
  the preset has none).
- `step_batches`: the network input of each training step when there is no cache (prepared in
  DataLoader workers).

What stage 2 reads from the build (tuples, val split, cloud paths) is `train.tuple_data`'s.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
from torch.utils.data import DataLoader, Dataset

from cgisnet.data.batch import Collate
from cgisnet.data.inputs import InputPipeline
from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.errors import ConfigError
from cgisnet.kpconv.calibration import calibrate_neighbor_limits
from cgisnet.methods.cgisnet.network import CGiSNet, make_encoder, make_head
from cgisnet.methods.cgisnet.presets import PlaceConfig
from cgisnet.models.checkpoint import load_kpfcnn
from cgisnet.models.config import preset
from cgisnet.train.tuple_data import TrainingData

log = logging.getLogger(__name__)


def build_network(
    cfg: PlaceConfig, stage1_checkpoint: str | Path | None, data: TrainingData
) -> tuple[CGiSNet, InputPipeline]:
    """CGiS-Net for `cfg` and its input pipeline: the stage-1 encoder (frozen) or a fresh one
    (`encoder.train`)."""
    colour = cfg.input.in_features_dim
    if cfg.encoder.train:
        if stage1_checkpoint is not None:
            raise ConfigError(
                f"{cfg.name}: the encoder is trained from scratch by the place loss; "
                "a stage-1 checkpoint is not used (leave out --stage1)"
            )
        kcfg = preset(cfg.encoder.preset, in_features_dim=colour, seed=cfg.loop.seed)
        if kcfg.neighbor_limits is None:
            kcfg = replace(kcfg, neighbor_limits=_calibrate(kcfg, cfg, data))
        encoder = make_encoder(kcfg)
    else:
        if stage1_checkpoint is None:
            raise ConfigError(f"{cfg.name}: stage 2 needs a stage-1 checkpoint (--stage1)")
        model, kcfg, _ = load_kpfcnn(stage1_checkpoint)
        if kcfg.in_features_dim != colour:
            raise ConfigError(
                f"{stage1_checkpoint}: the encoder takes {kcfg.in_features_dim} input features but "
                f"{cfg.name} uses {'[1, r, g, b]' if cfg.input.use_colour else '[1]'}; "
                "train stage 1 with the matching colour setting (input.use_colour)"
            )
        encoder = model.encoder
    try:
        head_cfg = cfg.head.with_level_dims(encoder.level_dims)
    except ValueError as exc:
        raise ConfigError(f"{cfg.name}: {exc}") from None
    net = CGiSNet(encoder, make_head(head_cfg, cfg.loop.seed), cfg.encoder.train)
    return net, _pipeline(kcfg.first_subsampling_dl_m, cfg, data)


def _pipeline(grid_m: float, cfg: PlaceConfig, data: TrainingData) -> InputPipeline:
    return InputPipeline(cfg.input, grid_m, data.manifest.grid_m)


def _calibrate(kcfg, cfg: PlaceConfig, data: TrainingData, sample: int = 64) -> tuple[int, ...]:
    """Neighbour limits (90 % untouched) on evenly spaced training clouds."""
    pipeline = _pipeline(kcfg.first_subsampling_dl_m, cfg, data)
    keys = data.sampler.keys
    chosen = [keys[i] for i in np.linspace(0, len(keys) - 1, min(sample, len(keys))).astype(int)]
    clouds = [pipeline.place_input(read_cloud_ply(data.paths[k]), k).xyz for k in chosen]
    return calibrate_neighbor_limits(clouds, kcfg.pyramid(random_grid_rotation=False))


class _StepInputs(Dataset):
    """The collated input of every step's distinct keyframes, each with its draw (None = the
    evaluation input), built in DataLoader workers."""

    def __init__(self, steps: list[list[tuple[str, int | None]]], paths, pipeline, pyramid) -> None:
        self.steps, self.paths, self.pipeline = steps, paths, pipeline
        self.collate = Collate(pyramid)

    def __len__(self) -> int:
        return len(self.steps)

    def __getitem__(self, i: int):
        return self.collate(
            [
                self.pipeline.place_input(read_cloud_ply(self.paths[k]), k, d)
                for k, d in self.steps[i]
            ]
        )


def step_batches(
    net: CGiSNet,
    pipeline: InputPipeline,
    data: TrainingData,
    steps: list[list[tuple[str, int | None]]],
    uncached: bool,
    num_workers: int,
) -> Iterator:
    """Per step: the `KPConvBatch` of its (key, draw) inputs (without a cache) or None (the cache
    serves the taps)."""
    if not uncached:
        return iter([None] * len(steps))
    pyramid = net.kpconv_cfg.pyramid(random_grid_rotation=True)  # only drawn inputs rotate
    dataset = _StepInputs(steps, data.paths, pipeline, pyramid)
    return iter(DataLoader(dataset, batch_size=None, shuffle=False, num_workers=num_workers))
