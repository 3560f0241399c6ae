"""TUM RGB-D layout: `rgb.txt`, `depth.txt` (`timestamp filename` lines), `groundtruth.txt`
(`timestamp tx ty tz qx qy qz qw`), depth PNGs at 5000 units per metre.

Colour, depth and pose are associated by nearest timestamp within `max_dt_s` (as TUM's own
`associate.py`: each depth image is used at most once, closest pairs first). Colour images with no
depth or no pose close enough become skipped frames, so the record says why they are missing.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cgisnet.io.errors import FormatError
from cgisnet.rgbd.sequence import CameraSpec, RGBDSequence, SourceFrame, intrinsics_matrix

FREIBURG1_K = intrinsics_matrix(517.3, 516.5, 318.6, 255.3)
TUM_DEPTH_UNITS_PER_M = 5000.0


def _data_lines(path: Path) -> list[tuple[int, list[str]]]:
    """Non-comment, non-blank lines of a TUM list file as (line number, tokens)."""
    out = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        s = line.strip()
        if s and not s.startswith("#"):
            out.append((n, s.split()))
    return out


def read_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """`timestamp filename` lines → (timestamps (N,) float64, file names), sorted by time."""
    stamps, names = [], []
    for n, tokens in _data_lines(path):
        try:
            if len(tokens) < 2:
                raise ValueError(f"{len(tokens)} fields")
            stamps.append(float(tokens[0]))
        except ValueError as exc:
            raise FormatError(path, f"line {n}", "'timestamp filename'", found=str(exc)) from exc
        names.append(tokens[1])
    order = np.argsort(np.asarray(stamps, dtype=np.float64), kind="stable")
    return np.asarray(stamps, dtype=np.float64)[order], [names[i] for i in order]


def read_groundtruth(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """`timestamp tx ty tz qx qy qz qw` lines → (timestamps (M,), poses (M, 4, 4)), sorted by time."""
    rows = []
    for n, tokens in _data_lines(path):
        try:
            if len(tokens) != 8:
                raise ValueError(f"{len(tokens)} fields")
            rows.append([float(t) for t in tokens])
        except ValueError as exc:
            expected = "8 numbers 'timestamp tx ty tz qx qy qz qw'"
            raise FormatError(path, f"line {n}", expected, found=str(exc)) from exc
    table = np.asarray(rows, dtype=np.float64).reshape(-1, 8)
    table = table[np.argsort(table[:, 0], kind="stable")]
    return table[:, 0], poses_from_tum(table[:, 1:4], table[:, 4:8])


def poses_from_tum(t: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    """Camera-to-world 4 × 4 poses from translations and unit quaternions (qx, qy, qz, qw).

    A quaternion of zero or non-finite norm gives a NaN pose (skipped later as invalid).
    """
    norm = np.linalg.norm(q_xyzw, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        q = q_xyzw / np.where(norm > 1e-12, norm, np.nan)
    x, y, z, w = q.T
    r = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=1,
    )
    poses = np.zeros((len(t), 4, 4))
    poses[:, :3, :3] = r
    poses[:, :3, 3] = t
    poses[:, 3, 3] = 1.0
    return poses


def nearest(sorted_times: np.ndarray, query: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest time in `sorted_times` for each query, and the absolute difference."""
    if len(sorted_times) == 0:
        return np.zeros(len(query), np.int64), np.full(len(query), np.inf)
    right = np.clip(np.searchsorted(sorted_times, query), 0, len(sorted_times) - 1)
    left = np.clip(right - 1, 0, len(sorted_times) - 1)
    d_left, d_right = np.abs(query - sorted_times[left]), np.abs(sorted_times[right] - query)
    idx = np.where(d_left <= d_right, left, right)
    return idx, np.minimum(d_left, d_right)


def associate_one_to_one(
    a: np.ndarray, b: np.ndarray, max_dt_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """For each time in `a`, the index of its nearest `b` (−1 if none within `max_dt_s` or if that
    `b` is closer to another `a`), and the time difference. Each `b` is used at most once."""
    idx, dt = nearest(b, a)
    match = np.where(dt <= max_dt_s, idx, -1)
    # Where several a's pick one b, the closest a keeps it (ties: the earlier a).
    order = np.lexsort((np.arange(len(a)), dt, match))
    first = np.ones(len(order), bool)
    first[1:] = match[order][1:] != match[order][:-1]
    keep = np.zeros(len(a), bool)
    keep[order[first]] = True
    return np.where(keep, match, -1), dt


def read_tum(root: Path, max_dt_s: float = 0.02) -> RGBDSequence:
    """A TUM RGB-D sequence folder."""
    rgb_t, rgb_names = read_file_list(root / "rgb.txt")
    depth_t, depth_names = read_file_list(root / "depth.txt")
    gt_t, gt_poses = read_groundtruth(root / "groundtruth.txt")
    depth_idx, _ = associate_one_to_one(rgb_t, depth_t, max_dt_s)
    pose_idx, pose_dt = nearest(gt_t, rgb_t)
    frames = []
    for i, (t, name) in enumerate(zip(rgb_t, rgb_names, strict=True)):
        color = root / name
        frame_name = Path(name).stem
        problem = None
        depth = pose = None
        pose_source = "groundtruth.txt"
        if depth_idx[i] < 0:
            problem = ("no depth match", f"no unused depth image within {max_dt_s} s of t={t:.6f}")
        else:
            depth = root / depth_names[depth_idx[i]]
        if pose_dt[i] <= max_dt_s:
            pose = gt_poses[pose_idx[i]]
            pose_source = f"groundtruth.txt t={gt_t[pose_idx[i]]:.6f}"
        elif problem is None:
            problem = ("no pose match", f"no ground-truth pose within {max_dt_s} s of t={t:.6f}")
        frames.append(SourceFrame(frame_name, color, depth, pose, pose_source, problem, float(t)))
    return RGBDSequence(
        "tum",
        root,
        tuple(frames),
        CameraSpec(
            FREIBURG1_K, (640, 480), "TUM Freiburg 1 camera (517.3, 516.5, 318.6, 255.3)", True
        ),
        depth_units_per_m=TUM_DEPTH_UNITS_PER_M,
    )
