"""The ScanNetPR builder: scans → keyframe clouds, place tuples, evaluation ground truth, manifest.

Steps (each writes one artifact, documented in docs/data-format.md):
`clouds.build_scan` (per scan: frames → crops → keyframes → PLYs + keyframes.json),
`manifest.finish_build` (tuples/<split>.json, eval/<split>.json, manifest.json).
`pipeline.run_build` runs them all; `release` reads the authors' released layout instead.
Everything after the build reads these artifacts through `cgisnet.io.artifacts`.
"""

from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.pipeline import run_build
from cgisnet.scannetpr.scan_runs import BuildError, BuildReport

__all__ = ["BuildConfig", "BuildError", "BuildReport", "run_build"]
