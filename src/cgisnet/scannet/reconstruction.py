"""A scan's labelled reconstruction: mesh vertices, colours and (when annotated) NYU40 labels.

Label sources, in order: the over-segmentation + aggregation JSON of the requested resolution with
the raw-category table (the official CGiS-Net route, SPEC Part 2 B.1), then
`<scan>_vh_clean_2.labels.ply` (the low-res mesh's vertices: used directly on that mesh, carried
to the high-res mesh by nearest vertex).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from cgisnet.io.errors import FormatError
from cgisnet.scannet.annotations import read_aggregation, read_segs
from cgisnet.scannet.labels import BENCHMARK_NYU40_IDS, LabelMap, to_benchmark_nyu40, vertex_nyu40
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


def labels_from_json(
    files: ScanFiles, resolution: str, num_vertices: int, label_map: LabelMap
) -> np.ndarray:
    """Raw NYU40 per vertex from segs + aggregation; groups outside the 20-set are skipped."""
    segs_path = files.segs(resolution)
    seg_indices = read_segs(segs_path)
    if len(seg_indices) != num_vertices:
        raise FormatError(
            segs_path,
            "segIndices",
            f"{num_vertices} entries (one per vertex of {files.mesh(resolution).name})",
            f"{len(seg_indices)}",
        )
    groups = read_aggregation(files.aggregation(resolution))
    return vertex_nyu40(seg_indices, groups, label_map, keep_nyu40=BENCHMARK_NYU40_IDS)


def labels_from_labels_ply(files: ScanFiles, xyz: np.ndarray) -> np.ndarray:
    """NYU40 per vertex of `xyz` from the labels PLY: as is on the same vertices, else nearest."""
    label_xyz, _, label_nyu40 = read_labels_ply(files.labels_ply)
    if len(label_xyz) == 0:
        raise FormatError(files.labels_ply, "vertex", "at least one labelled vertex", "0")
    if label_xyz.shape == xyz.shape and np.allclose(label_xyz, xyz, atol=1e-6):
        return label_nyu40
    log.info(
        "%s: carrying %d labels to %d vertices by nearest vertex",
        files.labels_ply.name,
        len(label_xyz),
        len(xyz),
    )
    _, nearest = cKDTree(label_xyz).query(xyz, k=1, workers=-1)
    return label_nyu40[nearest]


def load_reconstruction(
    files: ScanFiles, resolution: str, label_map: LabelMap | None
) -> Reconstruction:
    """The mesh of `resolution` with labels from the first available source (or None)."""
    xyz, rgb = read_mesh_vertices(files.mesh(resolution))
    nyu40 = None
    if files.has_json_labels(resolution) and label_map is not None:
        nyu40 = labels_from_json(files, resolution, len(xyz), label_map)
    elif files.labels_ply.is_file():
        if files.has_json_labels(resolution):
            log.warning(
                "%s: no scannetv2-labels.combined.tsv found; labels come from %s",
                files.scan_id,
                files.labels_ply.name,
            )
        nyu40 = labels_from_labels_ply(files, xyz)
    elif files.has_json_labels(resolution):
        log.warning(
            "%s: annotation JSON present but no scannetv2-labels.combined.tsv; unlabelled",
            files.scan_id,
        )
    return Reconstruction(xyz, rgb, None if nyu40 is None else to_benchmark_nyu40(nyu40))
