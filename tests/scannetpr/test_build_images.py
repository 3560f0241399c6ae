"""Keyframe colour images (what the image baselines read): the builder keeps one per keyframe in
`images/<scan>/`, the source's JPEG copied or a lossless PNG, recorded like the clouds (`image`,
`image_bytes`), rebuilt when damaged, counted when unreadable; the release reader points at
`color/<frame>.jpg`."""

from __future__ import annotations

import dataclasses
import io
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from cgisnet.io.cloud import read_cloud_ply, write_cloud_ply
from cgisnet.io.errors import FormatError, InputError
from cgisnet.io.hashing import stable_hash
from cgisnet.io.images import read_rgb_image
from cgisnet.io.jsonio import read_json
from cgisnet.io.manifest import Manifest
from cgisnet.io.scan_record import check_scan_record
from cgisnet.scannet import Scan, SensFrame, SensReader, write_matrix_txt, write_sens
from cgisnet.scannet.export import colour_file_bytes
from cgisnet.scannetpr import BuildConfig, run_build
from cgisnet.scannetpr.clouds import is_up_to_date
from cgisnet.scannetpr.summary import format_summary

SCAN = "scene0000_00"


def _source_dir(world: Path, scan: str) -> Path:
    return next(d / scan for d in (world / "scans", world / "scans_test") if (d / scan).is_dir())


def _lone_scan(tiny_world: Path, parent: Path, scan: str = SCAN) -> Path:
    """A copy of one scan of the tiny world (with the label table), to change or move freely."""
    (parent / "scans").mkdir(parents=True)
    shutil.copy(tiny_world / "scannetv2-labels.combined.tsv", parent)
    return Path(shutil.copytree(_source_dir(tiny_world, scan), parent / "scans" / scan))


def _record(out: Path, scan: str = SCAN) -> dict:
    return read_json(out / "scans" / scan / "keyframes.json")


def test_one_image_per_keyframe_with_the_source_jpeg_bytes(tiny_build, tiny_world):
    manifest = Manifest.read(tiny_build)
    assert manifest.keyframes
    for kf in manifest.keyframes:
        assert kf.image == f"images/{kf.scan}/{kf.frame:06d}.jpg"
        source = _source_dir(tiny_world, kf.scan) / "color" / f"{kf.frame}.jpg"
        assert manifest.image_path(kf).read_bytes() == source.read_bytes()
    # only keyframes: the train / val scans' extra segmentation frames get none
    kept = {p.relative_to(tiny_build).as_posix() for p in (tiny_build / "images").rglob("*.*")}
    assert kept == {kf.image for kf in manifest.keyframes}
    assert manifest.segmentation_clouds("train")  # there were other frames to leave out
    for scan in manifest.splits["train"]:
        record = _record(tiny_build, scan)
        assert record["images_unreadable"] == 0
        for entry in record["keyframes"]:
            assert entry["image_bytes"] == (tiny_build / entry["image"]).stat().st_size
        assert all("image" not in entry for entry in record["frames"])
    first = manifest.keyframes[0]
    colour = Scan(_source_dir(tiny_world, first.scan)).frame(first.frame).color
    assert np.array_equal(read_rgb_image(manifest.image_path(first)), colour)


def test_moved_build_and_dataset_folders_still_resolve_the_images(tiny_world, tmp_path):
    scan_dir = _lone_scan(tiny_world, tmp_path / "world")
    run_build(scan_dir, tmp_path / "build", BuildConfig(), progress=False)
    want = {
        kf.id: Scan(scan_dir).frame(kf.frame).color
        for kf in Manifest.read(tmp_path / "build").keyframes
    }
    shutil.move(tmp_path / "build", tmp_path / "elsewhere")
    shutil.rmtree(tmp_path / "world")  # the images are copies: the dataset may go
    manifest = Manifest.read(tmp_path / "elsewhere")
    assert set(want) == {kf.id for kf in manifest.keyframes}
    for kf in manifest.keyframes:
        path = manifest.image_path(kf)
        assert path.parent == tmp_path / "elsewhere" / "images" / SCAN
        assert np.array_equal(read_rgb_image(path), want[kf.id])


