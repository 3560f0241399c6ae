"""A small evaluated split with real cloud PLYs on disk, for the report tests."""

from __future__ import annotations

import numpy as np
import pytest

from cgisnet.io.artifacts import GroundTruth
from cgisnet.io.cloud import write_cloud_ply
from cgisnet.io.manifest import Keyframe
from cgisnet.retrieval.evaluate import ProtocolConfig, evaluate_descriptors
from cgisnet.retrieval.results import write_results
from cgisnet.scannetpr.ground_truth import ground_truth_document
from cgisnet.scannetpr.tuples import ScanKeyframes


def make_split(root, seed=0, n=48, scans=3):
    """Keyframes of `scans` scans walking around, each with a coloured cloud PLY under root."""
    rng = np.random.default_rng(seed)
    per = n // scans
    keyframes = []
    for s in range(scans):
        walk = np.cumsum(rng.normal(0, 1.0, (per, 3)), axis=0)
        for k in range(per):
            scan = f"scene{s:04d}_00"
            rel = f"clouds/{scan}/{15 * k:06d}.ply"
            xyz = rng.normal(0, 0.5, (300, 3)).astype(np.float32)
            rgb = np.clip(rng.normal(60 + 60 * s, 30, (300, 3)), 0, 255).astype(np.uint8)
            write_cloud_ply(root / rel, xyz, rgb, np.zeros(300, np.int32), np.array([0, 0, 2.0]))
            keyframes.append(
                Keyframe(
                    id=f"{scan}/{15 * k}", split="test", scene=f"scene{s:04d}", scan=scan,
                    frame=15 * k, index=k, cloud=rel, centroid_world=walk[k],
                    camera_centre=walk[k], pose=np.eye(4), num_points=300, recipe="official",
                )
            )  # fmt: skip
    place = np.array([k.centroid_world for k in keyframes])
    x = np.concatenate([place, rng.normal(0, 1.5, (len(keyframes), 13))], axis=1)
    return keyframes, (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


def builder_truth(keyframes) -> GroundTruth:
    """The ground truth the builder writes for these keyframes (greedy 3 m database, < 3 m)."""
    scans = {}
    for kf in keyframes:
        scans.setdefault(kf.scan, []).append(kf)
    members = [
        ScanKeyframes(scan, kfs[0].scene, [k.frame for k in kfs],
                      np.array([k.centroid_world for k in kfs]))
        for scan, kfs in scans.items()
    ]  # fmt: skip
    return GroundTruth.from_doc(ground_truth_document("test", members, 3.0, 3.0))


@pytest.fixture
def evaluated(tmp_path):
    """(paths of two results.json files, data root): a 'cgisnet' run and a 'no_colour' run."""
    root = tmp_path / "data"
    keyframes, x = make_split(root)
    paths = []
    for method, noise in (("cgisnet", 0.0), ("cgisnet_no_colour", 0.6)):
        xr = x + noise * np.random.default_rng(1).normal(size=x.shape).astype(np.float32)
        r = evaluate_descriptors(
            xr / np.linalg.norm(xr, axis=1, keepdims=True),
            keyframes,
            builder_truth(keyframes),
            method=method,
            dataset={"root": str(root), "split": "test", "name": "tiny"},
            cfg=ProtocolConfig(store_k=5),
        )
        paths.append(write_results(tmp_path / f"{method}.json", r))
    return paths, root
