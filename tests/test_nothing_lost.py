"""Issue #24: no input, symlink or artifact makes the tool write or delete outside `--out`, or
read outside the folders it was given; every user-facing failure is one line."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from cgisnet.cli import main
from cgisnet.io.errors import FormatError, OutputExistsError
from cgisnet.io.manifest import Manifest
from cgisnet.scannetpr import BuildConfig, run_build

SCAN = "scene0000_00"


def tree(folder: Path) -> dict[str, bytes]:
    """Every file under `folder` with its bytes (what must stay as it was)."""
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*")
            if p.is_file()}  # fmt: skip


def one_line(capsys, argv) -> str:
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 1 and len(lines) == 1 and "Traceback" not in err, (rc, err)
    assert lines[0].startswith(f"cgisnet {argv[0]}: error: ")
    return lines[0]


@pytest.fixture
def scans(tiny_world, tmp_path) -> Path:
    """A copy of the tiny world's scans (the input a build must never touch)."""
    return Path(shutil.copytree(tiny_world, tmp_path / "world"))


def test_a_symlink_inside_out_to_the_input_is_refused_and_the_input_kept(scans, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "clouds").symlink_to(scans / "scans")
    before = tree(scans)
    line = one_line(capsys, ["build", "--scans", str(scans), "--out", str(out)])
    assert "is a symlink" in line and str(out / "clouds") in line
    assert tree(scans) == before


def test_overwrite_never_deletes_through_a_link_into_a_scan_folder(scans, tmp_path, capsys):
    out = tmp_path / "out"
    run_build(scans, out, BuildConfig(), progress=False)
    images = out / "images" / SCAN
    shutil.rmtree(images)
    images.symlink_to(scans / "scans" / SCAN)  # the user's scan, reached from inside --out
    before = tree(scans)
    line = one_line(capsys, ["build", "--scans", str(scans), "--out", str(out), "--overwrite"])
    assert "is a symlink" in line and str(images) in line
    assert tree(scans) == before


def test_overwrite_deletes_only_what_the_build_made(tiny_world, tmp_path):
    out = tmp_path / "out"
    run_build(tiny_world, out, BuildConfig(), progress=False)
    mine = out / "clouds" / SCAN / "my_notes.txt"
    mine.write_text("keep me")
    with pytest.raises(OutputExistsError, match=r"my_notes\.txt: not a file the build wrote"):
        run_build(tiny_world, out, BuildConfig(), overwrite=True, progress=False)
    assert mine.read_text() == "keep me"


def _build_copy(tiny_build, tmp_path) -> Path:
    return Path(shutil.copytree(tiny_build, tmp_path / "build", symlinks=True))


