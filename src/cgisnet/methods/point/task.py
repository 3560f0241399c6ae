"""One training task for the point-cloud baselines (PointNetVLAD, MinkLoc3D, Indoor DH3D) on THE loop.

A method plugs in as a `PointMethod` (`methods.point.spec`); its config has the sections `name`,
`model` (the method's own), `training` (`methods.point.config.PointTrainingConfig`) and `loop`.

Per step, `training.queries_per_step` tuples from `data.tuples.TupleSampler` (query, P positives,
N negatives, the other negative) are stacked member by member — every member its own input, as
[PNV] feeds its batch, so BatchNorm sees all T·(P+N+2) clouds — through the network in training
mode, and the lazy quadruplet loss on squared L2 (`losses.quadruplet_squared`) is averaged over
the queries — or a method's own `step_loss` is taken (MinkLoc3D: a batch-hard triplet over every
member, masks from the build's ground truth). Training loads what the method's describer reads
(`PointMethod.reads`: the keyframe clouds, or the builder's 4,096- / 8,192-point clouds), so a
network is trained on the input it is evaluated on. Inputs are the evaluation input of each
keyframe (its deterministic point subset) or, with `train_variation`, a fresh draw per load, a
pure function of (tuple seed, epoch, step).
Validation: Recall@1/2/3 on the val split by `cgisnet evaluate`'s protocol, every epoch and
before training (epoch 0). Not distributed (one process; a GPU is the way to go faster).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset
from tqdm import tqdm

from cgisnet.io.cloud import Cloud, read_cloud_ply
from cgisnet.io.errors import ConfigError
from cgisnet.io.layout import POINT_KINDS
from cgisnet.io.manifest import Manifest
from cgisnet.losses.quadruplet_squared import lazy_quadruplet_squared_loss
from cgisnet.methods.point.config import INPUT_NAMES, PointTrainingConfig
from cgisnet.methods.point.spec import PointMethod
from cgisnet.retrieval.describe import read_points_ply
from cgisnet.retrieval.describer import describer_input
from cgisnet.train.loop import run_training
from cgisnet.train.tuple_data import open_training_data, step_draws
from cgisnet.train.validation import validate

log = logging.getLogger(__name__)


def train_point_baseline(
    method: PointMethod,
    dataset_dir: str | Path,
    out_dir: str | Path,
    cfg: Any,
    device: str = "auto",
    resume: bool = True,
    progress: bool = True,
) -> dict[str, Any]:
    """Train `method` into `out_dir`; returns (and writes to `summary.json`) the run's summary."""
    task = PointBaselineTask(method, Path(dataset_dir), cfg, progress)
    return run_training(task, cfg, cfg.loop, out_dir, device, resume, progress)


def tuple_losses(
    net: nn.Module, batch: torch.Tensor, num_tuples: int, train: PointTrainingConfig
) -> torch.Tensor:
    """(T,) losses of T tuples whose members are stacked in `batch` (T·M, N, C), tuple by tuple
    in the order [query, positives…, negatives…, other negative]."""
    p, n = train.tuples.num_positives, train.tuples.num_negatives
    desc = net(batch).reshape(num_tuples, 1 + p + n + 1, -1)
    return lazy_quadruplet_squared_loss(
        desc[:, 0],
        desc[:, 1 : 1 + p],
        desc[:, 1 + p : 1 + p + n],
        desc[:, -1],
        train.loss.margin,
        train.loss.second_margin,
        train.loss.positive,
    )


def training_inputs(
    manifest: Manifest, keys: Sequence[str], reads: str
) -> tuple[dict[str, Path], Callable[[Path], Cloud]]:
    """({key: file}, reader) of what training loads for `keys` when the method reads `reads`:
    the keyframe clouds (`read_cloud_ply`) or the builder's `reads` clouds (`read_points_ply`,
    the describe loop's reader). A keyframe without such a cloud is the InputError of
    `Manifest.points_path`, saying why (e.g. a build made with the kind switched off)."""
    if reads not in INPUT_NAMES:
        raise ConfigError(f"a point method reads one of {tuple(INPUT_NAMES)}, got {reads!r}")
    by_id = {kf.id: kf for kf in manifest.keyframes}
    if reads in POINT_KINDS:
        return {k: manifest.points_path(by_id[k], reads) for k in keys}, read_points_ply
    return {k: manifest.cloud_path(by_id[k]) for k in keys}, read_cloud_ply


