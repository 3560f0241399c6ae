"""The KPConv input pyramid of one cloud and of a packed batch of clouds (numpy, CPU, in workers).

Per cloud: level 0 = the input points as given (the data pipeline has already put them on the
`first_subsampling_dl_m` grid); level l+1 = grid-subsampling barycentres of level l at 2·dl_l,
optionally on a randomly rotated grid, a new rotation per cloud and level (training; docs/paper.md A.7), and
never rotated at evaluation (docs/paper.md choice 5, so evaluation is deterministic).

Neighbour matrices come from scipy's cKDTree `query(k=limit, distance_upper_bound=r)`: rows are
sorted by distance, truncated to the `limit` closest, and padded with the number of support points —
exactly KPConv's "shadow index" convention. Radii per level follow docs/paper.md A.2:

- neighbours of level l: 6·dl_l if any block of level l is deformable, else 2.5·dl_l;
- pools l → l+1 (query = level l+1, support = level l): the deform radius only if the strided block
  of level l is deformable, else 2.5·dl_l;
- upsamples l+1 → l (query = level l, support = level l+1): 2 × the pool radius; column 0 = nearest.

Limits: `neighbors[l]` and `pools[l]` use `neighbor_limits[l]`, `upsamples[l]` keeps
`upsample_columns` columns (only column 0 is ever read by the nearest upsampling).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from cgisnet.geometry.grid import grid_subsample


@dataclass(frozen=True)
class PyramidConfig:
    """Geometry of the KPConv pyramid (radii are multiples of each level's grid size)."""

    first_subsampling_dl_m: float = 0.04
    """Grid size of level 0 in metres (the input cloud's grid); doubles per level."""
    num_levels: int = 5
    """Number of levels (the paper: 5)."""
    conv_radius: float = 2.5
    """Rigid neighbourhood radius in units of the level's grid size."""
    deform_radius: float = 6.0
    """Neighbourhood radius (× dl) of levels that hold deformable blocks."""
    deformable_levels: tuple[bool, ...] = (False, False, True, True, True)
    """Per level: does any block of the level use a deformable KPConv (→ deform radius)?"""
    deformable_pools: tuple[bool, ...] = (False, False, True, True)
    """Per level l < L−1: is the strided block of level l deformable (→ deform pool radius)?"""
    neighbor_limits: tuple[int, ...] | None = None
    """Max neighbours kept per level (closest first); None = uncapped (calibration)."""
    upsample_columns: int = 1
    """Columns kept in upsample matrices (the nearest upsampling reads column 0 only)."""
    random_grid_rotation: bool = False
    """Rotate each cloud's subsampling grid at random (training); False at evaluation."""

    def __post_init__(self) -> None:
        if self.num_levels < 1:
            raise ValueError(f"num_levels must be ≥ 1, got {self.num_levels}")
        if len(self.deformable_levels) != self.num_levels:
            raise ValueError(
                f"deformable_levels needs {self.num_levels} entries, got {self.deformable_levels}"
            )
        if len(self.deformable_pools) != self.num_levels - 1:
            raise ValueError(
                f"deformable_pools needs {self.num_levels - 1} entries, got {self.deformable_pools}"
            )
        if self.neighbor_limits is not None and len(self.neighbor_limits) != self.num_levels:
            raise ValueError(
                f"neighbor_limits needs {self.num_levels} entries, got {self.neighbor_limits}"
            )
        if self.upsample_columns < 1:
            raise ValueError(f"upsample_columns must be ≥ 1, got {self.upsample_columns}")

    @property
    def levels_dl_m(self) -> tuple[float, ...]:
        """Grid size of every level in metres (dl doubles per level)."""
        return tuple(self.first_subsampling_dl_m * 2.0**level for level in range(self.num_levels))

    def conv_radius_m(self, level: int) -> float:
        """Rigid KPConv radius r of a level (kernel points are scaled by it)."""
        return self.levels_dl_m[level] * self.conv_radius

    def neighbor_radius_m(self, level: int) -> float:
        """Radius of the pre-computed neighbourhoods of a level."""
        factor = self.deform_radius if self.deformable_levels[level] else self.conv_radius
        return self.levels_dl_m[level] * factor

    def pool_radius_m(self, level: int) -> float:
        """Radius of the pool neighbourhoods from level `level` to `level + 1`."""
        factor = self.deform_radius if self.deformable_pools[level] else self.conv_radius
        return self.levels_dl_m[level] * factor

    def upsample_radius_m(self, level: int) -> float:
        """Radius of the upsample neighbourhoods from level `level + 1` back to `level`."""
        return 2.0 * self.pool_radius_m(level)

    def limit(self, level: int) -> int | None:
        """Neighbour limit of a level (None = uncapped)."""
        return None if self.neighbor_limits is None else int(self.neighbor_limits[level])


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random 3-D rotation matrix (QR of a Gaussian matrix, sign-fixed)."""
    q, r = np.linalg.qr(rng.standard_normal((3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] = -q[:, 0]
    return q


def subsample_level(points: np.ndarray, dl_m: float, rotation: np.ndarray | None) -> np.ndarray:
    """Grid barycentres of `points` at `dl_m`, on a grid rotated by `rotation` when given.

    Barycentres commute with rotation, so rotating the points, subsampling and rotating back equals
    subsampling on a rotated grid.
    """
    if rotation is None:
        return grid_subsample(points, dl_m)[0]
    sub = grid_subsample(points @ rotation, dl_m)[0].astype(np.float64)
    return (sub @ rotation.T).astype(np.float32)


def cloud_pyramid(
    xyz: np.ndarray, cfg: PyramidConfig, rng: np.random.Generator | None = None
) -> list[np.ndarray]:
    """Points (N_l, 3) float32 of every level of one cloud; level 0 is `xyz` itself."""
    levels = [np.ascontiguousarray(xyz, dtype=np.float32)]
    if cfg.random_grid_rotation and rng is None:
        raise ValueError("random_grid_rotation needs an rng")
    for level in range(1, cfg.num_levels):
        # A fresh grid orientation per level, as the official per-call random_grid_orient.
        rotation = random_rotation(rng) if cfg.random_grid_rotation else None
        levels.append(subsample_level(levels[-1], cfg.levels_dl_m[level], rotation))
    return levels


def radius_neighbors(
    queries: np.ndarray,
    supports: np.ndarray,
    radius_m: float,
    limit: int | None,
    tree: cKDTree | None = None,
) -> np.ndarray:
    """Indices (Nq, k) int64 of the supports within `radius_m` of each query, closest first.

    Missing slots hold `len(supports)` (the shadow index). Width = min(`limit`, largest count);
    `limit=None` keeps every neighbour. With no support points every slot is the shadow index.
    """
    nq, ns = len(queries), len(supports)
    if ns == 0 or nq == 0:
        return np.full((nq, 1 if limit is None else max(int(limit), 1)), ns, np.int64)
    tree = cKDTree(supports) if tree is None else tree
    if limit is None:
        counts = tree.query_ball_point(queries, radius_m, return_length=True)
        limit = int(max(int(np.max(counts)), 1))
    _, idx = tree.query(queries, k=int(limit), distance_upper_bound=radius_m)
    idx = np.asarray(idx, dtype=np.int64).reshape(nq, int(limit))
    # Width = min(limit, largest count), as the official radius search + truncation gives.
    width = max(int((idx < ns).sum(axis=1).max()), 1)
    return idx[:, :width]


def neighbor_counts(queries: np.ndarray, supports: np.ndarray, radius_m: float) -> np.ndarray:
    """Uncapped number of supports within `radius_m` of each query (for calibration)."""
    if len(supports) == 0 or len(queries) == 0:
        return np.zeros(len(queries), np.int64)
    tree = cKDTree(supports)
    return np.asarray(tree.query_ball_point(queries, radius_m, return_length=True), np.int64)


def cloud_neighborhoods(
    levels: list[np.ndarray], cfg: PyramidConfig
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Local (per-cloud) neighbour, pool and upsample matrices of one cloud's pyramid.

    Returns `(neighbors, pools, upsamples)`; each list has one matrix per level, the last pool and
    upsample being empty. Shadow = the number of support points of that matrix within this cloud.
    """
    trees = [cKDTree(p) if len(p) else None for p in levels]
    neighbors, pools, upsamples = [], [], []
    for level, pts in enumerate(levels):
        neighbors.append(
            radius_neighbors(pts, pts, cfg.neighbor_radius_m(level), cfg.limit(level), trees[level])
        )
        if level + 1 < cfg.num_levels:
            nxt = levels[level + 1]
            pools.append(
                radius_neighbors(nxt, pts, cfg.pool_radius_m(level), cfg.limit(level), trees[level])
            )
            upsamples.append(
                radius_neighbors(
                    pts, nxt, cfg.upsample_radius_m(level), cfg.upsample_columns, trees[level + 1]
                )
            )
        else:
            pools.append(np.zeros((0, 1), np.int64))
            upsamples.append(np.zeros((0, 1), np.int64))
    return neighbors, pools, upsamples


def pack_index_matrices(
    local: list[np.ndarray], support_lengths: np.ndarray, width: int | None = None
) -> np.ndarray:
    """Concatenate per-cloud index matrices into one global matrix of the packed batch.

    Cloud b's indices are shifted by the number of support points of clouds < b; its local shadow
    (= its support count) and the padding to the common width become the global shadow
    (= the total number of support points).
    """
    support_lengths = np.asarray(support_lengths, np.int64)
    offsets = np.concatenate([[0], np.cumsum(support_lengths)[:-1]])
    shadow = int(support_lengths.sum())
    width = max((m.shape[1] for m in local), default=1) if width is None else width
    rows = sum(m.shape[0] for m in local)
    out = np.full((rows, width), shadow, np.int64)
    row = 0
    for mat, offset, n_support in zip(local, offsets, support_lengths, strict=True):
        n = mat.shape[0]
        block = np.where(mat >= n_support, shadow, mat + offset)
        out[row : row + n, : mat.shape[1]] = block
        row += n
    return out
