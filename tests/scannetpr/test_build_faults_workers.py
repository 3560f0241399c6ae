"""A build's workers die with it, a second build of the same folder is refused, and the manifest
lists only clouds that exist as recorded."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from cgisnet.io.errors import OutputExistsError
from cgisnet.io.jsonio import read_json
from cgisnet.io.manifest import Manifest
from cgisnet.scannetpr import BuildConfig, run_build
from cgisnet.scannetpr.lock import BuildLock

CLI = [sys.executable, "-m", "cgisnet", "build"]


def _first_cloud(out: Path) -> bool:
    return any((out / "clouds").glob("*/*.ply")) if (out / "clouds").is_dir() else False


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_kill_9_with_two_workers_leaves_no_worker_and_the_rerun_is_byte_identical(
    mini_world, tmp_path, checks, processes
):
    clean = tmp_path / "clean"
    run_build(mini_world, clean, BuildConfig(), progress=False)
    killed = tmp_path / "killed"
    args = [*CLI, "--scans", str(mini_world), "--out", str(killed), "--workers", "2"]
    proc = subprocess.Popen([*args, "--no-progress"], stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 60
    workers: set[int] = set()
    while not _first_cloud(killed) and proc.poll() is None and time.monotonic() < deadline:
        workers.update(processes.children(proc.pid))
        time.sleep(0.002)
    workers.update(processes.children(proc.pid))
    assert proc.poll() is None and workers, "the build ended before a worker wrote a cloud"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (killed / "manifest.json").exists()
    deadline = time.monotonic() + 5
    while any(processes.alive(w) for w in workers) and time.monotonic() < deadline:
        time.sleep(0.02)
    left = [w for w in workers if processes.alive(w)]
    for w in left:  # do not leak them into the rest of the session
        os.kill(w, signal.SIGKILL)
    assert not left, f"worker(s) {left} outlived the killed build"
    rerun = subprocess.run([*args, "--no-progress"], capture_output=True, text=True)
    assert rerun.returncode == 0, rerun.stderr
    # Byte for byte, nothing excluded: the lock file is removed when a build ends.
    assert checks.tree_bytes(killed) == checks.tree_bytes(clean)


def test_a_second_build_of_the_same_folder_is_refused_naming_it_and_the_holder(
    mini_world, tmp_path, capsys
):
    """The holder here is this process; flock refuses a second open of the lock file all the same,
    as it would a second `cgisnet build` process."""
    from cgisnet.cli import main

    out = tmp_path / "out"
    out.mkdir()
    with BuildLock(out):
        code = main(["build", "--scans", str(mini_world), "--out", str(out), "--no-progress"])
        with pytest.raises(OutputExistsError, match=f"pid {os.getpid()}"):
            run_build(mini_world, out, BuildConfig(), progress=False)
    assert code == 1
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and str(out) in lines[0] and f"pid {os.getpid()}" in lines[0], lines
    assert sorted(p.name for p in out.iterdir()) == []  # nothing written, lock file gone


def _one_scan(mini_world):
    return mini_world / "scans" / "scene0002_00"


def test_a_cloud_damaged_after_its_record_is_rebuilt_before_the_manifest(
    mini_world, tmp_path, monkeypatch
):
    """What a stale process writing into the folder did: a record listing a cloud that is gone."""
    import cgisnet.scannetpr.scan_runs as scan_runs

    real = scan_runs.build_scan
    damaged = []

    def build_then_lose_a_cloud(scan_dir, out, *args, **kwargs):
        record = real(scan_dir, out, *args, **kwargs)
        if not damaged:
            damaged.append(Path(out) / record["keyframes"][0]["cloud"])
            damaged[0].unlink()
        return record

    monkeypatch.setattr(scan_runs, "build_scan", build_then_lose_a_cloud)
    out = tmp_path / "out"
    report = run_build(_one_scan(mini_world), out, BuildConfig(), progress=False)
    assert report.complete and damaged[0].is_file()
    for kf in Manifest.read(out).doc["keyframes"]:
        assert (out / kf["cloud"]).is_file()


def test_a_cloud_of_the_wrong_size_is_rebuilt(mini_world, tmp_path, checks):
    clean, out = tmp_path / "clean", tmp_path / "out"
    run_build(_one_scan(mini_world), clean, BuildConfig(), progress=False)
    run_build(_one_scan(mini_world), out, BuildConfig(), progress=False)
    record = read_json(out / "scans" / "scene0002_00" / "keyframes.json")
    cloud = out / record["keyframes"][1]["cloud"]
    cloud.write_bytes(cloud.read_bytes()[:-12])  # truncated by a writer that was cut off
    report = run_build(_one_scan(mini_world), out, BuildConfig(), progress=False)
    assert report.built == ["scene0002_00"]
    assert checks.tree_bytes(out) == checks.tree_bytes(clean)


def test_shards_of_one_build_share_the_folder_but_nothing_else_does(tmp_path):
    """`--shard i/n` runs side by side on one folder (a cluster); a whole build, a second copy
    of a shard and a shard of another cut (overlapping scans) are refused."""
    out = tmp_path / "out"
    out.mkdir()
    with BuildLock(out, (0, 2)), BuildLock(out, (1, 2)):
        for other, named in (((0, 1), "sharded builds"), ((1, 2), "copy of this shard"),
                             ((0, 3), "another cut")):  # fmt: skip
            with pytest.raises(OutputExistsError, match=named) as err:
                BuildLock(out, other).__enter__()
            assert str(out) in str(err.value) and f"pid {os.getpid()}" in str(err.value)
    assert list(out.iterdir()) == []  # the last holder removed the lock files
    with BuildLock(out), pytest.raises(OutputExistsError, match=f"pid {os.getpid()}"):
        BuildLock(out, (0, 2)).__enter__()
