"""Where am I? A query's places re-ranked by registration, and its 6-DoF pose.

`locate(recognizer, clouds, cfg)`: the descriptor's top places (`PlaceRecognizer.query`), the
top `cfg.k` registered to the query and re-ordered by registration score (ties and failures keep
the descriptor's order; nothing is dropped), and the pose of the query from the best
registration: its camera-to-world pose in the world frame of the matched entry, the score, and
whether it is trusted. A query with too few points or no overlap gets no pose, with the reason.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from cgisnet.io.cloud import Cloud
from cgisnet.io.errors import ConfigError
from cgisnet.query.database_clouds import entry_clouds, has_point_features
from cgisnet.query.recognizer import Match, PlaceRecognizer
from cgisnet.registration.cloud import prepare_clouds
from cgisnet.registration.config import DEFAULT_TRUSTED_SCORE, RerankConfig
from cgisnet.registration.rerank import QueryPose, pose_of, rerank
from cgisnet.retrieval.describer import check_descriptors


@dataclass(frozen=True)
class Located:
    """One query's re-ranked places and pose."""

    matches: list[Match]
    """The places, re-ranked (ranks renumbered; the descriptor's rank is `descriptor_rank`)."""
    descriptor_rank: list[int]
    """Each match's rank by descriptor alone."""
    scores: list[float | None]
    """Each match's registration score (None beyond the re-ranked top K)."""
    pose: QueryPose
    """The query's pose from its best registration, or why there is none."""

    def to_json(self) -> dict:
        return {
            "pose": {**self.pose.to_json(), "key": _key(self.matches[0]) if self.matches else None},
            "matches": [
                {
                    "rank": m.rank,
                    "descriptor_rank": r,
                    "key": _key(m),
                    "distance": m.distance,
                    "score": s,
                }
                for m, r, s in zip(self.matches, self.descriptor_rank, self.scores, strict=True)
            ],
        }


def _key(m: Match) -> str:
    return str(m.metadata.get("key", m.index))


class Locator:
    """A recognizer with its database's registration keypoints at hand."""

    def __init__(self, recognizer: PlaceRecognizer, folder, cfg: RerankConfig) -> None:
        if cfg.k < 1:
            raise ConfigError("locating a query needs rerank.k >= 1 (e.g. --rerank 10)")
        reg = cfg.registration
        if reg.features == "network" and not has_point_features(recognizer.describer):
            raise ConfigError(
                f"rerank.registration.features='network' needs a method whose network gives "
                f"every point a feature (CGiS-Net), not {recognizer.describer.name!r}"
            )
        self.recognizer, self.cfg = recognizer, cfg
        self.threshold = DEFAULT_TRUSTED_SCORE if cfg.trusted_score is None else cfg.trusted_score
        self.entries, self.source = entry_clouds(
            folder, recognizer.database, reg, recognizer.describer
        )

    def locate(
        self, clouds: Sequence[Cloud], k: int, keys: Sequence[str] | None = None
    ) -> list[Located]:
        """Each cloud's top max(k, K) places, the top K re-ranked, and its pose."""
        rec, reg = self.recognizer, self.cfg.registration
        keys = None if keys is None else list(keys)
        points = None
        if reg.features == "network":
            x, points = rec.describer.describe_points(list(clouds), keys)
            x = check_descriptors(x, len(clouds), rec.describer.dim, rec.describer.name)
        else:
            x = rec.describe(clouds, keys)
        found = rec.query_descriptors(x, max(k, self.cfg.k))
        queries = prepare_clouds(list(clouds), reg, points)
        return [self._one(q, m) for q, m in zip(queries, found, strict=True)]

    def _one(self, query, matches: list[Match]) -> Located:
        top = matches[: self.cfg.k]
        order, regs = rerank(query, [self.entries[m.index] for m in top], self.cfg.registration)
        ranked = [top[j] for j in order] + matches[self.cfg.k :]
        scores: list[float | None] = [regs[j].score for j in order]
        scores += [None] * (len(ranked) - len(top))
        if top:
            best = top[order[0]]
            pose_matrix = best.metadata.get("pose")
            target_pose = None if pose_matrix is None else np.asarray(pose_matrix, np.float64)
            pose = pose_of(
                regs[order[0]], query, self.entries[best.index], target_pose, self.threshold
            )
        else:
            pose = QueryPose(None, None, 0.0, 0.0, False, "the database returned no place")
        return Located(
            [replace(m, rank=r + 1) for r, m in enumerate(ranked)],
            [m.rank for m in ranked],
            scores,
            pose,
        )
