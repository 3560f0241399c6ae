"""ScanNet `.sens` files: the format (`sens_format`), the streaming reader (`sens_reader`) and the
writer / exporter (`sens_writer`), gathered here under one name."""

from cgisnet.scannet.sens_format import (
    COLOR_COMPRESSION,
    DEPTH_COMPRESSION,
    SENS_VERSION,
    SensHeader,
)
from cgisnet.scannet.sens_frame import SensFrame, depth_to_mm
from cgisnet.scannet.sens_reader import SensReader
from cgisnet.scannet.sens_writer import export_sens, info_from_header, timestamp_us, write_sens

__all__ = [
    "COLOR_COMPRESSION",
    "DEPTH_COMPRESSION",
    "SENS_VERSION",
    "SensFrame",
    "SensHeader",
    "SensReader",
    "depth_to_mm",
    "export_sens",
    "info_from_header",
    "timestamp_us",
    "write_sens",
]
