"""Training tuples for stage 2 (docs/paper.md D.1, choice 4): anchor, positives, negatives, n*.

Built from the builder's `tuples/<split>.json` (per-scan positives < 2 m, negatives > 4 m) and,
for the size quota, point counts; keyframes are indices into `TupleSampler.keys` (their ids).

Per anchor a (scan s, scene S):
- **positives**: `num_positives` distinct picks from a's positives; anchors with fewer are skipped
  and counted (`skipped["fewer_positives"]`), as the official loader returns an empty batch.
- **negatives**: one pick from a's same-scan negatives (if it has any), the rest from other scenes:
  a uniformly random scan whose scene differs from S (so rescans of the same room are never
  negatives), then a uniformly random keyframe of it. Negatives within a tuple are distinct.
  With `rescan_negatives = k > 0` (not the paper's rule), k of those are instead uniformly random
  keyframes of uniformly random *other scans of S*: ScanNetPR's protocol counts a retrieval from
  a rescan as wrong, so this teaches what the test asks (a scan with no rescan draws none).
- **other negative n***:
  - `"intended"`: a keyframe of a scene that differs from S and from every negative's scene, so it
    is negative to all of them. Its scan is drawn first (uniformly among the scans of scenes ≠ S),
    and the cross-scene negatives are then drawn from the remaining scenes — the rule holds by
    construction (a split needs ≥ 3 scenes).
  - `"official"`: the authors' code as it runs (its acceptance test compares the candidate with the
    anchor and keeps it only when the scene is the *same*): a uniformly random keyframe of a
    uniformly random scan of S — possibly a's own scan, even a positive.
- **size quota** (optional, the official GPU-memory control): at most one negative per bin of
  ≥ 9000, 7000–8999, 5000–6999 points (smaller: unlimited), drawn among bins with room.

Randomness: epoch e's anchor order from `default_rng([seed, e])`, step i's tuple from
`default_rng([seed, e, i])`: a resumed run draws exactly the tuples it would have drawn.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from cgisnet.data.tuple_config import TupleConfig
from cgisnet.io.artifacts import PlaceTuples
from cgisnet.io.errors import InputError
from cgisnet.io.layout import keyframe_id

log = logging.getLogger(__name__)

DEFAULT_TUPLES = TupleConfig()


@dataclass(frozen=True)
class PlaceTuple:
    """Global keyframe indices of one tuple."""

    anchor: int
    positives: tuple[int, ...]
    negatives: tuple[int, ...]
    other_negative: int

    def members(self) -> list[int]:
        """In the official stacking order: [anchor, positives…, negatives…, n*]."""
        return [self.anchor, *self.positives, *self.negatives, self.other_negative]


class TupleSampler:
    """Draws `PlaceTuple`s of one split (see the module docstring for the rules)."""

    def __init__(
        self,
        tuples: PlaceTuples,
        cfg: TupleConfig = DEFAULT_TUPLES,
        num_points: Mapping[str, int] | None = None,
    ) -> None:
        self.cfg = cfg
        keys: list[str] = []
        scan_of: list[int] = []
        positives: list[np.ndarray] = []
        negatives: list[np.ndarray] = []
        scenes: list[str] = []
        self.scan_ids: list[str] = []
        self.scan_members: list[np.ndarray] = []
        for s_idx, (scan, entry) in enumerate(tuples.scans.items()):
            base = len(keys)
            keys += [keyframe_id(scan, f) for f in entry.frames]
            scan_of += [s_idx] * len(entry.frames)
            positives += [base + np.asarray(p, np.int64) for p in entry.positives]
            negatives += [base + np.asarray(n, np.int64) for n in entry.negatives]
            scenes.append(entry.scene)
            self.scan_ids.append(scan)
            self.scan_members.append(np.arange(base, base + len(entry.frames), dtype=np.int64))
        self.keys = keys
        self.scan_of = np.asarray(scan_of, np.int64)
        scene_names = sorted(set(scenes))
        self.scan_scene = np.array([scene_names.index(s) for s in scenes], np.int64)
        self.scene_names = scene_names
        self.scene_of = self.scan_scene[self.scan_of] if len(keys) else np.zeros(0, np.int64)
        self.positives, self.negatives = positives, negatives
        self.num_points = self._point_counts(num_points)
        self._check_scenes(tuples.path)
        has_pos = np.array([len(p) >= cfg.num_positives for p in positives], bool)
        self.anchors = np.flatnonzero(has_pos)
        self.skipped = {"fewer_positives": int((~has_pos).sum())}
        """Anchors left out of every epoch, by reason."""
        if len(self.anchors) == 0:
            raise InputError(
                f"{tuples.path}: no keyframe has {cfg.num_positives} positives; nothing to train on"
            )
        log.info(
            "tuples: %d anchors of %d keyframes (%d skipped: fewer than %d positives), %d scenes",
            len(self.anchors),
            len(keys),
            self.skipped["fewer_positives"],
            cfg.num_positives,
            len(scene_names),
        )

    def _point_counts(self, num_points: Mapping[str, int] | None) -> np.ndarray | None:
        if self.cfg.size_quota is None:
            return None
        if num_points is None:
            raise ValueError("size_quota needs the point count of every keyframe (num_points)")
        missing = [k for k in self.keys if k not in num_points]
        if missing:
            raise ValueError(
                f"size_quota: no point count for {len(missing)} keyframes, e.g. {missing[:3]}"
            )
        return np.array([int(num_points[k]) for k in self.keys], np.int64)

    def _check_scenes(self, path: object) -> None:
        """Stage 2 needs negatives from other scenes (the fewest an anchor draws from: all but its
        scene's, and the other negative's under the intended rule); `path` names the split."""
        need = 3 if self.cfg.other_negative == "intended" else 2
        if len(self.scene_names) < need:
            raise InputError(
                f"{path}: the split has {len(self.scene_names)} scene(s) "
                f"({', '.join(self.scene_names) or 'none'}); cross-scene negatives"
                + (" and the intended other negative" if need == 3 else "")
                + f" need at least {need}"
                + (" (other_negative='official' needs 2)" if need == 3 else "")
            )
        pool = int(np.sort(np.bincount(self.scene_of))[::-1][need - 1 :].sum())
        # At least this many come from other scenes: all but the same-scan one and the rescans.
        cross = max(1, self.cfg.num_negatives - 1 - self.cfg.rescan_negatives)
        if pool < cross:
            raise InputError(
                f"{path}: the split's scenes ({', '.join(self.scene_names)}) leave {pool} "
                f"keyframe(s) to draw {cross} of the {self.cfg.num_negatives} negatives from: "
                "lower tuples.num_negatives or train on more scenes"
            )

    def __len__(self) -> int:
        return len(self.anchors)

    # ------------------------------------------------------------------ drawing

    def epoch_anchors(self, epoch: int) -> np.ndarray:
        """The anchors of `epoch` in their (seeded) random order."""
        return self.anchors[np.random.default_rng([self.cfg.seed, epoch]).permutation(len(self))]

    def tuple_at(self, epoch: int, step: int) -> PlaceTuple:
        """The tuple of step `step` of `epoch` (a pure function of seed, epoch and step)."""
        anchors = self.epoch_anchors(epoch)
        return self.sample(
            int(anchors[step % len(anchors)]), np.random.default_rng([self.cfg.seed, epoch, step])
        )

    def epoch_tuples(self, epoch: int, limit: int | None = None) -> list[PlaceTuple]:
        """The tuples of one epoch (every anchor once; the first `limit` if given)."""
        anchors = self.epoch_anchors(epoch)
        count = len(anchors) if limit is None else min(int(limit), len(anchors))
        return [
            self.sample(int(anchors[i]), np.random.default_rng([self.cfg.seed, epoch, i]))
            for i in range(count)
        ]

    def sample(self, anchor: int, rng: np.random.Generator) -> PlaceTuple:
        """One tuple for `anchor` (which must have enough positives)."""
        cfg = self.cfg
        pos = self.positives[anchor]
        if len(pos) < cfg.num_positives:
            raise ValueError(f"anchor {self.keys[anchor]} has {len(pos)} positives")
        positives = tuple(int(p) for p in rng.choice(pos, cfg.num_positives, replace=False))
        room = self._quota_room()
        chosen: list[int] = []
        same_scan = self._eligible(self.negatives[anchor], room, chosen)
        if len(same_scan):
            chosen.append(self._take(int(rng.choice(same_scan)), room))
        a_scene = int(self.scene_of[anchor])
        if cfg.other_negative == "official":
            other = self._random_keyframe(np.flatnonzero(self.scan_scene == a_scene), rng)
            banned = {a_scene}
        else:
            other = self._random_keyframe(np.flatnonzero(self.scan_scene != a_scene), rng)
            banned = {a_scene} if other is None else {a_scene, int(self.scene_of[other])}
        if other is None:
            raise ValueError(f"anchor {self.keys[anchor]}: no scan to draw the other negative from")
        if cfg.rescan_negatives:
            own_scan = int(self.scan_of[anchor])
            rescans = np.flatnonzero(self.scan_scene == a_scene)
            rescans = rescans[rescans != own_scan]
            for _ in range(cfg.rescan_negatives):
                pick = self._random_keyframe(rescans, rng, room, exclude=chosen)
                if pick is None:
                    break
                chosen.append(self._take(pick, room))
        scan_pool = np.flatnonzero(~np.isin(self.scan_scene, sorted(banned)))
        while len(chosen) < cfg.num_negatives:
            pick = self._random_keyframe(scan_pool, rng, room, exclude=chosen)
            if pick is None:  # every candidate is used or over quota: a shorter tuple is wrong
                raise InputError(
                    f"anchor {self.keys[anchor]}: cannot draw {cfg.num_negatives} distinct "
                    "negatives (too few keyframes in other scenes, or a too tight size quota): "
                    "lower tuples.num_negatives"
                )
            chosen.append(self._take(pick, room))
        return PlaceTuple(anchor, positives, tuple(chosen), int(other))

    # ------------------------------------------------------------------ helpers

    def _quota_room(self) -> list[int] | None:
        return None if self.cfg.size_quota is None else [1] * len(self.cfg.size_quota)

    def _bin(self, index: int) -> int | None:
        assert self.num_points is not None and self.cfg.size_quota is not None
        n = self.num_points[index]
        for b, (lo, hi) in enumerate(self.cfg.size_quota):
            if lo <= n <= hi:
                return b
        return None

    def _eligible(self, candidates: np.ndarray, room: list[int] | None, used: Sequence[int]):
        candidates = np.asarray(candidates, np.int64)
        if used:
            candidates = candidates[~np.isin(candidates, np.asarray(used, np.int64))]
        if room is None or len(candidates) == 0:
            return candidates
        counts = self.num_points[candidates]
        ok = np.ones(len(candidates), bool)
        for (lo, hi), left in zip(self.cfg.size_quota, room, strict=True):
            if left <= 0:
                ok &= ~((counts >= lo) & (counts <= hi))
        return candidates[ok]

    def _take(self, index: int, room: list[int] | None) -> int:
        if room is not None:
            b = self._bin(index)
            if b is not None:
                room[b] -= 1
        return index

    def _random_keyframe(
        self,
        scan_pool: np.ndarray,
        rng: np.random.Generator,
        room: list[int] | None = None,
        exclude: Sequence[int] = (),
    ) -> int | None:
        """A uniformly random scan of `scan_pool` that has an eligible keyframe, then a uniformly
        random eligible keyframe of it (None if there is none)."""
        if len(scan_pool) == 0:
            return None
        for _ in range(64):  # rejection of scans without an eligible keyframe: same distribution
            members = self._eligible(
                self.scan_members[int(scan_pool[rng.integers(len(scan_pool))])], room, exclude
            )
            if len(members):
                return int(rng.choice(members))
        options = [(s, self._eligible(self.scan_members[s], room, exclude)) for s in scan_pool]
        options = [(s, m) for s, m in options if len(m)]
        if not options:
            return None
        _, members = options[int(rng.integers(len(options)))]
        return int(rng.choice(members))
