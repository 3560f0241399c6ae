"""A whole synthetic world in ScanNet v2's layout.

```
OUT/scans/scene0000_00/ ...          train + val scans, with annotations
OUT/scans_test/scene0007_00/ ...     test scans, without annotation files
OUT/scannetv2-labels.combined.tsv    raw category → NYU40 for every category used
OUT/scannetv2_{train,val,test}.txt   split lists (by scene)
OUT/world.json                       seed, resolved config, per scene: room type, split, scans
```
Scans are generated in parallel (`workers` processes, `io.workers`: they die with the command, so a
killed run leaves none writing); every scan draws from its own seed, so the bytes do not depend on
the number of workers. A finished scan has a marker file written last; re-running skips finished
scans unless `overwrite` (and redoes a scan a killed run left half-written).
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from cgisnet.io.files import refuse_symlinks
from cgisnet.io.folder_lock import FolderLock
from cgisnet.io.jsonio import write_if_changed
from cgisnet.io.workers import worker_pool
from cgisnet.scannet import SPLITS, LabelRow, split_file_name, write_label_map, write_split
from cgisnet.synth.capture import (
    IN_PROGRESS,
    MARKER,
    ScanJob,
    config_digest,
    generate_scan,
    read_marker,
)
from cgisnet.synth.catalogue import CATEGORIES, nyu40_class
from cgisnet.synth.config import SynthConfig
from cgisnet.synth.rooms import ROOM_TYPES

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScenePlan:
    """A scene: its room type, split and scans."""

    scene_id: str
    room_type: str
    style: int
    split: str
    jobs: tuple[ScanJob, ...]


def assign_splits(num_scenes: int, cfg: SynthConfig, rng: np.random.Generator) -> list[str]:
    """Split of each scene: deterministic, about the configured fractions, and every split
    non-empty when there are at least 3 scenes."""
    n_val = round(cfg.val_fraction * num_scenes)
    n_test = round((1 - cfg.train_fraction - cfg.val_fraction) * num_scenes)
    if num_scenes >= 3:
        n_val, n_test = max(1, n_val), max(1, n_test)
        while n_val + n_test > num_scenes - 1:  # keep a train scene
            if n_val >= n_test:
                n_val -= 1
            else:
                n_test -= 1
    else:
        n_val, n_test = num_scenes - 1, 0
    order = rng.permutation(num_scenes)
    splits = ["train"] * num_scenes
    for k in order[:n_val]:
        splits[k] = "val"
    for k in order[n_val : n_val + n_test]:
        splits[k] = "test"
    return splits


def scan_counts(splits: list[str], cfg: SynthConfig) -> list[int]:
    """Scans of each scene. Val and test rooms: `scans_per_eval_scene` (1 by default, as
    ScanNetPR's test split). Train rooms: `scans_per_scene`, or with `train_scans_mean` a count in
    1 .. `scans_per_scene` per room, drawn from (seed, room) (1 + a binomial of that mean) and then
    nudged, rooms in a seeded order, until the split holds round(mean × train rooms) scans: a
    spread of single scans and rescans like ScanNet's, with the mean exact in a small world too."""
    counts = [cfg.scans_per_scene if sp == "train" else cfg.scans_per_eval_scene for sp in splits]
    train = [s for s, sp in enumerate(splits) if sp == "train"]
    top = cfg.scans_per_scene
    if cfg.train_scans_mean is None or not train or top == 1:
        return counts
    mean = min(cfg.train_scans_mean, float(top))
    for s in train:
        draw = np.random.default_rng([cfg.seed, s, 0x5CA2])
        counts[s] = 1 + int(draw.binomial(top - 1, (mean - 1) / (top - 1)))
    target = round(mean * len(train))
    order = [train[k] for k in np.random.default_rng([cfg.seed, 0x5CA3]).permutation(len(train))]
    while sum(counts[s] for s in train) != target:
        step = 1 if sum(counts[s] for s in train) < target else -1
        for s in order:
            if 1 <= counts[s] + step <= top:
                counts[s] += step
                break
        order = order[1:] + order[:1]  # spread the nudges over the rooms
    return counts


def plan_world(cfg: SynthConfig) -> list[ScenePlan]:
    """Room types, splits and scans of all scenes: every room type recurs (types are dealt in
    rounds); how many scans each room has is `scan_counts`'."""
    rng = np.random.default_rng([cfg.seed, 0x57A7])
    types = list(cfg.room_types)
    rounds = -(-cfg.scenes // len(types))
    dealt = [types[k] for _ in range(rounds) for k in rng.permutation(len(types))][: cfg.scenes]
    splits = assign_splits(cfg.scenes, cfg, rng)
    counts = scan_counts(splits, cfg)
    # Rooms of a type share a colour scheme `rooms_per_style` at a time (scheme = k // 2 for the
    # k-th room of its type by default): even a small world has look-alike rooms that only their
    # geometry tells apart.
    seen: Counter[str] = Counter()
    plans = []
    for s in range(cfg.scenes):
        style = (seen[dealt[s]] // cfg.rooms_per_style) % cfg.styles_per_room_type
        seen[dealt[s]] += 1
        jobs = tuple(
            ScanJob(f"scene{s:04d}_{k:02d}", s, k, dealt[s], splits[s], style)
            for k in range(counts[s])
        )
        plans.append(ScenePlan(f"scene{s:04d}", dealt[s], style, splits[s], jobs))
    return plans


def split_summary(plans: list[ScenePlan]) -> dict[str, dict]:
    """Per split: rooms, scans, scans per room (mean) and the rooms by scan count."""
    out = {}
    for split in SPLITS:
        counts = [len(p.jobs) for p in plans if p.split == split]
        out[split] = {
            "rooms": len(counts),
            "scans": sum(counts),
            "scans_per_room": sum(counts) / len(counts) if counts else 0.0,
            "rooms_with_scans": {str(n): counts.count(n) for n in sorted(set(counts))},
        }
    return out


def _run_job(args: tuple[SynthConfig, ScanJob, str, bool]) -> tuple[dict, bool]:
    cfg, job, root, overwrite = args
    if not overwrite:
        done = read_marker(Path(root) / job.folder / job.scan_id)
        if done is not None and done.get("config_digest") == config_digest(cfg):
            return done, True
        if done is not None:
            log.info("%s was generated with another config: regenerating", job.scan_id)
    return generate_scan(cfg, job, Path(root)), False


def _stale_scans(root: Path, planned: set[str], overwrite: bool) -> None:
    """Scan folders of an earlier, larger world: removed with `overwrite` (only if this generator
    wrote them), else reported."""
    for folder in ("scans", "scans_test"):
        for d in sorted((root / folder).glob("*")) if (root / folder).is_dir() else []:
            if d.name in planned or not d.is_dir():
                continue
            ours = (d / MARKER).is_file() or (d / IN_PROGRESS).is_file()
            if overwrite and ours:
                shutil.rmtree(d)
                log.info("removed %s (not part of this world)", d)
            else:
                log.warning("%s is not part of this world (use --overwrite to remove it)", d)


def label_rows(stats: list[dict]) -> list[LabelRow]:
    """The tsv rows: every raw category of the catalogue, counted over all annotated objects."""
    counts: Counter[str] = Counter()
    for s in stats:
        counts.update(s["category_counts"])
    return [
        LabelRow(i + 1, c.raw, c.raw, counts[c.raw], c.nyu40_id, nyu40_class(c.nyu40_id))
        for i, c in enumerate(CATEGORIES.values())
    ]


def generate_world(cfg: SynthConfig, out_dir: str | Path, overwrite: bool = False) -> dict:
    """Generate (or finish) the world in `out_dir`; returns the summary written to world.json.

    With `cfg.workers > 1` scans are made in spawned processes, so a script calling this must
    guard its entry point with `if __name__ == "__main__":` (the `cgisnet` command does).
    """
    root = Path(out_dir)
    root.mkdir(parents=True, exist_ok=True)
    with FolderLock(root / LOCK_NAME, "`cgisnet synth`"):  # two runs never interleave scans
        refuse_symlinks(root)
        return _generate(cfg, root, overwrite)


LOCK_NAME = ".synth.lock"
"""Held (flock) by the one `cgisnet synth` writing a folder; removed when it ends."""


def _generate(cfg: SynthConfig, root: Path, overwrite: bool) -> dict:
    start = time.perf_counter()
    plans = plan_world(cfg)
    tasks = [(cfg, job, str(root), overwrite) for plan in plans for job in plan.jobs]
    results: list[tuple[dict, bool]] = []
    bar = tqdm(total=len(tasks), desc="synth scans", unit="scan", leave=False)
    if cfg.workers > 1 and len(tasks) > 1:
        # spawned workers that die with this process: a killed run leaves none writing scans
        with worker_pool(cfg.workers) as pool:
            for r in pool.map(_run_job, tasks):
                results.append(r)
                bar.update()
    else:
        for t in tasks:
            results.append(_run_job(t))
            bar.update()
    bar.close()
    stats = [r[0] for r in results]
    by_id = {s["scan_id"]: s for s in stats}
    _stale_scans(root, set(by_id), overwrite)
    for split in SPLITS:
        ids = [j.scan_id for p in plans if p.split == split for j in p.jobs]
        write_split(root / split_file_name(split), sorted(ids))
    write_label_map(root / "scannetv2-labels.combined.tsv", label_rows(stats))
    world = {
        "seed": cfg.seed,
        "config": cfg.to_dict(),
        # Rescans in val / test are a protocol of their own (a retrieval from a rescan of the
        # query's room counts as wrong); ScanNetPR's test split has one scan per room.
        "eval_rescans": cfg.scans_per_eval_scene > 1,
        "splits": split_summary(plans),
        "scenes": [
            {
                "scene_id": p.scene_id,
                "room_type": p.room_type,
                "style": p.style,
                "scene_type": ROOM_TYPES[p.room_type].scene_type,
                "split": p.split,
                "scans": [by_id[j.scan_id] for j in p.jobs],
            }
            for p in plans
        ],
    }
    write_if_changed(
        root / "world.json", (json.dumps(world, indent=1, sort_keys=True) + "\n").encode()
    )
    elapsed = time.perf_counter() - start
    per_split = {sp: sum(1 for s in stats if s["split"] == sp) for sp in SPLITS}
    log.info(
        "synth: %d scenes, %d scans (train %d, val %d, test %d; %d already done), %d frames "
        "(%d exported), %.2fM mesh vertices, %.1f s -> %s",
        len(plans),
        len(stats),
        per_split["train"],
        per_split["val"],
        per_split["test"],
        sum(r[1] for r in results),
        sum(s["frames"] for s in stats),
        sum(s["exported_frames"] for s in stats),
        sum(s["mesh_vertices"] for s in stats) / 1e6,
        elapsed,
        root,
    )
    return world
