"""DH3D's point operations and layers in plain PyTorch (no custom kernels).

Everything is batched and channels-last: positions (B, N, 3), features (B, N, C), neighbourhoods
(B, N, K) int64 indices into the same cloud, nearest first (a point is its own neighbour 0).

- `knn`: exact k nearest neighbours: `knn_brute_force` (`torch.cdist` + `topk`, in row chunks: an
  8,192² distance matrix is 256 MiB) off the CPU, a k-d tree per cloud on it (same neighbours).
- `farthest_point_sample`: the iterative argmax of the distance to the chosen set. DH3D's op starts
  at index 0 of a shuffled cloud; here it starts at the point nearest the centroid, so the choice
  is a function of the point *set*, not of its order (ties aside).
- `three_nn` / `interpolate`: PointNet++'s 3-NN inverse-distance upsampling, as DH3D calls it. That
  op returns *squared* distances and the weights are their clamped inverses (DERIVED from its
  kernel), so the weights here are 1 / max(‖x − s‖², 1e-10), normalised to sum to 1.
- `ConvPointSet`: y_n = θᵀ(Σ_k f_k − K·f_n) + b (DH3D's `conv_pointset` kernel).
- `FlexConv`: y_{n,o} = Σ_k Σ_i f_{k,i} (B_{i,o} + Σ_p Θ_{p,i,o} (x_{k,p} − x_{n,p})) + b_o
  (the `flex_conv` kernel). Rearranged it is one Linear(4·Cin → Cout) on the moment features
  [Σ_k f_k, Σ_k δx_k f_k, Σ_k δy_k f_k, Σ_k δz_k f_k] — which is how it is computed.
- `flex_pool`: max over the K neighbours. `SEBlock`: DH3D's squeeze-and-excitation residual.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

KNN_CHUNK_ELEMENTS = 1 << 22
"""Distances per kNN chunk (16 MiB of float32): rows of queries are processed this many
distances at a time, so memory stays flat at any cloud size."""

MIN_SQUARED_DISTANCE = 1e-10
"""The clamp of PointNet++'s interpolation: a point on a sample gets (almost) all the weight."""


