"""Streaming reader for ScanNet `.sens` files.

A `.sens` holds thousands of frames (1–2 GB); this reader never loads the whole file. Iteration
reads one frame record at a time; `poses()` reads only the 96-byte record headers and seeks over the
image bytes; `frame(i)` seeks straight to frame i through an offset table it fills in lazily.
Truncation and corruption raise `FormatError` naming the file, the frame and the field. The frame
count is checked twice: against the file size when the header is read, and, once the end of the last
declared frame is known, against what follows it (the IMU block or nothing): a count smaller than
the frames present is a `FormatError` too, because reading on would drop the rest without a word.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from cgisnet.io.errors import FormatError
from cgisnet.scannet.sens_format import FRAME_HEADER_STRUCT, SensHeader, is_valid_tail, read_header
from cgisnet.scannet.sens_frame import SensFrame

log = logging.getLogger(__name__)


class SensReader:
    """Read a `.sens` file frame by frame."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise FileNotFoundError(f".sens file not found: {self.path}")
        self._file_size = os.path.getsize(self.path)
        with open(self.path, "rb") as f:
            self.header: SensHeader = read_header(f, self.path, self._file_size)
            # _offsets[k] = byte offset of frame k's record, known for k < len(_offsets).
            self._offsets: list[int] = [f.tell()]
            if self.header.num_frames == 0:
                self._check_tail(f, self._offsets[0])
        self._poses: np.ndarray | None = None

    def __len__(self) -> int:
        return self.header.num_frames

    def __repr__(self) -> str:
        return f"SensReader({str(self.path)!r}, frames={len(self)})"

    def _check_index(self, i: int) -> int:
        if not 0 <= i < len(self):
            raise IndexError(f"{self.path}: frame {i} out of range (file has {len(self)} frames)")
        return i

    def _record_header(self, f, k: int) -> tuple[np.ndarray, int, int, int, int]:
        """Read frame k's record header at the current position; check its bytes fit in the file."""
        start = f.tell()
        data = f.read(FRAME_HEADER_STRUCT.size)
        if len(data) != FRAME_HEADER_STRUCT.size:
            if is_valid_tail(f, start, self._file_size):  # the frames ended before the count did
                raise FormatError(
                    self.path,
                    "num_frames",
                    f"{len(self)} frames (the header's count)",
                    f"{k} frame records, then the IMU block or the end of the file",
                )
            raise FormatError(
                self.path,
                f"frame {k} record header",
                f"{FRAME_HEADER_STRUCT.size} bytes at byte {start}",
                f"{len(data)} bytes (file truncated)",
            )
        values = FRAME_HEADER_STRUCT.unpack(data)
        pose = np.array(values[:16], dtype=np.float64).reshape(4, 4)
        ts_color, ts_depth, n_color, n_depth = values[16:]
        color_end = start + FRAME_HEADER_STRUCT.size + n_color
        if color_end > self._file_size:
            raise FormatError(
                self.path,
                f"frame {k} colour bytes",
                f"{n_color} bytes",
                f"{max(self._file_size - color_end + n_color, 0)} bytes left (file truncated)",
            )
        if color_end + n_depth > self._file_size:
            raise FormatError(
                self.path,
                f"frame {k} depth bytes",
                f"{n_depth} bytes",
                f"{self._file_size - color_end} bytes left (file truncated)",
            )
        if len(self._offsets) == k + 1:
            self._offsets.append(color_end + n_depth)
            if k + 1 == len(self):  # the end of the declared frames: check what follows, once
                here = f.tell()
                self._check_tail(f, color_end + n_depth)
                f.seek(here)
        return pose, ts_color, ts_depth, n_color, n_depth

    def _check_tail(self, f, end: int) -> None:
        """After the last declared frame (at byte `end`) only the IMU block or nothing may follow;
        anything else means the header counts fewer frames than the file holds."""
        if is_valid_tail(f, end, self._file_size):
            return
        more = self._records_from(f, end)
        after = f"frame {len(self) - 1}" if len(self) else "the header"
        what = f"{more} more frame records" if more else "neither frame records nor an IMU block"
        raise FormatError(
            self.path,
            "num_frames",
            f"{len(self)} frames (the header's count), then the IMU block or the end of the file",
            f"{self._file_size - end} more bytes after {after} (byte {end}): {what}",
        )

    def _records_from(self, f, start: int) -> int:
        """How many whole frame records follow from byte `start` (for the error message)."""
        count = 0
        while True:
            f.seek(start)
            data = f.read(FRAME_HEADER_STRUCT.size)
            if len(data) != FRAME_HEADER_STRUCT.size:
                return count
            n_color, n_depth = FRAME_HEADER_STRUCT.unpack(data)[-2:]
            start += FRAME_HEADER_STRUCT.size + n_color + n_depth
            if start > self._file_size:
                return count
            count += 1
            if is_valid_tail(f, start, self._file_size):
                return count

    def _read_body(self, f, k: int, n: int, what: str) -> bytes:
        data = f.read(n)
        if len(data) != n:  # the file shrank after we measured it
            raise FormatError(
                self.path, f"frame {k} {what}", f"{n} bytes", f"{len(data)} bytes (file truncated)"
            )
        return data

    def _read_frame(self, f, k: int) -> SensFrame:
        pose, ts_color, ts_depth, n_color, n_depth = self._record_header(f, k)
        color = self._read_body(f, k, n_color, "colour bytes")
        depth = self._read_body(f, k, n_depth, "depth bytes")
        return SensFrame(k, pose, ts_color, ts_depth, color, depth, source=self.path)

    def _seek_to(self, f, k: int) -> None:
        """Position `f` at frame k's record, walking record headers past the known offsets."""
        if k >= len(self._offsets):
            f.seek(self._offsets[-1])
            for j in range(len(self._offsets) - 1, k):
                self._record_header(f, j)
                f.seek(self._offsets[j + 1])
        f.seek(self._offsets[k])

    def iter_frames(self, start: int = 0, step: int = 1) -> Iterator[SensFrame]:
        """Frames start, start + step, … in file order, one record in memory at a time."""
        if step < 1 or start < 0:
            raise ValueError(f"need start >= 0 and step >= 1, got start={start}, step={step}")
        with open(self.path, "rb") as f:
            if start >= len(self):
                return
            self._seek_to(f, start)
            for k in range(start, len(self)):
                if (k - start) % step == 0:
                    yield self._read_frame(f, k)
                else:
                    self._record_header(f, k)
                    f.seek(self._offsets[k + 1])

    def __iter__(self) -> Iterator[SensFrame]:
        return self.iter_frames()

    def frame(self, i: int) -> SensFrame:
        """Frame i (random access; seeks over earlier records' image bytes the first time)."""
        self._check_index(i)
        with open(self.path, "rb") as f:
            self._seek_to(f, i)
            return self._read_frame(f, i)

    def poses(self) -> np.ndarray:
        """All camera-to-world poses, (n, 4, 4) float64, without reading any image bytes."""
        if self._poses is None:
            # Grown record by record: memory follows the records found, never the header's count.
            poses = []
            with open(self.path, "rb") as f:
                for k in range(len(self)):
                    self._seek_to(f, k)  # offsets up to k are known: a plain seek
                    poses.append(self._record_header(f, k)[0])
            self._poses = np.array(poses, np.float64).reshape(len(poses), 4, 4)
        return self._poses.copy()

    def timestamps(self) -> np.ndarray:
        """(n, 2) uint64 colour and depth timestamps, read like `poses()`."""
        out = []
        with open(self.path, "rb") as f:
            for k in range(len(self)):
                self._seek_to(f, k)
                out.append(self._record_header(f, k)[1:3])
        return np.array(out, np.uint64).reshape(len(out), 2)
