"""A scan's reconstruction with an account of its labels: where they came from, how many vertices
carry one, and how many of those map to nothing (a raw category the tsv does not know, an id that is
no NYU40 class).

The sources and their order are those of `reconstruction.load_reconstruction` (segs + aggregation
with the tsv, then `<scan>_vh_clean_2.labels.ply`); this loader also says what it found, so the
builder can count, warn and refuse instead of storing clouds whose every point is silently ignored.
It keeps vertices with NaN coordinates (the builder drops and counts them) and carries labels to the
finite ones only.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from cgisnet.io.errors import FormatError
from cgisnet.io.labels import IGNORED_LABEL, NUM_NYU40
from cgisnet.scannet.annotations import read_aggregation, read_segs
from cgisnet.scannet.labels import (
    BENCHMARK_NYU40_IDS,
    TSV_FILE_NAME,
    LabelMap,
    to_benchmark_nyu40,
    unmapped_vertices,
    vertex_nyu40,
)
from cgisnet.scannet.mesh import read_labels_ply, read_mesh_vertices
from cgisnet.scannet.reconstruction import Reconstruction, ScanFiles

log = logging.getLogger(__name__)

UNMAPPED_WARN_FRACTION = 0.5
"""A scan is warned about when more than this fraction of its labelled vertices map to nothing."""
MAX_EXAMPLES = 10
"""Unmapped labels recorded per scan (the rest are only counted)."""


@dataclass(frozen=True)
class LabelAudit:
    """What a scan's label source gave (see the module docstring)."""

    source: Path | None = None
    """The file the labels came from (aggregation JSON or labels PLY); None = unlabelled."""
    table: Path | None = None
    """The raw-category table the aggregation's categories were looked up in."""
    labelled_points: int = 0
    """Vertices the source labels: in an annotated segment, or with a non-zero id."""
    unmapped_points: int = 0
    """Labelled vertices whose label maps to no NYU40 class (they end up ignored, as 0)."""
    benchmark_points: int = 0
    """Vertices left with a ScanNet-20 label."""
    unmapped_labels: tuple[str, ...] = ()
    """The labels that mapped to nothing (raw categories or ids), sorted, at most MAX_EXAMPLES."""
    unlabelled: str | None = None
    """Why a scan with some annotation files has no labels (names the missing file)."""

    @property
    def unmapped_fraction(self) -> float:
        return self.unmapped_points / self.labelled_points if self.labelled_points else 0.0

    def to_json(self) -> dict:
        return {
            "source": None if self.source is None else self.source.name,
            "labelled_points": self.labelled_points,
            "unmapped_points": self.unmapped_points,
            "benchmark_points": self.benchmark_points,
            "unmapped_labels": list(self.unmapped_labels),
            "unlabelled": self.unlabelled,
        }

    def check_usable(self) -> None:
        """Raise a FormatError naming the source when its labels leave no ScanNet-20 point."""
        if self.source is None or self.benchmark_points > 0:
            return
        examples = ", ".join(repr(x) for x in self.unmapped_labels)
        if self.table is not None:
            field, expected = "segGroups[].label", f"raw categories listed in {self.table}"
        else:
            field, expected = "vertex property 'label'", f"NYU40 ids 1..{NUM_NYU40}"
        if self.unmapped_points:
            found = (
                f"all labels map to nothing ({self.unmapped_points} of {self.labelled_points} "
                f"labelled vertices, e.g. {examples})"
            )
        elif self.labelled_points:
            found = (
                f"no label of the ScanNet-20 set on its {self.labelled_points} labelled vertices"
            )
        else:
            found = "no labelled vertex"
        raise FormatError(self.source, field, f"{expected} on ScanNet-20 classes", found)


def load_audited_reconstruction(
    files: ScanFiles, resolution: str, label_map: LabelMap | None
) -> tuple[Reconstruction, LabelAudit]:
    """The mesh of `resolution` (NaN vertices kept) with 20-set labels, and their account."""
    xyz, rgb = read_mesh_vertices(files.mesh(resolution), allow_nonfinite=True)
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
        unlabelled = LabelAudit(unlabelled=_why_unlabelled(files, resolution))
        return Reconstruction(xyz, rgb, None), unlabelled
    benchmark = to_benchmark_nyu40(nyu40)
    audit = replace(audit, benchmark_points=int((benchmark != IGNORED_LABEL).sum()))
    return Reconstruction(xyz, rgb, benchmark), audit


def _json_labels(
    files: ScanFiles, resolution: str, num_vertices: int, label_map: LabelMap
) -> tuple[np.ndarray, LabelAudit]:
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
    if label_xyz.shape == xyz.shape and np.allclose(label_xyz, xyz, atol=1e-6, equal_nan=True):
        ids = label_ids
    else:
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
