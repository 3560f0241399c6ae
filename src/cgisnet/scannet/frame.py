"""`Frame`: one decoded RGB-D frame of a scan with its camera-to-world pose."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Frame:
    """One RGB-D frame with its camera-to-world pose."""

    index: int
    """Frame number (the `.sens` index; export file names use it too)."""
    color: np.ndarray
    """Colour, uint8 (Hc, Wc, 3) RGB."""
    depth_mm: np.ndarray
    """Depth, uint16 (Hd, Wd) millimetres, 0 = missing."""
    pose: np.ndarray
    """Camera-to-world, float64 (4, 4); may hold -inf when `valid` is False."""
    valid: bool
    """Whether `pose` is a finite rigid transform (never use the pose of an invalid frame)."""

    @property
    def depth_m(self) -> np.ndarray:
        """Depth in metres, float32 (0 = missing)."""
        return self.depth_mm.astype(np.float32) / np.float32(1000.0)