@pytest.fixture(scope="module")
def sens_scan(tmp_path_factory) -> Path:
    """One scan of a small synthetic world stored as `.sens` only (JPEG colour, no export)."""
    from cgisnet.synth import generate_world
    from cgisnet.synth.presets import tiny_config

    root = tmp_path_factory.mktemp("sens_world")
    cfg = tiny_config(format="sens", scenes=1, scans_per_scene=1, frames_per_scan=60)
    generate_world(cfg, root)
    (scan,) = (root / "scans").iterdir()
    assert Scan(scan).source == "sens"
    return scan


def test_sens_jpeg_colour_is_copied_as_stored(sens_scan, tmp_path):
    run_build(sens_scan, tmp_path / "out", BuildConfig(), progress=False)
    manifest = Manifest.read(tmp_path / "out")
    reader, scan = SensReader(sens_scan / f"{sens_scan.name}.sens"), Scan(sens_scan)
    assert len(manifest.keyframes) >= 2
    for kf in manifest.keyframes:
        assert kf.image.endswith(f"{kf.frame:06d}.jpg")
        path = manifest.image_path(kf)
        assert path.read_bytes() == reader.frame(kf.frame).color_bytes
        assert np.array_equal(read_rgb_image(path), scan.frame(kf.frame).color)


def test_sens_raw_colour_is_kept_as_a_lossless_png(sens_scan, tmp_path):
    scan_dir = Path(shutil.copytree(sens_scan, tmp_path / "scans" / sens_scan.name))
    path = scan_dir / f"{scan_dir.name}.sens"
    reader = SensReader(sens_scan / path.name)
    raw = dataclasses.replace(reader.header, color_compression=0)  # uncompressed RGB
    frames = [
        SensFrame(f.index, f.pose, f.color_timestamp, f.depth_timestamp,
                  f.color(reader.header).tobytes(), f.depth_bytes)
        for f in reader
    ]  # fmt: skip
    write_sens(path, raw, frames)
    run_build(scan_dir, tmp_path / "out", BuildConfig(), progress=False)
    manifest = Manifest.read(tmp_path / "out")
    assert manifest.keyframes
    for kf in manifest.keyframes:
        assert kf.image == f"images/{scan_dir.name}/{kf.frame:06d}.png"
        with Image.open(manifest.image_path(kf)) as img:
            assert img.format == "PNG"
        want = reader.frame(kf.frame).color(reader.header)
        assert np.array_equal(read_rgb_image(manifest.image_path(kf)), want)


