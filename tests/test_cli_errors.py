"""A user's mistake on the command line ends in one line on stderr naming what was wrong, a
non-zero exit and no traceback (issue #12: nothing silent, no traceback for a user error)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from cgisnet.cli import main
from cgisnet.io.cloud import read_cloud_ply, write_cloud_ply
from cgisnet.retrieval.database import PlaceDatabase

# Stage-1 settings small enough that a run which should have been refused still ends quickly.
TINY_STAGE1 = ["--quiet", "--device", "cpu", "--set", "loop.epochs=1", "--set", "loop.num_workers=0",
               "--set", "batches.epoch_steps=1", "--set", "batches.calibration_clouds=2",
               "--set", "input.max_points=300"]  # fmt: skip
NO_SEMANTICS = ["--quiet", "--device", "cpu", "--preset", "demo_no_semantics",
                "--set", "loop.num_workers=0"]  # fmt: skip


def fails_with_one_line(capsys, argv: list[str], *named: str) -> str:
    """Run the command; assert exit 1 and exactly one error line that holds every `named` text."""
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 1, f"exit {rc}, stderr: {err}"
    assert "Traceback" not in err
    assert len(lines) == 1, err
    assert lines[0].startswith(f"cgisnet {argv[0]}: error: "), lines[0]
    for text in named:
        assert text in lines[0], f"{text!r} not in {lines[0]!r}"
    return lines[0]


@pytest.fixture(scope="module")
def database(tiny_build, tmp_path_factory) -> Path:
    """A histogram place database of the tiny build's test split (`cgisnet extract`)."""
    out = tmp_path_factory.mktemp("cli_errors_db")
    argv = ["extract", "--dataset", str(tiny_build), "--split", "test", "--method", "histogram",
            "--out", str(out / "test.npz"), "--database", str(out / "db"), "--no-progress"]  # fmt: skip
    assert main(argv) == 0
    return out / "db"


def a_cloud(tiny_build: Path) -> Path:
    return sorted((tiny_build / "clouds").glob("*/*.ply"))[0]


# ---------------------------------------------------------------- stage 1 without labels (2)


def test_stage1_refuses_a_dataset_without_labelled_points(tiny_build, tmp_path, capsys):
    dataset = tmp_path / "unlabelled"
    shutil.copytree(tiny_build, dataset)
    for path in (dataset / "clouds").rglob("*.ply"):  # keyframes and stored frames
        c = read_cloud_ply(path)
        write_cloud_ply(path, c.xyz, c.rgb, np.zeros_like(c.label), c.centroid_camera)
    argv = ["train-segmentation", "--dataset", str(dataset), "--out", str(tmp_path / "run"),
            *TINY_STAGE1]  # fmt: skip
    line = fails_with_one_line(capsys, argv, str(dataset), "no labelled point", "train")
    assert "split" in line
    assert not (tmp_path / "run" / "last.pt").exists()  # refused before training


# ---------------------------------------------------------------- query after a crash (4)


def test_query_opens_a_database_a_crash_left_between_its_renames(
    database, tiny_build, tmp_path, capsys
):
    folder = tmp_path / "db"
    shutil.copytree(database, folder)
    PlaceDatabase.load(folder).save(folder, _stop_at="old_moved")  # killed between the renames
    assert not folder.exists()
    argv = ["query", "--database", str(folder), "--method", "histogram",
            "--cloud", str(a_cloud(tiny_build)), "-k", "1"]  # fmt: skip
    assert main(argv) == 0
    assert "rank" in capsys.readouterr().out
    assert (folder / "database.json").is_file()  # recovered into place


# ---------------------------------------------------------------- tracebacks → one line (5)


@pytest.mark.parametrize("command", ["train-segmentation", "train-place"])
def test_training_names_a_missing_dataset(command, tmp_path, capsys):
    missing = tmp_path / "no_such_build"
    argv = [command, "--dataset", str(missing), "--out", str(tmp_path / "run"), "--quiet"]
    fails_with_one_line(capsys, argv, str(missing))


@pytest.mark.parametrize("command", ["train-segmentation", "train-place"])
def test_training_refuses_negative_workers(command, tiny_build, tmp_path, capsys):
    argv = [command, "--dataset", str(tiny_build), "--out", str(tmp_path / "run"), "--quiet",
            "--set", "loop.num_workers=-1"]  # fmt: skip
    fails_with_one_line(capsys, argv, "num_workers", "loop")


@pytest.mark.skipif(torch.cuda.is_available(), reason="needs a machine without CUDA")
@pytest.mark.parametrize("command", ["train-segmentation", "train-place"])
def test_training_refuses_cuda_without_cuda(command, tiny_build, tmp_path, capsys):
    argv = [command, "--dataset", str(tiny_build), "--out", str(tmp_path / "run"), "--quiet",
            "--device", "cuda"]  # fmt: skip
    fails_with_one_line(capsys, argv, "cuda", "not available")


