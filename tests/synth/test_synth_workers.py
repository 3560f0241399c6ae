"""`cgisnet synth`'s workers die with it: after a `kill -9` of the command no worker keeps writing
into the world, and a re-run finishes it byte for byte as an uninterrupted run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cgisnet.cli import main as cli_main

CLI = [sys.executable, "-m", "cgisnet", "synth"]
SETS = [
    "scenes=1", "scans_per_scene=2", "format=export", "depth_width=32", "depth_height=24",
    "color_width=48", "color_height=36", "frames_per_scan=30", "export_frame_skip=10",
    "mesh_spacing_m=0.2",
]  # fmt: skip
ARGS = [word for s in SETS for word in ("--set", s)]


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def _a_scan_folder(out: Path) -> bool:
    return (out / "scans").is_dir() and any((out / "scans").iterdir())


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_leaves_no_worker_and_the_rerun_is_byte_identical(tmp_path, processes):
    clean = tmp_path / "clean"
    assert cli_main(["synth", "--out", str(clean), *ARGS]) == 0
    killed = tmp_path / "killed"
    args = [*CLI, "--out", str(killed), *ARGS, "--set", "workers=2"]
    proc = subprocess.Popen(args, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    workers: set[int] = set()
    while not _a_scan_folder(killed) and proc.poll() is None and time.monotonic() < deadline:
        workers.update(processes.children(proc.pid))
        time.sleep(0.002)
    workers.update(processes.children(proc.pid))
    assert proc.poll() is None and workers, "synth ended before a worker started a scan"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (killed / "world.json").exists()
    deadline = time.monotonic() + 5
    while any(processes.alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.02)
    left = [w for w in workers if processes.alive(w)]
    for w in left:  # do not leak them into the rest of the session
        os.kill(w, signal.SIGKILL)
    assert not left, f"worker(s) {left} outlived the killed synth"
    rerun = subprocess.run(args, capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    a, b = _files(clean), _files(killed)
    assert a.keys() == b.keys()
    assert [k for k in a if a[k] != b[k]] == []
