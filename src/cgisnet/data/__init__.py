"""Batches and data loading for the networks."""

from cgisnet.data.batch import KPConvBatch, KPConvCollate, collate_clouds

__all__ = ["KPConvBatch", "KPConvCollate", "collate_clouds"]
