"""Max pooling and nearest upsampling against plain loops."""

from __future__ import annotations

import torch

from cgisnet.kpconv.pooling import closest_pool, max_pool


def loop_max_pool(x, pools, shadow_as_zero):
    """Per query, per channel: max over the row's real neighbours (0 if none), or — the official
    way — with every shadow slot read as 0."""
    n_s, c = x.shape
    out = torch.empty(len(pools), c, dtype=x.dtype)
    for i, row in enumerate(pools.tolist()):
        for ch in range(c):
            values = [float(x[j, ch]) for j in row if j < n_s]
            if shadow_as_zero and len(values) < len(row):
                values.append(0.0)
            out[i, ch] = max(values) if values else 0.0
    return out


def test_max_pool_matches_loop_in_both_shadow_modes():
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(30, 6, generator=gen) - 1.0  # mostly negative: shadow zeros matter
    pools = torch.randint(0, 30, (12, 5), generator=gen)
    pools[::3, -2:] = 30  # some shadow slots
    pools[4] = 30  # a row without any neighbour
    torch.testing.assert_close(max_pool(x, pools), loop_max_pool(x, pools, False))
    official = max_pool(x, pools, shadow_as_zero=True)
    torch.testing.assert_close(official, loop_max_pool(x, pools, True))
    assert torch.all(official[::3] >= 0)
    assert torch.any(max_pool(x, pools)[::3] < 0)
    # Extra shadow columns (as batching with a wider cloud adds) change nothing by default.
    padded = torch.cat([pools, torch.full((12, 4), 30)], dim=1)
    torch.testing.assert_close(max_pool(x, padded), max_pool(x, pools))


def test_max_pool_gradient_goes_to_the_winner():
    gen = torch.Generator().manual_seed(1)
    x = torch.randn(20, 4, dtype=torch.float64, generator=gen, requires_grad=True)
    pools = torch.randint(0, 21, (9, 6), generator=gen)
    assert torch.autograd.gradcheck(lambda t: max_pool(t, pools), (x,), fast_mode=True)
    g = torch.randn(9, 4, dtype=torch.float64, generator=gen)
    (max_pool(x, pools) * g).sum().backward()
    ref = torch.zeros_like(x)
    xp = torch.cat([x.detach(), torch.full((1, 4), -torch.inf, dtype=x.dtype)])
    for i, row in enumerate(pools.tolist()):
        for ch in range(4):
            j = max(row, key=lambda r, ch=ch: (float(xp[r, ch]), -row.index(r)))
            if j < 20:
                ref[j, ch] += g[i, ch]
    torch.testing.assert_close(x.grad, ref)


def test_closest_pool_copies_the_first_column_and_zeros_for_shadow():
    x = torch.arange(12, dtype=torch.float32).view(4, 3)
    ups = torch.tensor([[2, 0], [4, 4], [0, 1], [3, 2], [1, 4]])
    got = closest_pool(x, ups)
    ref = torch.stack([x[2], torch.zeros(3), x[0], x[3], x[1]])
    torch.testing.assert_close(got, ref)


def test_empty_pool():
    assert max_pool(torch.randn(5, 3), torch.zeros((0, 1), dtype=torch.int64)).shape == (0, 3)
