"""Losses: the deformable-KPConv regulariser (more to come: segmentation CE, place losses)."""

from cgisnet.losses.deformable import deformable_regularizer, fitting_and_repulsion

__all__ = ["deformable_regularizer", "fitting_and_repulsion"]
