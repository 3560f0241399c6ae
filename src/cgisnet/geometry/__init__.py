"""Pure-numpy geometry: pinhole cameras, rigid transforms, grid subsampling."""

from cgisnet.geometry.camera import Intrinsics, backproject_depth, project_points
from cgisnet.geometry.grid import grid_subsample
from cgisnet.geometry.transforms import invert_pose, is_valid_pose, transform_points

__all__ = [
    "Intrinsics",
    "backproject_depth",
    "grid_subsample",
    "invert_pose",
    "is_valid_pose",
    "project_points",
    "transform_points",
]