def test_colour_file_bytes_copies_jpeg_and_re_encodes_the_rest_losslessly(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (6, 8, 3), dtype=np.uint8)
    jpeg, png = io.BytesIO(), io.BytesIO()
    Image.fromarray(rgb).save(jpeg, format="JPEG")
    Image.fromarray(rgb).convert("RGBA").save(png, format="PNG")
    assert colour_file_bytes(jpeg.getvalue(), tmp_path, "x") == (jpeg.getvalue(), ".jpg")
    data, suffix = colour_file_bytes(png.getvalue(), tmp_path, "x")
    assert suffix == ".png" and data != png.getvalue()  # re-encoded as RGB
    assert np.array_equal(np.asarray(Image.open(io.BytesIO(data))), rgb)
    with pytest.raises(FormatError, match="frame 3 colour"):
        colour_file_bytes(jpeg.getvalue()[: len(jpeg.getvalue()) // 2], tmp_path, "frame 3 colour")


def test_a_deleted_or_truncated_image_is_rebuilt_by_a_re_run(tiny_build, tiny_world, tmp_path):
    out = Path(shutil.copytree(tiny_build, tmp_path / "out"))
    manifest = Manifest.read(out)
    by_scan = {}
    for kf in manifest.keyframes:
        by_scan.setdefault(kf.scan, kf)
    (deleted, truncated), untouched = list(by_scan.values())[:2], list(by_scan)[2:]
    manifest.image_path(deleted).unlink()
    path = manifest.image_path(truncated)
    path.write_bytes(path.read_bytes()[:100])
    for kf, why in ((deleted, "missing"), (truncated, "wrong size")):
        record = _record(out, kf.scan)
        config_hash = stable_hash(BuildConfig().crop_dict())
        assert not is_up_to_date(record, out, config_hash, record["inputs"], True), why
    report = run_build(tiny_world, out, BuildConfig(), progress=False)
    assert report.complete and report.built == sorted([deleted.scan, truncated.scan])
    assert set(report.up_to_date) == set(untouched)
    for kf in (deleted, truncated):
        rel = manifest.image_path(kf).relative_to(out)
        assert (out / rel).read_bytes() == (tiny_build / rel).read_bytes()
    assert run_build(tiny_world, out, BuildConfig(), progress=False).nothing_to_do


def test_an_unreadable_colour_jpeg_leaves_its_keyframe_without_an_image(tiny_world, tmp_path):
    scan_dir = _lone_scan(tiny_world, tmp_path / "world")
    run_build(scan_dir, tmp_path / "clean", BuildConfig(), progress=False)
    clean = Manifest.read(tmp_path / "clean")
    bad = clean.keyframes[1]
    colour = scan_dir / "color" / f"{bad.frame}.jpg"
    colour.write_bytes(colour.read_bytes()[: colour.stat().st_size // 2])  # truncated JPEG
    report = run_build(scan_dir, tmp_path / "out", BuildConfig(), progress=False)
    manifest = Manifest.read(tmp_path / "out")
    assert [kf.id for kf in manifest.keyframes] == [kf.id for kf in clean.keyframes]
    for got, want in zip(manifest.keyframes, clean.keyframes, strict=True):
        assert np.array_equal(got.centroid_world, want.centroid_world)  # places from depth
        cloud = manifest.cloud_path(got).read_bytes()
        assert cloud == clean.cloud_path(want).read_bytes()
        if got.id != bad.id:
            assert manifest.image_path(got).read_bytes() == clean.image_path(want).read_bytes()
    (got,) = [kf for kf in manifest.keyframes if kf.id == bad.id]
    assert got.image is None
    assert not (tmp_path / "out" / bad.image).exists()
    with pytest.raises(InputError, match="no colour image"):
        manifest.image_path(got)
    record = _record(tmp_path / "out")
    assert record["images_unreadable"] == 1
    (entry,) = [e for e in record["keyframes"] if e["frame"] == bad.frame]
    assert str(colour) in entry["image_detail"] and "image_bytes" not in entry
    assert manifest.doc["summary"]["images_unreadable"] == {SCAN: 1}
    assert manifest.doc["scans"][SCAN]["images_unreadable"] == 1
    assert "without a colour image (unreadable" in format_summary(report, tmp_path / "out")
    assert run_build(scan_dir, tmp_path / "out", BuildConfig(), progress=False).nothing_to_do


def test_keyframe_images_off_writes_none(tiny_world, tmp_path):
    scan_dir = _lone_scan(tiny_world, tmp_path / "world")
    out = tmp_path / "out"
    run_build(scan_dir, out, BuildConfig(), progress=False)
    assert (out / "images" / SCAN).is_dir()
    off = BuildConfig(keyframe_images=False)
    assert stable_hash(off.crop_dict()) != stable_hash(BuildConfig().crop_dict())
    report = run_build(scan_dir, out, off, overwrite=True, progress=False)
    assert report.built == [SCAN]
    assert not (out / "images" / SCAN).exists()  # the earlier build's images are gone
    manifest = Manifest.read(out)
    assert manifest.keyframes and all(kf.image is None for kf in manifest.keyframes)
    assert manifest.doc["summary"]["images_unreadable"] == {}  # none kept is not none readable
    with pytest.raises(InputError, match="keyframe_images=true"):
        manifest.image_path(manifest.keyframes[0])
    record = _record(out)
    assert is_up_to_date(record, out, stable_hash(off.crop_dict()), record["inputs"])
    assert not is_up_to_date(record, out, stable_hash(BuildConfig().crop_dict()), record["inputs"])


def test_record_image_fields_are_checked(tmp_path):
    entry = {"frame": 0, "index": 0, "num_points": 1, "centroid_world": [0, 0, 0],
             "camera_centre": [0, 0, 0], "pose": np.eye(4).tolist(), "cloud": "c.ply",
             "recipe": "official"}  # fmt: skip
    check_scan_record({"keyframes": [{**entry, "image": None}]}, tmp_path)
    check_scan_record({"keyframes": [{**entry, "image": "i.jpg", "image_bytes": 3}]}, tmp_path)
    for bad, field in (
        ({"image": 5}, "keyframes[0].image"),
        ({"image": "i.jpg", "image_bytes": -1}, "keyframes[0].image_bytes"),
        ({"image_detail": ["x"]}, "keyframes[0].image_detail"),
    ):
        with pytest.raises(FormatError) as err:
            check_scan_record({"keyframes": [{**entry, **bad}]}, tmp_path)
        assert err.value.field == field
    with pytest.raises(FormatError):
        check_scan_record({"keyframes": [], "images_unreadable": "2"}, tmp_path)


def test_release_images_are_its_colour_frames(tiny_world, tmp_path):
    scan_dir = _lone_scan(tiny_world, tmp_path / "world")
    run_build(scan_dir, tmp_path / "built", BuildConfig(), progress=False)
    built = Manifest.read(tmp_path / "built")
    release = tmp_path / "release" / "scans" / SCAN
    for kf in built.keyframes:  # the authors' layout, made from our build
        cloud = read_cloud_ply(built.cloud_path(kf))
        write_cloud_ply(release / "input_pcd_0mean" / f"{SCAN}_{kf.frame}_sub.ply",
                        cloud.xyz, cloud.rgb, cloud.label)  # fmt: skip
        unmeaned = (cloud.xyz.astype(np.float64) + cloud.centroid_camera).astype(np.float32)
        write_cloud_ply(release / "input_pcd" / f"{SCAN}_{kf.frame}_sub.ply",
                        unmeaned, cloud.rgb, cloud.label)  # fmt: skip
        write_matrix_txt(release / "pose" / f"{kf.frame}.txt", kf.pose)
    (release / f"{SCAN}.txt").write_text("depthWidth = 64\ndepthHeight = 48\n")
    (release / "color").mkdir()
    *present, absent = built.keyframes
    for kf in present:
        shutil.copy(scan_dir / "color" / f"{kf.frame}.jpg", release / "color")
    report = run_build(tmp_path / "release", tmp_path / "out", BuildConfig(), progress=False)
    manifest = Manifest.read(tmp_path / "out")
    assert report.complete and manifest.doc["sources"]["format"] == "scannetpr-release"
    images = {kf.frame: kf.image for kf in manifest.keyframes}
    for kf in present:
        assert images[kf.frame] == (release.resolve() / "color" / f"{kf.frame}.jpg").as_posix()
        got = manifest.image_path(next(k for k in manifest.keyframes if k.frame == kf.frame))
        assert np.array_equal(read_rgb_image(got), read_rgb_image(built.image_path(kf)))
    assert images[absent.frame] is None
    assert manifest.doc["summary"]["images_unreadable"] == {SCAN: 1}
    record = _record(tmp_path / "out")
    (entry,) = [e for e in record["keyframes"] if e["frame"] == absent.frame]
    assert f"color/{absent.frame}.jpg" in entry["image_detail"]
    run_build(tmp_path / "release", tmp_path / "off", BuildConfig(keyframe_images=False),
              progress=False)  # fmt: skip
    off = Manifest.read(tmp_path / "off")
    assert off.keyframes and all(kf.image is None for kf in off.keyframes)
    assert off.doc["summary"]["images_unreadable"] == {}
