"""Networks: the KPConv encoder–decoder (KP-FCNN) and its configuration."""

from cgisnet.models.config import PRESETS, KPConvConfig, preset
from cgisnet.models.encoder import KPEncoder
from cgisnet.models.optim import offset_param_groups
from cgisnet.models.segmentation import KPFCNN, KPDecoder

__all__ = [
    "KPFCNN",
    "PRESETS",
    "KPConvConfig",
    "KPDecoder",
    "KPEncoder",
    "offset_param_groups",
    "preset",
]