@pytest.mark.parametrize("command", ["train-segmentation", "train-place", "query"])
@pytest.mark.parametrize("device", ["mps", "meta", "gpu"])
def test_commands_refuse_a_device_they_cannot_run_on(
    command, device, tiny_build, database, tmp_path, capsys
):
    if command == "query":
        argv = ["query", "--database", str(database), "--method", "histogram",
                "--cloud", str(a_cloud(tiny_build))]  # fmt: skip
    else:
        argv = [command, "--dataset", str(tiny_build), "--out", str(tmp_path / "run"), "--quiet"]
    fails_with_one_line(capsys, [*argv, "--device", device], "--device", repr(device))


def test_stage2_names_the_split_with_too_few_scenes(tiny_build, tmp_path, capsys):
    # The tiny world has one scene per split; stage 2 needs negatives from other scenes.
    argv = ["train-place", "--dataset", str(tiny_build), "--out", str(tmp_path / "run"),
            *NO_SEMANTICS]  # fmt: skip
    fails_with_one_line(capsys, argv, str(tiny_build / "tuples" / "train.json"), "1 scene")


def test_build_names_a_missing_config_file(tiny_world, tmp_path, capsys):
    argv = ["build", "--scans", str(tiny_world), "--out", str(tmp_path / "b"),
            "--config", str(tmp_path / "missing.json")]  # fmt: skip
    fails_with_one_line(capsys, argv, "missing.json")
    assert not (tmp_path / "b").exists()


def test_extract_refuses_a_database_folder_it_did_not_write(tiny_build, tmp_path, capsys):
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "thesis.tex").write_text("precious")
    argv = ["extract", "--dataset", str(tiny_build), "--split", "test", "--method", "random",
            "--out", str(tmp_path / "t.npz"), "--database", str(foreign), "--no-progress"]  # fmt: skip
    fails_with_one_line(capsys, argv, str(foreign), "not a place database")
    assert (foreign / "thesis.tex").read_text() == "precious"
    assert not (tmp_path / "t.npz").exists()  # refused before describing anything


@pytest.mark.parametrize(
    "content, named",
    [(None, "no such file"), ("{not json", "line 1"), ('{"format": "x"}', "format")],
    ids=["missing", "garbage", "not-results"],
)
def test_report_names_a_bad_results_file(content, named, tmp_path, capsys):
    path = tmp_path / "results.json"
    if content is not None:
        path.write_text(content)
    fails_with_one_line(
        capsys, ["report", str(path), "--out", str(tmp_path / "r")], str(path), named
    )


# ---------------------------------------------------------------- odd values (6)


@pytest.mark.parametrize("value", ["-1", "0"])
def test_query_refuses_a_batch_size_below_one(value, database, tiny_build, capsys):
    argv = ["query", "--database", str(database), "--method", "histogram",
            "--cloud", str(a_cloud(tiny_build)), "--set", f"batch_size={value}"]  # fmt: skip
    fails_with_one_line(capsys, argv, "batch_size", value)


@pytest.mark.parametrize(
    "assignment, named",
    [
        ("loop.epochs=-1", "epochs"),
        ("loop.epochs=0", "loop.epochs"),  # stage 1 validates no untrained network: nothing
        ("batches.epoch_steps=-3", "epoch_steps"),
        ("batches.epoch_steps=0", "epoch_steps"),
        ("input.max_points=0", "max_points"),
        ("input.max_points=-5", "max_points"),
    ],
)
def test_stage1_refuses_odd_config_values(assignment, named, tiny_build, tmp_path, capsys):
    argv = ["train-segmentation", "--dataset", str(tiny_build), "--out", str(tmp_path / "run"),
            *TINY_STAGE1, "--set", assignment]  # fmt: skip
    fails_with_one_line(capsys, argv, named)
    assert not (tmp_path / "run" / "summary.json").exists()


@pytest.mark.parametrize(
    "assignment, named",
    [("loop.epochs=-1", "epochs"), ("input.max_points=0", "max_points"),
],
)  # fmt: skip
def test_stage2_refuses_odd_config_values(assignment, named, tiny_build, tmp_path, capsys):
    argv = ["train-place", "--dataset", str(tiny_build), "--out", str(tmp_path / "run"),
            *NO_SEMANTICS, "--set", assignment]  # fmt: skip
    fails_with_one_line(capsys, argv, named)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_query_names_a_cloud_with_non_finite_points(bad, database, tiny_build, tmp_path, capsys):
    c = read_cloud_ply(a_cloud(tiny_build))
    xyz = c.xyz.copy()
    xyz[3, 1] = bad
    path = tmp_path / "broken.ply"
    write_cloud_ply(path, xyz, c.rgb, c.label, c.centroid_camera)
    argv = ["query", "--database", str(database), "--method", "histogram", "--cloud", str(path)]
    fails_with_one_line(capsys, argv, str(path))


def test_report_refuses_a_negative_thumbnail_limit(tmp_path, capsys):
    argv = ["report", str(tmp_path / "r.json"), "--out", str(tmp_path / "r"),
            "--set", "thumbnail_limit=-1"]  # fmt: skip
    fails_with_one_line(capsys, argv, "thumbnail_limit")
