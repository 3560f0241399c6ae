"""MinkLoc3D v1 on spconv (`network`, `spconv_cpu`: the CPU backward fix), its input rule and
describer (`describer`), training augmentation (`augment`) and presets (`presets`: `cgisnet
train-point --method minkloc3d`)."""

from cgisnet.methods.method import PaperRow
from cgisnet.methods.minkloc3d.presets import MINKLOC3D_METHOD

METHOD = MINKLOC3D_METHOD.registered(
    "MinkLoc3D",
    (PaperRow("minkloc3d", "MinkLoc3D", "points", (3.32, 5.81, 8.27)),),
)
