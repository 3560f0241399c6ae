"""What stage 2 reads from a build, the network it trains, and the descriptors it validates.

- `open_place_data`: the manifest, the train split's `TupleSampler`, the val split's keyframes and
  the builder's val database (`eval/<split>.json`), the cloud path of every keyframe.
- `build_network`: CGiS-Net from a stage-1 checkpoint (frozen encoder) or, for "w/o semantics",
  from a fresh encoder (neighbour limits calibrated on training clouds when the preset has none).
- `step_batches`: the network input of each training step when there is no cache (prepared in
  DataLoader workers), `descriptors_cached` / `descriptors_uncached`: descriptors of many keys,
  `validate`: Recall@1/2/3 of the val split with the paper's protocol.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from cgisnet.build.artifacts import read_json
from cgisnet.build.manifest import cloud_path, load_manifest
from cgisnet.build.ply import read_cloud_ply
from cgisnet.data.batch import collate_clouds
from cgisnet.data.tuples import PlaceTuple, TupleSampler
from cgisnet.errors import FormatError
from cgisnet.kpconv.calibration import calibrate_neighbor_limits
from cgisnet.models.cgisnet import (
    CGiSNet,
    PlaceInputConfig,
    make_encoder,
    make_head,
    prepare_cloud,
)
from cgisnet.models.checkpoint import load_kpfcnn
from cgisnet.models.config import preset
from cgisnet.models.place_head import PlaceHeadConfig
from cgisnet.retrieval.protocol import evaluate_retrieval
from cgisnet.train.feature_cache import FeatureCache
from cgisnet.train.presets_place import PlaceTrainConfig

log = logging.getLogger(__name__)


@dataclass
class PlaceData:
    """The parts of a build that stage 2 uses."""

    root: Path
    """The build folder."""
    dataset_id: str
    """Hash of manifest.json's bytes (part of the cache fingerprint)."""
    source_grid_m: float
    """The build's grid (the stored clouds' resolution)."""
    sampler: TupleSampler
    """Training tuples of the train split."""
    paths: dict[str, Path]
    """Cloud PLY of every train and val keyframe."""
    val_keyframes: list[dict]
    """Manifest records of the val split (empty: no validation)."""
    val_database_ids: list[str]
    """The builder's val database (greedy 3 m rule)."""
    success_m: float
    """Success radius of the val protocol."""

    @property
    def cache_keys(self) -> list[str]:
        """Every key the cache must hold: train keyframes, then val keyframes."""
        return list(dict.fromkeys([*self.sampler.keys, *(kf["id"] for kf in self.val_keyframes)]))


def open_place_data(
    dataset_dir: str | Path, cfg: PlaceTrainConfig, train_split: str = "train"
) -> PlaceData:
    root = Path(dataset_dir)
    manifest_path = root / "manifest.json"
    if not manifest_path.is_file():
        raise FileNotFoundError(f"{manifest_path}: no such file (not a finished `cgisnet build`)")
    dataset_id = hashlib.sha256(manifest_path.read_bytes()).hexdigest()[:16]
    manifest = load_manifest(manifest_path)
    rel = manifest.get("tuples", {}).get(train_split)
    if rel is None:
        raise FormatError(manifest_path, f"tuples.{train_split}", "the train split's tuples file")
    keyframes = manifest.get("keyframes", [])
    num_points = {kf["id"]: int(kf["num_points"]) for kf in keyframes}
    sampler = TupleSampler(read_json(root / rel), cfg.tuple_config(), num_points, root / rel)
    val = [kf for kf in keyframes if kf.get("split") == cfg.val_split]
    db_ids: list[str] = []
    success_m = float(manifest.get("config", {}).get("success_m", 3.0))
    if val:
        eval_rel = manifest.get("eval", {}).get(cfg.val_split)
        if eval_rel is None:
            raise FormatError(manifest_path, f"eval.{cfg.val_split}", "the val split's eval file")
        truth = read_json(root / eval_rel)
        db_ids = list(truth.get("database", []))
        success_m = float(truth.get("success_m", success_m))
        if not db_ids or len(db_ids) == len(val):
            log.warning("val split %r has no database or no queries: no validation", cfg.val_split)
            val, db_ids = [], []
    else:
        log.warning("no %r split in %s: no validation, best.pt = last epoch", cfg.val_split, root)
    paths = {
        kf["id"]: cloud_path(root, kf)
        for kf in keyframes
        if kf.get("split") in (train_split, cfg.val_split)
    }
    missing = [k for k in sampler.keys if k not in paths]
    if missing:
        raise FormatError(
            root / rel, "scans", "keyframes listed in manifest.json", f"{missing[:3]}"
        )
    return PlaceData(
        root=root,
        dataset_id=dataset_id,
        source_grid_m=float(manifest.get("config", {}).get("grid_m", 0.04)),
        sampler=sampler,
        paths=paths,
        val_keyframes=val,
        val_database_ids=db_ids,
        success_m=success_m,
    )


