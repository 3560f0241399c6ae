"""One stage-1 epoch (cross-entropy + the deformable regulariser, gradients clipped by value) and
the validation pass's confusion matrix; their sums are all-reduced over the DDP ranks."""

from __future__ import annotations

import time

import torch
from tqdm import tqdm

from cgisnet.losses.deformable import deformable_regularizer
from cgisnet.train.runtime import all_reduce_sum, unwrap


def train_one_epoch(model, loader, optimizer, cfg, net, device, dist, progress) -> dict[str, float]:
    """One pass over `loader`; mean losses and accuracy over all ranks, this rank's throughput."""
    model.train()
    sums = torch.zeros(4, dtype=torch.float64, device=device)  # ce, reg, correct, valid
    steps, points, start = 0, 0, time.perf_counter()
    ce_loss = torch.nn.CrossEntropyLoss(ignore_index=-1, reduction="sum")
    clip = cfg.optimiser.grad_clip_value
    show = dist.is_main and progress
    for batch in tqdm(loader, desc="train", leave=False, disable=not show, unit="batch"):
        valid = int((batch.labels >= 0).sum())
        points += int(batch.lengths[0].sum())
        batch = batch.to(device, non_blocking=True)
        logits = model(batch)
        # Mean over valid points; an all-ignored batch gives 0 (not NaN) and still backpropagates.
        ce = ce_loss(logits, batch.labels) / max(valid, 1)
        reg = deformable_regularizer(unwrap(model), net.deform_fitting_power, net.repulse_extent)
        loss = ce + reg.to(device)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if clip is not None:
            torch.nn.utils.clip_grad_value_(model.parameters(), clip)
        optimizer.step()
        with torch.no_grad():
            hit = ((logits.argmax(1) == batch.labels) & (batch.labels >= 0)).sum()
            step = [ce.detach() * valid, reg.detach().to(device), hit, torch.tensor(valid)]
            sums += torch.stack([v.to(device, torch.float64) for v in step])
        steps += 1
    ce_sum, reg_sum, correct, valid_total = all_reduce_sum(sums, dist).tolist()
    reg_sum /= dist.world_size  # every rank runs the same number of steps
    seconds = time.perf_counter() - start
    return {
        "train_loss": (ce_sum / max(valid_total, 1)) + reg_sum / max(steps, 1),
        "train_ce": ce_sum / max(valid_total, 1),
        "train_deform_reg": reg_sum / max(steps, 1),
        "train_accuracy": correct / max(valid_total, 1),
        "train_steps": steps,
        "train_seconds": seconds,
        "train_points_per_s": points / max(seconds, 1e-9),
    }


@torch.no_grad()
def confusion_matrix(model, loader, num_classes, device, show) -> torch.Tensor:
    """(C, C) int64 counts over valid points: rows = ground truth, columns = prediction."""
    unwrap(model).eval()
    conf = torch.zeros(num_classes * num_classes, dtype=torch.int64, device=device)
    for batch in tqdm(loader, desc="val", leave=False, disable=not show, unit="batch"):
        batch = batch.to(device, non_blocking=True)
        pred = unwrap(model)(batch).argmax(1)
        keep = batch.labels >= 0
        conf += torch.bincount(
            batch.labels[keep] * num_classes + pred[keep], minlength=num_classes**2
        )
    return conf.view(num_classes, num_classes)
