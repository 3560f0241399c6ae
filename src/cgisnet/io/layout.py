"""Where things live on disk: the build folder (ScanNetPR) and a training run folder.

A build folder (written by `cgisnet build`, read by every later step):

    config.json                    the BuildConfig it was made with (+ its hash)
    scans/<scan>/keyframes.json    per-scan record: candidates, keyframes, reasons (the done-marker)
    clouds/<scan>/<frame:06d>.ply  keyframe clouds (camera frame, zero-meaned; `io.cloud`)
    clouds/<scan>/frames/<frame>.ply  the other usable candidate frames (train / val scans)
    images/<scan>/<frame:06d>.jpg  keyframe colour images (the source's JPEG; `.png` if it had none)
    points4096/<scan>/<frame:06d>.ply  the authors' 4,096-point clouds (PointNetVLAD, MinkLoc3D)
    points8192/<scan>/<frame:06d>.ply  indoor DH3D's 8,192-point clouds (xyz + rgb)
    tuples/<split>.json            training pairs: positives < 2 m, negatives > 4 m, per scan
    eval/<split>.json              evaluation ground truth: database ids, queries, true matches
    segmentation/<split>.json      stage 1's clouds of a split: every usable candidate frame
    manifest.json                  every keyframe of every split; written last (= build complete)
    .build.lock                    only while a build runs: its pid (flock; `scannetpr.lock`)
    .build.shard-<i>-of-<n>.lock   only while shard i/n of a sharded build runs: its pid

A run folder (written by `cgisnet train-segmentation` and `cgisnet train-place` alike):

    config.json     the resolved configuration of the run (re-runnable with --config)
    metrics.jsonl   one JSON record per epoch
    curves.png      the metrics against the epoch
    last.pt         the latest checkpoint (resume point);  best.pt: the best validated epoch
    summary.json    the run's summary, written at the end
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from cgisnet.io.errors import FormatError

MANIFEST_NAME = "manifest.json"
CONFIG_NAME = "config.json"
LOCK_NAME = ".build.lock"
POINT_KINDS = ("points4096", "points8192")
"""The point baselines' fixed-size keyframe clouds (`scannetpr.baseline_clouds`): each kind is a
folder of the build, a BuildConfig switch and a keyframe field of the same name."""


def keyframe_id(scan: str, frame: int) -> str:
    """The name of a keyframe in every artifact: `<scan>/<frame>`."""
    return f"{scan}/{int(frame)}"


@dataclass(frozen=True)
class BuildLayout:
    """Paths inside a build folder (relative paths are what the artifacts record)."""

    root: Path
    outside: tuple[Path, ...] = ()
    """Folders outside the build that its artifacts may name by absolute path (a build of the
    authors' release reads the release's clouds where they are)."""

    @classmethod
    def of(cls, path: str | Path) -> BuildLayout:
        """The layout of a build folder, or of the folder holding a given `manifest.json`."""
        path = Path(path)
        return cls(path.parent if path.name == MANIFEST_NAME and not path.is_dir() else path)

    @property
    def manifest(self) -> Path:
        return self.root / MANIFEST_NAME

    @property
    def config(self) -> Path:
        return self.root / CONFIG_NAME

    @property
    def lock(self) -> Path:
        """Held (flock) by the one build writing this folder; removed when it ends."""
        return self.root / LOCK_NAME

    def scan_record(self, scan: str) -> Path:
        return self.root / self.scan_record_rel(scan)

    @staticmethod
    def scan_record_rel(scan: str) -> str:
        return f"scans/{scan}/keyframes.json"

    def clouds_dir(self, scan: str) -> Path:
        return self.root / "clouds" / scan

    def partial_clouds_dir(self, scan: str) -> Path:
        """Where a scan's clouds are written before the folder is renamed into place."""
        return self.root / "clouds" / f".{scan}.partial"

    @staticmethod
    def cloud_rel(scan: str, frame: int) -> str:
        return f"clouds/{scan}/{int(frame):06d}.ply"

    @staticmethod
    def frame_cloud_rel(scan: str, frame: int) -> str:
        """The cloud of a candidate frame that is not a keyframe (stage 1's extra inputs)."""
        return f"clouds/{scan}/frames/{int(frame):06d}.ply"

    def images_dir(self, scan: str) -> Path:
        return self.root / "images" / scan

    def partial_images_dir(self, scan: str) -> Path:
        """Where a scan's keyframe images are written before the folder is renamed into place."""
        return self.root / "images" / f".{scan}.partial"

    @staticmethod
    def image_rel(scan: str, frame: int, suffix: str) -> str:
        """A keyframe's colour image; `suffix` is `.jpg` (the source's JPEG) or `.png`."""
        if suffix not in (".jpg", ".png"):
            raise ValueError(f"keyframe image suffix must be .jpg or .png, got {suffix!r}")
        return f"images/{scan}/{int(frame):06d}{suffix}"

    def points_dir(self, kind: str, scan: str) -> Path:
        return self.root / _point_kind(kind) / scan

    def partial_points_dir(self, kind: str, scan: str) -> Path:
        """Where a scan's clouds of one point kind are written before the folder is renamed."""
        return self.root / _point_kind(kind) / f".{scan}.partial"

    @staticmethod
    def points_rel(kind: str, scan: str, frame: int) -> str:
        """A keyframe's fixed-size cloud of one point kind (`POINT_KINDS`)."""
        return f"{_point_kind(kind)}/{scan}/{int(frame):06d}.ply"

    @staticmethod
    def segmentation_rel(split: str) -> str:
        return f"segmentation/{split}.json"

    @staticmethod
    def tuples_rel(split: str) -> str:
        return f"tuples/{split}.json"

    @staticmethod
    def eval_rel(split: str) -> str:
        return f"eval/{split}.json"

    def resolve(self, rel: str | Path) -> Path:
        """An artifact's recorded path, relative to the build folder and confined to it: an
        absolute path, a `..`, or a symlink leading out of the folder is a FormatError (a
        manifest never makes a command read outside the build it was given)."""
        return confined(self.root, rel, self.manifest, self.outside)

    def recorded(self, rel: str | Path) -> Path:
        """Where a scan record points, as written (the builder only stats it: is it current?)."""
        return self.root / rel


