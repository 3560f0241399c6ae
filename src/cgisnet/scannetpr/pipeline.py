"""`cgisnet build` as a library call: find scans, assign splits, run the per-scan step in a process
pool (optionally one shard of the scans), then the split-level steps and the manifest."""

from __future__ import annotations

import logging
from pathlib import Path

from cgisnet.io.files import refuse_symlinks
from cgisnet.io.hashing import stable_hash
from cgisnet.io.jsonio import json_bytes, read_json_or_none, write_if_changed
from cgisnet.io.layout import BuildLayout
from cgisnet.scannetpr.clouds import is_up_to_date, scan_inputs
from cgisnet.scannetpr.config import SEGMENTATION_SPLITS, BuildConfig
from cgisnet.scannetpr.fingerprint import tree_fingerprint
from cgisnet.scannetpr.lock import BuildLock
from cgisnet.scannetpr.manifest import finish_build
from cgisnet.scannetpr.scan_runs import BuildError, BuildReport, ScanRun
from cgisnet.scannetpr.stats import write_stats

log = logging.getLogger(__name__)

SPLIT_ORDER = ("train", "val", "test", "unsplit")


def discover(scans_root: Path) -> tuple[dict[str, Path], dict[str, list[str]], Path | None]:
    """(scan id → folder, split → scan ids from the split files, label tsv or None).

    `scans_root` is a ScanNet root (scans/, scans_test/, split lists, tsv), a folder that directly
    holds scan folders, or one scan folder.
    """
    from cgisnet.scannet import ScanNetRoot, find_label_map, is_scan_dir
    from cgisnet.scannet.splits import SPLIT_SUBDIRS

    scans_root = Path(scans_root)
    if not scans_root.is_dir():
        raise BuildError(f"--scans {scans_root}: not a folder")
    if is_scan_dir(scans_root) or (scans_root / "input_pcd_0mean").is_dir():
        dirs = {scans_root.name: scans_root}
        split_lists: dict[str, list[str]] = {}
        tsv = find_label_map([scans_root.parent, scans_root.parent.parent])
    else:
        root = ScanNetRoot(scans_root)
        dirs = dict(root.scan_dirs())
        split_lists = {k: list(v) for k, v in root.splits().items()}
        tsv = find_label_map([scans_root / sub for sub in SPLIT_SUBDIRS])
    return dirs, split_lists, tsv


def assign_splits(
    found: list[str],
    split_lists: dict[str, list[str]],
    overrides: dict[str, str] | None = None,
    selected: list[str] | None = None,
) -> tuple[dict[str, list[str]], dict[str, list[str]]]:
    """(split → scans found on disk, in split-file order; split → listed scans not found).

    Found scans in no list go to `unsplit`; when there are no split files at all (an imported
    RGB-D folder, a lone scan) every scan goes to `test`. `overrides` (scan → split) win.
    """
    found_set = set(found)
    splits: dict[str, list[str]] = {}
    missing: dict[str, list[str]] = {}
    for split, ids in split_lists.items():
        splits[split] = [s for s in ids if s in found_set]
        missing[split] = [s for s in ids if s not in found_set]
    listed = {s for ids in splits.values() for s in ids}
    rest = sorted(s for s in found if s not in listed)
    if rest:
        splits.setdefault("unsplit" if split_lists else "test", []).extend(rest)
    for scan, split in (overrides or {}).items():
        if scan not in found_set:
            raise BuildError(f"--split-of {scan}={split}: no scan {scan} under --scans")
        for ids in splits.values():
            if scan in ids:
                ids.remove(scan)
        splits.setdefault(split, []).append(scan)
    if selected is not None:
        unknown = sorted(set(selected) - set(splits) - set(SPLIT_ORDER))
        if unknown:
            raise BuildError(f"--split: unknown split(s) {unknown}; have {sorted(splits)}")
        splits = {k: v for k, v in splits.items() if k in selected}
        missing = {k: v for k, v in missing.items() if k in selected}
    order = {name: i for i, name in enumerate(SPLIT_ORDER)}
    splits = {
        k: splits[k] for k in sorted(splits, key=lambda k: (order.get(k, 99), k)) if splits[k]
    }
    return splits, {k: v for k, v in missing.items() if v}


def shard_of(scans: list[str], shard: tuple[int, int]) -> list[str]:
    """The scans of shard i of n: every n-th of the sorted ids, starting at i."""
    i, n = shard
    if not (n >= 1 and 0 <= i < n):
        raise BuildError(f"--shard {i}/{n}: need 0 <= i < n")
    return [s for k, s in enumerate(sorted(scans)) if k % n == i]


def check_config(out: Path, cfg: BuildConfig, overwrite: bool) -> None:
    """Refuse to mix configs in one output folder unless asked to overwrite."""
    path = BuildLayout(out).config
    old = read_json_or_none(path)
    if old is not None and old.get("config") != cfg.to_dict() and not overwrite:
        diff = sorted(k for k in cfg.to_dict() if old.get("config", {}).get(k) != getattr(cfg, k))
        raise BuildError(
            f"{out} was built with another config (differs in {diff}); "
            "pass --overwrite to rebuild it, or choose another --out"
        )
    doc = {"config": cfg.to_dict(), "config_hash": stable_hash(cfg.to_dict())}
    write_if_changed(path, json_bytes(doc))


