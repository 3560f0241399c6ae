"""Kernel-point dispositions: the stored file, its regeneration, per-KPConv orientation."""

from __future__ import annotations

import numpy as np
import torch

from cgisnet.kpconv.kernel_points import (
    disposition_energy,
    disposition_path,
    load_disposition,
    optimise_disposition,
    oriented_kernel_points,
)


def test_stored_disposition_shape_centre_and_ball():
    kp = load_disposition(15)
    assert disposition_path(15).is_file()
    assert kp.shape == (15, 3)
    np.testing.assert_array_equal(kp[0], 0.0)
    radii = np.linalg.norm(kp[1:], axis=1)
    assert np.all(radii < 1.0) and np.all(radii > 0.5)
    np.testing.assert_allclose(radii.mean(), 0.66, atol=1e-9)
    # Well spread: no two points closer than 0.5 (the official file's minimum gap is ≈0.59).
    gaps = np.linalg.norm(kp[:, None] - kp[None], axis=-1) + np.eye(15) * 9
    assert gaps.min() > 0.5


def test_stored_disposition_is_the_seeded_optimisation():
    np.testing.assert_allclose(optimise_disposition(15), load_disposition(15), atol=1e-9)


def test_optimisation_lowers_energy_against_random_starts():
    kp = optimise_disposition(7, num_candidates=4, num_steps=300, seed=3)
    rng = np.random.default_rng(0)
    random = rng.normal(size=(16, 7, 3))
    random[:, 0] = 0
    random *= 0.66 / np.linalg.norm(random[:, 1:], axis=-1).mean(axis=1)[:, None, None]
    assert disposition_energy(kp[None])[0] < disposition_energy(random).min()


def test_oriented_points_rotate_about_z_and_scale():
    radius = 0.1
    gen = torch.Generator().manual_seed(5)
    kp = oriented_kernel_points(15, radius, gen).double()
    unit = torch.from_numpy(load_disposition(15))
    # z is untouched by a z-rotation: equal to the unit z × radius up to the 0.01 noise.
    assert torch.allclose(kp[:, 2], unit[:, 2] * radius, atol=5 * 0.01 * radius)
    # Horizontal radii are preserved up to the noise as well.
    assert torch.allclose(
        kp[:, :2].norm(dim=1), unit[:, :2].norm(dim=1) * radius, atol=0.06 * radius
    )
    # Not the identity rotation for this seed.
    assert (kp[:, :2] - unit[:, :2] * radius).abs().max() > 0.2 * radius
    again = oriented_kernel_points(15, radius, torch.Generator().manual_seed(5))
    assert torch.equal(again, kp.float())
