"""The manifest (`manifest.json`): every keyframe of every split, and where the build's other
artifacts are — the entry point of every step after the build (`Manifest.read(build_folder)`)."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cgisnet.io.artifacts import (
    MANIFEST_FORMAT,
    GroundTruth,
    PlaceTuples,
    SegmentationCloud,
    require_format,
    segmentation_clouds,
)
from cgisnet.io.errors import FormatError, InputError, MissingInputError
from cgisnet.io.jsonio import read_json
from cgisnet.io.layout import BuildLayout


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

    @classmethod
    def from_json(cls, entry: Any, path: Path, where: str) -> Keyframe:
        if not isinstance(entry, Mapping):
            raise FormatError(path, where, "a keyframe object", type(entry).__name__)
        try:
            return cls(
                id=str(entry["id"]),
                split=str(entry["split"]),
                scene=str(entry.get("scene", entry["scan"])),
                scan=str(entry["scan"]),
                frame=int(entry["frame"]),
                index=int(entry["index"]),
                cloud=str(entry["cloud"]),
                centroid_world=np.asarray(entry["centroid_world"], np.float64).reshape(3),
                camera_centre=np.asarray(entry["camera_centre"], np.float64).reshape(3),
                pose=np.asarray(entry["pose"], np.float64).reshape(4, 4),
                num_points=int(entry["num_points"]),
                recipe=str(entry.get("recipe", "")),
            )
        except KeyError as exc:
            raise FormatError(path, f"{where}.{exc.args[0]}", "present", "missing") from None
        except (TypeError, ValueError) as exc:
            raise FormatError(path, where, "a keyframe record", str(exc)) from None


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
        data = path.read_bytes()
        doc = require_format(read_json(path, "a build manifest"), path, MANIFEST_FORMAT)
        entries = doc.get("keyframes")
        if not isinstance(entries, list):
            raise FormatError(path, "keyframes", "a list of keyframe records")
        keyframes = tuple(
            Keyframe.from_json(e, path, f"keyframes[{n}]") for n, e in enumerate(entries)
        )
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
            failed = self.doc.get("summary", {}).get("scans_failed", {})
            raise InputError(
                f"{self.layout.manifest}: split {split!r} has no keyframes"
                + (f" ({len(failed)} scan(s) failed to build)" if failed else "")
            )
        return mine

    def cloud_path(self, keyframe: Keyframe | SegmentationCloud) -> Path:
        return self.layout.resolve(keyframe.cloud)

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
