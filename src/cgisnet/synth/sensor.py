"""What a consumer RGB-D sensor does to the ideal images: depth noise, holes, range limits, and
colour noise and exposure."""

from __future__ import annotations

import numpy as np

from cgisnet.synth.texture import KIND_GLASS


def depth_image_mm(
    z_m: np.ndarray,
    part: np.ndarray,
    kind_of_part: np.ndarray,
    rng: np.random.Generator,
    noise_per_m2: float,
    min_m: float,
    max_m: float,
    hole_fraction: float,
) -> np.ndarray:
    """uint16 millimetre depth from the true depth `z_m` (H, W): Gaussian noise with standard
    deviation `noise_per_m2`·z², 0 outside [min_m, max_m], small random holes, dropouts along
    depth edges and on window glass."""
    h, w = z_m.shape
    z = z_m + (noise_per_m2 * z_m * z_m) * rng.standard_normal((h, w), dtype=np.float32)
    invalid = (z_m < min_m) | (z_m > max_m)
    if hole_fraction > 0:  # blobs of a few pixels: 4 × 4 cells, randomly shifted
        cells = rng.random((h // 4 + 2, w // 4 + 2)) < hole_fraction
        oy, ox = rng.integers(0, 4, 2)
        invalid |= np.repeat(np.repeat(cells, 4, 0), 4, 1)[oy : oy + h, ox : ox + w]
    # Structured-light sensors lose depth at object silhouettes (another part, much farther or
    # nearer; a floor seen at a grazing angle is no silhouette) and on glass.
    jump = np.zeros((h, w), bool)
    dz_x = (np.abs(np.diff(z_m, axis=1)) > 0.04 * z_m[:, 1:]) & (part[:, 1:] != part[:, :-1])
    dz_y = (np.abs(np.diff(z_m, axis=0)) > 0.04 * z_m[1:, :]) & (part[1:, :] != part[:-1, :])
    jump[:, 1:] |= dz_x
    jump[1:, :] |= dz_y
    invalid |= jump & (rng.random((h, w)) < 0.5)
    glass = kind_of_part[part] == KIND_GLASS
    invalid |= glass & (rng.random((h, w)) < 0.85)
    mm = np.rint(np.clip(z, 0.0, 65.535) * 1000.0)
    mm[invalid] = 0
    return mm.astype(np.uint16)


def color_image(
    rgb: np.ndarray, rng: np.random.Generator, noise_std: float, exposure: float
) -> np.ndarray:
    """uint8 colour from the ideal colour `rgb` (H, W, 3) in [0, 1]: exposure gain and Gaussian
    noise of `noise_std` grey levels."""
    img = rgb * (255.0 * exposure) + noise_std * rng.standard_normal(rgb.shape, dtype=np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
