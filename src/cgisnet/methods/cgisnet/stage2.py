"""Stage 2: train CGiS-Net's place head on the frozen semantic encoder (`cgisnet train-place`).

docs/paper.md C–D with this project's choices (choices 4, 7): tuples of anchor + 2 positives +
6 negatives + n* (`data.tuples`), the lazy quadruplet loss, Adam (lr 1e-4, weight decay 1e-3,
× 0.9 per epoch). The frozen encoder's taps are computed once per keyframe and cached on disk
(`methods.cgisnet.feature_cache`), so an epoch costs only the head. Unlike the official code, Recall@1 on
the val split is measured every epoch (the same evaluation as `cgisnet evaluate`, on the builder's
val ground truth) and the best checkpoint is kept; epoch 0 is the untrained head.

The loop, resume and outputs are `train.loop`'s; a checkpoint holds enough to rebuild the network
alone (`methods.cgisnet.describer.load_place_describer`). Tuples are seeded per (epoch, step), so a re-run
resumes from `last.pt` and ends with bit-identical weights. Under `torchrun` the steps of an epoch
are shared among the ranks (DDP).
"""

from __future__ import annotations

import hashlib
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from cgisnet.data.clouds import variant_key
from cgisnet.io.errors import InputError
from cgisnet.losses.deformable import deformable_regularizer
from cgisnet.losses.place import lazy_quadruplet_loss, lazy_triplet_loss
from cgisnet.methods.cgisnet.cached_taps import (
    FeatureCache,
    cached_describer,
    prepare_feature_cache,
)
from cgisnet.methods.cgisnet.checkpoint import place_checkpoint_fields
from cgisnet.methods.cgisnet.describer import PlaceDescriber
from cgisnet.methods.cgisnet.head_init import init_clusters
from cgisnet.methods.cgisnet.place_data import build_network, step_batches
from cgisnet.methods.cgisnet.presets import PlaceConfig
from cgisnet.train.loop import run_training
from cgisnet.train.runtime import all_reduce_sum
from cgisnet.train.tuple_data import open_training_data, step_draws, step_keys
from cgisnet.train.validation import validate

log = logging.getLogger(__name__)

__all__ = ["PlaceConfig", "PlaceTask", "train_place"]