def build_network(
    cfg: PlaceTrainConfig, stage1_checkpoint: str | Path | None, data: PlaceData
) -> CGiSNet:
    """CGiS-Net for `cfg`: the stage-1 encoder (frozen) or a fresh one (`train_encoder`)."""
    if cfg.train_encoder:
        if stage1_checkpoint is not None:
            raise ValueError(
                f"{cfg.name}: the encoder is trained from scratch by the place loss; "
                "a stage-1 checkpoint is not used (leave out --stage1)"
            )
        kcfg = preset(cfg.encoder_preset, in_features_dim=4 if cfg.use_colour else 1, seed=cfg.seed)
        if kcfg.neighbor_limits is None:
            kcfg = replace(kcfg, neighbor_limits=_calibrate(kcfg, cfg, data))
        encoder = make_encoder(kcfg)
    else:
        if stage1_checkpoint is None:
            raise ValueError(f"{cfg.name}: stage 2 needs a stage-1 checkpoint (--stage1)")
        model, kcfg, _ = load_kpfcnn(stage1_checkpoint)
        if kcfg.in_features_dim != (4 if cfg.use_colour else 1):
            raise ValueError(
                f"{stage1_checkpoint}: the encoder takes {kcfg.in_features_dim} input features but "
                f"{cfg.name} uses {'[1, r, g, b]' if cfg.use_colour else '[1]'}; "
                "train stage 1 with the matching colour setting"
            )
        encoder = model.encoder
    input_cfg = _input_config(kcfg.first_subsampling_dl_m, cfg, data)
    head_cfg = PlaceHeadConfig(
        levels=tuple(cfg.head_levels),
        level_dims=tuple(encoder.level_dims),
        num_clusters=cfg.num_clusters,
        out_dim=cfg.descriptor_dim,
    )
    bad = [lvl for lvl in cfg.head_levels if not 0 <= lvl < len(encoder.level_dims)]
    if bad:
        raise ValueError(
            f"head levels {bad} do not exist (the encoder has {len(encoder.level_dims)})"
        )
    net = CGiSNet(encoder, make_head(head_cfg, cfg.seed), input_cfg, cfg.train_encoder, cfg.name)
    net.describe_batch_size = cfg.batch_clouds
    return net


def _input_config(grid_m: float, cfg: PlaceTrainConfig, data: PlaceData) -> PlaceInputConfig:
    return PlaceInputConfig(
        grid_m=grid_m,
        source_grid_m=data.source_grid_m,
        max_points=cfg.max_points,
        use_colour=cfg.use_colour,
        seed=cfg.seed,
    )


def _calibrate(kcfg, cfg: PlaceTrainConfig, data: PlaceData, sample: int = 64) -> tuple[int, ...]:
    """Neighbour limits (90 % untouched) on evenly spaced training clouds."""
    input_cfg = _input_config(kcfg.first_subsampling_dl_m, cfg, data)
    keys = data.sampler.keys
    chosen = [keys[i] for i in np.linspace(0, len(keys) - 1, min(sample, len(keys))).astype(int)]
    clouds = [prepare_cloud(read_cloud_ply(data.paths[k]), input_cfg, k)[0] for k in chosen]
    return calibrate_neighbor_limits(clouds, kcfg.pyramid(random_grid_rotation=False))


