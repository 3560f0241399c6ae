"""How stage-2 tuples are drawn (`TupleConfig`; the rules themselves: `data.tuples`)."""

from __future__ import annotations

from dataclasses import dataclass

OTHER_NEGATIVE_RULES = ("intended", "official")

OFFICIAL_SIZE_QUOTA: tuple[tuple[int, int], ...] = ((9000, 2**31 - 1), (7000, 8999), (5000, 6999))
"""The official bins (inclusive point-count ranges), at most one negative in each."""


@dataclass(frozen=True)
class TupleConfig:
    """How training tuples are drawn."""

    num_positives: int = 2
    """Positives per tuple (m = 2); anchors with fewer positives are skipped."""
    num_negatives: int = 6
    """Negatives per tuple (n = 6): one same-scan negative (when there is one), the rest from
    other scenes."""
    other_negative: str = "intended"
    """Rule for n*: "intended" (negative to the anchor and every negative) or "official"
    (the authors' code: a keyframe of the anchor's own scene)."""
    rescan_negatives: int = 0
    """How many of the cross-scene negatives are drawn from other scans of the anchor's scene
    instead (0 = the official rule: rescans are never negatives)."""
    size_quota: tuple[tuple[int, int], ...] | None = None
    """Inclusive point-count bins holding at most one negative each (`OFFICIAL_SIZE_QUOTA`
    reproduces the authors' GPU-memory control); None = no quota."""
    seed: int = 0
    """Seed of the anchor order and of every tuple (mixed with epoch and step)."""

    def __post_init__(self) -> None:
        if self.other_negative not in OTHER_NEGATIVE_RULES:
            raise ValueError(
                f"other_negative must be one of {OTHER_NEGATIVE_RULES}, got {self.other_negative!r}"
            )
        if self.num_positives < 1 or self.num_negatives < 1:
            raise ValueError("a tuple needs at least one positive and one negative")
        if not 0 <= self.rescan_negatives < self.num_negatives:
            raise ValueError(
                f"rescan_negatives must lie in [0, num_negatives), got {self.rescan_negatives}"
            )
