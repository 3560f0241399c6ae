"""Configuration of the KPConv encoder–decoder (KP-FCNN) and its presets (docs/paper.md A.1–A.3, B).

Presets are data: `PRESETS["paper"]` keeps every number of the official code; `PRESETS["small"]`
is a narrow, mostly rigid network on a coarser grid that trains on a CPU in minutes. Variants
derive with `dataclasses.replace`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from cgisnet.io.bounds import check_between, check_grid, check_seed
from cgisnet.kpconv.blocks import parse_block_name
from cgisnet.kpconv.pyramid import PyramidConfig

PAPER_ENCODER: tuple[str, ...] = (
    "simple",
    "resnetb",
    "resnetb_strided",
    "resnetb",
    "resnetb",
    "resnetb_strided",
    "resnetb_deformable",
    "resnetb_deformable",
    "resnetb_deformable_strided",
    "resnetb_deformable",
    "resnetb_deformable",
    "resnetb_deformable_strided",
    "resnetb_deformable",
    "resnetb_deformable",
)
"""The 14 encoder blocks of docs/paper.md A.1 (train_ScannetSLAM.py)."""

PAPER_DECODER: tuple[str, ...] = (
    "nearest_upsample",
    "unary",
    "nearest_upsample",
    "unary",
    "nearest_upsample",
    "unary",
    "nearest_upsample",
    "unary",
)
"""The 8 decoder blocks of docs/paper.md A.1."""

SMALL_ENCODER: tuple[str, ...] = (
    "simple",
    "resnetb",
    "resnetb_strided",
    "resnetb",
    "resnetb_strided",
    "resnetb",
    "resnetb_strided",
    "resnetb",
    "resnetb_strided",
    "resnetb_deformable",
)
"""Five levels, one block per level, rigid except the bottleneck (exercises the offsets)."""


@dataclass(frozen=True)
class KPConvConfig:
    """KP-FCNN: architecture, widths, KPConv geometry, normalisation and regulariser."""

    in_features_dim: int = 4
    """Input features per point: 1 → [1], 4 → [1, r, g, b] (docs/paper.md A.6)."""
    first_features_dim: int = 64
    """Output width of level 0 (doubles per level: 64·2^l); the first block outputs half."""
    num_kernel_points: int = 15
    """Kernel points per KPConv (point 0 fixed at the centre)."""
    first_subsampling_dl_m: float = 0.04
    """Grid size of level 0 in metres = the input clouds' grid; doubles per level."""
    conv_radius: float = 2.5
    """Rigid KPConv radius in units of the level's grid size (kernel points scale with it)."""
    deform_radius: float = 6.0
    """Neighbour radius (× dl) of levels holding deformable blocks."""
    kp_extent: float = 1.0
    """Kernel-point influence distance σ in units of the grid size."""
    encoder_blocks: tuple[str, ...] = PAPER_ENCODER
    """Encoder block names; every `*_strided` block moves to the next level."""
    decoder_blocks: tuple[str, ...] = PAPER_DECODER
    """Decoder block names (`nearest_upsample` then `unary`, once per level)."""
    use_batch_norm: bool = True
    """BatchNorm after convolutions and unaries (else a learnable bias)."""
    batch_norm_momentum: float = 0.02
    """PyTorch BatchNorm momentum: running = 0.98·running + 0.02·batch."""
    deform_fitting_power: float = 1.0
    """Weight of the deformable regulariser (× (2·fitting + repulsive))."""
    repulse_extent: float = 1.2
    """Kernel points repel each other closer than this many σ."""
    deform_lr_factor: float = 0.1
    """Learning-rate multiplier for parameters whose name contains 'offset'."""
    neighbor_limits: tuple[int, ...] | None = None
    """Max neighbours per level (calibrated, 90 % untouched); None = uncapped."""
    pool_shadow_as_zero: bool = False
    """Strided shortcuts' max pool reads missing neighbours as 0, as the official code (which
    makes a cloud's features depend on its batch-mates); False skips them (batch-invariant)."""
    num_classes: int = 20
    """Segmentation classes (ScanNet-20; label 0 is ignored)."""
    relu_on_logits: bool = True
    """LeakyReLU on the logits, as [CGiS] (upstream KPConv later removed it)."""
    seed: int = 0
    """Seeds weight init and kernel orientations (the model is a function of its config)."""

    def __post_init__(self) -> None:
        if self.in_features_dim not in (1, 4):
            raise ValueError(
                f"in_features_dim must be 1 or 4 (docs/paper.md A.6), got {self.in_features_dim}"
            )
        for name in self.encoder_blocks + self.decoder_blocks:
            parse_block_name(name)
        strided = sum("strided" in b for b in self.encoder_blocks)
        ups = sum(b == "nearest_upsample" for b in self.decoder_blocks)
        if ups > strided:
            raise ValueError(f"{ups} upsamplings but only {strided} strided encoder blocks")
        if self.neighbor_limits is not None and len(self.neighbor_limits) != self.num_levels:
            raise ValueError(f"neighbor_limits needs {self.num_levels} entries")
        self._check_sizes()

    def _check_sizes(self) -> None:
        """Counts >= 1 and lengths > 0: a zero here builds a network that computes nothing (or
        divides by zero deep inside a convolution) instead of failing where it was set."""
        if self.first_features_dim < 4:  # a bottleneck block is a quarter wide: 0 channels
            raise ValueError(f"first_features_dim must be >= 4, got {self.first_features_dim}")
        for name in ("num_kernel_points", "num_classes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        # the kernel disposition needs a centre and one free point (kpconv.kernel_points)
        check_between("num_kernel_points", self.num_kernel_points, 2, 1024)
        check_between("first_features_dim", self.first_features_dim, 4, 2**16)
        check_grid("first_subsampling_dl_m", self.first_subsampling_dl_m)
        check_seed("seed", self.seed)
        for name in ("first_subsampling_dl_m", "conv_radius", "deform_radius", "kp_extent"):
            if not getattr(self, name) > 0:  # `not >` also refuses NaN
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.neighbor_limits is not None and any(n < 1 for n in self.neighbor_limits):
            raise ValueError(f"neighbor_limits must all be >= 1, got {self.neighbor_limits}")

    @property
    def num_levels(self) -> int:
        """Pyramid levels = strided encoder blocks + 1."""
        return sum("strided" in b for b in self.encoder_blocks) + 1

    def level_blocks(self) -> list[list[str]]:
        """Encoder block names grouped by the level they run at."""
        levels: list[list[str]] = [[] for _ in range(self.num_levels)]
        level = 0
        for name in self.encoder_blocks:
            levels[level].append(name)
            level += "strided" in name
        return levels

    def pyramid(self, random_grid_rotation: bool = False) -> PyramidConfig:
        """The pyramid geometry this network needs (radii per docs/paper.md A.2)."""
        groups = self.level_blocks()
        deform_levels = tuple(any("deformable" in b for b in g) for g in groups)
        deform_pools = tuple(
            any("deformable" in b and "strided" in b for b in g) for g in groups[:-1]
        )
        return PyramidConfig(
            first_subsampling_dl_m=self.first_subsampling_dl_m,
            num_levels=self.num_levels,
            conv_radius=self.conv_radius,
            deform_radius=self.deform_radius,
            deformable_levels=deform_levels,
            deformable_pools=deform_pools,
            neighbor_limits=self.neighbor_limits,
            random_grid_rotation=random_grid_rotation,
        )


PRESETS: dict[str, KPConvConfig] = {
    "paper": KPConvConfig(),
    "small": KPConvConfig(
        first_features_dim=16,
        first_subsampling_dl_m=0.08,
        encoder_blocks=SMALL_ENCODER,
    ),
}


def preset(name: str, **overrides: object) -> KPConvConfig:
    """A named preset, optionally with fields replaced (unknown fields are errors)."""
    if name not in PRESETS:
        raise KeyError(f"unknown KPConv preset {name!r}; choose from {sorted(PRESETS)}")
    return replace(PRESETS[name], **overrides)
