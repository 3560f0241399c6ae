"""Benchmark a whole query, cloud in, pose out: describe, search, register the top K, pose.

    .venv/bin/python benchmarks/bench_rerank.py --dataset DEMO/scannetpr \
        --method DEMO/runs/cgisnet/best.pt [--split test] [--queries 20] [-k 10]

The database side is precomputed as `cgisnet extract --database` stores it (descriptors in the
faiss index, every entry's keypoints, normals, FPFH and network features in registration.npz);
a query pays: reading nothing (its cloud is in memory), describing it (one encoder pass, the
per-point features from the same pass for the network verifier), preparing its keypoints, the
search, K registrations and the pose. The reference in the same run is the descriptor alone of
the same cloud, so the figures to quote are the ratios; the descriptor at the paper's widths
(an untrained paper-preset CGiS-Net on a 9,000-point cloud: timing does not depend on weights)
is measured beside it. One torch thread (cgisnet's default; `--threads N`); the load average
is printed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))


def _median(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def paper_describer():
    """An untrained CGiS-Net at the paper's widths (default presets) behind the describer."""
    from cgisnet.data.inputs import InputConfig, InputPipeline
    from cgisnet.methods.cgisnet.describer import PlaceDescriber
    from cgisnet.methods.cgisnet.network import CGiSNet, make_encoder, make_head
    from cgisnet.methods.cgisnet.place_head import PlaceHeadConfig
    from cgisnet.models.config import KPConvConfig

    kp = KPConvConfig()
    enc = make_encoder(kp)
    head = make_head(PlaceHeadConfig(level_dims=tuple(enc.level_dims)), 0)
    net = CGiSNet(enc, head).eval()
    pipe = InputPipeline(InputConfig(), kp.first_subsampling_dl_m, 0.04)
    return PlaceDescriber(net, pipe, "CGiS-Net (paper widths, untrained)")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--dataset", type=Path, required=True)
    parser.add_argument("--method", required=True)
    parser.add_argument("--split", default="test")
    parser.add_argument("--queries", type=int, default=20)
    parser.add_argument("-k", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument(
        "--threads", type=int, default=1, help="torch threads (cgisnet's default 1)"
    )
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    from cgisnet.io.manifest import Manifest
    from cgisnet.methods.registry import load_describer
    from cgisnet.query.database_clouds import compute_entry_clouds
    from cgisnet.query.locate import Locator
    from cgisnet.query.recognizer import PlaceRecognizer
    from cgisnet.registration.cloud import prepare_clouds
    from cgisnet.registration.config import RegistrationConfig, RerankConfig
    from cgisnet.retrieval.database import PlaceDatabase
    from cgisnet.retrieval.describe import describe_keyframes, read_clouds
    from cgisnet.retrieval.extract import database_records

    manifest = Manifest.read(args.dataset)
    kfs = manifest.require_split(args.split)
    truth = manifest.ground_truth(args.split)
    in_db = set(truth.database)
    db_kfs = [kf for kf in kfs if kf.id in in_db]
    queries = [kf for kf in kfs if kf.id not in in_db][: args.queries]
    describer = load_describer(args.method, "cpu")
    x, _ = describe_keyframes(describer, manifest, db_kfs, 16, False)
    database = PlaceDatabase.build(x, database_records(manifest, db_kfs, describer.name))
    clouds = read_clouds(manifest, queries)
    print(
        f"load average {os.getloadavg()[0]:.2f}; {len(database)} database entries, "
        f"{len(clouds)} queries, K = {args.k}, torch threads {torch.get_num_threads()}"
    )

    def per_query(fn) -> float:
        return _median(lambda: [fn(c) for c in clouds], args.repeats) / len(clouds)

    rows = [("descriptor alone (reference)", per_query(lambda c: describer.describe([c])))]
    for name, reg in (
        ("fpfh + ransac", RegistrationConfig()),
        ("network + spectral", RegistrationConfig(features="network", estimator="spectral")),
    ):
        if reg.features == "network" and not hasattr(describer, "describe_points"):
            continue
        cfg = RerankConfig(k=args.k, registration=reg)
        locator = Locator.__new__(Locator)  # the database side precomputed, as stored
        locator.recognizer, locator.cfg, locator.threshold = (
            PlaceRecognizer(describer, database),
            cfg,
            0.0,
        )
        locator.entries, locator.source = compute_entry_clouds(database, reg, describer), "bench"
        rows.append(
            (f"query keypoints ({name})", per_query(lambda c, r=reg: prepare_clouds([c], r)))
        )
        rows.append(
            (
                f"whole query, K = {args.k} ({name})",
                per_query(lambda c, lo=locator: lo.locate([c], args.k)),
            )
        )
    paper = paper_describer()
    big = max(clouds, key=lambda c: len(c.xyz))
    rows.append(
        (
            f"descriptor alone, paper widths ({len(big.xyz)}-point cloud)",
            _median(lambda: paper.describe([big]), args.repeats),
        )
    )
    ref = rows[0][1]
    print("| What | s per query | ÷ descriptor alone |\n|---|---:|---:|")
    for name, s in rows:
        print(f"| {name} | {s:.3f} | {s / ref:.2f} |")


if __name__ == "__main__":
    main()
