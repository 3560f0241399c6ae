"""Benchmark stage 2 with and without the encoder feature cache, on the same data in one run.

    .venv/bin/python benchmarks/bench_place_cache.py --dataset /tmp/s2demo/scannetpr \\
        --stage1 RUN1/best.pt [--preset demo] [--paper-tuples 6] [--threads 1] [--out DIR]

1. The chosen preset with the given stage-1 checkpoint: build the cache of every train + val
   keyframe (timed, disk size per keyframe), then one training epoch from the same untrained head
   with the cache and without it (same tuples, same optimiser settings), their mean losses, and
   the largest descriptor difference between the cached and the uncached path after training.
   Also the cost per cloud of each part of an uncached step (input + pyramid, encoder forward,
   head forward + backward): a cached step pays only the last, which bounds the speed-up.
2. With `--paper-tuples N`: the paper-width encoder (untrained, neighbour limits 35/42/298/277/86,
   9,000-point cap, K = 64, width 1024) on the first N tuples of an epoch, both ways; the cache is
   built for those tuples' keyframes only. The heavy encoder is where the cache pays most.

The machine is shared: the load average is printed with the numbers. Results go to
`--out/bench_place_cache.json` as well as the log.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from cgisnet.io.cloud import read_cloud_ply
from cgisnet.methods.cgisnet.cached_taps import FeatureCache
from cgisnet.methods.cgisnet.describer import PlaceDescriber
from cgisnet.methods.cgisnet.feature_cache import build_feature_cache
from cgisnet.methods.cgisnet.place_data import CachedHead
from cgisnet.methods.cgisnet.presets import PRESETS, CacheConfig
from cgisnet.methods.cgisnet.stage2 import PlaceTask
from cgisnet.models import KPFCNN, preset
from cgisnet.models.checkpoint import config_dict, save_checkpoint
from cgisnet.models.device import resolve_device
from cgisnet.retrieval.describe import describe_keyframes
from cgisnet.train.loop import LoopConfig
from cgisnet.train.runtime import Distributed
from cgisnet.train.tuple_data import open_place_data, step_keys

log = logging.getLogger("bench_place_cache")
PAPER_LIMITS = (35, 42, 298, 277, 86)


def one_epoch_both_ways(
    cfg, stage1, dataset, work: Path, keys: list[str] | None, device: torch.device
) -> dict:
    """Cache build + one epoch cached + one epoch uncached, from the same untrained head."""
    task = PlaceTask(Path(dataset), work, replace(cfg, cache=replace(cfg.cache, enabled=False)),
                     stage1, progress=False)  # fmt: skip
    task.setup(device, Distributed(), None)
    data, net, pipeline = task.data, task.net, task.pipeline
    keys = data.cache_keys if keys is None else keys
    items = [(k, data.paths[k], None) for k in keys]
    start = time.perf_counter()
    folder = build_feature_cache(
        work / "cache", net, pipeline, items, cfg.head.levels, data.manifest.dataset_id,
        cfg.cache.dtype, cfg.cache.chunk_keyframes, cfg.batch_clouds, cfg.loop.num_workers,
        progress=False,
    )  # fmt: skip
    cache_s = time.perf_counter() - start
    cache = FeatureCache(folder, net.kpconv_cfg.num_levels)
    untrained = {k: v.clone() for k, v in net.head.state_dict().items()}
    out = {"preset": cfg.name, "keyframes_cached": len(cache), "cache_build_s": cache_s}
    out["cache_mb_per_keyframe"] = cache.disk_bytes() / len(cache) / 2**20
    out["cache_dtype"] = cfg.cache.dtype
    opt = cfg.optimiser
    for mode, source in (("cached", cache), ("uncached", None)):
        net.head.load_state_dict(untrained)
        task.optimizer = torch.optim.Adam(
            net.head.parameters(), lr=opt.lr, weight_decay=opt.weight_decay
        )
        task.cache = source
        t0 = time.perf_counter()
        stats = task.train_epoch(1)
        _sync(device)
        stats["epoch_s"] = time.perf_counter() - t0
        out[mode] = stats
        log.info("%s %s: %s", cfg.name, mode, json.dumps(stats))
    out["speedup"] = out["uncached"]["epoch_s"] / out["cached"]["epoch_s"]
    out["per_cloud_s"] = cost_per_cloud(net, pipeline, data, keys[:16], device)
    probe = set(keys[: min(len(keys), 48)])
    keyframes = [kf for kf in data.manifest.keyframes if kf.id in probe]
    x_cached, _ = describe_keyframes(
        CachedHead(net, cache, cfg.name), data.manifest, keyframes, 8, progress=False
    )
    uncached = PlaceDescriber(net, pipeline, cfg.name, cfg.batch_clouds)
    x_plain, _ = describe_keyframes(uncached, data.manifest, keyframes, 8, progress=False)
    out["max_abs_descriptor_diff_after_training"] = float(np.abs(x_cached - x_plain).max())
    out["loss_diff"] = abs(out["cached"]["loss"] - out["uncached"]["loss"])
    return out


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def cost_per_cloud(net, pipeline, data, keys: list[str], device: torch.device) -> dict[str, float]:
    """Seconds per cloud of each part of an uncached step: reading + preparing + pyramid,
    encoder forward, head forward + backward (the only part a cached step pays)."""
    start = time.perf_counter()
    describer = PlaceDescriber(net, pipeline, "probe")
    batch = describer.batch([read_cloud_ply(data.paths[k]) for k in keys], keys).to(device)
    _sync(device)
    prepared = time.perf_counter()
    with torch.no_grad():
        taps = net.encode(batch)
    _sync(device)
    encoded = time.perf_counter()
    net.head(taps, batch.lengths).sum().backward()
    net.head.zero_grad(set_to_none=True)
    _sync(device)
    done = time.perf_counter()
    n = len(keys)
    return {
        "input_and_pyramid": (prepared - start) / n,
        "encoder_forward": (encoded - prepared) / n,
        "head_forward_backward": (done - encoded) / n,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--dataset", required=True)
    p.add_argument("--stage1", required=True, help="stage-1 checkpoint for --preset")
    p.add_argument("--preset", default="demo")
    p.add_argument("--paper-tuples", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch intra-op threads (default 1)")
    p.add_argument("--out", type=Path, default=Path("bench_place_cache"))
    p.add_argument("--device", default="cpu", help="cpu or cuda[:i] (default cpu)")
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    args.out.mkdir(parents=True, exist_ok=True)
    results = {
        "threads": args.threads,
        "device": str(device),
        "load_average_start": os.getloadavg(),
    }
    results["demo"] = one_epoch_both_ways(
        PRESETS[args.preset], args.stage1, args.dataset, args.out / args.preset, None, device
    )
    if args.paper_tuples:
        kcfg = preset("paper", neighbor_limits=PAPER_LIMITS)
        ckpt = save_checkpoint(
            args.out / "paper_untrained_stage1.pt",
            {"model": KPFCNN(kcfg).state_dict(), "kpconv_config": config_dict(kcfg)},
        )
        cfg = replace(
            PRESETS["default"], max_tuples_per_epoch=args.paper_tuples, batch_clouds=4,
            cache=CacheConfig(), loop=LoopConfig(epochs=1),
        )  # fmt: skip
        data = open_place_data(args.dataset, cfg)
        tuples = data.sampler.epoch_tuples(1, args.paper_tuples)
        needed = list(dict.fromkeys(k for t in tuples for k in step_keys(data.sampler, [t])))
        results["paper"] = one_epoch_both_ways(
            cfg, ckpt, args.dataset, args.out / "paper", needed, device
        )
    results["load_average_end"] = os.getloadavg()
    (args.out / "bench_place_cache.json").write_text(json.dumps(results, indent=2))
    for name in ("demo", "paper"):
        if name in results:
            r = results[name]
            log.info(
                "%s: epoch %.1f s uncached vs %.1f s cached = %.1fx; cache %.3f MB/keyframe "
                "(%s), built in %.1f s; max |Δ descriptor| %.2e, |Δ loss| %.2e",
                r["preset"], r["uncached"]["epoch_s"], r["cached"]["epoch_s"], r["speedup"],
                r["cache_mb_per_keyframe"], r["cache_dtype"], r["cache_build_s"],
                r["max_abs_descriptor_diff_after_training"], r["loss_diff"],
            )  # fmt: skip
            log.info("%s: seconds per cloud %s", r["preset"], json.dumps(r["per_cloud_s"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
