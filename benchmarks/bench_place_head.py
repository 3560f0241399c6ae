"""Benchmark the place head (projections + NetVLAD) forward+backward: old concatenating code vs new.

    .venv/bin/python benchmarks/bench_place_head.py [--threads 1] [--repeats 5] [--sizes paper small]

Stage 2 trains only the head on cached encoder features, so its forward+backward is an epoch's
cost. Both implementations run on the same head (same parameters) and the same random level taps,
alternately, in one process; loss = Σ descriptors, no optimiser. Sizes:

- `paper`: 10 clouds, level point counts ≈ (9000, 2300, 600, 150, 40) per cloud (±20 %, seeded),
  level widths (64, 128, 256, 512, 1024) → width 1024, K = 64, 256-d descriptors.
- `small`: 10 clouds, ≈ 3000 level-0 points and a quarter per level down, the widths of the
  `small` KPConv preset's levels (read from the model), K = 64, 256-d.

Reported: best-of-repeats milliseconds per cloud, the old/new ratio, the largest descriptor and
relative gradient differences, and (in a fresh process per run, `--no-memory` skips it) the peak
RSS growth of one step. The machine is shared: the load average is printed with the numbers.
"""

from __future__ import annotations

import argparse
import logging
import multiprocessing as mp
import os
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from cgisnet.methods.cgisnet.place_head import PlaceHead, PlaceHeadConfig
from cgisnet.models import KPFCNN, preset

log = logging.getLogger("bench_place_head")
NUM_CLOUDS = 10


def old_head_forward(head: PlaceHead, level_features, level_lengths) -> torch.Tensor:
    """The previous implementation, verbatim: one concatenated set per cloud, VLAD loop per cloud."""
    chunks: list[list[torch.Tensor]] = []
    for lvl in head.cfg.levels:
        projected = head.projections[str(lvl)](level_features[lvl])
        chunks.append(list(torch.split(projected, level_lengths[lvl].tolist())))
    per_cloud = [torch.cat(parts) for parts in zip(*chunks, strict=True)]
    lengths = torch.tensor([len(p) for p in per_cloud], device=per_cloud[0].device)
    features = torch.cat(per_cloud)
    net = head.netvlad
    assign = torch.softmax(net.assignment(features), dim=1)
    vlads = []
    for x, a in zip(
        torch.split(features, lengths.tolist()), torch.split(assign, lengths.tolist()), strict=True
    ):
        vlads.append(x.T @ a - net.centres * a.sum(dim=0, keepdim=True))
    v = F.normalize(torch.stack(vlads), p=2, dim=1)
    v = F.normalize(v.reshape(v.shape[0], -1), p=2, dim=1)
    return F.normalize(net.reduction(v), p=2, dim=1)


def new_head_forward(head: PlaceHead, level_features, level_lengths) -> torch.Tensor:
    return head(level_features, level_lengths)


IMPLS = {"old": old_head_forward, "new": new_head_forward}


def small_level_dims() -> tuple[int, ...]:
    """Encoder tap widths of the `small` KPConv preset (the demo's stage-1 encoder)."""
    return tuple(KPFCNN(preset("small")).encoder.level_dims)


def make_case(size: str, small_dims: tuple[int, ...]):
    """(head, level features, level lengths) of a benchmark size, seeded."""
    if size == "paper":
        dims, counts = (64, 128, 256, 512, 1024), (9000, 2300, 600, 150, 40)
    else:
        dims = small_dims
        counts = tuple(max(1, round(3000 / 4**lvl)) for lvl in range(len(dims)))
    torch.manual_seed(0)
    head = PlaceHead(PlaceHeadConfig(levels=tuple(range(len(dims))), level_dims=dims))
    g = torch.Generator().manual_seed(1)
    lengths = [
        torch.randint(max(1, int(0.8 * c)), int(1.2 * c) + 1, (NUM_CLOUDS,), generator=g)
        for c in counts
    ]
    feats = [torch.randn(int(n.sum()), d, generator=g) for n, d in zip(lengths, dims, strict=True)]
    return head, feats, lengths


