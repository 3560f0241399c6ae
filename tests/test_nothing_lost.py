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
    with pytest.raises(OutputExistsError, match="my_notes.txt: not a file the build wrote"):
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
