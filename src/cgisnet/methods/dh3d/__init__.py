"""Indoor DH3D (FD-SLAM's indoor DH3D, global branch): `layers`, `network` (the net, its input
rule and describer), `presets` (`cgisnet train-point --method dh3d`)."""

from cgisnet.methods.dh3d.presets import INDOOR_DH3D_METHOD
from cgisnet.methods.method import PaperRow

METHOD = INDOOR_DH3D_METHOD.registered(
    "Indoor DH3D",
    (PaperRow("indoor_dh3d", "Indoor DH3D", "RGB points", (16.10, 21.92, 25.30)),),
)
