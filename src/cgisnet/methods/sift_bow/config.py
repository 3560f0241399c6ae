"""The SIFT + BoW settings (`SiftBowConfig`) and their presets.

The CGiS-Net authors recorded none of their SIFT + BoW settings (docs/baselines.md), so every
choice here is ours, each a field with its reason.
"""

from __future__ import annotations

from dataclasses import dataclass

SIFT_DIM = 128


@dataclass(frozen=True)
class SiftBowConfig:
    """SIFT + BoW settings: the image, SIFT, the vocabulary and how it is learnt."""

    image_width: int = 640
    """Width the grey image is resized to before SIFT (0, with image_height 0: keep the image's
    own size). ScanNet colour frames are 1296 x 968; 640 x 480 halves them, as is usual."""
    image_height: int = 480
    """Height the grey image is resized to (0, with image_width 0: keep the image's size)."""
    root_sift: bool = False
    """RootSIFT (L1-normalise, square root) instead of plain SIFT. Off by default: the paper's
    baseline is named plain "SIFT + BoW"; RootSIFT is the known improvement, as an option."""
    max_keypoints: int = 0
    """OpenCV's nfeatures: keep the n strongest keypoints of an image (0 = every keypoint)."""
    octave_layers: int = 3
    """OpenCV's nOctaveLayers (its default)."""
    contrast_threshold: float = 0.04
    """OpenCV's contrastThreshold (its default): weaker DoG extrema are dropped."""
    edge_threshold: float = 10.0
    """OpenCV's edgeThreshold (its default): edge-like extrema are dropped."""
    sigma: float = 1.6
    """OpenCV's sigma of the first octave's Gaussian (its default)."""
    vocabulary_size: int = 4096
    """Number of visual words K (the descriptor's length)."""
    max_images: int = 1000
    """Training images the vocabulary is learnt from, drawn at random (seeded) from the split
    (0 = every keyframe of the split)."""
    descriptors_per_image: int = 200
    """At most this many descriptors of each image (drawn at random, seeded) join k-means."""
    max_descriptors: int = 200_000
    """At most this many descriptors in all (drawn at random, seeded, from the per-image draws)."""
    kmeans_iterations: int = 20
    """Lloyd iterations of faiss's k-means (initialised from random descriptors, seeded)."""
    seed: int = 0
    """Seed of the image draw, the descriptor draws and k-means."""

    def __post_init__(self) -> None:
        w, h = self.image_width, self.image_height
        if (w == 0) != (h == 0) or (w != 0 and min(w, h) < 16):
            raise ValueError(f"image_width x image_height: both >= 16 or both 0, got {w} x {h}")
        if self.max_keypoints < 0:
            raise ValueError(f"max_keypoints must be >= 0, got {self.max_keypoints}")
        if self.octave_layers < 1:
            raise ValueError(f"octave_layers must be >= 1, got {self.octave_layers}")
        for name in ("contrast_threshold", "edge_threshold", "sigma"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not 2 <= self.vocabulary_size <= 1 << 20:
            raise ValueError(f"vocabulary_size must be in [2, 2^20], got {self.vocabulary_size}")
        if self.max_images < 0:
            raise ValueError(f"max_images must be >= 0 (0 = all), got {self.max_images}")
        if self.descriptors_per_image < 1:
            raise ValueError(
                f"descriptors_per_image must be >= 1, got {self.descriptors_per_image}"
            )
        if self.max_descriptors < self.vocabulary_size:
            raise ValueError(
                f"max_descriptors ({self.max_descriptors}) must be >= vocabulary_size "
                f"({self.vocabulary_size}): k-means needs a descriptor per word at least"
            )
        if self.kmeans_iterations < 1:
            raise ValueError(f"kmeans_iterations must be >= 1, got {self.kmeans_iterations}")
        if not 0 <= self.seed < 1 << 31:  # faiss takes a C int
            raise ValueError(f"seed must be in [0, 2^31), got {self.seed}")


PRESETS: dict[str, SiftBowConfig] = {
    "default": SiftBowConfig(),
    # The demo world: 320 x 240 images of smooth synthetic rooms. At 640 x 480 SIFT finds about
    # 3x the keypoints it finds at 320 x 240 (~15-140 an image); a few hundred train keyframes,
    # every one of them; fewer words, as an image holds few.
    "demo": SiftBowConfig(vocabulary_size=256, max_images=0, max_descriptors=100_000),
    # Tests: the tiny world's 96 x 72 images at twice their size (~2.5x the keypoints), 32 words.
    "tiny": SiftBowConfig(
        image_width=192,
        image_height=144,
        vocabulary_size=32,
        max_images=0,
        descriptors_per_image=100,
        max_descriptors=10_000,
        kmeans_iterations=10,
    ),
}
