"""Random descriptors: unit, seeded by (seed, key), independent of batch, order and content."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from cgisnet.io.cloud import Cloud
from cgisnet.methods.random import RandomConfig, RandomDescriptor, key_seed


def cloud(n: int = 10, seed: int = 0) -> Cloud:
    rng = np.random.default_rng(seed)
    return Cloud(
        rng.normal(size=(n, 3)).astype(np.float32),
        rng.integers(0, 256, (n, 3)).astype(np.uint8),
        np.zeros(n, np.int32),
    )


KEYS = [f"scene{s:04d}_00/{15 * i}" for s in range(3) for i in range(20)]


def test_unit_rows_and_dim():
    d = RandomDescriptor()
    x = d.describe([cloud()] * len(KEYS), KEYS)
    assert d.dim == 256 and x.shape == (len(KEYS), 256) and x.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(x, axis=1), 1.0, atol=1e-6)


def test_independent_of_batch_order_and_content():
    d = RandomDescriptor()
    x = d.describe([cloud()] * len(KEYS), KEYS)
    order = np.random.default_rng(1).permutation(len(KEYS))
    shuffled = d.describe([cloud(5 + i, i) for i in range(len(KEYS))], [KEYS[i] for i in order])
    assert np.array_equal(shuffled, x[order])
    one = d.describe([cloud(99, 7)], [KEYS[11]])
    assert np.array_equal(one[0], x[11])


def test_keys_and_seed_decide_the_vector():
    a = RandomDescriptor().describe([cloud()] * len(KEYS), KEYS)
    b = RandomDescriptor(RandomConfig(seed=1)).describe([cloud()] * len(KEYS), KEYS)
    assert not np.allclose(a, b)
    assert len({row.tobytes() for row in a}) == len(KEYS)  # every key its own vector
    # uniform on the sphere: pairwise cosines are near 0 on average
    cos = a @ a.T
    off = cos[~np.eye(len(KEYS), dtype=bool)]
    assert abs(off.mean()) < 0.02 and np.abs(off).max() < 0.4


def test_seed_is_stable_across_processes():
    """No use of Python's salted hash(): another interpreter derives the same seed."""
    code = "from cgisnet.methods.random import key_seed; print(key_seed('scene0001_00/30', 3))"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={"PYTHONHASHSEED": "123"},
    ).stdout
    assert int(out) == key_seed("scene0001_00/30", 3)
    assert key_seed("a", 0) != key_seed("a", 1) != key_seed("b", 1)


def test_keys_are_required():
    with pytest.raises(ValueError, match="needs a key"):
        RandomDescriptor().describe([cloud()])
    with pytest.raises(ValueError, match="2 clouds but 1 keys"):
        RandomDescriptor().describe([cloud(), cloud()], ["x"])
    with pytest.raises(ValueError, match="dim"):
        RandomConfig(dim=0)