@pytest.mark.parametrize("where", ["dotdot", "absolute", "link"])
def test_a_manifest_path_out_of_the_build_is_never_read(tiny_build, tmp_path, capsys, where):
    build = _build_copy(tiny_build, tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    doc = json.loads((build / "manifest.json").read_text())
    kf = next(k for k in doc["keyframes"] if k["split"] == "test")
    shutil.copy(build / kf["cloud"], elsewhere / "x.ply")
    if where == "dotdot":
        kf["cloud"] = "../elsewhere/x.ply"
    elif where == "absolute":
        kf["cloud"] = (elsewhere / "x.ply").as_posix()
    else:  # a link inside the build leading out of it
        (build / kf["cloud"]).unlink()
        (build / kf["cloud"]).symlink_to(elsewhere / "x.ply")
    (build / "manifest.json").write_text(json.dumps(doc))
    manifest = Manifest.read(build)
    keyframe = next(k for k in manifest.keyframes if k.id == kf["id"])
    with pytest.raises(FormatError, match="expected a path inside"):
        manifest.cloud_path(keyframe)
    line = one_line(capsys, ["extract", "--dataset", str(build), "--split", "test",
                             "--method", "histogram", "--out", str(tmp_path / "d.npz"),
                             "--no-progress"])  # fmt: skip
    assert "manifest.json: path: expected a path inside" in line
    assert not (tmp_path / "d.npz").exists()


def test_a_second_synth_into_the_same_folder_is_refused_while_the_first_runs(tmp_path):
    from cgisnet.io.folder_lock import FolderLock
    from cgisnet.synth import generate_world
    from cgisnet.synth.presets import tiny_config
    from cgisnet.synth.world import LOCK_NAME

    with FolderLock(tmp_path / LOCK_NAME, "`cgisnet synth`"):  # the first run, still writing
        with pytest.raises(OutputExistsError, match="being written by another `cgisnet synth`"):
            generate_world(tiny_config(), tmp_path)
    assert not any(tmp_path.glob("scans/*"))


@pytest.mark.parametrize("what", ["ctrl_c", "disk_full", "worker_killed"])
def test_what_the_machine_does_to_a_run_is_one_line(tmp_path, capsys, monkeypatch, what):
    import errno
    from concurrent.futures.process import BrokenProcessPool

    import cgisnet.cli.build as build_cli

    def stopped(args):
        if what == "ctrl_c":
            raise KeyboardInterrupt
        if what == "worker_killed":
            raise BrokenProcessPool("A process in the process pool was terminated abruptly")
        from cgisnet.io.atomic import atomic_write_bytes

        def full(*a, **k):
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr("os.fdopen", full)
        atomic_write_bytes(tmp_path / "out" / "x.json", b"{}")

    monkeypatch.setattr(build_cli, "run", stopped)
    rc = main(["build", "--scans", str(tmp_path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    assert rc == (130 if what == "ctrl_c" else 1)
    if what == "disk_full":
        assert "x.json: no space left" in lines[0] and "MiB free" in lines[0]
    if what == "worker_killed":
        assert "worker process died" in lines[0]


@pytest.mark.parametrize(
    "argv",
    [
        ["train-place", "--set", "optimiser.lr=Infinity"],
        ["train-place", "--set", "loop.seed=-1"],
        ["train-place", "--set", "loop.seed=true"],
        ["train-place", "--set", "loop.epochs=" + "9" * 5000],
        ["train-place", "--set", "loop.epochs=" + "[" * 3000 + "]" * 3000],
        ["train-segmentation", "--set", "loop.num_threads=100000"],
        ["train-segmentation", "--set", "network.num_kernel_points=1"],
        ["train-segmentation", "--set", "network.first_subsampling_dl_m=1e-30"],
        ["train-segmentation", "--set", "batches.batch_num=1e308"],
        ["evaluate", "--set", "protocol.factory=garbage"],
        ["evaluate", "--set", "protocol.metric=cosine"],
        ["build", "--set", "grid_m=1e-30"],
        ["build", "--set", "sphere_radius_m=Infinity"],
        ["build", "--set", "keyframe_camera_m=-1"],
        ["build", "--set", "min_points=4611686018427387904"],
        ["build", "--set", "depth_tolerance_m=-0.1"],
        ["synth", "--set", "seed=-1"],
    ],
    ids=lambda argv: argv[-1][:40],
)
def test_config_values_are_refused_where_declared_in_one_line(tmp_path, capsys, argv):
    command, rest = argv[0], argv[1:]
    inputs = {"build": ["--scans", str(tmp_path)], "synth": [],
              "evaluate": ["--dataset", str(tmp_path), "--method", "random"]}  # fmt: skip
    extra = inputs.get(command, ["--dataset", str(tmp_path), "--stage1", str(tmp_path / "s.pt")])
    if command == "train-segmentation":
        extra = ["--dataset", str(tmp_path)]
    full = [command, *extra, "--out", str(tmp_path / "out"), *rest, "--show-config"]
    try:
        rc = main(full)
    except SystemExit as exc:
        rc = exc.code
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 1 and len(lines) == 1 and "Traceback" not in err, (rc, err)
    field = rest[-1].partition("=")[0].split(".")[-1]
    assert field in lines[0], lines[0]