def confined(root: Path, rel: str | Path, listed_in: Path, outside: tuple[Path, ...] = ()) -> Path:
    """`root / rel` if `rel` is a relative path that stays inside `root` once every symlink is
    followed (or an absolute one inside a folder of `outside`); else a FormatError naming
    `listed_in` (the artifact that recorded `rel`)."""
    text = str(rel)
    parts = PurePosixPath(text.replace("\\", "/")).parts
    absolute = PurePosixPath(text).is_absolute()
    tops = [Path(p).resolve() for p in outside] if absolute else [root.resolve()]
    if not parts or ".." in parts or "\0" in text or not tops:
        raise FormatError(listed_in, "path", f"a path inside {root}", repr(text)[:120])
    path = root / text
    real = path.resolve()
    if not any(real == top or top in real.parents for top in tops):
        raise FormatError(
            listed_in, "path", f"a path inside {root}", f"{text!r}, which leads to {real}"
        )
    return path


def _point_kind(kind: str) -> str:
    if kind not in POINT_KINDS:
        raise ValueError(f"point kind must be one of {POINT_KINDS}, got {kind!r}")
    return kind


@dataclass(frozen=True)
class RunLayout:
    """Paths inside a training run folder (the same for both stages)."""

    root: Path

    @property
    def config(self) -> Path:
        return self.root / CONFIG_NAME

    @property
    def metrics(self) -> Path:
        return self.root / "metrics.jsonl"

    @property
    def curves(self) -> Path:
        return self.root / "curves.png"

    @property
    def last(self) -> Path:
        return self.root / "last.pt"

    @property
    def best(self) -> Path:
        return self.root / "best.pt"

    @property
    def summary(self) -> Path:
        return self.root / "summary.json"

    def epoch_checkpoint(self, epoch: int) -> Path:
        return self.root / f"epoch_{int(epoch):04d}.pt"
