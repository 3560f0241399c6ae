"""A scan's labelled reconstruction: mesh vertices, colours, (when annotated) NYU40 labels, and an
account of those labels (`label_audit.LabelAudit`: where they came from, how many vertices carry one,
how many of those map to nothing).

Label sources, in order (the one place this order is written): the over-segmentation + aggregation
JSON of the requested resolution with the raw-category table (the official CGiS-Net route,
docs/paper.md B.1), then `<scan>_vh_clean_2.labels.ply` (the low-res mesh's vertices: used directly on that
mesh, carried to the high-res mesh by nearest vertex). With `allow_nonfinite` (the builder, which
drops and counts them) vertices with NaN coordinates are kept and labels are carried to the finite
ones only.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from cgisnet.io.errors import FormatError
from cgisnet.io.labels import IGNORED_LABEL, NUM_NYU40
from cgisnet.scannet.annotations import read_aggregation, read_segs
from cgisnet.scannet.label_audit import MAX_EXAMPLES, LabelAudit
from cgisnet.scannet.labels import (
    BENCHMARK_NYU40_IDS,
    TSV_FILE_NAME,
    LabelMap,
    to_benchmark_nyu40,
    unmapped_vertices,
    vertex_nyu40,
)
from cgisnet.scannet.mesh import read_labels_ply, read_mesh_vertices

log = logging.getLogger(__name__)

RESOLUTIONS = ("high", "low")


@dataclass
class Reconstruction:
    """A scan's reconstruction as a coloured, optionally labelled point set (world frame)."""

    xyz: np.ndarray
    """Vertex positions, float32 (N, 3), world frame, metres."""
    rgb: np.ndarray
    """Vertex colours, uint8 (N, 3)."""
    nyu40: np.ndarray | None = None
    """NYU40 id per vertex reduced to the ScanNet-20 set (0 = ignored), int64 (N,); None = unlabelled."""
    audit: LabelAudit = field(default_factory=LabelAudit)
    """Where the labels came from and how many map to nothing."""


@dataclass(frozen=True)
class ScanFiles:
    """Where a scan folder keeps its mesh and annotation files."""

    scan_dir: Path
    """The scan folder (its name is the scan id)."""

    @property
    def scan_id(self) -> str:
        return self.scan_dir.name

    def mesh(self, resolution: str) -> Path:
        """`_vh_clean.ply` (high) or `_vh_clean_2.ply` (low)."""
        return (
            self.scan_dir
            / f"{self.scan_id}{_suffix(resolution, '_vh_clean.ply', '_vh_clean_2.ply')}"
        )

    def segs(self, resolution: str) -> Path:
        return self.scan_dir / (
            self.scan_id
            + _suffix(resolution, "_vh_clean.segs.json", "_vh_clean_2.0.010000.segs.json")
        )

    def aggregation(self, resolution: str) -> Path:
        return self.scan_dir / (
            self.scan_id + _suffix(resolution, "_vh_clean.aggregation.json", ".aggregation.json")
        )

    @property
    def labels_ply(self) -> Path:
        return self.scan_dir / f"{self.scan_id}_vh_clean_2.labels.ply"

    def has_json_labels(self, resolution: str) -> bool:
        return self.segs(resolution).is_file() and self.aggregation(resolution).is_file()


def _suffix(resolution: str, high: str, low: str) -> str:
    if resolution not in RESOLUTIONS:
        raise ValueError(f"resolution must be one of {RESOLUTIONS}, got {resolution!r}")
    return high if resolution == "high" else low


def load_reconstruction(
    files: ScanFiles, resolution: str, label_map: LabelMap | None, allow_nonfinite: bool = False
) -> Reconstruction:
    """The mesh of `resolution` with 20-set labels from the first available source (or None) and
    their audit; NaN vertices are a FormatError unless `allow_nonfinite`."""
    xyz, rgb = read_mesh_vertices(files.mesh(resolution), allow_nonfinite=allow_nonfinite)
    if files.has_json_labels(resolution) and label_map is not None:
        nyu40, audit = _json_labels(files, resolution, len(xyz), label_map)
    elif files.labels_ply.is_file():
        if files.has_json_labels(resolution):
            log.warning(
                "%s: no %s found; labels come from %s",
                files.scan_id,
                TSV_FILE_NAME,
                files.labels_ply.name,
            )
        nyu40, audit = _ply_labels(files, xyz)
    else:
        audit = LabelAudit(unlabelled=_why_unlabelled(files, resolution))
        if audit.unlabelled:
            log.info("%s: unlabelled: %s", files.scan_id, audit.unlabelled)
        return Reconstruction(xyz, rgb, None, audit)
    benchmark = to_benchmark_nyu40(nyu40)
    audit = replace(audit, benchmark_points=int((benchmark != IGNORED_LABEL).sum()))
    return Reconstruction(xyz, rgb, benchmark, audit)


