"""The scan info file `<scan>.txt`: `key = value` lines (image sizes, intrinsics, frame counts).

ScanNet writes its keys in sorted order (axisAlignment, colorHeight, colorToDepthExtrinsics, …), and
the official CGiS-Net code depends on that order (it takes the lines containing `depth` in file
order), so `write_info` keeps it. `axisAlignment` is absent from ScanNet's test scans, so it is
optional (identity), as are `colorToDepthExtrinsics` (identity), `numIMUMeasurements` (0) and
`sceneType` ("").
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cgisnet.geometry import Intrinsics
from cgisnet.io.atomic import atomic_write_text
from cgisnet.io.errors import FormatError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ScanInfo:
    """The contents of a scan's info file."""

    color_width: int
    """Colour image width, pixels (1296 in ScanNet)."""
    color_height: int
    """Colour image height, pixels (968 in ScanNet)."""
    depth_width: int
    """Depth image width, pixels (640 in ScanNet)."""
    depth_height: int
    """Depth image height, pixels (480 in ScanNet)."""
    color_intrinsics: Intrinsics
    """Colour camera (fx_color, fy_color, mx_color, my_color)."""
    depth_intrinsics: Intrinsics
    """Depth camera (fx_depth, fy_depth, mx_depth, my_depth)."""
    color_to_depth: np.ndarray = field(default_factory=lambda: np.eye(4))
    """colorToDepthExtrinsics, 4 × 4."""
    axis_alignment: np.ndarray = field(default_factory=lambda: np.eye(4))
    """axisAlignment, 4 × 4 (aligns the scan with the world axes; identity when absent)."""
    num_color_frames: int = 0
    """numColorFrames."""
    num_depth_frames: int = 0
    """numDepthFrames."""
    num_imu_measurements: int = 0
    """numIMUMeasurements."""
    scene_type: str = ""
    """sceneType (e.g. "Office"); may contain spaces."""
    extra: dict[str, str] = field(default_factory=dict)
    """Keys this reader does not interpret, kept verbatim so a rewrite loses nothing."""


_KNOWN = {
    "axisAlignment",
    "colorHeight",
    "colorToDepthExtrinsics",
    "colorWidth",
    "depthHeight",
    "depthWidth",
    "fx_color",
    "fx_depth",
    "fy_color",
    "fy_depth",
    "mx_color",
    "mx_depth",
    "my_color",
    "my_depth",
    "numColorFrames",
    "numDepthFrames",
    "numIMUMeasurements",
    "sceneType",
}


def _parse_lines(path: Path) -> dict[str, str]:
    values: dict[str, str] = {}
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as e:
        raise FormatError(path, "encoding", "UTF-8 text", str(e)) from e
    for line_no, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        key, sep, value = line.partition("=")
        if not sep or not key.strip():
            raise FormatError(path, f"line {line_no}", "'key = value'", repr(line))
        key = key.strip()
        if key in values:
            log.warning("%s: key %s appears twice; keeping the first", path, key)
            continue
        values[key] = value.strip()
    return values


def _get(path: Path, values: dict[str, str], key: str, kind: type, default=None):
    if key not in values:
        if default is None:
            raise FormatError(path, key, f"a line '{key} = <{kind.__name__}>'", "missing")
        return default
    try:
        return kind(values[key])
    except ValueError as e:
        raise FormatError(path, key, f"a {kind.__name__}", repr(values[key])) from e


def _matrix(path: Path, values: dict[str, str], key: str) -> np.ndarray:
    if key not in values:
        return np.eye(4)
    try:
        numbers = np.array([float(t) for t in values[key].split()], dtype=np.float64)
    except ValueError as e:
        raise FormatError(path, key, "16 numbers", repr(values[key])) from e
    if numbers.size != 16:
        raise FormatError(path, key, "16 numbers (a 4x4 matrix)", f"{numbers.size} numbers")
    return numbers.reshape(4, 4)


def _camera(path: Path, values: dict[str, str], which: str, width: int, height: int) -> Intrinsics:
    fx, fy, cx, cy = (_get(path, values, f"{k}_{which}", float) for k in ("fx", "fy", "mx", "my"))
    for key, f in ((f"fx_{which}", fx), (f"fy_{which}", fy)):
        if not (np.isfinite(f) and f > 0):
            raise FormatError(path, key, "a positive focal length", str(f))
    return Intrinsics(fx, fy, cx, cy, width, height)


def read_info(path: str | Path) -> ScanInfo:
    """Parse `<scan>.txt`; a missing or malformed required key is a FormatError naming it."""
    path = Path(path)
    values = _parse_lines(path)
    sizes = {}
    for key in ("colorWidth", "colorHeight", "depthWidth", "depthHeight"):
        sizes[key] = _get(path, values, key, int)
        if sizes[key] <= 0:
            raise FormatError(path, key, "a positive image size", str(sizes[key]))
    cw, ch, dw, dh = (
        sizes["colorWidth"],
        sizes["colorHeight"],
        sizes["depthWidth"],
        sizes["depthHeight"],
    )
    return ScanInfo(
        color_width=cw,
        color_height=ch,
        depth_width=dw,
        depth_height=dh,
        color_intrinsics=_camera(path, values, "color", cw, ch),
        depth_intrinsics=_camera(path, values, "depth", dw, dh),
        color_to_depth=_matrix(path, values, "colorToDepthExtrinsics"),
        axis_alignment=_matrix(path, values, "axisAlignment"),
        num_color_frames=_get(path, values, "numColorFrames", int),
        num_depth_frames=_get(path, values, "numDepthFrames", int),
        num_imu_measurements=_get(path, values, "numIMUMeasurements", int, default=0),
        scene_type=values.get("sceneType", ""),
        extra={k: v for k, v in values.items() if k not in _KNOWN},
    )


def _num(v: float) -> str:
    return repr(float(v))


def write_info(path: str | Path, info: ScanInfo) -> None:
    """Write `<scan>.txt` with ScanNet's keys, in ScanNet's (sorted) order."""
    c, d = info.color_intrinsics, info.depth_intrinsics
    entries = {
        "axisAlignment": " ".join(_num(v) for v in np.asarray(info.axis_alignment).ravel()),
        "colorHeight": str(int(info.color_height)),
        "colorToDepthExtrinsics": " ".join(
            _num(v) for v in np.asarray(info.color_to_depth).ravel()
        ),
        "colorWidth": str(int(info.color_width)),
        "depthHeight": str(int(info.depth_height)),
        "depthWidth": str(int(info.depth_width)),
        "fx_color": _num(c.fx),
        "fx_depth": _num(d.fx),
        "fy_color": _num(c.fy),
        "fy_depth": _num(d.fy),
        "mx_color": _num(c.cx),
        "mx_depth": _num(d.cx),
        "my_color": _num(c.cy),
        "my_depth": _num(d.cy),
        "numColorFrames": str(int(info.num_color_frames)),
        "numDepthFrames": str(int(info.num_depth_frames)),
        "numIMUMeasurements": str(int(info.num_imu_measurements)),
        "sceneType": info.scene_type,
    }
    for key, value in info.extra.items():
        if key not in entries:
            entries[key] = value
    for key, value in entries.items():
        if "\n" in value or "=" in key:
            raise ValueError(f"info entry {key!r} may not contain '=' in its key or a newline")
    atomic_write_text(path, "".join(f"{k} = {entries[k]}\n" for k in sorted(entries)))
