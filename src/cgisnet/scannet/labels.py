"""Semantic labels: the raw-category → NYU40 table, per-vertex NYU40 ids, and the ScanNet-20 set.

CGiS-Net trains on the ScanNet-20 benchmark classes (docs/paper.md B.1): NYU40 ids outside
`BENCHMARK_NYU40_IDS` become 0 (ignored); training targets are the index in the sorted 20-set,
-1 for ignored.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from cgisnet.io.errors import FormatError
from cgisnet.io.jsonio import write_if_changed
from cgisnet.io.labels import (
    BENCHMARK_CLASS_NAMES,
    BENCHMARK_NYU40_IDS,
    IGNORED_LABEL,
    NUM_NYU40,
    benchmark_index,
    to_benchmark_nyu40,
)
from cgisnet.scannet.annotations import (
    SegGroup,
    read_aggregation,
    read_segs,
    write_aggregation,
    write_segs,
)
from cgisnet.scannet.mesh import read_labels_ply, write_labels_ply

log = logging.getLogger(__name__)

TSV_FILE_NAME = "scannetv2-labels.combined.tsv"
# The header of ScanNet's scannetv2-labels.combined.tsv, in its column order.
TSV_COLUMNS: tuple[str, ...] = (
    "id",
    "raw_category",
    "category",
    "count",
    "nyu40id",
    "eigen13id",
    "nyuClass",
    "nyu40class",
    "eigen13class",
    "ModelNet40",
    "ModelNet10",
    "ShapeNetCore55",
    "synsetoffset",
    "wnsynsetid",
    "wnsynsetkey",
    "mpcat40",
    "mpcat40index",
)

__all__ = [
    "BENCHMARK_CLASS_NAMES",
    "BENCHMARK_NYU40_IDS",
    "IGNORED_LABEL",
    "TSV_COLUMNS",
    "TSV_FILE_NAME",
    "LabelMap",
    "LabelRow",
    "SegGroup",
    "benchmark_index",
    "find_label_map",
    "load_label_map",
    "read_aggregation",
    "read_label_map",
    "read_labels_ply",
    "read_segs",
    "to_benchmark_nyu40",
    "unmapped_vertices",
    "vertex_nyu40",
    "write_aggregation",
    "write_label_map",
    "write_labels_ply",
    "write_segs",
]


@dataclass(frozen=True)
class LabelRow:
    """One row of `scannetv2-labels.combined.tsv` (the columns this project uses)."""

    id: int
    """Row id."""
    raw_category: str
    """The label annotators typed (what aggregation files carry)."""
    category: str
    """Cleaned-up category name."""
    count: int
    """How many annotated instances carry this raw category."""
    nyu40id: int
    """NYU40 class id, 1..40 (0 = none)."""
    nyu40class: str
    """NYU40 class name."""


@dataclass(frozen=True)
class LabelMap:
    """Raw category → NYU40 id, as read from `scannetv2-labels.combined.tsv`."""

    raw_to_nyu40: dict[str, int] = field(default_factory=dict)
    """Raw category (exactly as in the tsv) → NYU40 id."""
    source: Path | None = field(default=None, compare=False)
    """The tsv it was read from (for messages), None when made in memory."""

    def nyu40_of(self, raw_category: str) -> int:
        """NYU40 id of a raw category; 0 when unknown (matched exactly, then case/space-folded)."""
        if raw_category in self.raw_to_nyu40:
            return self.raw_to_nyu40[raw_category]
        return self._folded.get(raw_category.strip().lower(), IGNORED_LABEL)

    @cached_property
    def _folded(self) -> dict[str, int]:
        folded: dict[str, int] = {}
        for k, v in self.raw_to_nyu40.items():
            folded.setdefault(k.strip().lower(), v)
        return folded


def read_label_map(tsv_path: str | Path) -> LabelMap:
    """Read `scannetv2-labels.combined.tsv`; columns are found by the header row's names."""
    path = Path(tsv_path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as e:
        raise FormatError(path, "encoding", "UTF-8 text", str(e)) from e
    if not lines:
        raise FormatError(path, "header", "a tab-separated header row", "an empty file")
    header = [c.strip() for c in lines[0].split("\t")]
    for column in ("raw_category", "nyu40id"):
        if column not in header:
            raise FormatError(path, "header", f"a column named '{column}'", f"columns {header}")
    raw_col, nyu_col = header.index("raw_category"), header.index("nyu40id")
    mapping: dict[str, int] = {}
    for line_no, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split("\t")
        if len(cells) <= max(raw_col, nyu_col):
            raise FormatError(
                path,
                f"line {line_no}",
                f"at least {max(raw_col, nyu_col) + 1} columns",
                str(len(cells)),
            )
        raw, nyu_text = cells[raw_col], cells[nyu_col].strip()
        try:
            nyu = int(nyu_text) if nyu_text else IGNORED_LABEL
        except ValueError as e:
            raise FormatError(path, f"line {line_no} nyu40id", "an integer", repr(nyu_text)) from e
        if not 0 <= nyu <= NUM_NYU40:
            raise FormatError(path, f"line {line_no} nyu40id", "an id in 0..40", str(nyu))
        if raw in mapping:
            if mapping[raw] != nyu:
                log.warning(
                    "%s: line %d repeats raw category %r; keeping the first", path, line_no, raw
                )
            continue
        mapping[raw] = nyu
    return LabelMap(raw_to_nyu40=mapping, source=path)


def write_label_map(tsv_path: str | Path, rows: Sequence[LabelRow]) -> None:
    """Write a `scannetv2-labels.combined.tsv` with ScanNet's full header (unknown columns empty)."""
    out = ["\t".join(TSV_COLUMNS)]
    for row in rows:
        values = {
            "id": str(int(row.id)),
            "raw_category": row.raw_category,
            "category": row.category,
            "count": str(int(row.count)),
            "nyu40id": str(int(row.nyu40id)),
            "nyu40class": row.nyu40class,
        }
        for v in values.values():
            if "\t" in v or "\n" in v:
                raise ValueError(f"label map values may not contain tabs or newlines: {v!r}")
        out.append("\t".join(values.get(c, "") for c in TSV_COLUMNS))
    # unchanged bytes keep the file (and its mtime): a re-run must not look like new input
    write_if_changed(tsv_path, ("\n".join(out) + "\n").encode())


def vertex_nyu40(
    seg_indices: np.ndarray,
    groups: Sequence[SegGroup],
    label_map: LabelMap,
    keep_nyu40: Sequence[int] | None = None,
) -> np.ndarray:
    """NYU40 id (int64) per vertex from its segment id and the annotated segment groups.

    Vertices whose segment is in no group, or whose group's raw category is unknown, get 0. Groups
    are applied in file order, so a later group wins a segment claimed twice. With `keep_nyu40`,
    groups whose id is not in it are skipped entirely, as the official CGiS-Net loader does with the
    20-set (an ignored group then cannot overwrite a segment an earlier group labelled).
    """
    seg_indices = np.asarray(seg_indices).astype(np.int64)
    keep = None if keep_nyu40 is None else {int(k) for k in keep_nyu40}
    seg_ids: list[np.ndarray] = []
    seg_labels: list[np.ndarray] = []
    for g in groups:
        nyu = label_map.nyu40_of(g.label)
        if keep is not None and nyu not in keep:
            continue
        seg_ids.append(np.asarray(g.segments, np.int64))
        seg_labels.append(np.full(len(g.segments), nyu, np.int64))
    out = np.zeros(len(seg_indices), np.int64)
    if not seg_ids:
        return out
    ids, labels = np.concatenate(seg_ids), np.concatenate(seg_labels)
    # Last occurrence of each segment id wins: unique over the reversed arrays keeps the last one.
    uniq, first_in_reversed = np.unique(ids[::-1], return_index=True)
    uniq_labels = labels[::-1][first_in_reversed]
    pos = np.clip(np.searchsorted(uniq, seg_indices), 0, len(uniq) - 1)
    hit = uniq[pos] == seg_indices
    out[hit] = uniq_labels[pos[hit]]
    return out


def unmapped_vertices(
    seg_indices: np.ndarray, groups: Sequence[SegGroup], label_map: LabelMap
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(labelled, unmapped, the raw categories that map to nothing) of the annotated vertices.

    A vertex is labelled when a group claims its segment, and unmapped when every group claiming
    it has a raw category the table maps to no NYU40 class (not in it, or a row without an id):
    `vertex_nyu40` gives such vertices 0, exactly like the ones no annotator touched.
    """
    seg_indices = np.asarray(seg_indices).astype(np.int64)
    mapped: list[list[int]] = []
    unmapped: list[list[int]] = []
    categories: set[str] = set()
    for g in groups:
        if label_map.nyu40_of(g.label) == IGNORED_LABEL:
            unmapped.append(g.segments)
            categories.add(g.label)
        else:
            mapped.append(g.segments)

    def claimed_by(segment_lists: list[list[int]]) -> np.ndarray:
        segments = [s for segs in segment_lists for s in segs]
        return np.isin(seg_indices, np.asarray(segments, np.int64))

    has_mapped, has_unmapped = claimed_by(mapped), claimed_by(unmapped)
    return has_mapped | has_unmapped, has_unmapped & ~has_mapped, sorted(categories)


def find_label_map(folders: Sequence[str | Path]) -> Path | None:
    """The first `scannetv2-labels.combined.tsv` directly inside one of `folders`, or None."""
    for folder in folders:
        candidate = Path(folder) / TSV_FILE_NAME
        if candidate.is_file():
            return candidate
    return None


_LOADED: dict[tuple[str, int, int], LabelMap] = {}


def load_label_map(tsv_path: str | Path) -> LabelMap:
    """`read_label_map`, cached per file version (every scan of a root shares one table)."""
    path = Path(tsv_path)
    stat = path.stat()
    key = (str(path.resolve()), stat.st_mtime_ns, stat.st_size)
    if key not in _LOADED:
        _LOADED[key] = read_label_map(path)
    return _LOADED[key]
