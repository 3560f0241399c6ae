"""What stage 2 reads from a build, the network it trains, and the inputs of its steps.

- `open_place_data`: the manifest, the train split's `TupleSampler`, the val split's keyframes and
  ground truth, the cloud path of every keyframe.
- `build_network`: CGiS-Net and its input pipeline from a stage-1 checkpoint (frozen encoder) or,
  for "w/o semantics", from a fresh encoder (neighbour limits calibrated on training clouds when
  the preset has none).
- `step_batches`: the network input of each training step when there is no cache (prepared in
  DataLoader workers); `CachedHead`: the describer that validates from the cache.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from cgisnet.data.batch import Collate
from cgisnet.data.inputs import InputPipeline
from cgisnet.data.tuples import PlaceTuple, TupleSampler
from cgisnet.io.artifacts import GroundTruth
from cgisnet.io.cloud import read_cloud_ply
from cgisnet.io.errors import ConfigError, FormatError
from cgisnet.io.manifest import Keyframe, Manifest
from cgisnet.kpconv.calibration import calibrate_neighbor_limits
from cgisnet.models.cgisnet import CGiSNet, make_encoder, make_head
from cgisnet.models.checkpoint import load_kpfcnn
from cgisnet.models.config import preset
from cgisnet.train.feature_cache import FeatureCache
from cgisnet.train.presets_place import PlaceConfig

log = logging.getLogger(__name__)


@dataclass
class PlaceData:
    """The parts of a build that stage 2 uses."""

    manifest: Manifest
    sampler: TupleSampler
    """Training tuples of the train split."""
    paths: dict[str, Path]
    """Cloud PLY of every train and val keyframe."""
    val_keyframes: list[Keyframe]
    """The val split's keyframes (empty: no validation)."""
    val_truth: GroundTruth | None
    """The builder's val ground truth (database, queries, true matches)."""

    @property
    def cache_keys(self) -> list[str]:
        """Every key the cache must hold: train keyframes, then val keyframes."""
        return list(dict.fromkeys([*self.sampler.keys, *(kf.id for kf in self.val_keyframes)]))


def open_place_data(dataset_dir: str | Path, cfg: PlaceConfig, train_split: str = "train"):
    manifest = Manifest.read(dataset_dir)
    num_points = {kf.id: kf.num_points for kf in manifest.keyframes}
    tuples = manifest.tuples(train_split)
    sampler = TupleSampler(tuples, cfg.tuples, num_points)
    val = manifest.split_keyframes(cfg.val_split)
    truth = None
    if val:
        truth = manifest.ground_truth(cfg.val_split)
        if not truth.database or len(truth.database) == len(val):
            log.warning("val split %r has no database or no queries: no validation", cfg.val_split)
            val, truth = [], None
    else:
        log.warning(
            "no %r split in %s: no validation, best.pt = last epoch", cfg.val_split, manifest.root
        )
    paths = {
        kf.id: manifest.cloud_path(kf)
        for kf in manifest.keyframes
        if kf.split in (train_split, cfg.val_split)
    }
    missing = [k for k in sampler.keys if k not in paths]
    if missing:
        raise FormatError(
            tuples.path, "scans", "keyframes listed in manifest.json", f"{missing[:3]}"
        )
    return PlaceData(manifest, sampler, paths, val, truth)


def build_network(
    cfg: PlaceConfig, stage1_checkpoint: str | Path | None, data: PlaceData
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


def _pipeline(grid_m: float, cfg: PlaceConfig, data: PlaceData) -> InputPipeline:
    return InputPipeline(cfg.input, grid_m, data.manifest.grid_m)


def _calibrate(kcfg, cfg: PlaceConfig, data: PlaceData, sample: int = 64) -> tuple[int, ...]:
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


def step_keys(sampler: TupleSampler, group: Sequence[PlaceTuple]) -> list[str]:
    """The distinct keys of a step's tuples, in order of first appearance."""
    return list(dict.fromkeys(sampler.keys[i] for t in group for i in t.members()))


def step_draws(
    keys: Sequence[str], seed: int, epoch: int, step: int, variants: int | None
) -> list[int]:
    """The training draw of each key of a step: one of `variants` cached draws, or (None) a fresh
    draw from a practically endless range; a pure function of (seed, epoch, step)."""
    rng = np.random.default_rng([seed, epoch, step, 1])
    return rng.integers(variants if variants is not None else 2**62, size=len(keys)).tolist()


def step_batches(
    net: CGiSNet,
    pipeline: InputPipeline,
    data: PlaceData,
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


class CachedHead:
    """A describer of cached keyframes: the place head over their cached encoder taps."""

    reads = "keys"

    def __init__(self, net: CGiSNet, cache: FeatureCache, name: str) -> None:
        self.net, self.cache, self.name = net, cache, name

    @property
    def dim(self) -> int:
        return self.net.dim

    @torch.no_grad()
    def describe(self, clouds: Sequence, keys: Sequence[str] | None = None) -> np.ndarray:
        was = self.net.training
        self.net.eval()
        device = next(self.net.head.parameters()).device
        levels, lengths = self.cache.taps(list(keys), device)
        out = self.net.head(levels, lengths).float().cpu().numpy()
        self.net.train(was)
        return out

    def config(self) -> dict:
        return {"method": self.name, "cache": str(self.cache.folder)}
