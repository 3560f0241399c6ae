"""Benchmark MinkLoc3D ([ML1] `MinkFPN_GeM` on spconv) on the CPU: a descriptor per 4,096-point
cloud at q = 0.01 (the paper's) and 0.04 m (metric), and one training step, with references
measured in the same run.

    .venv/bin/python benchmarks/bench_minkloc3d.py [--threads 1] [--repeats 2]
        [--step-clouds 32] [--quantizations 0.01,0.04] [--device cpu] [--out DIR]

Inputs are synthetic 4,096-point clouds sampled on the surfaces of a 4 × 3 × 2.5 m room seen
from inside (camera frame, not zero-meaned, as the builder's `points4096` clouds), so no build is
needed. Measured per quantisation step q:
1. voxels per cloud after quantisation, and sites of the stride-4 output;
2. `describe`: seconds per cloud of `MinkLoc3DDescriber.describe` (eval mode) in batches of 1
   and of 8 clouds; the quantisation alone;
3. one training step: forward + backward + Adam of `--step-clouds` clouds (the `paper` preset's
   step: 8 tuples of 1 + 1 + 1 + 1 = 32) with the batch-hard triplet loss (clouds 2k and 2k + 1
   positive, every other pair negative);
4. references on the same machine in the same run: the histogram descriptor
   (`cgisnet.methods.histogram`) on the same clouds, and the plain float32 GEMM
   (4,096 × 128) · (128 × 1,024) that bench_pointnetvlad.py also times, so numbers from a loaded
   machine can be scaled and compared.
The machine is shared: the load average is printed with the numbers. Results also go to
`--out/bench_minkloc3d.json`.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from cgisnet.io.cloud import Cloud
from cgisnet.losses.batch_hard_triplet import batch_hard_triplet_loss
from cgisnet.methods.histogram import HistogramDescriptor
from cgisnet.methods.minkloc3d.describer import (
    MinkLoc3DConfig,
    MinkLoc3DDescriber,
    build_minkloc3d,
    fixed_points,
)
from cgisnet.methods.minkloc3d.network import quantise_batch
from timing import best_of


def room_cloud(seed: int, n: int = 4096) -> Cloud:
    """`n` points on the floor, ceiling and walls of a 4 × 3 × 2.5 m box around a camera near its
    middle (x right, y down, z forward), with 1 cm noise."""
    rng = np.random.default_rng(seed)
    u, v = rng.random(n), rng.random(n)
    face = rng.integers(0, 5, n)
    x, y, z = u * 4 - 2, v * 2.5 - 1.3, v * 3 + 0.3
    xyz = np.stack([x, y, z], axis=1)
    xyz[face == 0] = np.stack([x, np.full(n, 1.2), u * 3 + 0.3], axis=1)[face == 0]  # floor
    xyz[face == 1] = np.stack([x, np.full(n, -1.3), v * 3 + 0.3], axis=1)[face == 1]  # ceiling
    xyz[face == 2] = np.stack([np.full(n, -2.0), y, u * 3 + 0.3], axis=1)[face == 2]  # left
    xyz[face == 3] = np.stack([np.full(n, 2.0), y, v * 3 + 0.3], axis=1)[face == 3]  # right
    xyz[face == 4] = np.stack([x, y, np.full(n, 3.3)], axis=1)[face == 4]  # far wall
    xyz += rng.normal(scale=0.01, size=xyz.shape)
    rgb = rng.integers(0, 256, size=(n, 3), dtype=np.uint8)
    return Cloud(xyz.astype(np.float32), rgb, np.zeros(n, np.int32))


def pair_masks(b: int) -> tuple[torch.Tensor, torch.Tensor]:
    pair = torch.arange(b) // 2
    pos = (pair[:, None] == pair[None, :]) & ~torch.eye(b, dtype=torch.bool)
    return pos, pair[:, None] != pair[None, :]


def bench_step(q: float, args, device, out: dict) -> None:
    cfg = MinkLoc3DConfig(quantization_m=q)
    net = build_minkloc3d(cfg, seed=0).to(device)
    clouds = [room_cloud(i) for i in range(8)]
    keys = [f"bench/{i}" for i in range(8)]
    inputs = [fixed_points(cfg, c, k) for c, k in zip(clouds, keys, strict=True)]
    points = torch.from_numpy(np.stack(inputs))
    voxels, _ = quantise_batch(points, q)
    tag = f"q{q:g}"
    out[f"{tag}_voxels_per_cloud"] = len(voxels) / len(clouds)
    net.eval()
    with torch.no_grad():
        out[f"{tag}_stride4_sites_per_cloud"] = len(net.feature_map(points.to(device)).indices) / 8
    describer = MinkLoc3DDescriber(net, batch_size=8)
    out[f"{tag}_describe_s_per_cloud_batch1"] = best_of(
        lambda: describer.describe(clouds[:1], keys[:1]), args.repeats
    )
    out[f"{tag}_describe_s_per_cloud_batch8"] = best_of(
        lambda: describer.describe(clouds, keys), args.repeats
    ) / len(clouds)
    out[f"{tag}_quantise_s_per_cloud"] = best_of(
        lambda: quantise_batch(points, q), args.repeats
    ) / len(clouds)
    step_clouds = [room_cloud(100 + i) for i in range(args.step_clouds)]
    batch = torch.from_numpy(np.stack([fixed_points(cfg, c, f"t/{i}")
                                       for i, c in enumerate(step_clouds)])).to(device)  # fmt: skip
    pos, neg = pair_masks(len(step_clouds))
    optimizer = torch.optim.Adam(net.parameters(), lr=1e-5, weight_decay=1e-3)
    net.train()

    def step() -> None:
        loss = batch_hard_triplet_loss(net(batch), pos, neg).loss
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if device.type == "cuda":
            torch.cuda.synchronize()

    out[f"{tag}_train_step_s"] = best_of(step, max(1, args.repeats - 1))
    out[f"{tag}_train_step_s_per_cloud"] = out[f"{tag}_train_step_s"] / len(step_clouds)
    out["params"] = sum(p.numel() for p in net.parameters())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--step-clouds", type=int, default=32, help="clouds per training step")
    ap.add_argument("--quantizations", default="0.01,0.04")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--out", type=Path, default=Path("/tmp"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    out: dict = {"threads": args.threads, "device": str(device), "torch": torch.__version__,
                 "cpu": platform.processor() or platform.machine(),
                 "step_clouds": args.step_clouds}  # fmt: skip
    clouds = [room_cloud(i) for i in range(8)]
    histogram = HistogramDescriptor()
    out["histogram_s_per_cloud"] = best_of(
        lambda: histogram.describe(clouds, [f"h/{i}" for i in range(8)]), args.repeats
    ) / len(clouds)
    a, b = torch.randn(4096, 128, device=device), torch.randn(128, 1024, device=device)
    out["gemm_4096x128x1024_s"] = best_of(lambda: a @ b, max(args.repeats, 10))
    for q in (float(v) for v in args.quantizations.split(",")):
        bench_step(q, args, device, out)
    out["load_average"] = os.getloadavg()
    for key, value in out.items():
        print(f"{key:36s} {value}")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_minkloc3d.json").write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
