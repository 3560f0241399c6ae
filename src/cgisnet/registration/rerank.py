"""Re-ranking a ranked list by registration, and the pose it gives the query (pure geometry: the
database side is a list of prepared clouds and the entries' camera poses)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cgisnet.registration.cloud import RegCloud
from cgisnet.registration.config import RegistrationConfig
from cgisnet.registration.pose import query_camera_pose
from cgisnet.registration.register import Registration, register
from cgisnet.registration.threads import one_blas_thread


def rerank_order(registrations: Sequence[Registration]) -> list[int]:
    """Positions of `registrations` (in descriptor order) by registration score, best first;
    ties and failures (score 0) keep the descriptor's order. A permutation: nothing dropped."""
    return sorted(range(len(registrations)), key=lambda j: -registrations[j].score)


def rerank(
    query: RegCloud, candidates: Sequence[RegCloud], cfg: RegistrationConfig
) -> tuple[list[int], list[Registration]]:
    """(the new order as positions into `candidates`, each candidate's registration in the
    input order)."""
    with one_blas_thread():
        regs = [register(query, c, cfg) for c in candidates]
    return rerank_order(regs), regs


@dataclass(frozen=True)
class QueryPose:
    """The query's 6-DoF pose from its best registration, or why there is none."""

    pose: np.ndarray | None
    """(4, 4) camera-to-world pose in the world frame of the matched entry; None: no pose."""
    transform: np.ndarray | None
    """(4, 4) query cloud frame → the entry's cloud frame (the registration)."""
    score: float
    overlap: float
    trusted: bool
    """score >= the trusted-pose threshold (never for no pose)."""
    reason: str | None = None
    """Why there is no pose."""

    def to_json(self) -> dict:
        def mat(m):
            return None if m is None else [[float(v) for v in row] for row in m]

        return {
            "pose": mat(self.pose),
            "registration": mat(self.transform),
            "score": float(self.score),
            "overlap": float(self.overlap),
            "trusted": bool(self.trusted),
            "reason": self.reason,
        }


def pose_of(
    reg: Registration,
    query: RegCloud,
    target: RegCloud,
    target_pose: np.ndarray | None,
    trusted_score: float,
) -> QueryPose:
    """The query's camera pose in the world frame of `target` (whose camera-to-world pose is
    `target_pose`) from registration `reg`."""
    if not reg.ok:
        return QueryPose(None, None, 0.0, 0.0, False, reg.reason)
    if target_pose is None:
        return QueryPose(
            None,
            reg.transform,
            reg.score,
            reg.overlap,
            False,
            "the database entry records no camera pose",
        )
    pose = query_camera_pose(
        np.asarray(target_pose, np.float64),
        target.centroid_camera,
        reg.transform,
        query.centroid_camera,
    )
    return QueryPose(pose, reg.transform, reg.score, reg.overlap, reg.score >= trusted_score)
