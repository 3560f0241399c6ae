"""CGiS-Net (Ming et al., IROS 2022): the KPConv encoder–decoder's multi-level features → NetVLAD
→ a 256-d place descriptor.

Stage 1 (`stage1`, `stage1_presets`, `stage1_metrics`): the KP-FCNN encoder–decoder
(`cgisnet.models`) trained for semantic segmentation. Stage 2 (`stage2`, `presets`,
`place_data`, `feature_cache`, `head_init`): the place head (`place_head`, `network`) trained by
the lazy quadruplet loss on the frozen encoder's cached taps. `describer` puts the network behind
the describer contract; `checkpoint` is its stage-2 checkpoint.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from cgisnet.methods.cgisnet.checkpoint import PLACE_CHECKPOINT_KIND
from cgisnet.methods.cgisnet.describer import place_describer_from_state
from cgisnet.methods.cgisnet.presets import PRESETS, PlaceConfig
from cgisnet.methods.method import Method, PaperRow


def _train(
    dataset_dir: str | Path,
    out_dir: str | Path,
    cfg: PlaceConfig,
    device: str = "auto",
    resume: bool = True,
    progress: bool = True,
    stage1: str | Path | None = None,
) -> dict[str, Any]:
    """Stage 2 (`stage2.train_place`) on the stage-1 checkpoint `stage1`."""
    from cgisnet.methods.cgisnet.stage2 import train_place

    return train_place(dataset_dir, out_dir, cfg, stage1, device, resume, progress)


METHOD = Method(
    name="cgisnet",
    title="CGiS-Net",
    kinds=(PLACE_CHECKPOINT_KIND,),
    load=place_describer_from_state,
    config_cls=PlaceConfig,
    presets=PRESETS,
    default_preset="default",
    train=_train,
    reads=lambda cfg: "clouds",
    paper_rows=(
        PaperRow("cgisnet", "CGiS-Net (default)", "RGB points", (61.12, 70.23, 75.06)),
        PaperRow("cgisnet_no_colour", "CGiS-Net w/o colour", "points", (39.62, 50.92, 56.14)),
        PaperRow(
            "cgisnet_no_geometry", "CGiS-Net w/o geometry", "RGB points", (40.07, 51.28, 58.96)
        ),
        PaperRow(
            "cgisnet_no_semantics", "CGiS-Net w/o semantics", "RGB points", (54.95, 64.49, 70.36)
        ),
        PaperRow(
            "cgisnet_fixed_density", "CGiS-Net fixed density", "points", (31.58, 42.29, 48.93)
        ),
    ),
)
"""`cgisnet train-segmentation` then `cgisnet train-place`; `--method RUN/best.pt`."""
