"""The per-scan step of a build over some scans (in this process or a pool of workers), and what
one build run reports."""

from __future__ import annotations

import logging
from concurrent.futures import as_completed
from dataclasses import dataclass, field
from pathlib import Path

from tqdm import tqdm

from cgisnet.io.errors import InputError
from cgisnet.io.jsonio import read_json_or_none
from cgisnet.io.layout import BuildLayout
from cgisnet.io.workers import worker_pool
from cgisnet.scannetpr.clouds import build_scan, damaged_clouds
from cgisnet.scannetpr.config import BuildConfig

log = logging.getLogger(__name__)


class BuildError(InputError):
    """The build cannot start (no scans, a conflicting output folder, a bad argument)."""


@dataclass
class BuildReport:
    """What one run did."""

    complete: bool
    """True when every selected scan has its record and the manifest is written."""
    built: list[str] = field(default_factory=list)
    """Scans (re)built by this run."""
    up_to_date: list[str] = field(default_factory=list)
    """Scans whose record was already current."""
    pending: list[str] = field(default_factory=list)
    """Selected scans still without a record (other shards' work)."""
    written: list[str] = field(default_factory=list)
    """Split-level artifacts this run (re)wrote."""
    manifest: dict | None = None

    @property
    def nothing_to_do(self) -> bool:
        return self.complete and not self.built and not self.written


@dataclass
class ScanRun:
    """The per-scan step over some scans, in this process or in a pool of workers."""

    dirs: dict[str, Path]
    out: Path
    cfg: BuildConfig
    tsv: Path | None
    frames_for: set[str]
    lock_fds: list[int]
    """The build's locks, held open by every worker too (`io.workers`)."""

    def _args(self, scan: str, force: bool) -> tuple:
        return (self.dirs[scan], self.out, self.cfg, self.tsv, force, scan in self.frames_for)

    def build(self, scans: list[str], workers: int, force: bool, progress: bool) -> BuildReport:
        report = BuildReport(complete=False)
        bar = tqdm(total=len(scans), desc="build scans", unit="scan", disable=not progress)

        def done(scan_id: str, record: dict) -> None:
            (report.built if record["built"] else report.up_to_date).append(scan_id)
            bar.set_postfix_str(f"{scan_id}: {len(record.get('keyframes', []))} keyframes")
            bar.update()

        if workers <= 1 or len(scans) <= 1:
            for s in scans:
                done(s, build_scan(*self._args(s, force)))
        else:
            with worker_pool(workers, self.lock_fds) as pool:
                futures = {pool.submit(build_scan, *self._args(s, force)): s for s in scans}
                for fut in as_completed(futures):
                    done(futures[fut], fut.result())
        bar.close()
        report.built.sort()
        report.up_to_date.sort()
        return report

    def damaged(self, scans: list[str]) -> list[str]:
        """Scans whose record lists a file (cloud, keyframe image, baseline cloud) that is not on
        disk as written."""
        layout = BuildLayout(self.out)
        return [
            s
            for s in scans
            if damaged_clouds(self.out, read_json_or_none(layout.scan_record(s)) or {})
        ]

    def rebuild_damaged(self, scans: list[str], report: BuildReport) -> None:
        """Before the manifest: rebuild (once) every scan whose files are not as recorded."""
        damaged = self.damaged(scans)
        if not damaged:
            return
        log.warning(
            "%d scan(s) list files missing or changed on disk, rebuilding: %s",
            len(damaged),
            ", ".join(damaged),
        )
        self.build(damaged, 1, force=True, progress=False)
        report.built = sorted(set(report.built) | set(damaged))
        report.up_to_date = [s for s in report.up_to_date if s not in damaged]
        still = self.damaged(damaged)
        if still:
            raise BuildError(
                f"{self.out}: the files of {', '.join(still)} are missing again after a "
                "rebuild; is another process writing into this folder?"
            )
