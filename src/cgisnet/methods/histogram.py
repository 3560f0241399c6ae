"""A colour + geometry histogram descriptor: the plain, no-learning reference method.

Recipe (every block is a histogram of the whole cloud, so the descriptor is invariant to point
order and, being normalised by the point count, to density; labels are never used):

Colour, from the uint8 RGB of each point:
- `rgb`: joint R×G×B histogram, `rgb_bins` per channel (hard bins of 256 / rgb_bins levels);
- `chroma`: joint rg-chromaticity histogram (r = R/(R+G+B), g = G/(R+G+B), black → 1/3, 1/3),
  `chroma_bins`², which ignores how bright the light is (rescans are lit differently);
- `brightness`: (R+G+B)/3 in `brightness_bins` soft bins.

Geometry, of the cloud moved to its own centroid (camera frame: x right, y down, z forward):
- `radius`: distance to the centroid in `radius_bins` soft bins over [0, `radius_max_m`];
- `axes`: x, y and z each in `axis_bins` soft bins over [-`axis_extent_m`, `axis_extent_m`]
  (view-dependent, like the clouds the network sees: docs/paper.md G.4).

Soft bins share each value linearly between the two nearest bin centres (values outside the range
go to the end bins), so a small shift of a point moves mass smoothly. Each block is divided by its
sum, raised to `power` (0.5 = the Hellinger map, under which L2 compares distributions better than
on raw frequencies), L2-normalised, multiplied by its weight; the concatenation is L2-normalised.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import InputError
from cgisnet.methods.method import Method
from cgisnet.methods.normalise import l2_normalise_rows

BLOCKS = ("rgb", "chroma", "brightness", "radius", "axes")


@dataclass(frozen=True)
class HistogramConfig:
    """Bins, ranges and weights of the histogram descriptor (see the module docstring)."""

    rgb_bins: int = 8
    """Bins per channel of the joint RGB histogram (rgb_bins³ values)."""
    chroma_bins: int = 8
    """Bins per axis of the joint rg-chromaticity histogram (chroma_bins² values)."""
    brightness_bins: int = 16
    """Soft bins of the mean of R, G, B over [0, 255]."""
    radius_bins: int = 16
    """Soft bins of the distance to the centroid."""
    radius_max_m: float = 2.5
    """Upper end of the distance range, metres (builder clouds lie within ~2 m of their centre)."""
    axis_bins: int = 16
    """Soft bins per camera axis of the centred coordinates."""
    axis_extent_m: float = 2.5
    """Half-width of the per-axis coordinate range, metres."""
    power: float = 0.5
    """Exponent applied to each block's frequencies before its L2 normalisation (1 = none)."""
    weights: tuple[float, float, float, float, float] = (1.0, 0.5, 0.5, 0.25, 0.25)
    """Weights of the blocks rgb, chroma, brightness, radius, axes (after each is L2-normalised)."""

    def __post_init__(self) -> None:
        for name in ("rgb_bins", "chroma_bins", "brightness_bins", "radius_bins", "axis_bins"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.radius_max_m <= 0 or self.axis_extent_m <= 0:
            raise ValueError("radius_max_m and axis_extent_m must be > 0")
        if self.power <= 0:
            raise ValueError(f"power must be > 0, got {self.power}")
        if len(self.weights) != len(BLOCKS) or min(self.weights) < 0 or max(self.weights) <= 0:
            raise ValueError(f"weights: {len(BLOCKS)} values >= 0 (not all 0) for {BLOCKS}")

    @property
    def block_sizes(self) -> tuple[int, ...]:
        return (
            self.rgb_bins**3,
            self.chroma_bins**2,
            self.brightness_bins,
            self.radius_bins,
            3 * self.axis_bins,
        )

    @property
    def dim(self) -> int:
        return sum(self.block_sizes)


def hard_bin(values: np.ndarray, lo: float, hi: float, bins: int) -> np.ndarray:
    """Bin index of each value for `bins` equal bins over [lo, hi) (outside → end bins)."""
    t = (np.asarray(values, np.float64) - lo) * (bins / (hi - lo))
    return np.clip(np.floor(t), 0, bins - 1).astype(np.int64)


def soft_histogram(values: np.ndarray, lo: float, hi: float, bins: int) -> np.ndarray:
    """Histograms of the columns of `values` (N, C) → (C, bins): linear shares to bin centres."""
    v = np.asarray(values, np.float64)
    v = v.reshape(len(v), -1)
    # Bin b's centre sits at t = b; values beyond the first / last centre stay in that end bin.
    t = np.clip((v - lo) * (bins / (hi - lo)) - 0.5, 0.0, bins - 1)
    i0 = np.floor(t).astype(np.int64)
    w1 = t - i0
    i1 = np.minimum(i0 + 1, bins - 1)
    offset = np.arange(v.shape[1], dtype=np.int64) * bins  # one bincount for all columns
    size = bins * v.shape[1]
    hist = np.bincount((i0 + offset).ravel(), (1.0 - w1).ravel(), size)
    hist += np.bincount((i1 + offset).ravel(), w1.ravel(), size)
    return hist.reshape(v.shape[1], bins)


def colour_blocks(rgb: np.ndarray, cfg: HistogramConfig) -> list[np.ndarray]:
    """The rgb, chroma and brightness histograms (counts) of (N, 3) uint8 colours."""
    c = np.asarray(rgb, np.float64)
    nb = cfg.rgb_bins
    idx = hard_bin(c, 0.0, 256.0, nb)
    rgb_hist = np.bincount((idx[:, 0] * nb + idx[:, 1]) * nb + idx[:, 2], minlength=nb**3)
    total = c.sum(axis=1)
    safe = np.where(total > 0, total, 1.0)
    r = np.where(total > 0, c[:, 0] / safe, 1.0 / 3.0)
    g = np.where(total > 0, c[:, 1] / safe, 1.0 / 3.0)
    cb = cfg.chroma_bins
    # r + g <= 1, so the (r, g) histogram uses the lower triangle; its empty cells cost nothing.
    chroma = np.bincount(
        hard_bin(r, 0.0, 1.0 + 1e-9, cb) * cb + hard_bin(g, 0.0, 1.0 + 1e-9, cb),
        minlength=cb**2,
    )
    brightness = soft_histogram(total / 3.0, 0.0, 255.0, cfg.brightness_bins)[0]
    return [rgb_hist.astype(np.float64), chroma.astype(np.float64), brightness]


def geometry_blocks(xyz: np.ndarray, cfg: HistogramConfig) -> list[np.ndarray]:
    """The radius and per-axis histograms (counts) of (N, 3) points about their centroid."""
    p = np.asarray(xyz, np.float64)
    p = p - p.mean(axis=0)
    radius = soft_histogram(np.linalg.norm(p, axis=1), 0.0, cfg.radius_max_m, cfg.radius_bins)[0]
    e = cfg.axis_extent_m
    axes = soft_histogram(p, -e, e, cfg.axis_bins).ravel()
    return [radius, axes]


def histogram_descriptor(cloud: Cloud, cfg: HistogramConfig) -> np.ndarray:
    """The (dim,) float64 unit descriptor of one cloud."""
    xyz, rgb = np.asarray(cloud.xyz), np.asarray(cloud.rgb)
    if len(xyz) == 0:
        raise InputError("the histogram descriptor needs at least one point, got an empty cloud")
    if xyz.shape != (len(xyz), 3) or rgb.shape != xyz.shape:
        raise ValueError(f"cloud arrays disagree: xyz {xyz.shape}, rgb {rgb.shape}")
    blocks = colour_blocks(rgb, cfg) + geometry_blocks(xyz, cfg)
    parts = []
    for hist, weight in zip(blocks, cfg.weights, strict=True):
        freq = (hist / hist.sum()) ** cfg.power
        parts.append(weight * freq / np.linalg.norm(freq))
    return l2_normalise_rows(np.concatenate(parts))


class HistogramDescriptor:
    """Colour + geometry histograms of a cloud (see the module docstring for the recipe)."""

    name = "histogram"

    def __init__(self, cfg: HistogramConfig = HistogramConfig()) -> None:
        self.cfg = cfg
        self.dim = cfg.dim

    def describe(self, clouds: Sequence[Cloud], keys: Sequence[str] | None = None) -> np.ndarray:
        out = np.zeros((len(clouds), self.dim), np.float32)
        for row, cloud in enumerate(clouds):  # per cloud; the work inside is vectorised
            try:
                out[row] = histogram_descriptor(cloud, self.cfg)
            except InputError as exc:
                where = f" {keys[row]!r}" if keys is not None else f" {row}"
                raise InputError(f"cloud{where}: {exc}") from exc
        return out

    def config(self) -> dict:
        d = dataclasses.asdict(self.cfg)
        d["weights"] = dict(zip(BLOCKS, self.cfg.weights, strict=True))
        return {"method": self.name, "dim": self.dim, **d}


METHOD = Method(
    name="histogram", title="colour + geometry histogram", describer=HistogramDescriptor
)
"""`--method histogram`: the reference that learns nothing."""
