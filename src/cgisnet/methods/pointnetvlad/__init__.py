"""PointNetVLAD (Uy & Lee, CVPR 2018) as the PyTorch port the CGiS authors ran: `network` (the
net, its input rule and describer), `presets` (`cgisnet train-point --method pointnetvlad`)."""

from cgisnet.methods.method import PaperRow
from cgisnet.methods.pointnetvlad.presets import POINTNETVLAD_METHOD

METHOD = POINTNETVLAD_METHOD.registered(
    "PointNetVLAD",
    (PaperRow("pointnetvlad", "PointNetVLAD", "points", (5.31, 7.50, 9.99)),),
)
