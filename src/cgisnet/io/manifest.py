"""The manifest (`manifest.json`): every keyframe of every split, and where the build's other
artifacts are — the entry point of every step after the build (`Manifest.read(build_folder)`)."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cgisnet.io.artifacts import (
    MANIFEST_FORMAT,
    GroundTruth,
    PlaceTuples,
    SegmentationCloud,
    checked_keyframe,
    checked_positive,
    checked_str,
    field_of,
    require_format,
    segmentation_clouds,
    shown,
)
from cgisnet.io.errors import FormatError, InputError, MissingInputError
from cgisnet.io.files import read_regular_bytes
from cgisnet.io.jsonio import JSON_MAX_BYTES, read_json
from cgisnet.io.layout import POINT_KINDS, BuildLayout


@dataclass(frozen=True)
class Keyframe:
    """One keyframe of the manifest: where its cloud is and where the place is."""

    id: str
    """`<scan>/<frame>`."""
    split: str
    scene: str
    scan: str
    frame: int
    index: int
    """Position in its scan's keyframe order."""
    cloud: str
    """The cloud PLY, relative to the build folder (absolute for the release reader)."""
    centroid_world: np.ndarray
    """(3,) float64 world centroid of the cloud: the place position."""
    camera_centre: np.ndarray
    """(3,) float64."""
    pose: np.ndarray
    """(4, 4) float64 camera-to-world."""
    num_points: int
    recipe: str
    image: str | None = None
    """The keyframe's colour image (what image baselines read), relative to the build folder
    (absolute for the release reader); None when the build kept no image for it."""
    points4096: str | None = None
    """The authors' 4,096-point geometry-only cloud (PointNetVLAD, MinkLoc3D), relative to the
    build folder; None when the build made none for it (refused: no point in its depth box). A
    keyframe with fewer than 4,096 points in its box has one, padded with duplicates."""
    points8192: str | None = None
    """Indoor DH3D's 8,192-point RGB cloud, relative to the build folder; None when the build made
    none."""

    @classmethod
    def from_json(cls, entry: Any, path: Path, where: str) -> Keyframe:
        """A manifest entry, every field checked (`checked_keyframe` + id, split, scene, scan,
        the optional image and point-baseline clouds)."""
        fields = checked_keyframe(entry, path, where, recipe="")
        names = {
            key: checked_str(field_of(entry, key, path, where), path, f"{where}.{key}")
            for key in ("id", "split", "scan")
        }
        scene = checked_str(entry.get("scene", names["scan"]), path, f"{where}.scene")
        optional = {}
        for key in ("image", *POINT_KINDS):
            value = entry.get(key)
            optional[key] = None if value is None else checked_str(value, path, f"{where}.{key}")
        return cls(**names, scene=scene, **optional, **fields)