def train_place(
    dataset_dir: str | Path,
    out_dir: str | Path,
    cfg: PlaceConfig,
    stage1_checkpoint: str | Path | None = None,
    device: str = "auto",
    resume: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Train stage 2 into `out_dir`; returns (and writes to `summary.json`) the run's summary."""
    task = PlaceTask(Path(dataset_dir), Path(out_dir), cfg, stage1_checkpoint, progress)
    return run_training(task, cfg, cfg.loop, out_dir, device, resume, progress)


def encoder_sha(net) -> str:
    h = hashlib.sha256()
    for name, t in sorted(net.encoder.state_dict().items()):
        h.update(name.encode())
        h.update(t.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def tuple_loss(desc: torch.Tensor, rows: torch.Tensor, cfg: PlaceConfig) -> torch.Tensor:
    """(T,) losses of tuples whose members (T, 1+P+N+1) index rows of `desc`."""
    x = desc[rows]
    p, n = cfg.tuples.num_positives, cfg.tuples.num_negatives
    anchor, pos, neg, other = x[:, 0], x[:, 1 : 1 + p], x[:, 1 + p : 1 + p + n], x[:, -1]
    if cfg.loss.kind == "lazy_triplet":
        return lazy_triplet_loss(anchor, pos, neg, cfg.loss.margin)
    return lazy_quadruplet_loss(anchor, pos, neg, other, cfg.loss.margin, cfg.loss.second_margin)


def grad_norms(net) -> dict[str, float]:
    """L2 norm of the gradient of each part of the network: every projection, NetVLAD's centres,
    assignment and reduction, the encoder as a whole (when trained)."""
    sums: dict[str, float] = {}
    for name, p in net.named_parameters():
        if p.grad is None:
            continue
        parts = name.split(".")
        group = "encoder" if parts[0] == "encoder" else ".".join(parts[1:3])
        sums[group] = sums.get(group, 0.0) + float(p.grad.detach().pow(2).sum())
    return {g: v**0.5 for g, v in sums.items()}


class PlaceTask:
    """Stage 2 as a `train.loop.Task`."""

    best_metric = "val_recall_at_1"
    curve_keys = ("loss", "val_recall_at_1", "active_fraction", "lr")
    validate_untrained = True
    resumable = ("cache.dir",)

    def __init__(self, dataset: Path, out: Path, cfg: PlaceConfig, stage1, progress: bool) -> None:
        self.dataset, self.out, self.cfg, self.progress = dataset, out, cfg, progress
        self.stage1 = None if stage1 is None else Path(stage1)
        self.name = cfg.name
        self.cache: FeatureCache | None = None
        self.cache_s = 0.0

    def setup(self, device, dist, resumed: dict | None) -> None:
        cfg = self.cfg
        self.device, self.dist = device, dist
        self.data = open_training_data(self.dataset, cfg)
        net, self.pipeline = build_network(cfg, self.stage1, self.data)
        self.net = net.to(device)
        self.sha = encoder_sha(self.net)
        trainable = self.net if self.net.train_encoder else self.net.head
        self.optimizer = torch.optim.Adam(
            trainable.parameters(), lr=cfg.optimiser.lr, weight_decay=cfg.optimiser.weight_decay
        )
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(
            self.optimizer, gamma=cfg.optimiser.lr_decay
        )
        if cfg.cache.enabled:
            start = time.perf_counter()
            root = Path(cfg.cache.dir) if cfg.cache.dir else self.out / "feature_cache"
            self.cache = prepare_feature_cache(
                root, self.net, self.pipeline, self.data, cfg, dist, self.progress
            )
            self.cache_s = time.perf_counter() - start
        if cfg.head_init.clusters == "kmeans" and resumed is None:  # a resumed run loads its head
            init_clusters(self.net, self.pipeline, self.data, self.cache, cfg, self.device)
        self.model: torch.nn.Module = trainable
        if dist.enabled:
            ids = [device.index] if device.type == "cuda" else None
            self.model = torch.nn.parallel.DistributedDataParallel(trainable, device_ids=ids)

    def can_validate(self) -> bool:
        return bool(self.data.val_keyframes)

    def train_epoch(self, epoch: int) -> dict[str, Any]:
        """One epoch; `self.model` receives the gradients (the head, the whole net, or DDP)."""
        cfg, net, data, dist = self.cfg, self.net, self.data, self.dist
        steps, inputs = self._epoch_steps(epoch)
        net.train()
        losses, active, norms = [], 0, {}
        batches = step_batches(
            net, self.pipeline, data, inputs, self.cache is None, cfg.loop.num_workers
        )
        show = self.progress and dist.is_main
        bar = tqdm(steps, desc=f"epoch {epoch}", unit="step", disable=not show, leave=False)
        for group, step_inputs, batch in zip(bar, inputs, batches, strict=True):
            row = {k: r for r, (k, _) in enumerate(step_inputs)}  # the batch's cloud order
            members = [[row[data.sampler.keys[i]] for i in t.members()] for t in group]
            rows = torch.tensor(members, device=self.device)
            if self.cache is not None:
                names = [variant_key(k, d) for k, d in step_inputs]
                levels, lengths = self.cache.taps(names, self.device)
                desc = self.model(levels, lengths)
            else:
                batch = batch.to(self.device)
                desc = (
                    self.model(batch)
                    if net.train_encoder
                    else self.model(net.encode(batch), batch.lengths)
                )
            per_tuple = tuple_loss(desc, rows, cfg)
            loss = per_tuple.mean()
            if net.train_encoder and cfg.encoder.deform_regularizer:
                k = net.kpconv_cfg
                reg = deformable_regularizer(net.encoder, k.deform_fitting_power, k.repulse_extent)
                loss = loss + reg.to(self.device)
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            for group, norm in grad_norms(net).items():
                norms[group] = norms.get(group, 0.0) + norm / len(steps)
            self.optimizer.step()
            losses.append(float(per_tuple.detach().sum()))
            active += int((per_tuple.detach() > 0).sum())
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
        counts = [float(np.sum(losses)), active, sum(len(g) for g in steps), len(steps)]
        totals = torch.tensor(counts, dtype=torch.float64, device=self.device)
        loss_sum, active_sum, num_tuples, num_steps = all_reduce_sum(totals, dist).tolist()
        n = max(num_tuples, 1)
        return {
            "loss": loss_sum / n,
            "active_fraction": active_sum / n,
            "tuples": int(num_tuples),
            "steps": int(num_steps),
            "grad_norm": norms,
        }

    def _epoch_steps(self, epoch: int):
        """This rank's steps of an epoch (their tuples), and per step its distinct (key, draw)
        inputs; the draws are a pure function of (seed, epoch, global step), so every rank and a
        resumed run draw the same."""
        cfg, dist, sampler = self.cfg, self.dist, self.data.sampler
        tuples = sampler.epoch_tuples(epoch, cfg.max_tuples_per_epoch)
        per = cfg.tuples_per_step
        numbered = list(enumerate(tuples[i : i + per] for i in range(0, len(tuples), per)))
        if dist.world_size > 1:  # every rank takes the same number of steps (DDP all-reduces each)
            usable = len(numbered) // dist.world_size * dist.world_size
            numbered = numbered[:usable][dist.rank :: dist.world_size]
        variants = cfg.cache.variants if self.cache is not None else None
        inputs = []
        for index, group in numbered:
            keys = step_keys(sampler, group)
            draws = (
                step_draws(keys, cfg.tuples.seed, epoch, index, variants)
                if cfg.train_variation
                else [None] * len(keys)
            )
            inputs.append(list(zip(keys, draws, strict=True)))
        return [group for _, group in numbered], inputs

    def validate(self, epoch: int) -> dict[str, Any]:
        """Recall@1/2/3 on the val split (rank 0 only; the others return {})."""
        if not self.dist.is_main:
            return {}
        cfg = self.cfg
        if self.cache is None:
            describer = PlaceDescriber(self.net, self.pipeline, cfg.name, cfg.batch_clouds)
            return validate(describer, self.data, cfg.batch_clouds, cfg.name)
        describer = cached_describer(self.net, self.cache, cfg.name)
        return validate(describer, self.data, 4 * cfg.batch_clouds, cfg.name)

    def checkpoint_fields(self) -> dict[str, Any]:
        return place_checkpoint_fields(self.net, self.pipeline, self.cfg.name)

    def load_checkpoint_fields(self, state: dict[str, Any]) -> None:
        self.net.head.load_state_dict(state["head"])
        if self.net.train_encoder:
            self.net.encoder.load_state_dict(state["encoder"])

    def check_resumable(self, state: dict[str, Any], path: Path) -> None:
        if not self.net.train_encoder and state.get("encoder_sha") != self.sha:
            raise InputError(f"{path}: made with another stage-1 encoder; use --no-resume")

    def run_info(self) -> dict[str, Any]:
        return {
            "stage": "place",
            "encoder_sha": self.sha,
            "stage1_checkpoint": None if self.stage1 is None else str(self.stage1),
            "dataset": str(self.dataset.resolve()),
            "dataset_id": self.data.manifest.dataset_id,
        }

    def summary(self) -> dict[str, Any]:
        cache = self.cache
        return {
            "skipped_anchors": self.data.sampler.skipped,
            "anchors": len(self.data.sampler),
            "cache": None
            if cache is None
            else {
                "folder": str(cache.folder),
                "dtype": self.cfg.cache.dtype,
                "keyframes": len(cache),
                "bytes": cache.disk_bytes(),
                "mb_per_keyframe": cache.disk_bytes() / max(len(cache), 1) / 2**20,
                "prepare_s": self.cache_s,
            },
        }
