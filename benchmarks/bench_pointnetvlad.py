"""Benchmark PointNetVLAD ([PNV] size) on the CPU: a descriptor per 4,096-point cloud and one
training step, with references measured in the same run.

    .venv/bin/python benchmarks/bench_pointnetvlad.py [--threads 1] [--repeats 3] [--queries 1]
        [--points 4096] [--negatives 18] [--preset NAME] [--device cpu] [--out DIR]

`--preset` takes the network (points, widths) and the tuple sizes from a `train-point
--method pointnetvlad` preset (e.g. `demo`) instead of [PNV]'s defaults and the flags.

Inputs are synthetic clouds of 10,000 points (the describer brings each to `--points`), so no
build is needed. Measured:
1. `describe`: seconds per cloud of `PointNetVLADDescriber.describe` (subset + net, eval mode)
   with batches of 1 and of 8 clouds;
2. one training step: forward + backward + Adam step of `--queries` tuples of
   1 + 2 + `--negatives` + 1 clouds (the paper's tuple: 22 clouds), the loss of `train-point`;
3. references on the same machine in the same run: the histogram descriptor
   (`cgisnet.methods.histogram`) on the same clouds, and a plain float32 GEMM
   (4,096 × 128) · (128 × 1,024) — the trunk's conv5 on one cloud — so numbers from a loaded
   machine can be scaled.
The machine is shared: the load average is printed with the numbers. Results also go to
`--out/bench_pointnetvlad.json`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from cgisnet.data.tuple_config import TupleConfig
from cgisnet.io.cloud import Cloud
from cgisnet.io.machine import machine_info
from cgisnet.methods.histogram import HistogramDescriptor
from cgisnet.methods.point.config import PointTrainingConfig
from cgisnet.methods.point.task import tuple_losses
from cgisnet.methods.pointnetvlad.network import (
    PointNetVLADConfig,
    PointNetVLADDescriber,
    build_pointnetvlad,
    prepare_points,
)
from cgisnet.methods.pointnetvlad.presets import PRESETS
from timing import best_of


def synthetic_cloud(seed: int, n: int = 10_000) -> Cloud:
    rng = np.random.default_rng(seed)
    xyz = (rng.normal(size=(n, 3)) * [1.0, 0.6, 0.8]).astype(np.float32)
    rgb = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    return Cloud(xyz, rgb, np.zeros(n, np.int32), np.array([0.0, 0.0, 2.0]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--queries", type=int, default=1, help="tuples per training step")
    ap.add_argument("--negatives", type=int, default=18)
    ap.add_argument("--points", type=int, default=4096)
    ap.add_argument("--preset", default=None, help="network and tuples of this train preset")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, default=Path("/tmp"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    cfg = PointNetVLADConfig(num_points=args.points)
    if args.preset is not None:
        preset = PRESETS[args.preset]
        cfg, args.points = preset.model, preset.model.num_points
        args.negatives = preset.training.tuples.num_negatives
        args.queries = preset.training.queries_per_step
    net = build_pointnetvlad(cfg, seed=0).to(device)
    params = sum(p.numel() for p in net.parameters())
    clouds = [synthetic_cloud(i) for i in range(8)]
    keys = [f"bench/{i}" for i in range(8)]
    describer = PointNetVLADDescriber(net, batch_size=8)
    histogram = HistogramDescriptor()
    out: dict = {"threads": args.threads, "device": str(device), "params": params,
                 "num_points": args.points, "preset": args.preset,
                 "feature_dim": cfg.feature_dim, "clusters": cfg.cluster_size,
                 "machine": machine_info()}  # fmt: skip

    out["describe_s_per_cloud_batch1"] = best_of(
        lambda: describer.describe(clouds[:1], keys[:1]), args.repeats
    )
    out["describe_s_per_cloud_batch8"] = best_of(
        lambda: describer.describe(clouds, keys), args.repeats
    ) / len(clouds)
    out["prepare_s_per_cloud"] = best_of(
        lambda: [prepare_points(cfg, c, k) for c, k in zip(clouds, keys, strict=True)],
        args.repeats,
    ) / len(clouds)
    out["histogram_s_per_cloud"] = best_of(
        lambda: histogram.describe(clouds, keys), args.repeats
    ) / len(clouds)
    a = torch.randn(4096, 128, device=device)  # fixed: the reference must not move with --points
    b = torch.randn(128, 1024, device=device)
    out["gemm_4096x128x1024_s"] = best_of(lambda: a @ b, max(args.repeats, 10))

    train = PointTrainingConfig(tuples=TupleConfig(num_positives=2, num_negatives=args.negatives),
                                queries_per_step=args.queries)  # fmt: skip
    members = 1 + 2 + args.negatives + 1
    batch_clouds = [synthetic_cloud(100 + i) for i in range(args.queries * members)]
    batch = torch.from_numpy(np.stack([prepare_points(cfg, c, f"t/{i}")
                                       for i, c in enumerate(batch_clouds)])).to(device)  # fmt: skip
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-5)
    net.train()

    def step() -> None:
        loss = tuple_losses(net, batch, args.queries, train).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize()

    out["train_step_clouds"] = len(batch_clouds)
    out["train_step_s"] = best_of(step, max(1, args.repeats - 1))
    out["train_step_s_per_cloud"] = out["train_step_s"] / len(batch_clouds)
    out["load_average"] = os.getloadavg()
    for key, value in out.items():
        print(f"{key:32s} {value}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_pointnetvlad.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