def step(head: PlaceHead, impl: str, feats, lengths) -> torch.Tensor:
    head.zero_grad(set_to_none=True)
    out = IMPLS[impl](head, feats, lengths)
    out.sum().backward()
    return out.detach()


def time_size(size: str, small_dims: tuple[int, ...], repeats: int) -> dict:
    head, feats, lengths = make_case(size, small_dims)
    outs, grads = {}, {}
    for impl in IMPLS:  # also the warm-up
        outs[impl] = step(head, impl, feats, lengths)
        grads[impl] = {n: p.grad.clone() for n, p in head.named_parameters()}
    grad_err = max(float((grads["new"][n] - g).norm() / g.norm()) for n, g in grads["old"].items())
    best = {impl: float("inf") for impl in IMPLS}
    for _ in range(repeats):
        for impl in IMPLS:  # alternate so both see the same load
            t0 = time.perf_counter()
            step(head, impl, feats, lengths)
            best[impl] = min(best[impl], time.perf_counter() - t0)
    return {
        "size": size,
        "points_per_cloud": [int(n.sum()) // NUM_CLOUDS for n in lengths],
        "level_dims": list(head.cfg.level_dims),
        "ms_per_cloud": {impl: 1e3 * t / NUM_CLOUDS for impl, t in best.items()},
        "ratio": best["old"] / best["new"],
        "max_descriptor_diff": float((outs["new"] - outs["old"]).abs().max()),
        "max_rel_grad_diff": grad_err,
        "loadavg": os.getloadavg(),
    }


def _vm_kib(field: str) -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith(field + ":"))


def _peak_step_rss(size: str, small_dims, impl: str, threads: int, queue) -> None:
    torch.set_num_threads(threads)
    head, feats, lengths = make_case(size, small_dims)
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")  # reset the peak RSS (VmHWM) to the current RSS
    before = _vm_kib("VmRSS")
    step(head, impl, feats, lengths)
    queue.put((_vm_kib("VmHWM") - before) * 1024)


def peak_step_mib(size: str, small_dims, impl: str, threads: int) -> float:
    """Peak RSS growth (MiB) of one step in a fresh process."""
    ctx = mp.get_context("spawn")
    queue = ctx.Queue()
    proc = ctx.Process(target=_peak_step_rss, args=(size, small_dims, impl, threads, queue))
    proc.start()
    grown = queue.get()
    proc.join()
    return grown / 2**20


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    p.add_argument("--repeats", type=int, default=5, help="timed steps per implementation")
    p.add_argument("--sizes", nargs="+", choices=("paper", "small"), default=["paper", "small"])
    p.add_argument("--no-memory", action="store_true", help="skip the peak-RSS processes")
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(args.threads)
    log.info("torch %s, %d thread(s), best of %d", torch.__version__, args.threads, args.repeats)
    small_dims = small_level_dims()
    for size in args.sizes:
        r = time_size(size, small_dims, args.repeats)
        ms = r["ms_per_cloud"]
        log.info(
            "%-5s dims %s, points/cloud %s: old %.1f ms/cloud, new %.1f ms/cloud, ratio %.2fx "
            "| max |Δdesc| %.1e, max rel Δgrad %.1e | load average %.2f %.2f %.2f",
            size,
            r["level_dims"],
            r["points_per_cloud"],
            ms["old"],
            ms["new"],
            r["ratio"],
            r["max_descriptor_diff"],
            r["max_rel_grad_diff"],
            *r["loadavg"],
        )
        if not args.no_memory:
            mib = {impl: peak_step_mib(size, small_dims, impl, args.threads) for impl in IMPLS}
            log.info(
                "%-5s peak RSS growth of one step: old %.0f MiB, new %.0f MiB",
                size,
                mib["old"],
                mib["new"],
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