def _json_labels(
    files: ScanFiles, resolution: str, num_vertices: int, label_map: LabelMap
) -> tuple[np.ndarray, LabelAudit]:
    """Raw NYU40 per vertex from segs + aggregation (groups outside the 20-set skipped)."""
    segs_path, aggregation = files.segs(resolution), files.aggregation(resolution)
    seg_indices = read_segs(segs_path)
    if len(seg_indices) != num_vertices:
        raise FormatError(
            segs_path,
            "segIndices",
            f"{num_vertices} entries (one per vertex of {files.mesh(resolution).name})",
            f"{len(seg_indices)}",
        )
    groups = read_aggregation(aggregation)
    labelled, unmapped, categories = unmapped_vertices(seg_indices, groups, label_map)
    nyu40 = vertex_nyu40(seg_indices, groups, label_map, keep_nyu40=BENCHMARK_NYU40_IDS)
    audit = LabelAudit(
        source=aggregation,
        table=label_map.source or Path(TSV_FILE_NAME),
        labelled_points=int(labelled.sum()),
        unmapped_points=int(unmapped.sum()),
        unmapped_labels=tuple(categories[:MAX_EXAMPLES]),
    )
    return nyu40, audit


def _ply_labels(files: ScanFiles, xyz: np.ndarray) -> tuple[np.ndarray, LabelAudit]:
    """Ids of the labels PLY per vertex of `xyz`: as they are on the same vertices, else carried
    from the nearest labelled vertex (non-finite vertices get 0)."""
    label_xyz, _, label_ids = read_labels_ply(files.labels_ply)
    if len(label_xyz) == 0:
        raise FormatError(files.labels_ply, "vertex", "at least one labelled vertex", "0")
    bad = ~np.isfinite(label_xyz).all(axis=1)
    if bad.any():  # its labels are carried by position: a NaN position carries nothing
        raise FormatError(
            files.labels_ply,
            "vertex x/y/z",
            "finite positions",
            f"{int(bad.sum())} of {len(label_xyz)} vertices non-finite",
        )
    if label_xyz.shape == xyz.shape and np.allclose(label_xyz, xyz, atol=1e-6, equal_nan=True):
        ids = label_ids
    else:
        log.info(
            "%s: carrying %d labels to %d vertices by nearest vertex",
            files.labels_ply.name,
            len(label_xyz),
            len(xyz),
        )
        finite = np.isfinite(xyz).all(axis=1)
        ids = np.zeros(len(xyz), label_ids.dtype)
        _, nearest = cKDTree(label_xyz).query(xyz[finite], k=1, workers=-1)
        ids[finite] = label_ids[nearest]
    no_class = ids > NUM_NYU40
    audit = LabelAudit(
        source=files.labels_ply,
        labelled_points=int((ids != IGNORED_LABEL).sum()),
        unmapped_points=int(no_class.sum()),
        unmapped_labels=tuple(str(i) for i in np.unique(ids[no_class])[:MAX_EXAMPLES]),
    )
    return ids, audit


def _why_unlabelled(files: ScanFiles, resolution: str) -> str | None:
    """Why a scan with some annotation files has no labels; None when it has none at all."""
    segs, aggregation = files.segs(resolution), files.aggregation(resolution)
    if segs.is_file() and aggregation.is_file():
        return f"no {TSV_FILE_NAME} to map the categories of {aggregation.name}"
    if segs.is_file():
        return f"{aggregation.name} is missing (its segments {segs.name} are there)"
    if aggregation.is_file():
        return f"{segs.name} is missing (its aggregation {aggregation.name} is there)"
    return None