class _StepClouds(Dataset):
    """The collated input of every step's distinct keyframes (built in DataLoader workers)."""

    def __init__(self, steps_keys: list[list[str]], paths, input_cfg, pyramid) -> None:
        self.steps_keys, self.paths, self.input_cfg, self.pyramid = (
            steps_keys,
            paths,
            input_cfg,
            pyramid,
        )

    def __len__(self) -> int:
        return len(self.steps_keys)

    def __getitem__(self, i: int):
        keys = self.steps_keys[i]
        items = [prepare_cloud(read_cloud_ply(self.paths[k]), self.input_cfg, k) for k in keys]
        return collate_clouds(items, self.pyramid)


def step_keys(sampler: TupleSampler, group: Sequence[PlaceTuple]) -> list[str]:
    """The distinct keys of a step's tuples, in order of first appearance."""
    return list(dict.fromkeys(sampler.keys[i] for t in group for i in t.members()))


def step_batches(
    net: CGiSNet, data: PlaceData, steps: list[list[PlaceTuple]], uncached: bool, num_workers: int
) -> Iterator:
    """Per step: its `KPConvBatch` (without a cache) or None (the cache serves the taps)."""
    if not uncached:
        return iter([None] * len(steps))
    dataset = _StepClouds(
        [step_keys(data.sampler, g) for g in steps],
        data.paths,
        net.input_cfg,
        net.kpconv_cfg.pyramid(random_grid_rotation=False),
    )
    loader = DataLoader(dataset, batch_size=None, shuffle=False, num_workers=num_workers)
    return iter(loader)


@torch.no_grad()
def descriptors_cached(
    net: CGiSNet, cache: FeatureCache, keys: Sequence[str], batch: int, device
) -> np.ndarray:
    """(N, dim) float32 descriptors of `keys` from cached taps (the head only)."""
    was = net.training
    net.eval()
    out = []
    for s in range(0, len(keys), batch):
        levels, lengths = cache.taps(keys[s : s + batch], device)
        out.append(net.head(levels, lengths).float().cpu().numpy())
    net.train(was)
    return np.concatenate(out) if out else np.zeros((0, net.dim), np.float32)


def descriptors_uncached(
    net: CGiSNet, paths: dict[str, Path], keys: Sequence[str], batch: int
) -> np.ndarray:
    """(N, dim) float32 descriptors of `keys` through the whole network (`net.describe`)."""
    out = []
    for s in range(0, len(keys), batch):
        part = list(keys[s : s + batch])
        out.append(net.describe([read_cloud_ply(paths[k]) for k in part], part))
    return np.concatenate(out) if out else np.zeros((0, net.dim), np.float32)


def validate(
    net: CGiSNet, data: PlaceData, cache: FeatureCache | None, cfg: PlaceTrainConfig, device
) -> dict[str, float]:
    """Recall@1/2/3 on the val split (builder's database, success < success_m)."""
    if not data.val_keyframes:
        return {}
    start = time.perf_counter()
    keys = [kf["id"] for kf in data.val_keyframes]
    if cache is not None:
        x = descriptors_cached(net, cache, keys, 4 * cfg.batch_clouds, device)
    else:
        x = descriptors_uncached(net, data.paths, keys, cfg.batch_clouds)
    db = set(data.val_database_ids)
    meta = [
        {
            "id": kf["id"],
            "scan": kf["scan"],
            "scene": kf["scene"],
            "centroid_world": kf["centroid_world"],
        }
        for kf in data.val_keyframes
    ]
    is_db = np.array([kf["id"] in db for kf in data.val_keyframes], bool)
    res = evaluate_retrieval(
        x[~is_db],
        x[is_db],
        [m for m, b in zip(meta, is_db, strict=True) if not b],
        [m for m, b in zip(meta, is_db, strict=True) if b],
        ks=(1, 2, 3),
        success_m=data.success_m,
        store_k=3,
    )
    out = {f"val_recall_at_{k}": float(v) for k, v in res["recall_at_k"].items()}
    out["val_s"] = time.perf_counter() - start
    return out
