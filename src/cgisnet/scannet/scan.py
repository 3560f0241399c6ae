"""`Scan`: one ScanNet scan folder as frames (colour, depth, pose, cameras) and a reconstruction.

Frames come from the SensReader export (color/ depth/ pose/) when the folder has one, else from the
`.sens` file; both give the same frames (export_sens copies the JPEG bytes and writes poses in full
precision). A frame whose pose is not finite (ScanNet's -inf for lost tracking) or not rigid has
`valid=False`; so has a frame whose pose file cannot be read (garbage, empty, not 4 × 4): its pose
is NaN, it is logged and listed in `unreadable_poses`, and the builder skips it as an invalid pose.
Images must have the size of their camera (`cameras`): a frame whose depth or colour image does not
is a FormatError naming the image, which `frames(skip_corrupt=True)` skips and records.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Iterator
from functools import cached_property
from pathlib import Path

import numpy as np

from cgisnet.geometry import Intrinsics, is_valid_pose
from cgisnet.io.errors import FormatError
from cgisnet.scannet import export
from cgisnet.scannet.cameras import check_image_size, export_camera, sens_cameras
from cgisnet.scannet.frame import Frame
from cgisnet.scannet.info import ScanInfo, read_info
from cgisnet.scannet.labels import LabelMap, find_label_map, load_label_map
from cgisnet.scannet.reconstruction import Reconstruction, ScanFiles, load_reconstruction
from cgisnet.scannet.sens_format import COLOR_JPEG, COLOR_PNG
from cgisnet.scannet.sens_frame import SensFrame, depth_to_mm
from cgisnet.scannet.sens_reader import SensReader
from cgisnet.scannet.sens_writer import info_from_header
from cgisnet.scannet.splits import scene_id_of

log = logging.getLogger(__name__)


class Scan:
    """A scan folder `<scan_id>/` of ScanNet v2 (raw `.sens` and/or its SensReader export)."""

    def __init__(
        self, scan_dir: str | Path, label_map: LabelMap | str | Path | None = None
    ) -> None:
        self.scan_dir = Path(scan_dir)
        if not self.scan_dir.is_dir():
            raise FileNotFoundError(f"scan folder not found: {self.scan_dir}")
        self.scan_id: str = self.scan_dir.name
        self.scene_id: str = scene_id_of(self.scan_id)
        self.files = ScanFiles(self.scan_dir)
        self._label_map_arg = label_map
        self.skipped_frames: list[tuple[int, str]] = []
        """(frame, reason) for each frame `frames(skip_corrupt=True)` left out."""
        self.unreadable_poses: dict[int, str] = {}
        """Frame → why its pose file could not be read (the frame is invalid, like lost tracking)."""
        self._export_ids = (
            export.export_frame_ids(self.scan_dir) if export.has_export(self.scan_dir) else []
        )
        if self._export_ids:
            self.source = "export"
        elif self.sens_path.is_file():
            self.source = "sens"
        else:
            self.source = "none"  # a reconstruction-only folder: frame methods raise

    def __repr__(self) -> str:
        return f"Scan({str(self.scan_dir)!r}, source={self.source!r})"

    @property
    def sens_path(self) -> Path:
        return self.scan_dir / f"{self.scan_id}.sens"

    @property
    def info_path(self) -> Path:
        return self.scan_dir / f"{self.scan_id}.txt"

    @cached_property
    def _reader(self) -> SensReader:
        return SensReader(self.sens_path)

    def _need_frames(self) -> None:
        if self.source == "none":
            raise FileNotFoundError(
                f"{self.scan_dir}: no frames (neither color/ depth/ pose/ nor {self.sens_path.name})"
            )

    @cached_property
    def info(self) -> ScanInfo:
        """The info file `<scan>.txt`, or one derived from the `.sens` header / the export."""
        if self.info_path.is_file():
            return read_info(self.info_path)
        self._need_frames()
        if self.source == "sens":
            return info_from_header(self._reader.header, len(self._reader), self.sens_path)
        color, depth = export.read_intrinsics(self.scan_dir)
        n = len(self._export_ids)
        sizes = (color.width, color.height, depth.width, depth.height)
        return ScanInfo(*sizes, color, depth, num_color_frames=n, num_depth_frames=n)

    @cached_property
    def _cameras(self) -> tuple[Intrinsics, Intrinsics]:
        if self.source == "export":  # images may be resized (SensReader's image_size)
            color, depth = export.read_intrinsics(self.scan_dir)
            return (
                export_camera(self.scan_dir, export.COLOR_DIR, color, self._export_ids),
                export_camera(self.scan_dir, export.DEPTH_DIR, depth, self._export_ids),
            )
        info = self.info
        if self.source == "sens":  # the info file's cameras at the size of the .sens images
            return sens_cameras(info, self._reader.header, self.info_path)
        return info.color_intrinsics, info.depth_intrinsics

    @property
    def color_intrinsics(self) -> Intrinsics:
        """The colour camera, at the size of the colour images this scan gives."""
        return self._cameras[0]

    @property
    def depth_intrinsics(self) -> Intrinsics:
        """The depth camera, at the size of the depth images this scan gives."""
        return self._cameras[1]

    def frame_ids(self, step: int = 1, start: int = 0) -> list[int]:
        """Frame ids i >= start with (i - start) % step == 0 that exist (all frames by default;
        ids are original frame numbers, so an export made with a skip keeps its gaps)."""
        if step < 1 or start < 0:
            raise ValueError(f"need start >= 0 and step >= 1, got start={start}, step={step}")
        self._need_frames()
        if self.source == "export":
            return [i for i in self._export_ids if i >= start and (i - start) % step == 0]
        return list(range(start, len(self._reader), step))

    def valid_frame_ids(self, step: int = 1, start: int = 0) -> list[int]:
        """`frame_ids` restricted to frames whose pose is valid."""
        ids, poses = self.poses()
        keep = {int(i) for i, p in zip(ids, poses, strict=True) if is_valid_pose(p)}
        return [i for i in self.frame_ids(step, start) if i in keep]

    @cached_property
    def _id_set(self) -> set[int]:
        return set(self.frame_ids())

    def _check_id(self, i: int) -> int:
        if int(i) not in self._id_set:
            raise KeyError(f"{self.scan_dir}: no frame {i}")
        return int(i)

    @cached_property
    def _sens_poses(self) -> np.ndarray:
        return self._reader.poses()

    def pose(self, i: int) -> np.ndarray:
        """Camera-to-world pose of frame i, float64 (4, 4) (may be non-finite: check validity)."""
        i = self._check_id(i)
        if self.source == "export":
            return self._export_pose(i)
        return self._sens_poses[i].copy()

    def _export_pose(self, i: int) -> np.ndarray:
        """`pose/<i>.txt`; a file that cannot be read as a 4 × 4 matrix gives a NaN pose (the frame
        is then invalid, counted with lost tracking) instead of failing the whole scan."""
        try:
            return export.read_pose(self.scan_dir, i)
        except (FormatError, OSError) as e:
            if i not in self.unreadable_poses:
                log.warning("%s: frame %d skipped as an invalid pose: %s", self.scan_id, i, e)
                self.unreadable_poses[i] = str(e)
            return np.full((4, 4), np.nan)

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """(frame ids int64 (n,), poses float64 (n, 4, 4)) of all frames, without decoding images."""
        ids = np.asarray(self.frame_ids(), np.int64)
        if self.source == "export":
            poses = (
                np.stack([self._export_pose(int(i)) for i in ids])
                if len(ids)
                else np.zeros((0, 4, 4))
            )
            return ids, poses
        return ids, self._sens_poses.copy()

    def depth_mm(self, i: int) -> np.ndarray:
        """Depth of frame i alone, uint16 (H, W) millimetres, checked against the depth camera
        (a FormatError naming the image otherwise); no colour is decoded."""
        i = self._check_id(i)
        if self.source == "export":
            return self._export_depth(i)
        return self._sens_depth(self._reader.frame(i))

    def color_image(self, i: int) -> tuple[bytes, str]:
        """Frame i's colour alone as an image file's bytes and its suffix (what the builder keeps
        per keyframe): the stored JPEG bytes unchanged when the scan stores a JPEG (an export's
        `color/<i>.jpg`, a `.sens` with JPEG colour), else the decoded colour as a lossless PNG.
        The image is checked to decode (a FormatError naming the file and frame otherwise; a
        missing file is an OSError); its size is not checked against the colour camera, which
        no image reader needs."""
        i = self._check_id(i)
        if self.source == "export":
            path = export.frame_path(self.scan_dir, export.COLOR_DIR, i)
            return export.colour_file_bytes(path.read_bytes(), path, "image")
        sens_frame, header = self._reader.frame(i), self._reader.header
        if header.color_compression in (COLOR_JPEG, COLOR_PNG):
            where = f"frame {i} colour"
            return export.colour_file_bytes(sens_frame.color_bytes, self.sens_path, where)
        return export.png_file_bytes(sens_frame.color(header))  # raw RGB: no file to copy

    def _export_depth(self, i: int) -> np.ndarray:
        depth = export.read_depth_mm(self.scan_dir, i)
        path = export.frame_path(self.scan_dir, export.DEPTH_DIR, i)
        check_image_size(depth, self.depth_intrinsics, path, f"frame {i} depth")
        return depth

    def _sens_depth(self, sens_frame: SensFrame) -> np.ndarray:
        header = self._reader.header
        depth = depth_to_mm(sens_frame.depth(header), header.depth_shift)
        check_image_size(
            depth, self.depth_intrinsics, self.sens_path, f"frame {sens_frame.index} depth"
        )
        return depth

    def _frame_from_export(self, i: int) -> Frame:
        color = export.read_color(self.scan_dir, i)
        path = export.frame_path(self.scan_dir, export.COLOR_DIR, i)
        check_image_size(color, self.color_intrinsics, path, f"frame {i} colour")
        depth = self._export_depth(i)
        pose = self._export_pose(i)
        return Frame(i, color, depth, pose, is_valid_pose(pose))

    def _frame_from_sens(self, sens_frame: SensFrame) -> Frame:
        color = sens_frame.color(self._reader.header)
        where = f"frame {sens_frame.index} colour"
        check_image_size(color, self.color_intrinsics, self.sens_path, where)
        depth = self._sens_depth(sens_frame)
        pose = sens_frame.pose
        return Frame(sens_frame.index, color, depth, pose, is_valid_pose(pose))

    def frame(self, i: int) -> Frame:
        """Frame i, decoded."""
        i = self._check_id(i)
        if self.source == "export":
            return self._frame_from_export(i)
        return self._frame_from_sens(self._reader.frame(i))

    def frames(self, step: int = 1, start: int = 0, skip_corrupt: bool = False) -> Iterator[Frame]:
        """Stream frames `frame_ids(step, start)`, one decoded frame in memory at a time.

        With `skip_corrupt`, a frame whose images do not decode is logged, recorded in
        `skipped_frames` and left out; otherwise its FormatError propagates. A truncated `.sens`
        always raises (nothing after the break can be found)."""
        self._need_frames()
        if self.source == "export":
            items = (
                (i, functools.partial(self._frame_from_export, i))
                for i in self.frame_ids(step, start)
            )
        else:
            items = (
                (f.index, functools.partial(self._frame_from_sens, f))
                for f in self._reader.iter_frames(start, step)
            )
        for index, decode in items:
            try:
                yield decode()
            except FormatError as e:
                if not skip_corrupt:
                    raise
                log.warning("%s: skipping frame %d: %s", self.scan_id, index, e)
                self.skipped_frames.append((index, str(e)))

    @cached_property
    def label_map(self) -> LabelMap | None:
        """The raw-category table: as given, else the tsv in the scan folder's parent or
        grand-parent, else None."""
        arg = self._label_map_arg
        if isinstance(arg, LabelMap):
            return arg
        if arg is not None:
            return load_label_map(Path(arg))
        found = find_label_map([self.scan_dir.parent, self.scan_dir.parent.parent])
        return None if found is None else load_label_map(found)

    @property
    def has_labels(self) -> bool:
        """True if a label source exists (annotation JSON + tsv, or the labels PLY)."""
        if self.files.labels_ply.is_file():
            return True
        has_json = any(self.files.has_json_labels(r) for r in ("high", "low"))
        return has_json and self.label_map is not None

    def reconstruction(
        self, resolution: str = "high", allow_nonfinite: bool = False
    ) -> Reconstruction:
        """Mesh vertices (`high`: `_vh_clean.ply`, `low`: `_vh_clean_2.ply`) with 20-set labels and
        their audit (`Reconstruction.audit`); NaN vertices are kept only with `allow_nonfinite`."""
        return load_reconstruction(self.files, resolution, self.label_map, allow_nonfinite)