class _StepInputs(Dataset):
    """The stacked (M, N, C) input of each step's (key, draw) members (in DataLoader workers)."""

    def __init__(self, steps, paths, read, prepare, model_cfg) -> None:
        self.steps, self.paths, self.read = steps, paths, read
        self.prepare, self.model_cfg = prepare, model_cfg

    def __len__(self) -> int:
        return len(self.steps)

    def __getitem__(self, i: int) -> torch.Tensor:
        return torch.from_numpy(
            np.stack(
                [
                    self.prepare(self.model_cfg, self.read(self.paths[k]), k, d)
                    for k, d in self.steps[i]
                ]
            )
        )


class PointBaselineTask:
    """A point baseline as a `train.loop.Task`."""

    best_metric = "val_recall_at_1"
    curve_keys = ("loss", "val_recall_at_1", "active_fraction", "lr")
    validate_untrained = True
    resumable = ("training.batch_clouds",)

    def __init__(self, method: PointMethod, dataset: Path, cfg: Any, progress: bool) -> None:
        self.method, self.dataset, self.cfg, self.progress = method, dataset, cfg, progress
        self.name = cfg.name
        self.trained_epochs = 0

    def setup(self, device, dist, resumed: dict | None) -> None:
        if dist.enabled:
            raise ConfigError(f"{self.name}: train-point runs in one process (no torchrun)")
        cfg, train = self.cfg, self.cfg.training
        self.device = device
        self.data = open_training_data(self.dataset, train)  # reads .tuples and .val_split only
        self.net = self.method.build_network(cfg.model, cfg.loop.seed).to(device)
        self.reads = self.method.reads(cfg.model)
        described = describer_input(self.describer())
        if described != self.reads:  # training must see what evaluation will hand the net
            raise ConfigError(
                f"{self.name}: the describer reads {described!r} but the method "
                f"says it reads {self.reads!r}"
            )
        self.paths, self.read = training_inputs(
            self.data.manifest, list(self.data.paths), self.reads
        )
        opt = train.optimiser
        self.optimizer = torch.optim.Adam(
            self.net.parameters(), lr=opt.lr, weight_decay=opt.weight_decay
        )
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, opt.lr_decay)

    def can_validate(self) -> bool:
        return bool(self.data.val_keyframes)

    def epoch_steps(self, epoch: int) -> tuple[list, list[list[tuple[str, int | None]]]]:
        """The tuples of each step of `epoch`, and per step its members' (key, draw) in stacking
        order (draw None: the evaluation input); a pure function of (tuple seed, epoch)."""
        train, sampler = self.cfg.training, self.data.sampler
        tuples = sampler.epoch_tuples(epoch, train.max_tuples_per_epoch)
        per = train.queries_per_step
        groups = [tuples[i : i + per] for i in range(0, len(tuples), per)]
        inputs = []
        for step, group in enumerate(groups):
            keys = [sampler.keys[m] for t in group for m in t.members()]
            draws = (
                step_draws(keys, train.tuples.seed, epoch, step, None)
                if train.train_variation
                else [None] * len(keys)
            )
            inputs.append(list(zip(keys, draws, strict=True)))
        return groups, inputs

    def step_batches(self, inputs: list[list[tuple[str, int | None]]]) -> DataLoader:
        """Per step, the stacked (M, N, C) input of its members (prepared in DataLoader workers)."""
        dataset = _StepInputs(inputs, self.paths, self.read, self.method.prepare, self.cfg.model)
        return DataLoader(
            dataset, batch_size=None, shuffle=False, num_workers=self.cfg.loop.num_workers
        )

    def step_loss(self, group: list, batch: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(objective, per-item losses) of one step: the method's `step_loss`, or the lazy
        quadruplet of each tuple."""
        if self.method.step_loss is not None:
            return self.method.step_loss(self.net, batch, group, self.data.sampler, self.cfg)
        per_tuple = tuple_losses(self.net, batch, len(group), self.cfg.training)
        return per_tuple.mean(), per_tuple

    def train_epoch(self, epoch: int) -> dict[str, Any]:
        groups, inputs = self.epoch_steps(epoch)
        self.net.train()
        losses, active, clouds, tuples, start = [], 0, 0, 0, time.perf_counter()
        bar = tqdm(
            zip(groups, self.step_batches(inputs), strict=True),
            total=len(groups),
            desc=f"epoch {epoch}",
            unit="step",
            disable=not self.progress,
            leave=False,
        )
        for group, batch in bar:
            loss, per_item = self.step_loss(group, batch.to(self.device))
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            losses += per_item.detach().cpu().tolist()
            active += int((per_item.detach() > 0).sum())
            clouds += len(batch)
            tuples += len(group)
            bar.set_postfix(loss=f"{float(loss.detach()):.3f}")
        seconds = time.perf_counter() - start
        self.trained_epochs = epoch
        count = max(len(losses), 1)
        return {
            "loss": float(np.sum(losses)) / count,
            "active_fraction": active / count,
            "tuples": tuples,
            "steps": len(groups),
            "train_seconds": seconds,
            "train_clouds_per_s": clouds / max(seconds, 1e-9),
        }

    def provenance(self) -> str:
        cfg, train = self.cfg, self.cfg.training
        init = f"from random init (seed {cfg.loop.seed})"
        if self.trained_epochs == 0:
            return f"untrained: {init}"
        t = train.tuples
        per_epoch = len(self.data.sampler)
        if train.max_tuples_per_epoch is not None:
            per_epoch = min(per_epoch, train.max_tuples_per_epoch)
        return (
            f"trained by `cgisnet train-point --method {self.method.key}` on "
            f"{self.data.manifest.dataset_id} (split train, its {INPUT_NAMES[self.reads]}) for "
            f"{self.trained_epochs} epoch(s) "
            f"× {per_epoch} tuples ({t.num_positives}+{t.num_negatives}+1, "
            f"{train.queries_per_step} per step), Adam lr {train.optimiser.lr:g}, {init}"
        )

    def settings(self) -> dict[str, Any]:
        train = self.cfg.training
        t, loss = train.tuples, train.loss
        return {
            "tuples": f"{t.num_positives}+{t.num_negatives}+1",
            "queries_per_step": train.queries_per_step,
            "positive": loss.positive,
            "margins": f"{loss.margin:g}/{loss.second_margin:g}",
            "lr": train.optimiser.lr,
            "epochs": self.trained_epochs,
            "train_variation": train.train_variation,
        }

    def describer(self):
        return self.method.describer(
            self.net, self.cfg.model, self.name, self.provenance(), self.settings()
        )

    def validate(self, epoch: int) -> dict[str, Any]:
        """Recall@1/2/3 on the val split."""
        return validate(self.describer(), self.data, self.cfg.training.batch_clouds, self.name)

    def checkpoint_fields(self) -> dict[str, Any]:
        return self.method.checkpoint_fields(
            self.net, self.cfg.model, self.name, self.provenance(), self.settings()
        )

    def load_checkpoint_fields(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["model"])
        self.trained_epochs = int(state["epoch"])

    def check_resumable(self, state: dict[str, Any], path: Path) -> None:
        """Nothing beyond the config comparison: the checkpoint holds the whole network."""

    def run_info(self) -> dict[str, Any]:
        return {
            "stage": "point",
            "point_method": self.method.key,
            "reads": self.reads,
            "dataset": str(self.dataset.resolve()),
            "dataset_id": self.data.manifest.dataset_id,
        }

    def summary(self) -> dict[str, Any]:
        return {
            "skipped_anchors": self.data.sampler.skipped,
            "anchors": len(self.data.sampler),
            "provenance": self.provenance(),
        }
