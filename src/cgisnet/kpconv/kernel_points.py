"""Kernel-point dispositions: K points in the unit ball, point 0 fixed at the centre.

The disposition is made once by our own repulsion optimisation (`optimise_disposition`, fixed seed)
and stored beside this module as `kernel_points_k{K}.npy`; `load_disposition` reads it (and makes
it, without writing, for a K that has no stored file). Each KPConv then draws its own copy:
N(0, 0.01²) noise on the unit disposition, scaled by the block radius, rotated by a random angle
about the z axis only (docs/paper.md A.4: what the official code does for `fixed='center'`).

Energy minimised (per candidate): Σ_{i<j} 1/‖p_i − p_j‖ + 5 Σ_i ‖p_i‖² — mutual repulsion held
together by a quadratic well. The result is rescaled so that the mean distance of the free points to
the centre is `radius_ratio` (0.66, as the official dispositions: 12 points at ≈0.661, 2 at ≈0.654).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import torch

logger = logging.getLogger(__name__)

PACKAGE_DIR = Path(__file__).resolve().parent
RADIUS_RATIO = 0.66
DEFAULT_SEED = 20210524
NOISE_STD = 0.01


def disposition_path(num_points: int) -> Path:
    """Where the stored disposition of `num_points` kernel points lives."""
    return PACKAGE_DIR / f"kernel_points_k{num_points:d}.npy"


def disposition_energy(points: np.ndarray) -> np.ndarray:
    """Energy of candidates `points` (C, K, 3): Coulomb repulsion + 5·‖p‖² well, shape (C,)."""
    diff = points[:, :, None, :] - points[:, None, :, :]
    dist = np.sqrt(np.sum(diff**2, axis=-1))
    k = points.shape[1]
    iu = np.triu_indices(k, 1)
    return np.sum(1.0 / dist[:, iu[0], iu[1]], axis=1) + 5.0 * np.sum(points**2, axis=(1, 2))


def optimise_disposition(
    num_points: int = 15,
    num_candidates: int = 32,
    num_steps: int = 1500,
    seed: int = DEFAULT_SEED,
    radius_ratio: float = RADIUS_RATIO,
) -> np.ndarray:
    """Repulsion optimisation of `num_candidates` random starts; returns the best (K, 3) float64.

    Point 0 stays at the origin. Steps follow the negative energy gradient, each move clipped to
    0.05 (so close pairs cannot explode) with a slowly decaying step size; the candidate with the
    lowest final energy wins and is rescaled to a mean free-point radius of `radius_ratio`.
    """
    if num_points < 2:
        raise ValueError(f"need at least 2 kernel points, got {num_points}")
    rng = np.random.default_rng(seed)
    # Uniform starts inside a ball of radius 1/√2 (rejection sampling, vectorised per candidate).
    starts = rng.uniform(-1.0, 1.0, size=(num_candidates, 8 * num_points, 3))
    inside = np.sum(starts**2, axis=-1) < 0.5
    order = np.argsort(~inside, axis=1, kind="stable")[:, :num_points]
    pts = np.take_along_axis(starts, order[:, :, None], axis=1)
    pts[:, 0, :] = 0.0
    step_size = 1e-2
    for _ in range(num_steps):
        diff = pts[:, :, None, :] - pts[:, None, :, :]
        d2 = np.sum(diff**2, axis=-1)
        np.einsum("ckk->ck", d2)[...] = np.inf  # no self-repulsion
        # d/dp_i of Σ 1/d_ij = −Σ_j (p_i − p_j)/d³; the well adds 10·p_i.
        grad = -np.sum(diff / d2[..., None] ** 1.5, axis=2) + 10.0 * pts
        norm = np.linalg.norm(grad, axis=-1, keepdims=True)
        move = np.minimum(step_size * norm, 0.05) * grad / (norm + 1e-12)
        move[:, 0, :] = 0.0
        pts -= move
        step_size *= 0.9995
    best = int(np.argmin(disposition_energy(pts)))
    kp = pts[best]
    kp *= radius_ratio / np.mean(np.linalg.norm(kp[1:], axis=1))
    return kp


def load_disposition(num_points: int = 15) -> np.ndarray:
    """Unit-scale disposition (K, 3) float64: the stored file, or a fresh optimisation without one."""
    path = disposition_path(num_points)
    if path.is_file():
        kp = np.load(path)
        if kp.shape != (num_points, 3):
            raise ValueError(f"{path}: expected shape ({num_points}, 3), found {kp.shape}")
        return kp
    logger.info(
        "no stored disposition for K=%d, optimising one (seed %d)", num_points, DEFAULT_SEED
    )
    return optimise_disposition(num_points)


def write_disposition(num_points: int = 15) -> Path:
    """Optimise and store the disposition for `num_points` (atomic write). Used once, by hand."""
    path = disposition_path(num_points)
    tmp = path.with_suffix(".tmp.npy")
    np.save(tmp, optimise_disposition(num_points))
    tmp.replace(path)
    return path


def oriented_kernel_points(
    num_points: int, radius_m: float, generator: torch.Generator | None = None
) -> torch.Tensor:
    """One KPConv's kernel points (K, 3) float32: noisy, scaled by `radius_m`, z-rotated.

    Order as the official `load_kernels`: noise at unit scale, then scale, then rotation.
    """
    unit = torch.from_numpy(load_disposition(num_points))
    theta = float(torch.rand((), generator=generator, dtype=torch.float64)) * 2.0 * np.pi
    noise = torch.randn(unit.shape, generator=generator, dtype=torch.float64) * NOISE_STD
    c, s = np.cos(theta), np.sin(theta)
    rot = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
    # Row vectors times R, as the official np.matmul(points, R).
    return (((unit + noise) * radius_m) @ rot).to(torch.float32)
