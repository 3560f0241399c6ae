"""Benchmark the CPU thread policy: each step idle and beside one other CPU-bound process.

    .venv/bin/python benchmarks/bench_threads.py --dataset DEMO/scannetpr \\
        --stage1 DEMO/runs/stage1/best.pt [--threads 1 2] [--repeats 2] [--out DIR]

Steps, each run in a fresh process (imports excluded from the time), with torch's intra-op
threads set to each `--threads` value:

- `stage1`: 10 optimiser steps of stage 1 (`small` preset, its DataLoader workers) + validation;
- `stage2`: one stage-2 epoch of 32 tuples on the feature cache (`demo` preset, the epoch's own
  time from metrics.jsonl; the cache is built once beforehand);
- `evaluate`: the val split described uncached by that stage-2 checkpoint (encoder + head) and
  searched (`retrieval.evaluate.evaluate_split`).

Each is timed idle and beside a busy process (a Python loop that keeps one core at 100 %), in
turn, best of `--repeats`; the ratio busy / idle is what the thread policy must keep under 2×
on a 2-core machine. The load average is printed with the numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

BUSY = "while True: pass"
STEPS = ("stage1", "stage2", "evaluate")


def child(step: str, threads: int, dataset: Path, stage1: Path, work: Path) -> float:
    """Run one step in this process; returns its seconds."""
    from cgisnet.methods.cgisnet.presets import PRESETS as PLACE
    from cgisnet.methods.cgisnet.stage1 import train_segmentation
    from cgisnet.methods.cgisnet.stage1_presets import PRESETS as SEGMENTATION
    from cgisnet.methods.cgisnet.stage2 import train_place
    from cgisnet.methods.registry import load_describer
    from cgisnet.retrieval.evaluate import evaluate_split
    from cgisnet.train.loop import LoopConfig
    from cgisnet.train.runtime import torch_threads

    if step == "stage1":
        cfg = SEGMENTATION["small"]
        cfg = replace(cfg, batches=replace(cfg.batches, epoch_steps=10),
                      loop=replace(cfg.loop, epochs=1, num_threads=threads))  # fmt: skip
        start = time.perf_counter()
        train_segmentation(dataset, work / f"stage1_{time.time_ns()}", cfg, "cpu", progress=False)
        return time.perf_counter() - start
    if step == "stage2":
        out = work / f"stage2_{time.time_ns()}"
        cfg = PLACE["demo"]
        cfg = replace(cfg, max_tuples_per_epoch=32, cache=replace(cfg.cache, dir=str(work / "cache")),
                      loop=LoopConfig(epochs=1, num_threads=threads))  # fmt: skip
        train_place(dataset, out, cfg, stage1, "cpu", resume=False, progress=False)
        records = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
        return float(next(r["epoch_s"] for r in records if r.get("epoch") == 1))
    checkpoint = work / "stage2_reference" / "best.pt"
    with torch_threads(threads):
        start = time.perf_counter()
        evaluate_split(dataset, "val", load_describer(str(checkpoint), "cpu"),
                       work / f"eval_{time.time_ns()}.json", progress=False)  # fmt: skip
        return time.perf_counter() - start


def timed(args, step: str, threads: int, busy: bool) -> float:
    cmd = [sys.executable, __file__, "--child", step, "--child-threads", str(threads),
           "--dataset", str(args.dataset), "--stage1", str(args.stage1), "--out", str(args.out)]  # fmt: skip
    hog = subprocess.Popen([sys.executable, "-c", BUSY]) if busy else None
    try:
        if hog is not None:
            time.sleep(0.5)  # let it reach full speed
        done = subprocess.run(cmd, check=True, capture_output=True, text=True)
    finally:
        if hog is not None:
            hog.kill()
            hog.wait()
    return float(done.stdout.strip().splitlines()[-1])


def prepare(args) -> None:
    """The feature cache and a reference stage-2 checkpoint (one epoch), made once."""
    from cgisnet.methods.cgisnet.presets import PRESETS as PLACE
    from cgisnet.methods.cgisnet.stage2 import train_place
    from cgisnet.train.loop import LoopConfig

    cfg = PLACE["demo"]
    cfg = replace(cfg, max_tuples_per_epoch=32, cache=replace(cfg.cache, dir=str(args.out / "cache")),
                  loop=LoopConfig(epochs=1))  # fmt: skip
    train_place(
        args.dataset, args.out / "stage2_reference", cfg, args.stage1, "cpu", progress=False
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, required=True)
    ap.add_argument("--stage1", type=Path, required=True)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--steps", nargs="+", default=list(STEPS), choices=STEPS)
    ap.add_argument("--out", type=Path, default=Path("/tmp/bench_threads"))
    ap.add_argument("--child", choices=STEPS, help=argparse.SUPPRESS)
    ap.add_argument("--child-threads", type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        seconds = child(args.child, args.child_threads, args.dataset, args.stage1, args.out)
        print(f"{seconds:.4f}")
        return
    args.out.mkdir(parents=True, exist_ok=True)
    prepare(args)
    print(f"cores {os.cpu_count()}, load average before {os.getloadavg()[0]:.2f}")
    print("| step | torch threads | idle s | beside a busy process s | busy / idle |")
    print("|---|---:|---:|---:|---:|")
    rows = []
    for step in args.steps:
        for threads in args.threads:
            best = {False: float("inf"), True: float("inf")}
            for _ in range(args.repeats):
                for busy in (False, True):
                    best[busy] = min(best[busy], timed(args, step, threads, busy))
            ratio = best[True] / best[False]
            rows.append({"step": step, "threads": threads, "idle_s": best[False],
                         "busy_s": best[True], "ratio": ratio})  # fmt: skip
            print(f"| {step} | {threads} | {best[False]:.1f} | {best[True]:.1f} | {ratio:.2f}× |",
                  flush=True)  # fmt: skip
    print(f"load average after {os.getloadavg()[0]:.2f}")
    (args.out / "bench_threads.json").write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
