"""Training: shared plumbing (devices, checkpoints, RNG, metrics, curves, DDP) and the two stages."""
