"""`KPConvBatch`: a packed batch of point clouds with its KPConv pyramid, and the collate making it.

Packing convention (the one place it is written down):

- A batch of B clouds is **stacked**, never padded: level l holds all clouds' points concatenated in
  batch order, `points[l]` (N_l, 3) with N_l = Σ_b `lengths[l][b]`; cloud b owns rows
  `sum(lengths[l][:b]) : sum(lengths[l][:b+1])` at every level.
- Index matrices hold **global row indices** into their support level's stack:
  `neighbors[l]` (N_l, H_l) → level l; `pools[l]` (N_{l+1}, P_l) → level l;
  `upsamples[l]` (N_l, U_l) → level l+1. The last `pools` / `upsamples` are empty (0, 1).
- Rows are sorted by distance (closest first); missing neighbours hold the **shadow index** = the
  number of rows of the support level (N_l for neighbors and pools, N_{l+1} for upsamples). Operators
  append one dummy row (a point at 1e6, a zero feature) so the shadow index gathers it.
- `features` (N_0, F) float32 and `labels` (N_0,) int64 (optional) belong to level 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, fields, replace
from typing import Any

import numpy as np
import torch

from cgisnet.kpconv.pyramid import (
    PyramidConfig,
    cloud_neighborhoods,
    cloud_pyramid,
    pack_index_matrices,
)


@dataclass(frozen=True)
class KPConvBatch:
    """A packed batch (see the module docstring for the convention)."""

    points: tuple[torch.Tensor, ...]
    """Per level: (N_l, 3) float32 stacked coordinates."""
    neighbors: tuple[torch.Tensor, ...]
    """Per level: (N_l, H_l) int64, support = level l, shadow = N_l."""
    pools: tuple[torch.Tensor, ...]
    """Per level: (N_{l+1}, P_l) int64, support = level l, shadow = N_l; last one (0, 1)."""
    upsamples: tuple[torch.Tensor, ...]
    """Per level: (N_l, U_l) int64, support = level l+1, shadow = N_{l+1}; last one (0, 1)."""
    lengths: tuple[torch.Tensor, ...]
    """Per level: (B,) int64 points per cloud."""
    features: torch.Tensor
    """(N_0, F) float32 input features of level 0."""
    labels: torch.Tensor | None = None
    """(N_0,) int64 per-point labels of level 0, or None."""

    @property
    def num_levels(self) -> int:
        return len(self.points)

    @property
    def num_clouds(self) -> int:
        return int(self.lengths[0].shape[0])

    def to(self, device: torch.device | str, non_blocking: bool = False) -> KPConvBatch:
        """A copy with every tensor on `device`."""

        def move(value: Any) -> Any:
            if isinstance(value, torch.Tensor):
                return value.to(device, non_blocking=non_blocking)
            if isinstance(value, tuple):
                return tuple(move(v) for v in value)
            return value

        return replace(self, **{f.name: move(getattr(self, f.name)) for f in fields(self)})

    def pin_memory(self) -> KPConvBatch:
        """Pinned copy (DataLoader(pin_memory=True) calls this on custom batch types)."""

        def pin(value: Any) -> Any:
            if isinstance(value, torch.Tensor):
                return value.pin_memory()
            if isinstance(value, tuple):
                return tuple(pin(v) for v in value)
            return value

        return replace(self, **{f.name: pin(getattr(self, f.name)) for f in fields(self)})

    def cloud_slices(self, level: int = 0) -> list[slice]:
        """Row range of every cloud at `level`."""
        ends = np.cumsum(self.lengths[level].cpu().numpy())
        starts = np.concatenate([[0], ends[:-1]])
        return [slice(int(s), int(e)) for s, e in zip(starts, ends, strict=True)]


def _unpack_item(item: Any, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """(xyz, features, labels) of one batch item: a tuple or an object with those attributes."""
    if isinstance(item, (tuple, list)):
        if len(item) not in (2, 3):
            raise ValueError(
                f"batch item {index}: expected (xyz, features[, labels]), got {len(item)}"
            )
        xyz, feats = item[0], item[1]
        labels = item[2] if len(item) == 3 else None
    else:
        xyz = getattr(item, "xyz", None)
        if xyz is None:
            xyz = item.points
        feats, labels = item.features, getattr(item, "labels", None)
    xyz = np.asarray(xyz, dtype=np.float32)
    feats = np.asarray(feats, dtype=np.float32)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"batch item {index}: xyz must be (N, 3), got {xyz.shape}")
    if feats.ndim != 2 or feats.shape[0] != xyz.shape[0]:
        raise ValueError(
            f"batch item {index}: features must be (N={len(xyz)}, F), got {feats.shape}"
        )
    if labels is not None:
        labels = np.asarray(labels)
        if labels.shape != (len(xyz),):
            raise ValueError(
                f"batch item {index}: labels must be ({len(xyz)},), got {labels.shape}"
            )
    if len(xyz) == 0:
        raise ValueError(f"batch item {index}: empty cloud")
    return xyz, feats, labels


def _as_tensors(arrays: list[np.ndarray]) -> tuple[torch.Tensor, ...]:
    return tuple(torch.from_numpy(np.ascontiguousarray(a)) for a in arrays)


def collate_clouds(
    items: Sequence[Any],
    cfg: PyramidConfig,
    rngs: Sequence[np.random.Generator | None] | None = None,
) -> KPConvBatch:
    """Build a `KPConvBatch` from clouds given as `(xyz (N,3), features (N,F)[, labels (N,)])`.

    Items may also be objects with `xyz` (or `points`), `features` and optional `labels`.
    All items must agree on having labels. With `cfg.random_grid_rotation`, `rngs[i]` draws the
    pooling-grid rotations of item i alone (None: that item is not rotated), so a cloud's pyramid
    never depends on its batch-mates.
    """
    if len(items) == 0:
        raise ValueError("cannot collate an empty batch")
    unpacked = [_unpack_item(item, i) for i, item in enumerate(items)]
    has_labels = [lab is not None for _, _, lab in unpacked]
    if any(has_labels) and not all(has_labels):
        raise ValueError("either every batch item has labels or none has")
    if len({f.shape[1] for _, f, _ in unpacked}) != 1:
        raise ValueError(f"feature widths differ: {[f.shape[1] for _, f, _ in unpacked]}")

    if cfg.random_grid_rotation and (rngs is None or len(rngs) != len(items)):
        raise ValueError("random_grid_rotation needs one rng (or None) per batch item")
    plain = replace(cfg, random_grid_rotation=False)
    per_cloud = []
    for i, (xyz, _, _) in enumerate(unpacked):
        rng = rngs[i] if cfg.random_grid_rotation else None
        levels = cloud_pyramid(xyz, cfg if rng is not None else plain, rng)
        per_cloud.append((levels, *cloud_neighborhoods(levels, cfg)))

    num_levels = cfg.num_levels
    lengths = [np.array([len(c[0][lv]) for c in per_cloud], np.int64) for lv in range(num_levels)]
    points, neighbors, pools, upsamples = [], [], [], []
    for lv in range(num_levels):
        points.append(np.concatenate([c[0][lv] for c in per_cloud], axis=0))
        neighbors.append(pack_index_matrices([c[1][lv] for c in per_cloud], lengths[lv]))
        if lv + 1 < num_levels:
            pools.append(pack_index_matrices([c[2][lv] for c in per_cloud], lengths[lv]))
            upsamples.append(pack_index_matrices([c[3][lv] for c in per_cloud], lengths[lv + 1]))
        else:
            pools.append(np.zeros((0, 1), np.int64))
            upsamples.append(np.zeros((0, 1), np.int64))

    labels = None
    if all(has_labels):
        labels = torch.from_numpy(np.concatenate([lab for _, _, lab in unpacked]).astype(np.int64))
    return KPConvBatch(
        points=_as_tensors(points),
        neighbors=_as_tensors(neighbors),
        pools=_as_tensors(pools),
        upsamples=_as_tensors(upsamples),
        lengths=_as_tensors(lengths),
        features=torch.from_numpy(np.concatenate([f for _, f, _ in unpacked], axis=0)),
        labels=labels,
    )


class Collate:
    """Picklable `collate_fn` (the pyramid is computed in the DataLoader workers): `collate_clouds`
    with each cloud's pooling-grid rotations drawn from its own `seed` (None: not rotated), so a
    cloud's input depends only on itself, whichever batch and worker it is in. Without
    `random_grid_rotation` it is deterministic and the seeds are not read."""

    def __init__(self, cfg: PyramidConfig) -> None:
        self.cfg = cfg

    def __call__(self, items: Sequence[Any]) -> KPConvBatch:
        rngs = None
        if self.cfg.random_grid_rotation:
            rngs = [None if s.seed is None else np.random.default_rng(int(s.seed)) for s in items]
        return collate_clouds(items, self.cfg, rngs)
