"""Benchmark of the place database: exact (`Flat`) against IVF-PQ search at a million places.

10^6 random 256-d unit descriptors (the models' descriptor size) in one `PlaceDatabase` per
factory. Printed, per factory: build time, search time per query (one batch of all queries, and
one query at a time as a robot would ask), the speed ratio to Flat, and IVF-PQ's agreement with
exact search (Recall@1 agreement = its top-1 is the exact top-1; and whether the exact top-1 is in
its top 10). Two query sets:

- "revisit": noisy copies of random database entries (a place seen again; the exact top-1 is
  the original entry, so agreement measures what the approximation loses);
- "random": fresh random unit vectors (no true neighbour: the hardest case for any index, as all
  distances are nearly equal in 256-d).

IVF-PQ is trained on a random subset. Needs ~3 GB of memory.

    .venv/bin/python benchmarks/bench_retrieval.py [--n 1000000] [--factory IVF1024,PQ32]
        [--train 50000] [--queries 300] [--nprobe 1,8,32,64] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import faiss
import numpy as np

from cgisnet.retrieval.database import PlaceDatabase


def unit_rows(rng: np.random.Generator, n: int, dim: int, chunk: int = 100_000) -> np.ndarray:
    """n random unit vectors, generated in chunks so float64 temporaries stay small."""
    x = np.empty((n, dim), np.float32)
    for start in range(0, n, chunk):
        block = rng.standard_normal((min(chunk, n - start), dim), dtype=np.float32)
        x[start : start + len(block)] = block / np.linalg.norm(block, axis=1, keepdims=True)
    return x


def time_search(db: PlaceDatabase, xq: np.ndarray, k: int, single: int) -> dict:
    """Batched and one-at-a-time search time per query (s) and the batched results."""
    start = time.perf_counter()
    d, i = db.search(xq, k)
    batched = (time.perf_counter() - start) / len(xq)
    start = time.perf_counter()
    for q in range(single):
        db.search(xq[q : q + 1], k)
    one = (time.perf_counter() - start) / max(single, 1)
    return {"batched_s_per_query": batched, "single_s_per_query": one, "D": d, "I": i}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=1_000_000, help="database descriptors")
    ap.add_argument("--dim", type=int, default=256)
    ap.add_argument("--factory", default="IVF1024,PQ32", help="approximate index to compare")
    ap.add_argument("--train", type=int, default=50_000, help="training subset size")
    ap.add_argument("--queries", type=int, default=300)
    ap.add_argument("--single", type=int, default=50, help="queries also timed one at a time")
    ap.add_argument("--nprobe", default="1,8,32,64", help="IVF lists visited, comma-separated")
    ap.add_argument("--noise", type=float, default=0.5, help="norm of a revisit's perturbation")
    ap.add_argument("--k", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the figures to this JSON file")
    args = ap.parse_args()

    rng = np.random.default_rng(args.seed)
    print(
        f"# {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"faiss {faiss.__version__} with {faiss.omp_get_max_threads()} threads"
    )
    t0 = time.perf_counter()
    xb = unit_rows(rng, args.n, args.dim)
    origin = rng.choice(args.n, args.queries, replace=False)
    noise = rng.standard_normal((args.queries, args.dim), dtype=np.float32)
    revisit = xb[origin] + args.noise * noise / np.linalg.norm(noise, axis=1, keepdims=True)
    queries = {
        "revisit": revisit / np.linalg.norm(revisit, axis=1, keepdims=True),
        "random": unit_rows(rng, args.queries, args.dim),
    }
    print(f"generated {args.n:,} x {args.dim} descriptors in {time.perf_counter() - t0:.1f} s")

    report: dict = {"n": args.n, "dim": args.dim, "queries": args.queries, "factory": args.factory}
    start = time.perf_counter()
    flat = PlaceDatabase.build(xb, factory="Flat")
    report["flat_build_s"] = time.perf_counter() - start
    exact = {name: time_search(flat, xq, args.k, args.single) for name, xq in queries.items()}
    assert (exact["revisit"]["I"][:, 0] == origin).mean() > 0.99, "revisits must find their origin"
    del flat

    approx = PlaceDatabase(args.dim, args.factory)
    start = time.perf_counter()
    approx.train_if_needed(xb[rng.choice(args.n, min(args.train, args.n), replace=False)])
    report["approx_train_s"] = time.perf_counter() - start
    start = time.perf_counter()
    approx.add(xb)
    report["approx_add_s"] = time.perf_counter() - start

    print(
        f"Flat: built in {report['flat_build_s']:.1f} s; {args.factory}: trained on "
        f"{min(args.train, args.n):,} in {report['approx_train_s']:.1f} s, added in "
        f"{report['approx_add_s']:.1f} s"
    )
    header = (
        f"{'queries':8} {'index':22} {'batch s/q':>10} {'single s/q':>11} "
        f"{'ratio batch':>11} {'ratio single':>12} {'R@1 agree':>10} {'top1 in top10':>14}"
    )
    print(header)
    rows = []
    for name, xq in queries.items():
        e = exact[name]
        print(
            f"{name:8} {'Flat (exact)':22} {e['batched_s_per_query']:10.2e} "
            f"{e['single_s_per_query']:11.2e} {'1.0':>11} {'1.0':>12} {'1.000':>10} {'1.000':>14}"
        )
        for nprobe in [int(v) for v in args.nprobe.split(",")]:
            approx.set_search_parameters(f"nprobe={nprobe}")
            a = time_search(approx, xq, args.k, args.single)
            agree = float((a["I"][:, 0] == e["I"][:, 0]).mean())
            in_top = float((a["I"] == e["I"][:, :1]).any(axis=1).mean())
            ratio = e["batched_s_per_query"] / a["batched_s_per_query"]
            ratio_single = e["single_s_per_query"] / a["single_s_per_query"]
            label = f"{args.factory} np={nprobe}"
            print(
                f"{name:8} {label:22} {a['batched_s_per_query']:10.2e} "
                f"{a['single_s_per_query']:11.2e} {ratio:10.1f}x {ratio_single:11.1f}x "
                f"{agree:10.3f} {in_top:14.3f}"
            )
            rows.append({
                "queries": name, "nprobe": nprobe,
                "flat_batched_s_per_query": e["batched_s_per_query"],
                "flat_single_s_per_query": e["single_s_per_query"],
                "approx_batched_s_per_query": a["batched_s_per_query"],
                "approx_single_s_per_query": a["single_s_per_query"],
                "speed_ratio_batched": ratio, "speed_ratio_single": ratio_single,
                "recall_at_1_agreement": agree, "exact_top1_in_approx_top10": in_top,
            })  # fmt: skip
    report["rows"] = rows
    report["total_s"] = time.perf_counter() - t0
    print(f"total {report['total_s']:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f, indent=1, sort_keys=True)


if __name__ == "__main__":
    main()
