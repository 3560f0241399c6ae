"""ScanNet v2 on disk: the only package that knows ScanNet's file formats.

`.sens` streams (reader, writer, export), the SensReader export layout, the scan info file, meshes,
labels (tsv, aggregation / segs JSON, labels PLY, NYU40 → ScanNet-20), the split lists, and the
`Scan` / `ScanNetRoot` objects later steps use.
"""

from cgisnet.scannet.export import (
    export_frame_ids,
    has_export,
    read_color,
    read_depth_mm,
    read_intrinsics,
    read_matrix_txt,
    read_pose,
    write_frame,
    write_intrinsics,
    write_matrix_txt,
)
from cgisnet.scannet.frame import Frame
from cgisnet.scannet.info import ScanInfo, read_info, write_info
from cgisnet.scannet.labels import (
    BENCHMARK_CLASS_NAMES,
    BENCHMARK_NYU40_IDS,
    IGNORED_LABEL,
    TSV_FILE_NAME,
    LabelMap,
    LabelRow,
    SegGroup,
    benchmark_index,
    find_label_map,
    load_label_map,
    read_aggregation,
    read_label_map,
    read_labels_ply,
    read_segs,
    to_benchmark_nyu40,
    vertex_nyu40,
    write_aggregation,
    write_label_map,
    write_labels_ply,
    write_segs,
)
from cgisnet.scannet.mesh import read_mesh_vertices, write_mesh_ply
from cgisnet.scannet.reconstruction import Reconstruction, ScanFiles
from cgisnet.scannet.root import ScanNetRoot, is_scan_dir
from cgisnet.scannet.scan import Scan
from cgisnet.scannet.sens import (
    SensFrame,
    SensHeader,
    SensReader,
    export_sens,
    info_from_header,
    write_sens,
)
from cgisnet.scannet.splits import (
    SPLITS,
    find_split_files,
    read_split,
    scene_id_of,
    split_file_name,
    write_split,
)

__all__ = [
    "BENCHMARK_CLASS_NAMES",
    "BENCHMARK_NYU40_IDS",
    "IGNORED_LABEL",
    "SPLITS",
    "TSV_FILE_NAME",
    "Frame",
    "LabelMap",
    "LabelRow",
    "Reconstruction",
    "Scan",
    "ScanFiles",
    "ScanInfo",
    "ScanNetRoot",
    "SegGroup",
    "SensFrame",
    "SensHeader",
    "SensReader",
    "benchmark_index",
    "export_frame_ids",
    "export_sens",
    "find_label_map",
    "find_split_files",
    "has_export",
    "info_from_header",
    "is_scan_dir",
    "load_label_map",
    "read_aggregation",
    "read_color",
    "read_depth_mm",
    "read_info",
    "read_intrinsics",
    "read_label_map",
    "read_labels_ply",
    "read_matrix_txt",
    "read_mesh_vertices",
    "read_pose",
    "read_segs",
    "read_split",
    "scene_id_of",
    "split_file_name",
    "to_benchmark_nyu40",
    "vertex_nyu40",
    "write_aggregation",
    "write_frame",
    "write_info",
    "write_intrinsics",
    "write_label_map",
    "write_labels_ply",
    "write_matrix_txt",
    "write_mesh_ply",
    "write_segs",
    "write_sens",
    "write_split",
]
