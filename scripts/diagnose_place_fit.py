"""Does stage 2 fit its own training split? A fast probe on the feature cache.

    .venv/bin/python scripts/diagnose_place_fit.py --dataset DEMO/scannetpr \
        --stage1 DEMO/runs/stage1/best.pt --cache DIR [--preset demo] [--init kmeans|random] \
        [--levels 2,3,4] [--epochs 12] [--lr 1e-3] [--weight-decay 0]

It builds the preset's network and cache exactly as `cgisnet train-place` does (evaluation inputs,
no input variation), prints what the untrained head sees (per level: feature norms, how much of
them is the cloud's mean, the soft assignment's entropy), then trains the head on every anchor
per epoch at a constant learning rate and after each epoch prints the loss, the share of tuples
with a non-zero loss and **train-split** Recall@1 with its failures (rescan of the right room,
right scan but too far, other scene), plus mean descriptor distances within a scan, to rescans
and to other scenes; the same for the val split (rooms never trained on: does fitting carry
over?). `--probe` first fits linear probes of scan and scene identity on the frozen
taps (mean-pooled per level), the histogram descriptor and the mean colour. One torch thread;
seeded.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from cgisnet.methods.cgisnet.presets import PRESETS
from cgisnet.methods.cgisnet.stage2 import PlaceTask, tuple_loss
from cgisnet.retrieval.evaluate import ProtocolConfig, evaluate_descriptors
from cgisnet.retrieval.results import top1_failures
from cgisnet.train.runtime import Distributed


def describe(head, cache, keys, batch=32) -> torch.Tensor:
    with torch.no_grad():
        return torch.cat(
            [head(*cache.taps(keys[i : i + batch])) for i in range(0, len(keys), batch)]
        )


def report(tag, task, keyframes, split="train") -> None:
    m, head, cache = task.data.manifest, task.net.head, task.cache
    x = describe(head, cache, [kf.id for kf in keyframes])
    d = torch.cdist(x, x)
    scans = np.array([kf.scan for kf in keyframes])
    scenes = np.array([kf.scene for kf in keyframes])
    same_scan = torch.tensor(scans[:, None] == scans[None])
    same_scene = torch.tensor(scenes[:, None] == scenes[None])
    off = ~torch.eye(len(keyframes), dtype=torch.bool)
    r = evaluate_descriptors(x.numpy(), keyframes, m.ground_truth(split), method="probe",
                             dataset={"split": split}, cfg=ProtocolConfig(ks=(1,), store_k=1))  # fmt: skip
    fails = top1_failures(r)
    print(f"[{tag}] {split} R@1 {100 * r['recall_at_k']['1']:.1f} % of {len(r['queries'])} queries; "
          f"failures: rescan {fails['rescan']}, right scan too far {fails['too_far']}, other scene "
          f"{fails['other_scene']}; mean distance same scan {d[same_scan & off].mean():.3f}, "
          f"rescan {d[same_scene & ~same_scan].mean():.3f}, other scene {d[~same_scene].mean():.3f}",
          flush=True)  # fmt: skip


def untrained_stats(task, keys) -> None:
    head = task.net.head
    taps, _ = task.cache.taps(keys[:8])
    with torch.no_grad():
        for lvl in head.cfg.levels:
            p = head.projections[str(lvl)](taps[lvl])
            a = torch.softmax(head.netvlad.assignment(p), dim=1)
            entropy = float(-(a * a.clamp_min(1e-30).log()).sum(1).mean())
            print(f"level {lvl}: |projected point| {p.norm(dim=1).mean():.2f}, |cloud mean| "
                  f"{p.mean(0).norm():.2f}; assignment entropy {entropy:.2f} of "
                  f"{np.log(a.shape[1]):.2f} nats, largest weight {a.max(1).values.mean():.3f}",
                  flush=True)  # fmt: skip


def linear_probe(x: np.ndarray, labels: np.ndarray, held_out: np.ndarray) -> float:
    """Held-out accuracy of a multinomial logistic regression (L-BFGS, small L2) of `labels`."""
    classes, y = np.unique(labels, return_inverse=True)
    mu, sd = x[~held_out].mean(0), x[~held_out].std(0) + 1e-6
    xt, yt = torch.tensor((x - mu) / sd, dtype=torch.float32), torch.tensor(y)
    w = torch.zeros(x.shape[1], len(classes), requires_grad=True)
    b = torch.zeros(len(classes), requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=500, line_search_fn="strong_wolfe")
    train = torch.tensor(~held_out)

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.cross_entropy(xt[train] @ w + b, yt[train]) + 1e-3 * (w**2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    pred = (xt @ w + b).argmax(1).numpy()
    return float((pred[held_out] == y[held_out]).mean())


def probe_report(task, keyframes) -> None:
    """What the frozen taps carry: scan and scene identity, linearly decodable from each level's
    mean-pooled taps, against the histogram descriptor and the mean colour (half of each scan's
    keyframes held out)."""
    from cgisnet.io.cloud import read_cloud_ply
    from cgisnet.methods.histogram import HistogramDescriptor

    m = task.data.manifest
    taps = [task.cache.taps([kf.id])[0] for kf in keyframes]
    clouds = [read_cloud_ply(m.cloud_path(kf)) for kf in keyframes]
    scans = np.array([kf.scan for kf in keyframes])
    scenes = np.array([kf.scene for kf in keyframes])
    held_out = np.zeros(len(keyframes), bool)
    rng = np.random.default_rng(0)
    for s in np.unique(scans):
        idx = np.flatnonzero(scans == s)
        held_out[rng.permutation(idx)[: len(idx) // 2]] = True
    inputs = {f"level {lvl} mean tap": np.stack([t[lvl].mean(0).numpy() for t in taps])
              for lvl in task.net.head.cfg.levels}  # fmt: skip
    inputs["all levels"] = np.concatenate(list(inputs.values()), axis=1)
    inputs["histogram descriptor"] = HistogramDescriptor().describe(clouds)
    inputs["mean colour (3 numbers)"] = np.stack([c.rgb.mean(0) for c in clouds])
    print(f"linear probe, held-out accuracy (chance: scan {1 / len(np.unique(scans)):.2f}, "
          f"scene {1 / len(np.unique(scenes)):.2f}):")  # fmt: skip
    for name, x in inputs.items():
        print(f"  {name} ({x.shape[1]}): scan {linear_probe(x, scans, held_out):.2f}, "
              f"scene {linear_probe(x, scenes, held_out):.2f}", flush=True)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--stage1", type=Path, required=True)
    ap.add_argument("--cache", type=Path, required=True, help="feature-cache root (reused)")
    ap.add_argument("--preset", default="demo")
    ap.add_argument("--init", choices=("kmeans", "random"), default="kmeans")
    ap.add_argument("--levels", default=None, help="head levels, e.g. 2,3,4 (default: preset's)")
    ap.add_argument("--epochs", type=int, default=12)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--weight-decay", type=float, default=0.0)
    ap.add_argument("--tuples-per-step", type=int, default=4)
    ap.add_argument("--probe", action="store_true", help="also run the linear probes")
    args = ap.parse_args()
    torch.set_num_threads(1)
    cfg = PRESETS[args.preset]
    levels = cfg.head.levels if args.levels is None else tuple(map(int, args.levels.split(",")))
    cfg = replace(cfg, head=replace(cfg.head, levels=levels), train_variation=False,
                  head_init=replace(cfg.head_init, clusters=args.init),
                  cache=replace(cfg.cache, dir=str(args.cache)))  # fmt: skip
    task = PlaceTask(args.dataset, args.cache / "unused-run", cfg, args.stage1, progress=False)
    task.setup(torch.device("cpu"), Distributed(), None)
    keyframes = task.data.manifest.split_keyframes("train")
    held_out = task.data.manifest.split_keyframes(cfg.val_split)
    untrained_stats(task, task.data.sampler.keys)
    if args.probe:
        probe_report(task, keyframes)
    report("untrained", task, keyframes)
    report("untrained", task, held_out, cfg.val_split)
    head, sampler = task.net.head, task.data.sampler
    opt = torch.optim.Adam(head.parameters(), lr=args.lr, weight_decay=args.weight_decay)
    for epoch in range(1, args.epochs + 1):
        start, tuples, total, active = time.perf_counter(), sampler.epoch_tuples(epoch), 0.0, 0
        for s in range(0, len(tuples), args.tuples_per_step):
            group = [t.members() for t in tuples[s : s + args.tuples_per_step]]
            distinct = list(dict.fromkeys(i for members in group for i in members))
            where = {i: j for j, i in enumerate(distinct)}
            rows = torch.tensor([[where[i] for i in members] for members in group])
            per_tuple = tuple_loss(
                head(*task.cache.taps([sampler.keys[i] for i in distinct])), rows, cfg
            )
            opt.zero_grad()
            per_tuple.mean().backward()
            opt.step()
            total += float(per_tuple.detach().sum())
            active += int((per_tuple.detach() > 0).sum())
        print(f"epoch {epoch}: loss {total / len(tuples):.4f}, non-zero loss {active / len(tuples):.0%} "
              f"of {len(tuples)} tuples ({time.perf_counter() - start:.0f} s)", flush=True)  # fmt: skip
        report(f"epoch {epoch}", task, keyframes)
        report(f"epoch {epoch}", task, held_out, cfg.val_split)


if __name__ == "__main__":
    main()