def gather(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """x (B, M, C) at index (B, ...) → (B, ..., C): per-cloud row lookup (differentiable)."""
    b, m, c = x.shape
    offsets = torch.arange(b, device=index.device).view(b, *([1] * (index.ndim - 1))) * m
    flat = (index + offsets).reshape(-1)
    return x.reshape(b * m, c).index_select(0, flat).view(*index.shape, c)


@torch.no_grad()
def knn(query: torch.Tensor, ref: torch.Tensor, k: int) -> torch.Tensor:
    """(B, M, k) indices of the k points of `ref` (B, N, 3) nearest each `query` (B, M, 3),
    nearest first. Exact either way: on the CPU a k-d tree per cloud (scipy; 14x faster than
    the brute force at 8,192 points, whose `topk` dominates), elsewhere `knn_brute_force`."""
    if k > ref.shape[1]:
        raise ValueError(f"knn: k = {k} but the reference cloud has {ref.shape[1]} points")
    if ref.device.type != "cpu":
        return knn_brute_force(query, ref, k)
    from scipy.spatial import cKDTree

    q, r = query.detach().numpy(), ref.detach().numpy()
    out = [cKDTree(r[b]).query(q[b], k=k)[1].reshape(len(q[b]), k) for b in range(len(r))]
    return torch.from_numpy(np.stack(out).astype(np.int64))


@torch.no_grad()
def knn_brute_force(
    query: torch.Tensor, ref: torch.Tensor, k: int, chunk_elements: int = KNN_CHUNK_ELEMENTS
) -> torch.Tensor:
    """`knn` by brute force: `torch.cdist` + `topk`, `chunk_elements` distances at a time."""
    if k > ref.shape[1]:
        raise ValueError(f"knn: k = {k} but the reference cloud has {ref.shape[1]} points")
    rows = max(1, chunk_elements // max(ref.shape[1], 1))
    parts = []
    for start in range(0, query.shape[1], rows):
        d = torch.cdist(query[:, start : start + rows], ref)
        parts.append(d.topk(k, dim=2, largest=False, sorted=True).indices)
    return torch.cat(parts, dim=1)


@torch.no_grad()
def nearest_to_centroid(xyz: torch.Tensor) -> torch.Tensor:
    """(B,) index of each cloud's point nearest its centroid (FPS's start)."""
    centre = xyz.mean(dim=1, keepdim=True)
    return ((xyz - centre) ** 2).sum(dim=2).argmin(dim=1)


@torch.no_grad()
def farthest_point_sample(
    xyz: torch.Tensor, m: int, start: torch.Tensor | None = None
) -> torch.Tensor:
    """(B, m) indices of farthest point sampling of `xyz` (B, N, 3) from `start` (B,) (default:
    the point nearest the centroid): each next point maximises the squared distance to the
    chosen ones (the first of equal maxima). 1,024 steps of tiny operations: on the CPU they
    run in numpy (about 5x less overhead per step than torch)."""
    b, n, _ = xyz.shape
    if not 0 < m <= n:
        raise ValueError(f"farthest point sampling of {m} points from a cloud of {n}")
    first = nearest_to_centroid(xyz) if start is None else start.to(xyz.device)
    if xyz.device.type == "cpu":
        points, starts = xyz.detach().numpy(), first.tolist()
        chosen = [_fps_one(points[i], m, starts[i]) for i in range(b)]
        return torch.from_numpy(np.stack(chosen))
    return _fps_torch(xyz, m, first)


def _fps_one(xyz: np.ndarray, m: int, current: int) -> np.ndarray:
    """FPS of one (N, 3) cloud in float32 numpy, coordinates as planes (contiguous rows)."""
    planes = np.ascontiguousarray(xyz.T, dtype=np.float32)
    chosen = np.empty(m, np.int64)
    nearest = np.full(len(xyz), np.inf, np.float32)
    d, t = np.empty_like(nearest), np.empty_like(nearest)
    for i in range(m):
        chosen[i] = current
        np.subtract(planes[0], planes[0, current], out=d)
        np.multiply(d, d, out=d)
        for p in (1, 2):
            np.subtract(planes[p], planes[p, current], out=t)
            np.multiply(t, t, out=t)
            d += t
        np.minimum(nearest, d, out=nearest)
        current = int(nearest.argmax())
    return chosen


def _fps_torch(xyz: torch.Tensor, m: int, current: torch.Tensor) -> torch.Tensor:
    b, n, _ = xyz.shape
    rows = torch.arange(b, device=xyz.device)
    chosen = torch.empty(b, m, dtype=torch.long, device=xyz.device)
    nearest = torch.full((b, n), float("inf"), dtype=xyz.dtype, device=xyz.device)
    for i in range(m):
        chosen[:, i] = current
        d = ((xyz - xyz[rows, current][:, None, :]) ** 2).sum(dim=2)
        torch.minimum(nearest, d, out=nearest)
        current = nearest.argmax(dim=1)
    return chosen


@torch.no_grad()
def three_nn(xyz: torch.Tensor, samples: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices (B, N, 3) of the 3 `samples` (B, M, 3) nearest each point of `xyz` (B, N, 3) and
    their interpolation weights (B, N, 3): 1 / max(squared distance, 1e-10), normalised."""
    index = knn(xyz, samples, 3)
    # recomputed from the coordinates: exact, whatever cdist's matmul shortcut rounded
    d2 = ((gather(samples, index) - xyz[:, :, None, :]) ** 2).sum(dim=3)
    inverse = 1.0 / d2.clamp(min=MIN_SQUARED_DISTANCE)
    return index, inverse / inverse.sum(dim=2, keepdim=True)


def interpolate(features: torch.Tensor, index: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Σ_j weight_j · features[index_j]: features (B, M, C) at the samples → (B, N, C)."""
    return (gather(features, index) * weight[..., None]).sum(dim=2)


def flex_pool(features: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
    """Max over each point's neighbourhood: (B, N, C), (B, N, K) → (B, N, C)."""
    return gather(features, neighbours).amax(dim=2)


def point_batch_norm(bn: nn.BatchNorm1d, x: torch.Tensor) -> torch.Tensor:
    """BatchNorm over every point of every cloud (as DH3D's BN over (B, N)): (B, N, C)."""
    return bn(x.reshape(-1, x.shape[-1])).view_as(x)


class ConvPointSet(nn.Module):
    """y_n = θᵀ(Σ_{k∈N(n)} f_k − K·f_n) + b: a linear map of the neighbourhood's differences."""

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.linear = nn.Linear(in_dim, out_dim)

    def forward(self, features: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
        k = neighbours.shape[-1]
        return self.linear(gather(features, neighbours).sum(dim=2) - k * features)


class FlexConv(nn.Module):
    """DH3D's FlexConv as one Linear(4·Cin → Cout) on the neighbourhood moments.

    The weight's column block p·Cin … (p+1)·Cin − 1 is B (p = 0) or Θ_p (p = 1, 2, 3 for δx, δy,
    δz); `position_bias` and `position_theta` show them in the kernel's layout. Init as DH3D's
    layer: Θ Glorot-uniform, both biases zero.
    """

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.in_dim, self.out_dim = in_dim, out_dim
        self.linear = nn.Linear(4 * in_dim, out_dim)
        with torch.no_grad():
            # Keras' Glorot for a [3, Cin, Cout] kernel: fans 3·Cin and 3·Cout
            bound = (6.0 / (3 * in_dim + 3 * out_dim)) ** 0.5
            self.linear.weight.uniform_(-bound, bound)
            self.linear.weight[:, :in_dim].zero_()
            self.linear.bias.zero_()

    @property
    def position_bias(self) -> torch.Tensor:
        """B (Cin, Cout)."""
        return self.linear.weight[:, : self.in_dim].T

    @property
    def position_theta(self) -> torch.Tensor:
        """Θ (3, Cin, Cout)."""
        w = self.linear.weight[:, self.in_dim :]  # (Cout, 3·Cin)
        return w.reshape(self.out_dim, 3, self.in_dim).permute(1, 2, 0)

    def forward(
        self, features: torch.Tensor, xyz: torch.Tensor, neighbours: torch.Tensor
    ) -> torch.Tensor:
        """features (B, N, Cin), positions (B, N, 3), neighbourhoods (B, N, K) → (B, N, Cout)."""
        f = gather(features, neighbours)  # (B, N, K, Cin)
        delta = gather(xyz, neighbours) - xyz[:, :, None, :]  # (B, N, K, 3)
        basis = torch.cat([torch.ones_like(delta[..., :1]), delta], dim=3)  # (B, N, K, 4)
        # one batched (4 × K) @ (K × Cin) per point: 1.7x faster than four weighted sums
        moments = torch.matmul(basis.transpose(2, 3), f)  # (B, N, 4, Cin)
        return self.linear(moments.flatten(2))


class SEBlock(nn.Module):
    """DH3D's SE residual: s = sigmoid(W₂ ReLU(W₁ flex_pool(x))), x ← ReLU(x + x ⊙ s), with
    1×1 layers C → C/reduction → C (bias, no BatchNorm)."""

    def __init__(self, channels: int, reduction: int = 4) -> None:
        super().__init__()
        if channels % reduction:
            raise ValueError(f"SE block: {channels} channels do not divide by {reduction}")
        self.squeeze = nn.Linear(channels, channels // reduction)
        self.excite = nn.Linear(channels // reduction, channels)

    def forward(self, x: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
        s = torch.sigmoid(self.excite(F.relu(self.squeeze(flex_pool(x, neighbours)))))
        return F.relu(x + x * s)
