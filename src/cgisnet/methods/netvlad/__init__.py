"""NetVLAD on the keyframe images (VGG16 trunk, NetVLAD K = 64), the paper's second image baseline.

`vgg16` (the trunk and its HED weights), `network` (the NetVLAD layer, head and net), `describer`
(behind the describer contract; the checkpoint), `features` (the conv5 map cache), `task` (the
training task), `presets` (`cgisnet train-netvlad --preset`).
"""

from __future__ import annotations

from typing import Any

from cgisnet.methods.method import Method, PaperRow
from cgisnet.methods.netvlad.describer import IMAGE_NETVLAD_KIND, image_netvlad_describer
from cgisnet.methods.netvlad.presets import PRESETS, NetVLADTrainConfig


def _train(*args: Any, **kwargs: Any) -> dict[str, Any]:
    from cgisnet.methods.netvlad.task import train_image_netvlad

    return train_image_netvlad(*args, **kwargs)


METHOD = Method(
    name="netvlad",
    title="NetVLAD",
    kinds=(IMAGE_NETVLAD_KIND,),
    load=image_netvlad_describer,
    config_cls=NetVLADTrainConfig,
    presets=PRESETS,
    default_preset="paper_reduction_quadruplet",
    train=_train,
    reads=lambda cfg: "images",
    paper_rows=(
        PaperRow("netvlad", "NetVLAD", "RGB images", (21.77, 33.81, 41.49)),
        # The authors' own log of a variant the paper did not report (docs/paper.md K2.1: the
        # paper's NetVLAD row is the weakest of three they ran).
        PaperRow(
            "netvlad_triplet",
            "NetVLAD, triplet loss, no reduction",
            "RGB images",
            (40.57, 52.55, 60.14),
            source="authors' log",
        ),
    ),
)
"""`cgisnet train-netvlad`; `--method RUN/best.pt`."""
