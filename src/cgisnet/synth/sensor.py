"""What a consumer RGB-D sensor does to the ideal images: depth noise, holes, range limits, and
colour noise and exposure."""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from cgisnet.synth.texture import KIND_GLASS, KIND_SCREEN


def depth_image_mm(
    z_m: np.ndarray,
    part: np.ndarray,
    kind_of_part: np.ndarray,
    rng: np.random.Generator,
    noise_per_m2: float,
    min_m: float,
    max_m: float,
    hole_fraction: float,
    edge_px: int = 1,
    albedo_of_part: np.ndarray | None = None,
    dark_dropout: float = 0.0,
    shiny_dropout: float = 0.0,
    far_dropout: float = 0.0,
) -> np.ndarray:
    """uint16 millimetre depth from the true depth `z_m` (H, W): Gaussian noise with standard
    deviation `noise_per_m2`·z², 0 outside [min_m, max_m], small random holes, dropouts in a band
    `edge_px` wide along depth edges and on window glass; then, where asked, dropouts on dark
    surfaces (`dark_dropout` on black, falling to 0 at albedo luminance 0.25; needs
    `albedo_of_part` (P, 3)), on screens (`shiny_dropout`) and far away (`far_dropout` at
    `max_m`, from 0 at 3 m), as a structured-light sensor loses them."""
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
    if edge_px > 1:  # a band along the silhouette, not only its pixels
        jump = ndimage.binary_dilation(jump, iterations=edge_px - 1)
    invalid |= jump & (rng.random((h, w)) < 0.5)
    glass = kind_of_part[part] == KIND_GLASS
    invalid |= glass & (rng.random((h, w)) < 0.85)
    if dark_dropout > 0 or shiny_dropout > 0 or far_dropout > 0:
        keep = np.ones((h, w), np.float32)
        if dark_dropout > 0 and albedo_of_part is not None:
            lum = albedo_of_part.astype(np.float32) @ np.float32([0.2126, 0.7152, 0.0722])
            dark = np.clip((0.25 - lum) / 0.25, 0, 1) * dark_dropout
            keep *= 1 - dark[part]
        if shiny_dropout > 0:
            keep *= 1 - shiny_dropout * (kind_of_part[part] == KIND_SCREEN)
        if far_dropout > 0 and max_m > 3.0:
            keep *= 1 - far_dropout * np.clip((z_m - 3.0) / (max_m - 3.0), 0, 1)
        invalid |= rng.random((h, w), dtype=np.float32) >= keep
    mm = np.rint(np.clip(z, 0.0, 65.535) * 1000.0)
    mm[invalid] = 0
    return mm.astype(np.uint16)


def color_image(
    rgb: np.ndarray, rng: np.random.Generator, noise_std: float, exposure: float | np.ndarray
) -> np.ndarray:
    """uint8 colour from the ideal colour `rgb` (H, W, 3) in [0, 1]: exposure gain (a number, or
    one per channel: white balance) and Gaussian noise of `noise_std` grey levels."""
    if not np.isscalar(exposure):
        exposure = np.asarray(exposure, np.float32)
    img = rgb * (255.0 * exposure) + noise_std * rng.standard_normal(rgb.shape, dtype=np.float32)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
