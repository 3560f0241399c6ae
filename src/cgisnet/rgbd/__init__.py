"""Posed RGB-D sequences in other layouts → scans in ScanNet's layout, with a fused reconstruction.

Layouts: a ScanNet export, 7-Scenes (`frame-XXXXXX.*`), TUM RGB-D, and `images/ depth/ poses.txt
K.txt`. The reconstruction is fused from the frames (`fusion.VoxelFusion`); imported scans have no
labels.
"""

from cgisnet.rgbd.config import ImportConfig
from cgisnet.rgbd.fusion import FusedCloud, FusionConfig, VoxelFusion
from cgisnet.rgbd.layouts import LAYOUTS, detect_layout, open_sequence
from cgisnet.rgbd.output import ImportSummary
from cgisnet.rgbd.sequence import CameraSpec, RGBDSequence, SourceFrame


def __getattr__(name: str):
    # The importer pulls in cgisnet.scannet (and scipy through it); loading it lazily keeps
    # `cgisnet --help`, which imports this package's CLI module, fast.
    if name in ("import_rgbd", "default_scan_id"):
        from cgisnet.rgbd import importer

        return getattr(importer, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "LAYOUTS",
    "CameraSpec",
    "FusedCloud",
    "FusionConfig",
    "ImportConfig",
    "ImportSummary",
    "RGBDSequence",
    "SourceFrame",
    "VoxelFusion",
    "default_scan_id",
    "detect_layout",
    "import_rgbd",
    "open_sequence",
]
