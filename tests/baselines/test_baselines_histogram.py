"""The colour + geometry histogram descriptor against a plain per-point reference."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cgisnet.io.cloud import Cloud
from cgisnet.methods.histogram import (
    HistogramConfig,
    HistogramDescriptor,
    colour_blocks,
    soft_histogram,
)


def make_cloud(seed: int, n: int = 700) -> Cloud:
    rng = np.random.default_rng(seed)
    xyz = rng.normal(0.0, 0.8, (n, 3)).astype(np.float32)
    xyz[: n // 10] *= 4.0  # some points beyond the histogram ranges (end bins)
    rgb = rng.integers(0, 256, (n, 3)).astype(np.uint8)
    rgb[:5] = 0  # black points: chromaticity 1/3, 1/3
    return Cloud(xyz=xyz, rgb=rgb, label=np.zeros(n, np.int32))


# ---------------------------------------------------------------- plain per-point reference


def ref_soft(values, lo, hi, bins):
    hist = [0.0] * bins
    width = (hi - lo) / bins
    for v in values:
        t = (float(v) - lo) / width - 0.5
        t = min(max(t, 0.0), bins - 1)
        i = math.floor(t)
        frac = t - i
        hist[i] += 1.0 - frac
        hist[min(i + 1, bins - 1)] += frac
    return np.array(hist)


def ref_bin(v, lo, hi, bins):
    return min(max(math.floor((v - lo) * bins / (hi - lo)), 0), bins - 1)


def ref_colour(rgb, cfg: HistogramConfig):
    nb, cb = cfg.rgb_bins, cfg.chroma_bins
    rgb_h = np.zeros(nb**3)
    chroma_h = np.zeros(cb**2)
    bright = []
    for r, g, b in rgb.astype(float):
        rgb_h[
            (ref_bin(r, 0, 256, nb) * nb + ref_bin(g, 0, 256, nb)) * nb + ref_bin(b, 0, 256, nb)
        ] += 1
        s = r + g + b
        cr, cg = (r / s, g / s) if s > 0 else (1 / 3, 1 / 3)
        chroma_h[ref_bin(cr, 0, 1 + 1e-9, cb) * cb + ref_bin(cg, 0, 1 + 1e-9, cb)] += 1
        bright.append(s / 3)
    return rgb_h, chroma_h, ref_soft(bright, 0, 255, cfg.brightness_bins)


def ref_descriptor(cloud: Cloud, cfg: HistogramConfig) -> np.ndarray:
    rgb_h, chroma_h, bright_h = ref_colour(cloud.rgb, cfg)
    pts = cloud.xyz.astype(float)
    centre = pts.sum(axis=0) / len(pts)
    radii = [math.dist(p, centre) for p in pts]
    e = cfg.axis_extent_m
    axes = np.concatenate(
        [ref_soft([p[a] - centre[a] for p in pts], -e, e, cfg.axis_bins) for a in range(3)]
    )
    blocks = [
        rgb_h,
        chroma_h,
        bright_h,
        ref_soft(radii, 0, cfg.radius_max_m, cfg.radius_bins),
        axes,
    ]
    parts = []
    for h, w in zip(blocks, cfg.weights, strict=True):
        f = (h / h.sum()) ** cfg.power
        parts.append(w * f / math.sqrt((f * f).sum()))
    d = np.concatenate(parts)
    return d / math.sqrt((d * d).sum())


def test_soft_histogram_matches_loop():
    rng = np.random.default_rng(0)
    v = rng.uniform(-1.0, 4.0, (300, 2))
    got = soft_histogram(v, 0.0, 3.0, 7)
    for c in range(2):
        np.testing.assert_allclose(got[c], ref_soft(v[:, c], 0.0, 3.0, 7), atol=1e-12)
    assert np.allclose(got.sum(axis=1), 300)  # every value keeps weight 1


def test_colour_blocks_match_loop():
    cloud = make_cloud(1)
    cfg = HistogramConfig(rgb_bins=5, chroma_bins=6)
    for got, ref in zip(colour_blocks(cloud.rgb, cfg), ref_colour(cloud.rgb, cfg), strict=True):
        np.testing.assert_allclose(got, ref, atol=1e-9)


@pytest.mark.parametrize(
    "cfg",
    [HistogramConfig(), HistogramConfig(rgb_bins=4, power=1.0, weights=(1, 2, 0, 1, 0.5))],
)
def test_descriptor_matches_reference(cfg):
    cloud = make_cloud(2, 400)
    got = HistogramDescriptor(cfg).describe([cloud])[0]
    np.testing.assert_allclose(got, ref_descriptor(cloud, cfg), atol=1e-6)


def test_unit_norm_dim_and_dtype():
    d = HistogramDescriptor()
    x = d.describe([make_cloud(s) for s in range(4)])
    assert x.shape == (4, d.dim) and x.dtype == np.float32
    assert d.dim == 8**3 + 8**2 + 16 + 16 + 48
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-6)


def test_order_density_and_translation_invariance():
    d = HistogramDescriptor()
    cloud = make_cloud(3)
    base = d.describe([cloud])[0]
    perm = np.random.default_rng(0).permutation(len(cloud.xyz))
    shuffled = Cloud(cloud.xyz[perm], cloud.rgb[perm], cloud.label[perm])
    doubled = Cloud(
        np.concatenate([cloud.xyz] * 2),
        np.concatenate([cloud.rgb] * 2),
        np.zeros(2 * len(perm), np.int32),
    )
    moved = Cloud(cloud.xyz + np.float32([0.5, -0.25, 1.0]), cloud.rgb, cloud.label)
    for other in (shuffled, doubled, moved):
        np.testing.assert_allclose(d.describe([other])[0], base, atol=1e-5)


def test_deterministic_identical_and_different_clouds():
    d = HistogramDescriptor()
    a, b = make_cloud(4), make_cloud(5)
    x1 = d.describe([a, b, a])
    x2 = d.describe([a, b, a])
    assert np.array_equal(x1, x2)
    assert np.array_equal(x1[0], x1[2])  # identical clouds, identical descriptors
    assert np.linalg.norm(x1[0] - x1[1]) > 0.05
    # colour alone changes the descriptor, so does geometry alone
    recoloured = Cloud(a.xyz, (255 - a.rgb).astype(np.uint8), a.label)
    stretched = Cloud(a.xyz * np.float32([1.0, 0.3, 1.0]), a.rgb, a.label)
    for other in (recoloured, stretched):
        assert np.linalg.norm(d.describe([other])[0] - x1[0]) > 0.05
    # batching does not matter
    assert np.array_equal(d.describe([b])[0], x1[1])


def test_empty_cloud_and_bad_config_are_clear_errors():
    empty = Cloud(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint8), np.zeros(0, np.int32))
    with pytest.raises(ValueError, match=r"'scene0000_00/15'.*empty"):
        HistogramDescriptor().describe([empty], ["scene0000_00/15"])
    with pytest.raises(ValueError, match="rgb_bins"):
        HistogramConfig(rgb_bins=0)
    with pytest.raises(ValueError, match="weights"):
        HistogramConfig(weights=(0, 0, 0, 0, 0))


def test_config_is_json_ready():
    import json

    cfg = HistogramDescriptor().config()
    assert cfg["method"] == "histogram" and cfg["dim"] == HistogramDescriptor().dim
    assert set(cfg["weights"]) == {"rgb", "chroma", "brightness", "radius", "axes"}
    json.dumps(cfg)
