"""`cgisnet train-netvlad`: the NetVLAD image baseline ([NV], docs/paper.md K2) as a task of the
one training loop (`train.loop.run_training`).

On a CPU the VGG16 trunk is frozen and run once per keyframe image (`methods.netvlad.features`); an
epoch trains NetVLAD (and the optional reduction) on the cached conv5_3 maps. With
`model.trunk_trainable_from` (e.g. "conv5_1", [NV]'s fine-tuning, for a GPU) the frozen prefix's
maps are cached and the rest of the trunk trains too. Tuples come from the build's
`tuples/train.json` (`data.tuples.TupleSampler`); the loss is the lazy quadruplet
(`losses.place`) or [NV]'s triplet margin loss (`netvlad_triplet_loss`). NetVLAD starts from
[NV]'s cluster initialisation. Recall@1 on the val split (the evaluation of `cgisnet evaluate`,
from the cached val maps) picks `best.pt`; epoch 0 is the initialised, untrained head. Tuples are
seeded per (epoch, step), so a resumed run ends with the same checkpoint as an uninterrupted one.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from cgisnet.data.tuples import PlaceTuple
from cgisnet.io.config import config_to_dict
from cgisnet.io.errors import ConfigError, InputError
from cgisnet.methods.netvlad.describer import image_netvlad_checkpoint_fields
from cgisnet.methods.netvlad.features import (
    TRAIN_SPLIT,
    build_map_cache,
    cached_describer,
    open_image_data,
    weights_digest,
)
from cgisnet.methods.netvlad.losses import tuple_loss, tuple_members
from cgisnet.methods.netvlad.network import ImageNetVLADNet
from cgisnet.methods.netvlad.presets import NetVLADTrainConfig
from cgisnet.models.inference import eval_mode
from cgisnet.train.loop import run_training
from cgisnet.train.validation import validate

log = logging.getLogger(__name__)


def train_image_netvlad(
    dataset_dir: str | Path,
    out_dir: str | Path,
    cfg: NetVLADTrainConfig,
    device: str = "auto",
    resume: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Train into `out_dir`; returns (and writes to `summary.json`) the run's summary."""
    task = ImageNetVLADTask(Path(dataset_dir), Path(out_dir), cfg, progress)
    return run_training(task, cfg, cfg.loop, out_dir, device, resume, progress)