@dataclass(frozen=True)
class Manifest:
    """`manifest.json`: every keyframe of every split, and where the other artifacts are."""

    layout: BuildLayout
    doc: dict
    """The parsed document (for the fields not given a property here, e.g. `summary`)."""
    keyframes: tuple[Keyframe, ...]
    dataset_id: str
    """Hash of the manifest's bytes: identifies this build (e.g. in cache fingerprints)."""

    @classmethod
    def read(cls, path: str | Path) -> Manifest:
        """Read the manifest of a build folder (or a `manifest.json` path)."""
        layout = BuildLayout.of(path)
        path = layout.manifest
        if not path.is_file():
            raise MissingInputError(
                f"{path}: no such file (not a `cgisnet build` output folder, or its build has not "
                "finished)"
            )
        data = read_regular_bytes(path, "a build manifest", JSON_MAX_BYTES)
        doc = require_format(read_json(path, "a build manifest"), path, MANIFEST_FORMAT)
        entries = doc.get("keyframes")
        if not isinstance(entries, list):
            raise FormatError(path, "keyframes", "a list of keyframe records")
        keyframes = tuple(
            Keyframe.from_json(e, path, f"keyframes[{n}]") for n, e in enumerate(entries)
        )
        _check_unique_ids(keyframes, path)
        _check_listings(doc, path)
        sources = doc.get("sources")
        if isinstance(sources, dict) and sources.get("format") == "scannetpr-release":
            if isinstance(sources.get("scans"), str):  # its clouds stay in the release folder
                layout = BuildLayout(layout.root, (Path(sources["scans"]),))
        return cls(layout, doc, keyframes, hashlib.sha256(data).hexdigest()[:16])

    @property
    def root(self) -> Path:
        return self.layout.root

    @property
    def grid_m(self) -> float:
        """The grid of the stored clouds (the build's `grid_m`)."""
        return float((self.doc.get("config") or {}).get("grid_m") or 0.04)

    @property
    def splits(self) -> dict[str, list[str]]:
        return {str(k): list(v) for k, v in (self.doc.get("splits") or {}).items()}

    def split_keyframes(self, split: str) -> list[Keyframe]:
        """The keyframes of `split`, in manifest order (may be empty)."""
        return [kf for kf in self.keyframes if kf.split == split]

    def require_split(self, split: str) -> list[Keyframe]:
        """The keyframes of `split`; an InputError when the build has no such split or it is
        empty."""
        if split not in self.splits:
            raise InputError(
                f"{self.layout.manifest}: split {split!r} is not in this build "
                f"(splits: {', '.join(self.splits) or 'none'})"
            )
        mine = self.split_keyframes(split)
        if not mine:
            failed = (self.doc.get("summary") or {}).get("scans_failed") or {}
            raise InputError(
                f"{self.layout.manifest}: split {split!r} has no keyframes"
                + (f" ({len(failed)} scan(s) failed to build)" if failed else "")
            )
        return mine

    def cloud_path(self, keyframe: Keyframe | SegmentationCloud) -> Path:
        return self.layout.resolve(keyframe.cloud)

    def image_path(self, keyframe: Keyframe) -> Path:
        """The keyframe's colour image; an InputError when the build kept none for it (a build
        made before images were kept, or with `keyframe_images` off: re-run `cgisnet build`)."""
        if keyframe.image is None:
            raise InputError(
                f"{self.layout.manifest}: keyframe {keyframe.id} has no colour image (the build "
                "kept none: re-run `cgisnet build` with keyframe_images=true, the default)"
            )
        return self.layout.resolve(keyframe.image)

    def points_path(self, keyframe: Keyframe, kind: str) -> Path:
        """The keyframe's fixed-size cloud of `kind` ("points4096": the authors' 4,096-point
        geometry-only cloud; "points8192": indoor DH3D's 8,192-point RGB cloud); an InputError
        when the build has none for it, saying why."""
        if kind not in POINT_KINDS:
            raise ValueError(f"point kind must be one of {POINT_KINDS}, got {kind!r}")
        rel = getattr(keyframe, kind)
        if rel is not None:
            return self.layout.resolve(rel)
        sources = self.doc.get("sources")
        release = isinstance(sources, dict) and sources.get("format") == "scannetpr-release"
        if release:
            why = "a build read from the authors' release has none: build from the scans"
        elif not (self.doc.get("config") or {}).get(kind) or kind != "points4096":
            why = f"the build made none: re-run `cgisnet build` with {kind}=true, the default"
        else:  # only the 4,096-point cloud is ever refused
            why = (
                "the build refused it one, e.g. no reconstruction point in its depth box; see "
                f"points4096_detail in {BuildLayout.scan_record_rel(keyframe.scan)}"
            )
        raise InputError(
            f"{self.layout.manifest}: keyframe {keyframe.id} has no {kind} cloud ({why})"
        )

    def _listed(self, kind: str, split: str) -> Path:
        rel = (self.doc.get(kind) or {}).get(split)
        if rel is None:
            raise FormatError(
                self.layout.manifest, f"{kind}.{split}", f"the {kind} file of {split}"
            )
        return self.layout.resolve(rel)

    def ground_truth(self, split: str) -> GroundTruth:
        return GroundTruth.read(self._listed("eval", split))

    def tuples(self, split: str) -> PlaceTuples:
        return PlaceTuples.read(self._listed("tuples", split))

    def segmentation_clouds(self, split: str) -> list[SegmentationCloud] | None:
        """Every stored candidate cloud of `split` (stage 1's inputs), or None when the build
        stored only keyframes for it."""
        if split not in (self.doc.get("segmentation") or {}):
            return None
        path = self._listed("segmentation", split)
        return segmentation_clouds(read_json(path, "stage-1 clouds"), path)


def _check_unique_ids(keyframes: tuple[Keyframe, ...], path: Path) -> None:
    """Two entries with one id would make every id → keyframe lookup ambiguous."""
    first: dict[str, int] = {}
    for n, kf in enumerate(keyframes):
        if kf.id in first:
            raise FormatError(
                path,
                f"keyframes[{n}].id",
                "a unique keyframe id",
                f"{kf.id!r}, also keyframes[{first[kf.id]}]",
            )
        first[kf.id] = n


def _check_listings(doc: dict, path: Path) -> None:
    """The fields the properties and `_listed` read: `splits` {split: [scan…]}, `tuples` /
    `eval` / `segmentation` {split: relative path}, `config.grid_m` a positive number,
    `summary` an object (each optional, as the readers give defaults)."""
    splits = doc.get("splits") or {}
    if not isinstance(splits, dict):
        raise FormatError(path, "splits", "an object {split: [scan id…]}", shown(splits))
    for split, scans in splits.items():
        if not isinstance(scans, list):
            raise FormatError(path, f"splits.{split}", "a list of scan ids", shown(scans))
        for k, scan in enumerate(scans):
            checked_str(scan, path, f"splits.{split}[{k}]")
    for kind in ("tuples", "eval", "segmentation"):
        listed = doc.get(kind) or {}
        if not isinstance(listed, dict):
            raise FormatError(path, kind, f"an object {{split: {kind} file}}", shown(listed))
        for split, rel in listed.items():
            checked_str(rel, path, f"{kind}.{split}")
    config = doc.get("config") or {}
    if not isinstance(config, dict):
        raise FormatError(path, "config", "an object (the build's config)", shown(config))
    if config.get("grid_m") is not None:
        checked_positive(config["grid_m"], path, "config.grid_m")
    for key in ("summary", "scans"):
        if not isinstance(doc.get(key) or {}, dict):
            raise FormatError(path, key, "an object", shown(doc[key]))
    failed = (doc.get("summary") or {}).get("scans_failed") or {}
    if not isinstance(failed, dict):
        raise FormatError(path, "summary.scans_failed", "an object {scan: error}", shown(failed))