def _record_is_current(
    out: Path, scan_dir: Path, cfg: BuildConfig, tsv: Path | None, frames: bool
) -> bool:
    fingerprint = tree_fingerprint(scan_inputs(scan_dir, tsv))
    record = read_json_or_none(BuildLayout(out).scan_record(scan_dir.name))
    return is_up_to_date(record, out, stable_hash(cfg.crop_dict()), fingerprint, frames)


def check_folders(scans_root: Path, out: Path) -> None:
    """Refuse an output that is a file, or that nests with the input either way (the build would
    write into its own input, or read its output as scans)."""
    if out.exists() and not out.is_dir():
        raise BuildError(f"--out {out}: exists and is not a folder")
    scans, target = scans_root.resolve(), out.resolve()
    if target == scans or scans in target.parents:
        raise BuildError(
            f"--out {out} is --scans {scans_root} or inside it: the build would write into its "
            "input; choose an --out outside it"
        )
    if target in scans.parents:
        raise BuildError(
            f"--scans {scans_root} is inside --out {out}: the build would write around its "
            "input; choose an --out that does not hold the scans"
        )


def _make_folder(out: Path) -> None:
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BuildError(f"--out {out}: cannot create the folder: {exc.strerror or exc}") from exc


def run_build(
    scans_root: Path,
    out: Path,
    cfg: BuildConfig,
    selected_splits: list[str] | None = None,
    split_of: dict[str, str] | None = None,
    workers: int = 1,
    shard: tuple[int, int] = (0, 1),
    overwrite: bool = False,
    progress: bool = True,
    release_centroids: str = "error",
) -> BuildReport:
    """Build ScanNetPR from `scans_root` into `out` (see docs/data-format.md for what is written).

    One build (or one copy of each shard) at a time per `out` (`scannetpr.lock`): a second is
    refused with the holder's pid.
    """
    if workers < 1:
        raise BuildError(f"--workers must be >= 1, got {workers}")
    scans_root, out = Path(scans_root), Path(out)
    check_folders(scans_root, out)
    scans_root = scans_root.resolve()
    dirs, split_lists, tsv = discover(scans_root)
    if not dirs:
        raise BuildError(f"no scan folders under {scans_root}")
    splits, missing = assign_splits(sorted(dirs), split_lists, split_of, selected_splits)
    for split, ids in missing.items():
        log.warning("split %s: %d listed scan(s) not found, e.g. %s", split, len(ids), ids[:3])
    selected = [s for ids in splits.values() for s in ids]
    if not selected:
        raise BuildError(f"no scans selected under {scans_root} (splits {selected_splits})")
    mine = shard_of(selected, shard)
    _make_folder(out)
    with BuildLock(out, shard) as lock:
        refuse_symlinks(out)  # nothing is written or deleted through a link out of --out
        check_config(out, cfg, overwrite)
        release = any((dirs[s] / "input_pcd_0mean").is_dir() for s in selected)
        if release:
            tsv, frames_for = None, set()  # release records depend on the release folder only
            report = _import_release(dirs, mine, out, cfg, overwrite, release_centroids, progress)
            _check_release(scans_root, out, mine, cfg, split_lists)
        else:
            frames_for = set()
            if cfg.segmentation_frames:  # (a release holds its keyframes' clouds only)
                frames_for = {s for split in SEGMENTATION_SPLITS for s in splits.get(split, [])}
            run = ScanRun(dirs, out, cfg, tsv, frames_for, lock.fds)
            report = run.build(mine, workers, overwrite, progress)
            run.rebuild_damaged(mine, report)
        done = set(report.built) | set(report.up_to_date)
        report.pending = [
            s
            for s in selected
            if s not in done and not _record_is_current(out, dirs[s], cfg, tsv, s in frames_for)
        ]
        if report.pending:
            log.info(
                "%d scan(s) of other shards are not built yet; not writing the manifest",
                len(report.pending),
            )
            return report
        source = {"scans": scans_root.as_posix(), "format": "scannet"}
        if release:
            source["format"] = "scannetpr-release"
        manifest, report.written = finish_build(out, cfg, splits, source, missing)
        write_stats(out)
        log.info("calibration figures beside ScanNetPR's: %s", out / "stats.md")
    report.manifest, report.complete = manifest, True
    return report


def _import_release(dirs, mine, out, cfg, overwrite, release_centroids, progress) -> BuildReport:
    from cgisnet.scannetpr.release import import_release_scans

    built = import_release_scans(
        {s: dirs[s] for s in mine}, out, cfg, overwrite, release_centroids, progress
    )
    return BuildReport(complete=False, built=built, up_to_date=sorted(set(mine) - set(built)))


def _check_release(scans_root, out, mine, cfg, split_lists) -> None:
    """The release's pickled lists against what was read (`scannetpr.release_lists`)."""
    from cgisnet.scannetpr.release_lists import check_release

    if not split_lists:
        log.warning(
            "release %s: no scannetv2_{train,val,test}.txt (ScanNet's split lists, which the "
            "official loader reads from tools/Tasks/Benchmark/): every scan goes to 'test'; copy "
            "them from ScanNet's repository (Tasks/Benchmark) next to scans/ to keep the splits",
            scans_root,
        )
    check_release(scans_root, out, mine, cfg)
