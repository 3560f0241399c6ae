"""ScanNet-style annotations of a synthetic mesh: an over-segmentation into surface patches and
the aggregation of patches into labelled object instances."""

from __future__ import annotations

import numpy as np

from cgisnet.scannet import SegGroup, to_benchmark_nyu40
from cgisnet.synth.catalogue import CATEGORIES
from cgisnet.synth.primitives import SurfaceMesh
from cgisnet.synth.texture import face_coordinates, tangent_pair

SEGS_PARAMS = {"kThresh": "0.0001", "segMinVerts": "20", "minPoints": "750", "maxPoints": "30000"}
"""The `params` block ScanNet's segmentator writes (recorded as provenance only)."""


def segment(mesh: SurfaceMesh, table: dict[str, np.ndarray], size_m: float) -> np.ndarray:
    """Segment id per vertex: square patches of about `size_m` on each face of each part (ids
    0..S-1, in order of (part, face, patch)), so no segment spans two objects."""
    half = np.take(table["half"], mesh.part, axis=0)
    a, b, _, _ = face_coordinates(mesh.local, mesh.axis, half)
    ha, hb = tangent_pair(half, mesh.axis)
    ia = np.clip(np.floor((a + ha) / size_m), 0, 1023).astype(np.int64)
    ib = np.clip(np.floor((b + hb) / size_m), 0, 1023).astype(np.int64)
    face = 2 * mesh.axis + mesh.positive
    key = ((mesh.part.astype(np.int64) * 8 + face) * 1024 + ia) * 1024 + ib
    _, seg = np.unique(key, return_inverse=True)
    return seg.reshape(-1).astype(np.int64)


def object_groups(
    seg: np.ndarray,
    vertex_object: np.ndarray,
    categories: list[str | None],
    annotated: np.ndarray,
) -> list[SegGroup]:
    """One group per annotated object that has vertices: its segments and raw category."""
    seg_object = np.zeros(int(seg.max()) + 1 if len(seg) else 0, np.int64)
    seg_object[seg] = vertex_object
    groups = []
    for obj in np.unique(vertex_object):
        if not annotated[obj]:
            continue
        segments = np.nonzero(seg_object == obj)[0]
        groups.append(SegGroup(len(groups), len(groups), segments.tolist(), categories[obj]))
    return groups


def choose_annotated(
    categories: list[str | None], rng: np.random.Generator, fraction: float
) -> np.ndarray:
    """Which object ids an annotator labelled: all but a random `fraction` (walls and floors
    always; ids without an object, never)."""
    keep = rng.random(len(categories)) >= fraction
    keep[[i for i, c in enumerate(categories) if c in ("wall", "floor")]] = True
    keep[[i for i, c in enumerate(categories) if c is None]] = False
    return keep


def vertex_labels(
    vertex_object: np.ndarray, categories: list[str | None], annotated: np.ndarray
) -> np.ndarray:
    """Benchmark NYU40 id per vertex (0 for unannotated objects and classes outside the 20)."""
    nyu = np.array([CATEGORIES[c].nyu40_id if c else 0 for c in categories], np.int64)
    return to_benchmark_nyu40((nyu * annotated)[vertex_object])
