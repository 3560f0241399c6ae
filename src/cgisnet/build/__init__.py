"""The ScanNetPR builder: scans → keyframe clouds, place tuples, evaluation ground truth, manifest.

Steps (each writes one artifact, documented in docs/data-format.md):
`clouds.build_scan` (per scan: candidates → crops → keyframes → PLYs + keyframes.json),
`manifest.finish_build` (tuples/<split>.json, eval/<split>.json, manifest.json).
`pipeline.run_build` runs them all; `scannetpr` reads the authors' released layout instead.
"""

from cgisnet.build.config import BuildConfig
from cgisnet.build.manifest import cloud_path, load_manifest
from cgisnet.build.pipeline import BuildError, BuildReport, run_build
from cgisnet.build.ply import Cloud, read_cloud_ply, write_cloud_ply

__all__ = [
    "BuildConfig",
    "BuildError",
    "BuildReport",
    "Cloud",
    "cloud_path",
    "load_manifest",
    "read_cloud_ply",
    "run_build",
    "write_cloud_ply",
]