class ImageNetVLADTask:
    """The image NetVLAD baseline as a `train.loop.Task`."""

    best_metric = "val_recall_at_1"
    curve_keys = ("loss", "val_recall_at_1", "active_fraction", "lr")
    validate_untrained = True
    resumable = ("cache.dir", "batch_images")

    def __init__(self, dataset: Path, out: Path, cfg: NetVLADTrainConfig, progress: bool) -> None:
        self.dataset, self.out, self.cfg, self.progress = dataset, out, cfg, progress
        self.name = cfg.method_name
        self.cluster_info: dict[str, Any] | None = None
        self.cache_s = 0.0

    def setup(self, device, dist, resumed: dict | None) -> None:
        cfg = self.cfg
        if dist.world_size > 1:
            raise ConfigError("train-netvlad trains in one process (no torchrun)")
        self.device = device
        self.data = open_image_data(self.dataset, cfg)
        self.net = ImageNetVLADNet(cfg.model, seed=cfg.loop.seed).to(device)
        self.frozen_sha = weights_digest(self.net.frozen_state())
        self.optimizer = torch.optim.Adam(
            self.net.trainable_parameters(),
            lr=cfg.optimiser.lr,
            weight_decay=cfg.optimiser.weight_decay,
        )
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(
            self.optimizer, gamma=cfg.optimiser.lr_decay
        )
        start = time.perf_counter()
        root = Path(cfg.cache.dir) if cfg.cache.dir else self.out / "map_cache"
        keyframes = list(
            {kf.id: kf for kf in (*self.data.train_keyframes, *self.data.val_keyframes)}.values()
        )
        self.cache = build_map_cache(
            root,
            self.net,
            self.data.manifest,
            keyframes,
            cfg.cache.dtype,
            cfg.cache.chunk_keyframes,
            cfg.batch_images,
            self.progress,
        )
        self.cache_s = time.perf_counter() - start
        log.info(
            "map cache %s: %d keyframes, %.3f MiB each (%s)",
            self.cache.folder,
            len(self.cache),
            self.cache.disk_bytes() / len(self.cache) / 2**20,
            cfg.cache.dtype,
        )
        if resumed is not None:  # the checkpoint holds the initialised (and trained) head
            self.cluster_info = (resumed.get("training") or {}).get("cluster_init")
        elif cfg.cluster_init.enabled:
            self.cluster_info = self._init_clusters()

    @torch.no_grad()
    def _init_clusters(self) -> dict[str, Any]:
        """[NV] `--mode=cluster` on the cached maps (through any trained trunk layers)."""
        import faiss  # the project's vector library; here only for its k-means

        init, seed, net = self.cfg.cluster_init, self.cfg.loop.seed, self.net
        keys = self.data.sampler.keys
        rng = np.random.default_rng([seed, 0x5EED])
        chosen = sorted(rng.choice(len(keys), min(init.images, len(keys)), replace=False))
        rows = []
        for start in range(0, len(chosen), self.cfg.batch_images):
            batch = [keys[i] for i in chosen[start : start + self.cfg.batch_images]]
            maps = self.cache.maps(batch, self.device)
            conv5 = net.trunk.forward_range(maps, net.split, len(net.trunk.layers))
            local = F.normalize(conv5, p=2, dim=1).flatten(2).transpose(1, 2).cpu().numpy()
            for desc in local:  # (h·w, D): a different random subset of locations per image
                pick = rng.choice(len(desc), min(init.per_image, len(desc)), replace=False)
                rows.append(desc[np.sort(pick)])
        x = np.ascontiguousarray(np.concatenate(rows), dtype=np.float32)
        k = self.cfg.model.num_clusters
        if len(x) < k:
            raise InputError(
                f"cluster init: {len(x)} local descriptors for {k} clusters "
                "(more training images or cluster_init.per_image)"
            )
        kmeans = faiss.Kmeans(x.shape[1], k, niter=init.iterations, seed=seed, verbose=False)
        kmeans.train(x)
        alpha = net.head.vlad.init_from_clusters(kmeans.centroids, x)
        log.info(
            "NetVLAD clusters: k-means of %d descriptors of %d images (alpha %.3g)",
            len(x),
            len(chosen),
            alpha,
        )
        return {"images": len(chosen), "descriptors": len(x), "alpha": alpha}

    def can_validate(self) -> bool:
        return bool(self.data.val_keyframes)

    def epoch_steps(self, epoch: int) -> list[list[PlaceTuple]]:
        """The tuples of each optimiser step of `epoch` (a pure function of the tuple seed)."""
        tuples = self.data.sampler.epoch_tuples(epoch, self.cfg.max_tuples_per_epoch)
        per = self.cfg.tuples_per_step
        return [tuples[i : i + per] for i in range(0, len(tuples), per)]

    def step_losses(self, group: Sequence[PlaceTuple]) -> torch.Tensor:
        """(T,) losses of one step's tuples (with gradients when the net trains)."""
        keys_of, kind = self.data.sampler.keys, self.cfg.loss.kind
        members = [tuple_members(t, kind) for t in group]
        keys = list(dict.fromkeys(keys_of[i] for m in members for i in m))
        row = {k: r for r, k in enumerate(keys)}
        rows = torch.tensor([[row[keys_of[i]] for i in m] for m in members], device=self.device)
        desc = self.net.from_frozen(self.cache.maps(keys, self.device))
        return tuple_loss(desc, rows, self.cfg)

    @torch.no_grad()
    def mean_loss(self, steps: Sequence[Sequence[PlaceTuple]]) -> float:
        """The mean tuple loss of `steps` without training (e.g. a fixed set, before vs after)."""
        with eval_mode(self.net):
            losses = torch.cat([self.step_losses(group) for group in steps])
        return float(losses.mean())

    def train_epoch(self, epoch: int) -> dict[str, Any]:
        steps = self.epoch_steps(epoch)
        self.net.train()
        total, active, count = 0.0, 0, 0
        bar = tqdm(
            steps, desc=f"epoch {epoch}", unit="step", disable=not self.progress, leave=False
        )
        for group in bar:
            per_tuple = self.step_losses(group)
            loss = per_tuple.mean()
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            total += float(per_tuple.detach().sum())
            active += int((per_tuple.detach() > 0).sum())
            count += len(group)
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
        n = max(count, 1)
        return {
            "loss": total / n,
            "active_fraction": active / n,
            "tuples": count,
            "steps": len(steps),
        }

    def validate(self, epoch: int) -> dict[str, Any]:
        """Recall@1/2/3 on the val split, from the cached val maps."""
        describer = cached_describer(self.net, self.cache, self.name)
        return validate(describer, self.data, 4 * self.cfg.batch_images, self.name)

    def training_info(self) -> dict[str, Any]:
        """How the checkpoint's network was trained (its describer's `config()["training"]`)."""
        cfg = self.cfg
        return {
            "dataset": str(self.dataset.resolve()),
            "dataset_id": self.data.manifest.dataset_id,
            "split": TRAIN_SPLIT,
            "val_split": cfg.val_split,
            "epochs_planned": cfg.loop.epochs,
            "loss": config_to_dict(cfg.loss),
            "tuples": config_to_dict(cfg.tuples),
            "tuples_per_step": cfg.tuples_per_step,
            "optimiser": {"kind": "adam", **config_to_dict(cfg.optimiser)},
            "trunk_weights": cfg.model.trunk_weights,
            "trunk_trained_from": cfg.model.trunk_trainable_from,
            "cluster_init": self.cluster_info,
        }

    def checkpoint_fields(self) -> dict[str, Any]:
        return image_netvlad_checkpoint_fields(self.net, self.name, self.training_info())

    def load_checkpoint_fields(self, state: dict[str, Any]) -> None:
        self.net.head.load_state_dict(state["head"])
        self.net.trunk.load_state_dict(state["trunk"])

    def check_resumable(self, state: dict[str, Any], path: Path) -> None:
        if state.get("frozen_sha") != self.frozen_sha:
            raise InputError(f"{path}: made with other frozen trunk weights; use --no-resume")

    def run_info(self) -> dict[str, Any]:
        return {
            "stage": "image_netvlad",
            "dataset": str(self.dataset.resolve()),
            "dataset_id": self.data.manifest.dataset_id,
            "frozen_sha": self.frozen_sha,
        }

    def summary(self) -> dict[str, Any]:
        cache = self.cache
        return {
            "method": self.name,
            "descriptor_dim": self.net.dim,
            "anchors": len(self.data.sampler),
            "skipped_anchors": self.data.sampler.skipped,
            "cluster_init": self.cluster_info,
            "cache": {
                "folder": str(cache.folder),
                "dtype": cache.dtype,
                "keyframes": len(cache),
                "bytes": cache.disk_bytes(),
                "prepare_s": self.cache_s,
            },
        }


def summary_line(summary: dict) -> str:
    """One line: method, best val Recall@1 and its epoch, the untrained value, the checkpoint."""

    def pct(value) -> str:
        return "-" if value is None else f"{100 * value:.2f} %"

    return (
        f"train-netvlad: {summary['method']}: best val R@1 "
        f"{pct(summary.get('best_val_recall_at_1'))} at epoch {summary['best_epoch']} "
        f"(untrained {pct(summary.get('untrained_val_recall_at_1'))}, {summary['epochs']} "
        f"epochs) -> {summary['checkpoint_best'] or summary['checkpoint_last']}"
    )
