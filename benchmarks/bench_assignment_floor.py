"""Benchmark NetVLAD with a sharp assignment: subnormal soft assignments vs `ASSIGNMENT_FLOOR`.

    .venv/bin/python benchmarks/bench_assignment_floor.py [--threads 1] [--repeats 5]

A k-means-initialised (or trained) NetVLAD assigns most points almost entirely to one cluster;
the other 63 softmax weights underflow to subnormal floats, which x86 CPUs process far slower.
`models.netvlad` zeroes weights below `ASSIGNMENT_FLOOR`. This times one forward + backward of
NetVLAD (demo-like sizes: 10 clouds × 2,000 points, D = 256, K = 64) with the floor (as shipped)
and without it (floor 0), alternately in one process, and prints the ratio and the largest
descriptor difference between the two.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from cgisnet.models import netvlad


def step(net: netvlad.NetVLAD, x: torch.Tensor, counts: list[int]) -> tuple[float, torch.Tensor]:
    net.zero_grad(set_to_none=True)
    start = time.perf_counter()
    desc = net.descriptor_from_sums(*net.level_sums(x, counts))
    desc.sum().backward()
    return time.perf_counter() - start, desc.detach()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    net = netvlad.NetVLAD(256, 64, 256)
    x = torch.randn(20000, 256) * 3 + torch.randn(256)
    alpha = net.init_from_features(x[::4])
    counts = [2000] * 10
    shipped = netvlad.ASSIGNMENT_FLOOR
    times: dict[float, list[float]] = {shipped: [], 0.0: []}
    descs: dict[float, torch.Tensor] = {}
    for _ in range(args.repeats):
        for floor in times:
            netvlad.ASSIGNMENT_FLOOR = floor
            t, descs[floor] = step(net, x, counts)
            times[floor].append(t)
    netvlad.ASSIGNMENT_FLOOR = shipped
    a = torch.softmax(x[:2000] @ net.assignment.weight.T + net.assignment.bias, dim=1)
    subnormal = float(((a > 0) & (a < torch.finfo(torch.float32).tiny)).float().mean())
    best = {f: min(v) for f, v in times.items()}
    print(
        f"k-means init alpha {alpha:.3g}; subnormal assignments without the floor: {subnormal:.1%}"
    )
    print(
        f"threads {args.threads}: floor {shipped:g} {best[shipped] * 1e3:.0f} ms, "
        f"floor 0 {best[0.0] * 1e3:.0f} ms per step (best of {args.repeats}); "
        f"ratio {best[0.0] / best[shipped]:.2f}x; "
        f"max descriptor difference {float((descs[shipped] - descs[0.0]).abs().max()):.1e}"
    )


if __name__ == "__main__":
    main()
