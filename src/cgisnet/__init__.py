"""cgisnet: indoor place recognition from RGB point clouds (CGiS-Net, ScanNetPR)."""

__version__ = "0.1.0"
