"""KPConv: kernel points, the per-cloud grid pyramid with neighbours/pools/upsamples, calibration
of neighbour limits and batch budgets, the (deformable) KPConv operator and the network blocks."""

from cgisnet.kpconv.aggregate import kpconv_aggregate
from cgisnet.kpconv.blocks import (
    BatchNormBlock,
    NearestUpsampleBlock,
    ResnetBottleneckBlock,
    SimpleBlock,
    UnaryBlock,
)
from cgisnet.kpconv.calibration import (
    PointBudgetBatchSampler,
    calibrate_batch_limit,
    calibrate_max_in_points,
    calibrate_neighbor_limits,
    limits_from_histogram,
    point_budget_batches,
)
from cgisnet.kpconv.kernel_points import load_disposition, oriented_kernel_points
from cgisnet.kpconv.operator import KPConv
from cgisnet.kpconv.pooling import closest_pool, max_pool
from cgisnet.kpconv.pyramid import PyramidConfig, cloud_neighborhoods, cloud_pyramid

__all__ = [
    "BatchNormBlock",
    "KPConv",
    "NearestUpsampleBlock",
    "PointBudgetBatchSampler",
    "PyramidConfig",
    "ResnetBottleneckBlock",
    "SimpleBlock",
    "UnaryBlock",
    "calibrate_batch_limit",
    "calibrate_max_in_points",
    "calibrate_neighbor_limits",
    "closest_pool",
    "cloud_neighborhoods",
    "cloud_pyramid",
    "kpconv_aggregate",
    "limits_from_histogram",
    "load_disposition",
    "max_pool",
    "oriented_kernel_points",
    "point_budget_batches",
]
