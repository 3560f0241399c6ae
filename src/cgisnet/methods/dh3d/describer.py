"""Indoor DH3D's input rule and describer.

`dh3d_points` brings any `Cloud` to `num_points` by DH3D's rule; `IndoorDH3DDescriber` is the
describer, reading what the config's `reads` says (the keyframe clouds or the builder's
8,192-point clouds, which the rule takes whole at 8,192 points).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cgisnet.data.inputs import canonicalise, content_key, draw_rng, keyed_rng, sample_of
from cgisnet.io.cloud import Cloud
from cgisnet.methods.dh3d.network import DH3D_NAME, IndoorDH3DConfig
from cgisnet.methods.point.describer import PointDescriber


def dh3d_points(
    cloud: Cloud, key: str | None, cfg: IndoorDH3DConfig, draw: int | None = None
) -> np.ndarray:
    """A cloud of any size → (num_points, in_dim) float32 network input, by DH3D's rule.

    The points are first put in canonical order (x, y, z, r, g, b), so the result depends on the
    point set and `key` only. xyz minus its mean (DH3D's loader), rgb × `colour_scale`. More than
    `num_points`: the `num_points` nearest the centroid (stable sort), shuffled; otherwise every
    point plus `num_points − n` duplicates drawn uniformly with replacement, appended. The draws
    come from (`resample_seed`, key) — a hash of the points when there is no key — so evaluation
    is deterministic; `draw = d` (training) is the d-th other draw.
    """
    sample = canonicalise(sample_of(cloud, name=key or ""))
    name = content_key(sample.xyz) if key is None else key
    rng = (
        keyed_rng(name, cfg.resample_seed)
        if draw is None
        else draw_rng(name, cfg.resample_seed, draw)
    )
    xyz = sample.xyz.astype(np.float64)
    xyz -= xyz.mean(axis=0)
    points = np.concatenate([xyz, sample.rgb.astype(np.float64) * cfg.colour_scale], axis=1)
    n, target = len(points), cfg.num_points
    if n > target:
        keep = np.argsort((xyz**2).sum(axis=1), kind="stable")[:target]
        points = points[rng.permutation(keep)]
    elif n < target:
        points = np.concatenate([points, points[rng.integers(0, n, target - n)]])
    return np.ascontiguousarray(points[:, : cfg.in_dim], dtype=np.float32)


class IndoorDH3DDescriber(PointDescriber):
    """`IndoorDH3D` behind the describer contract (`PointDescriber`): clouds of any size →
    (B, output_dim) unit rows (the net ends in an L2 of its own)."""

    descriptor = "the network's output (it ends in an L2 of its own)"
    l2_normalise = False
    default_name = DH3D_NAME
    default_provenance = "untrained (random initialisation)"
    default_batch_size = 4

    def prepare(self, cloud: Cloud, key: str | None) -> np.ndarray:
        return dh3d_points(cloud, key, self.cfg)

    def model_settings(self) -> dict[str, Any]:
        cfg = self.cfg
        return {
            "reads": cfg.reads,
            "points": cfg.num_points,
            "input": "xyz+rgb/255" if cfg.use_colour else "xyz",
            "k": cfg.neighbours,
            "fps": cfg.global_points,
            "clusters": cfg.num_clusters,
            "dim": cfg.output_dim,
        }
