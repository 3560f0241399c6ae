"""A small evaluated split with real cloud PLYs on disk, for the report tests."""

from __future__ import annotations

import numpy as np
import pytest

from cgisnet.build.ply import write_cloud_ply
from cgisnet.retrieval.evaluate import ProtocolConfig, evaluate_descriptors
from cgisnet.retrieval.results import write_results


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
                {
                    "id": f"{scan}/{15 * k}",
                    "scan": scan,
                    "scene": f"scene{s:04d}",
                    "centroid_world": walk[k].tolist(),
                    "cloud": rel,
                }
            )
    place = np.array([k["centroid_world"] for k in keyframes])
    x = np.concatenate([place, rng.normal(0, 1.5, (len(keyframes), 13))], axis=1)
    return keyframes, (x / np.linalg.norm(x, axis=1, keepdims=True)).astype(np.float32)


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
            method=method,
            dataset={"root": str(root), "split": "test", "name": "tiny"},
            cfg=ProtocolConfig(store_k=5),
        )
        paths.append(write_results(tmp_path / f"{method}.json", r))
    return paths, root
