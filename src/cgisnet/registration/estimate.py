"""From local features to a rigid transform: correspondences, Kabsch, RANSAC, spectral.

A correspondence is a pair (query keypoint i, database keypoint j). `spectral` is SpectralGV's
verification (Vidanapathirana et al., RA-L 2023; Leordeanu and Hebert, ICCV 2005): two correct
correspondences keep the distance between their points, so the matrix
M[a, b] = max(0, 1 − (|p_a − p_b| − |q_a − q_b|)² / τ²) has one dense block of the consistent
pairs; its leading eigenvector picks them and its eigenvalue measures them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Estimate:
    """A robust estimate: the transform (query frame → database frame) and its support."""

    transform: np.ndarray
    """(4, 4) float64."""
    inliers: int
    """Correspondences within the inlier distance."""
    score: float
    """The estimator's own measure: inliers (RANSAC) or the leading eigenvalue (spectral)."""


def mutual_matches(
    query: np.ndarray, target: np.ndarray, limit: int, unit: bool = False, mutual: bool = True
) -> np.ndarray:
    """(C, 2) int64 mutual nearest neighbours in feature space (L2; inner product for
    `unit`-norm features), the `limit` closest, from one matrix product."""
    if len(query) == 0 or len(target) == 0:
        return np.zeros((0, 2), np.int64)
    q, t = np.asarray(query, np.float32), np.asarray(target, np.float32)
    sim = q @ t.T  # unit features: the inner product; else -|q - t|² up to a row constant
    if not unit:
        sim -= 0.5 * np.einsum("ij,ij->i", t, t)[None]
    fwd = sim.argmax(axis=1)
    back_sim = q.T if unit else np.concatenate([q, np.ones((len(q), 1), np.float32)], 1).T
    back_t = t if unit else np.concatenate([t, np.ones((len(t), 1), np.float32)], 1)
    if not unit:  # -|q - t|² up to a column constant, with the query's norm folded in
        back_sim = back_sim.copy()
        back_sim[-1] = -0.5 * np.einsum("ij,ij->i", q, q)
    back = (back_t @ back_sim).argmax(axis=1)
    dist = -sim[np.arange(len(q)), fwd]
    i = np.flatnonzero(back[fwd] == np.arange(len(query))) if mutual else np.arange(len(q))
    order = np.argsort(dist[i], kind="stable")[:limit]
    i = i[order]
    return np.stack([i, fwd[i]], axis=1).astype(np.int64)


def kabsch(src: np.ndarray, dst: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """(4, 4) rigid transform minimising Σ w |R src + t − dst|² (batched: (B, n, 3) → (B, 4, 4))."""
    src, dst = np.asarray(src, np.float64), np.asarray(dst, np.float64)
    single = src.ndim == 2
    if single:
        src, dst = src[None], dst[None]
        weights = None if weights is None else np.asarray(weights, np.float64)[None]
    w = np.ones(src.shape[:2]) if weights is None else weights
    w = w / np.maximum(w.sum(axis=1, keepdims=True), 1e-12)
    cs = np.einsum("bn,bni->bi", w, src)
    cd = np.einsum("bn,bni->bi", w, dst)
    h = np.einsum("bn,bni,bnj->bij", w, src - cs[:, None], dst - cd[:, None])
    u, _, vt = np.linalg.svd(h)
    d = np.sign(
        np.linalg.det(np.einsum("bij,bjk->bik", vt.transpose(0, 2, 1), u.transpose(0, 2, 1)))
    )
    fix = np.ones((len(src), 3))
    fix[:, 2] = np.where(d == 0, 1.0, d)
    r = np.einsum("bji,bj,bkj->bik", vt, fix, u)
    out = np.tile(np.eye(4), (len(src), 1, 1))
    out[:, :3, :3] = r
    out[:, :3, 3] = cd - np.einsum("bij,bj->bi", r, cs)
    return out[0] if single else out


def apply(transform: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """(N, 3) points moved by a (4, 4) transform."""
    return xyz @ transform[:3, :3].T + transform[:3, 3]


def _refit(src: np.ndarray, dst: np.ndarray, transform: np.ndarray, tol: float) -> Estimate:
    """Kabsch on the inliers of `transform`, twice; the final inlier count."""
    for _ in range(2):
        inl = np.linalg.norm(apply(transform, src) - dst, axis=1) < tol
        if inl.sum() < 3:
            break
        transform = kabsch(src[inl], dst[inl])
    inl = np.linalg.norm(apply(transform, src) - dst, axis=1) < tol
    return Estimate(transform, int(inl.sum()), float(inl.sum()))


def ransac(
    src: np.ndarray, dst: np.ndarray, tol: float, iterations: int, rng: np.random.Generator
) -> Estimate | None:
    """RANSAC over 3-correspondence samples, all hypotheses at once; samples whose three lengths
    disagree by more than `tol` are dropped before they are fitted. None: fewer than 3 pairs."""
    n = len(src)
    if n < 3:
        return None
    idx = rng.integers(0, n, size=(iterations, 3))
    idx = idx[(idx[:, 0] != idx[:, 1]) & (idx[:, 1] != idx[:, 2]) & (idx[:, 0] != idx[:, 2])]
    ps, pd = src[idx], dst[idx]
    ok = np.ones(len(idx), bool)
    for a, b in ((0, 1), (1, 2), (0, 2)):
        ls = np.linalg.norm(ps[:, a] - ps[:, b], axis=1)
        ld = np.linalg.norm(pd[:, a] - pd[:, b], axis=1)
        ok &= (np.abs(ls - ld) < tol) & (ls > tol)
    if not ok.any():
        return Estimate(np.eye(4), 0, 0.0)
    hyp = kabsch(ps[ok], pd[ok])
    moved = np.matmul(hyp[:, :3, :3], src.T) + hyp[:, :3, 3:]  # (B, 3, n)
    counts = (np.square(moved - dst.T[None]).sum(axis=1) < tol * tol).sum(axis=1)
    return _refit(src, dst, hyp[int(np.argmax(counts))], tol)


def spectral(src: np.ndarray, dst: np.ndarray, tol: float, iterations: int = 30) -> Estimate | None:
    """SpectralGV's verification: the leading eigenvector of the length-consistency matrix
    (power iteration), its consistent set grown greedily in eigenvector order, Kabsch on it.
    `score` is the leading eigenvalue. None: fewer than 3 pairs."""
    n = len(src)
    if n < 3:
        return None
    ds = np.linalg.norm(src[:, None] - src[None], axis=2)
    dd = np.linalg.norm(dst[:, None] - dst[None], axis=2)
    m = np.maximum(0.0, 1.0 - ((ds - dd) / tol) ** 2)
    np.fill_diagonal(m, 0.0)
    v = np.ones(n) / np.sqrt(n)
    for _ in range(iterations):
        nv = m @ v
        norm = np.linalg.norm(nv)
        if norm == 0:
            return Estimate(np.eye(4), 0, 0.0)
        v = nv / norm
    eigenvalue = float(v @ m @ v)
    consistent = m > 0
    chosen = np.zeros(n, bool)
    for a in np.argsort(-v, kind="stable"):
        if v[a] <= 0.1 * v.max():
            break
        if not chosen.any() or consistent[a, chosen].all():
            chosen[a] = True
    if chosen.sum() < 3:
        return Estimate(np.eye(4), int(chosen.sum()), eigenvalue)
    fitted = _refit(src, dst, kabsch(src[chosen], dst[chosen]), tol)
    return Estimate(fitted.transform, fitted.inliers, eigenvalue)
