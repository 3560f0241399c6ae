"""Benchmark the KPConv encoder and one KPConv layer on 2 CPU threads.

    .venv/bin/python benchmarks/bench_kpconv.py [--repeats 5]

1. Encoder at the paper preset on one 9,000-point indoor cloud (synthetic room: floor, two walls,
   a table and a box, 2 m sphere, 4 cm grid, 9,000-point cap), neighbour limits 35/42/298/277/86
   (neighbour matrices padded with shadow columns to exactly those widths): forward (eval,
   inference_mode) and forward+backward (train mode, loss = Σ level means + deformable
   regulariser), per level, cold first call and steady state (min / median of the repeats).
2. One KPConv layer: 20,000 points, 40 neighbours, 64→64, forward and forward+backward, against
   the plain autograd formulation of the official code (advanced indexing, (N, H, K, 3) differences).
3. Gathers: `index_select` vs advanced indexing, forward+backward, same run.

Every phase runs in a fresh process so its peak RSS (getrusage) is its own. The machine is shared:
the load average is printed with the numbers.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import resource
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

QUOTED_WIDTHS = (35, 42, 298, 277, 86)


def indoor_cloud(seed: int = 0, n_max: int = 9000) -> np.ndarray:
    """A synthetic room seen from inside: 2 m sphere, 4 cm grid, random cap to `n_max` points."""
    from cgisnet.geometry.grid import grid_subsample

    rng = np.random.default_rng(seed)
    ex, ey, ez = np.eye(3)

    def plane(origin, u, v, lu, lv):
        a = rng.uniform(0, 1, (int(lu * lv * 2500), 2))
        return origin + a[:, :1] * u * lu + a[:, 1:] * v * lv

    parts = [
        plane(np.array([-3.0, -3, 0]), ex, ey, 6, 6),
        plane(np.array([-3.0, 1.5, 0]), ex, ez, 6, 2.6),
        plane(np.array([1.2, -3, 0]), ey, ez, 6, 2.6),
    ]
    for cx, cy, w, d, h in [(-0.5, 0.3, 1.2, 0.7, 0.75), (0.6, -0.8, 0.5, 0.5, 0.45)]:
        o = np.array([cx, cy, 0.0])
        parts += [plane(o + h * ez, ex, ey, w, d), plane(o, ex, ez, w, h)]
        parts += [
            plane(o + d * ey, ex, ez, w, h),
            plane(o, ey, ez, d, h),
            plane(o + w * ex, ey, ez, d, h),
        ]
    pts = np.concatenate(parts)
    pts += rng.normal(0, 0.02, pts.shape)
    pts = pts[np.linalg.norm(pts - [0.2, 0.0, 0.9], axis=1) < 2.0]
    sub = grid_subsample(pts, 0.04)[0]
    if len(sub) > n_max:
        sub = sub[np.sort(rng.choice(len(sub), n_max, replace=False))]
    return (sub - sub.mean(axis=0)).astype(np.float32)


def paper_batch():
    from dataclasses import replace

    from cgisnet.data.batch import collate_clouds
    from cgisnet.models import preset

    cfg = preset("paper", neighbor_limits=QUOTED_WIDTHS)
    xyz = indoor_cloud()
    feats = np.ones((len(xyz), 4), np.float32)
    t0 = time.perf_counter()
    batch = collate_clouds([(xyz, feats)], cfg.pyramid())
    collate_s = time.perf_counter() - t0
    padded = []
    for nb, width in zip(batch.neighbors, QUOTED_WIDTHS, strict=True):
        extra = width - nb.shape[1]
        padded.append(torch.cat([nb, torch.full((len(nb), extra), len(nb))], 1) if extra else nb)
    return cfg, replace(batch, neighbors=tuple(padded)), collate_s


def stats(values):
    return f"min {min(values):.3f} s, median {statistics.median(values):.3f} s"


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def level_of(block) -> int:
    return block.level + int(block.strided)


def phase_encoder(repeats: int) -> None:
    from cgisnet.losses import deformable_regularizer
    from cgisnet.models import KPFCNN

    cfg, batch, collate_s = paper_batch()
    print(
        f"cloud levels {[len(p) for p in batch.points]}, neighbour widths "
        f"{[n.shape[1] for n in batch.neighbors]}, pool widths {[p.shape[1] for p in batch.pools[:4]]}"
    )
    print(f"collate (pyramid + neighbours + pools + upsamples): {collate_s:.3f} s")
    net = KPFCNN(cfg)
    blocks = list(net.encoder.blocks)

    def timed_forward():
        per_level = [0.0] * 5
        x = batch.features
        for block in blocks:
            t = time.perf_counter()
            x = block(x, batch)
            per_level[block.level] += time.perf_counter() - t
        return per_level

    net.eval()
    runs = []
    with torch.inference_mode():
        for _ in range(repeats + 1):
            runs.append(timed_forward())
    totals = [sum(r) for r in runs]
    best = runs[1 + int(np.argmin(totals[1:]))]
    print(f"encoder forward (eval, inference_mode): cold {totals[0]:.3f} s; {stats(totals[1:])}")
    print(
        "  per level (best run): " + ", ".join(f"L{i} {t * 1e3:.0f} ms" for i, t in enumerate(best))
    )

    net.train()
    fwd, bwd, per_level_fwd, per_level_bwd = [], [], [], []
    for _ in range(repeats + 1):
        stamps = {}
        levels_t = [0.0] * 5
        x, taps = batch.features, []
        t0 = time.perf_counter()
        for i, block in enumerate(blocks):
            if block.strided:
                taps.append(x)
            t = time.perf_counter()
            x = block(x, batch)
            levels_t[block.level] += time.perf_counter() - t
            x.register_hook(lambda g, i=i, s=stamps: s.__setitem__(i, time.perf_counter()))
        taps.append(x)
        loss = sum(f.mean() for f in taps) + deformable_regularizer(net)
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        # Block i's backward runs between the gradient reaching its output and its input.
        back = [0.0] * 5
        for i, block in enumerate(blocks):
            end = stamps.get(i - 1, t2) if i > 0 else t2
            back[block.level] += end - stamps[i]
        fwd.append(t1 - t0)
        bwd.append(t2 - t1)
        per_level_fwd.append(levels_t)
        per_level_bwd.append(back)
        net.zero_grad(set_to_none=True)
    total = [f + b for f, b in zip(fwd, bwd, strict=True)]
    k = 1 + int(np.argmin(total[1:]))
    print(
        f"encoder forward+backward (train): cold {total[0]:.3f} s; {stats(total[1:])} "
        f"(best: forward {fwd[k]:.3f} s + backward {bwd[k]:.3f} s)"
    )
    print(
        "  per level fwd/bwd (best run): "
        + ", ".join(
            f"L{i} {a * 1e3:.0f}/{b * 1e3:.0f} ms"
            for i, (a, b) in enumerate(zip(per_level_fwd[k], per_level_bwd[k], strict=True))
        )
    )
    print(f"peak RSS of this phase: {peak_rss_mb():.0f} MB")


def layer_problem():
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(0)
    pts = (rng.uniform(0, 1, (20000, 3)) * [1, 1, 0.05]).astype(np.float32)
    _, idx = cKDTree(pts).query(pts, k=40, distance_upper_bound=0.1)
    assert np.all(idx < len(pts)), "every row must hold 40 real neighbours"
    return torch.from_numpy(pts), torch.from_numpy(idx.astype(np.int64))


def official_style_kpconv(q, s, nb, x, kernel, weights, sigma):
    """The plain autograd formulation of the official code, for comparison."""
    s = torch.cat((s, torch.zeros_like(s[:1]) + 1e6), 0)
    neighbors = s[nb] - q.unsqueeze(1)
    sq = torch.sum((neighbors.unsqueeze(2) - kernel) ** 2, dim=3)
    w = torch.clamp(1 - torch.sqrt(sq) / sigma, min=0.0).transpose(1, 2)
    x = torch.cat((x, torch.zeros_like(x[:1])), 0)
    feats = torch.matmul(w, x[nb])
    return torch.sum(torch.matmul(feats.permute(1, 0, 2), weights), dim=0)


def phase_layer(repeats: int, official: bool) -> None:
    from cgisnet.kpconv.operator import KPConv

    pts, nb = layer_problem()
    torch.manual_seed(0)
    conv = KPConv(64, 64, radius_m=0.1, sigma_m=0.04)
    x = torch.randn(len(pts), 64, requires_grad=True)
    if official:
        fn = lambda: official_style_kpconv(pts, pts, nb, x, conv.kernel_points, conv.weights, 0.04)  # noqa: E731
    else:
        fn = lambda: conv(pts, pts, nb, x)  # noqa: E731
    fb = []
    for _ in range(repeats + 1):
        t = time.perf_counter()
        fn().square().mean().backward()
        fb.append(time.perf_counter() - t)
        x.grad, conv.weights.grad = None, None
    f = []
    with torch.no_grad():
        for _ in range(repeats + 1):
            t = time.perf_counter()
            fn()
            f.append(time.perf_counter() - t)
    name = "official-style autograd" if official else "cgisnet KPConv"
    print(
        f"{name:24s} forward {stats(f[1:])}; forward+backward {stats(fb[1:])}; "
        f"peak RSS {peak_rss_mb():.0f} MB"
    )


def phase_gather(repeats: int) -> None:
    pts, nb = layer_problem()
    x = torch.randn(len(pts) + 1, 64, requires_grad=True)
    ways = {
        "index_select": lambda: x.index_select(0, nb.reshape(-1)).view(*nb.shape, 64),
        "advanced indexing": lambda: x[nb],
    }
    best = {}
    for name, fn in ways.items():
        times = []
        for _ in range(repeats + 1):
            t = time.perf_counter()
            fn().sum().backward()
            times.append(time.perf_counter() - t)
            x.grad = None
        best[name] = min(times[1:])
        print(f"gather (20k×40 rows of 64) fwd+bwd, {name:17s}: {stats(times[1:])}")
    ratio = best["advanced indexing"] / best["index_select"]
    print(f"advanced indexing / index_select: {ratio:.2f}×")


def run_phase(name: str, repeats: int, *args) -> None:
    torch.set_num_threads(2)
    import cgisnet.models  # noqa: F401  (imports count in the baseline, not in the phase)

    print(f"[{name}] RSS after imports {peak_rss_mb():.0f} MB")
    {"encoder": phase_encoder, "layer": phase_layer, "gather": phase_gather}[name](repeats, *args)
    sys.stdout.flush()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed runs after a warm-up run")
    args = parser.parse_args()
    print(f"torch {torch.__version__}, 2 threads, load average {os.getloadavg()}")
    ctx = mp.get_context("spawn")
    for name, extra in (("encoder", ()), ("layer", (False,)), ("layer", (True,)), ("gather", ())):
        proc = ctx.Process(target=run_phase, args=(name, args.repeats, *extra))
        proc.start()
        proc.join()
        if proc.exitcode != 0:
            print(f"phase {name} failed with exit code {proc.exitcode}")
            return 1
    print(f"load average at the end {os.getloadavg()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
