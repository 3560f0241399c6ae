"""Benchmark Indoor DH3D on the CPU: the descriptor of one cloud, and one training step.

    .venv/bin/python benchmarks/bench_dh3d.py [--threads 1] [--repeats 1] [--points 8192]

Inputs are synthetic room-like clouds (floor + two walls inside a 2 m sphere, ~1.25× `--points`
points, so the input rule cuts them), with random colours. Measured, best of `--repeats`:

- `describe`: `IndoorDH3DDescriber.describe` of one cloud (input rule + graph + network, eval),
  and its parts: the input rule (`dh3d_points`), the graph (kNN, FPS, 3-NN) and the network;
- `graph (reference)`: the same graph by the brute-force torch path (cdist + topk kNN, torch FPS
  loop) that runs off the CPU — the reference the CPU path (k-d tree, numpy FPS) is timed against;
- `train step`: one step of the `paper` preset — 1 query × (2 pos + 4 neg + 1 other) = 8 clouds,
  forward (train mode) + lazy quadruplet loss + backward + Adam — and the peak RSS after it;
- `matmul reference`: GFLOP/s of a 2048² float32 matmul in the same process, to compare machines.

The machine may be shared: the load average is printed with the numbers.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from cgisnet.io.cloud import Cloud
from cgisnet.losses.quadruplet_squared import lazy_quadruplet_squared_loss
from cgisnet.methods.dh3d.describer import IndoorDH3DDescriber, dh3d_points
from cgisnet.methods.dh3d.layers import _fps_torch, gather, knn_brute_force, nearest_to_centroid
from cgisnet.methods.dh3d.network import IndoorDH3DConfig, build_indoor_dh3d
from timing import best_of


def room_cloud(n: int, seed: int) -> Cloud:
    """~n points on a floor and two walls within 2 m of a point 1.2 m in front of the camera."""
    rng = np.random.default_rng(seed)
    parts = []
    for axis, offset in ((1, 1.0), (2, 2.0), (0, -1.5)):
        p = rng.uniform(-2.5, 2.5, (n, 3))
        p[:, axis] = offset + rng.normal(0, 0.005, n)
        parts.append(p)
    xyz = np.concatenate(parts)
    xyz = xyz[np.linalg.norm(xyz - [0, 0, 1.2], axis=1) < 2.0]
    xyz = xyz[rng.permutation(len(xyz))[:n]]
    xyz = (xyz - xyz.mean(axis=0)).astype(np.float32)
    rgb = rng.integers(0, 256, (len(xyz), 3)).astype(np.uint8)
    return Cloud(xyz, rgb, np.zeros(len(xyz), np.int32))


def reference_graph(xyz: torch.Tensor, cfg: IndoorDH3DConfig) -> None:
    """The graph as the torch path builds it off the CPU (brute-force kNN, torch FPS)."""
    knn_brute_force(xyz, xyz, cfg.neighbours)
    index = _fps_torch(xyz, cfg.stage2_points, nearest_to_centroid(xyz))
    sub = gather(xyz, index)
    knn_brute_force(sub, sub, cfg.neighbours)
    knn_brute_force(xyz, sub, 3)


def matmul_gflops() -> float:
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    a @ b
    seconds = best_of(lambda: a @ b, 3, warm_up=False)
    return 2 * 2048**3 / seconds / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--points", type=int, default=8192)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    samples = max(args.points // 8, 8)
    cfg = replace(IndoorDH3DConfig(), num_points=args.points, stage2_points=samples,
                  global_points=samples)  # fmt: skip
    net = build_indoor_dh3d(cfg, seed=0)
    describer = IndoorDH3DDescriber(net, batch_size=1)
    clouds = [room_cloud(int(args.points * 1.25), seed) for seed in range(8)]
    keys = [f"bench/{i}" for i in range(8)]
    print(f"Indoor DH3D, {args.points} points (FPS {samples}), {args.threads} thread(s), "
          f"best of {args.repeats}; load average {os.getloadavg()[0]:.2f}; torch "
          f"{torch.__version__}")  # fmt: skip
    print(f"matmul reference: {matmul_gflops():.1f} GFLOP/s (2048² float32)")
    describer.describe(clouds[:1], keys[:1])  # warm-up
    t_describe = best_of(
        lambda: describer.describe(clouds[:1], keys[:1]), args.repeats, warm_up=False
    )
    points = torch.from_numpy(dh3d_points(clouds[0], keys[0], cfg))[None]
    t_input = best_of(lambda: dh3d_points(clouds[0], keys[0], cfg), args.repeats, warm_up=False)
    t_graph = best_of(lambda: net.graph(points), args.repeats, warm_up=False)
    t_reference = best_of(
        lambda: reference_graph(points[..., :3].contiguous(), cfg), args.repeats, warm_up=False
    )
    net.eval()
    with torch.no_grad():
        t_net = best_of(lambda: net(points), args.repeats, warm_up=False)
    print(f"describe: {t_describe * 1e3:.0f} ms per cloud (input rule {t_input * 1e3:.0f} ms, "
          f"graph {t_graph * 1e3:.0f} ms, graph + network {t_net * 1e3:.0f} ms)")  # fmt: skip
    print(f"graph (reference, brute-force torch): {t_reference * 1e3:.0f} ms "
          f"({t_reference / t_graph:.1f}x the CPU path)")  # fmt: skip
    batch = torch.from_numpy(
        np.stack([dh3d_points(c, k, cfg) for c, k in zip(clouds, keys, strict=True)])
    )
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-4, weight_decay=1e-5)

    def step() -> None:
        net.train()
        d = net(batch)[None]
        loss = lazy_quadruplet_squared_loss(d[:, 0], d[:, 1:3], d[:, 3:7], d[:, 7], 0.5, 0.2,
                                            "best").mean()  # fmt: skip
        optimiser.zero_grad(set_to_none=True)
        loss.backward()
        optimiser.step()

    t_step = best_of(step, args.repeats, warm_up=False)
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    print(f"train step (8 clouds: 1 + 2 + 4 + 1, fwd + bwd + Adam): {t_step:.1f} s "
          f"({t_step / 8 * 1e3:.0f} ms per cloud); peak RSS {rss:.2f} GiB")  # fmt: skip


if __name__ == "__main__":
    main()
