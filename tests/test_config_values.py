"""Odd config values are refused up front, in one line naming the field (issue #12 finding 6).

Every typed config checks its own fields in `__post_init__`; `io.config` names the section and the
command prints one line. `--show-config` resolves the config without reading the dataset, so each
refusal is checked through the real command line in milliseconds.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from cgisnet.cli import main
from cgisnet.io.artifacts import GroundTruth
from cgisnet.io.atomic_folder import replace_folder, resolve_folder
from cgisnet.io.config import config_from_dict, config_to_dict
from cgisnet.io.errors import ConfigError, FormatError, MissingInputError, OutputExistsError
from cgisnet.io.manifest import Keyframe
from cgisnet.methods.cgisnet.place_head import PlaceHeadConfig
from cgisnet.methods.cgisnet.presets import PRESETS as PLACE_PRESETS
from cgisnet.methods.cgisnet.presets import PlaceConfig
from cgisnet.methods.cgisnet.stage1_presets import PRESETS as SEGMENTATION_PRESETS
from cgisnet.methods.cgisnet.stage1_presets import SegmentationConfig
from cgisnet.models.config import PRESETS as NETWORK_PRESETS
from cgisnet.models.config import KPConvConfig
from cgisnet.models.device import resolve_device
from cgisnet.retrieval.evaluate import PRESETS as EVALUATE_PRESETS
from cgisnet.retrieval.evaluate import EvaluateConfig, ProtocolConfig, evaluate_descriptors
from cgisnet.retrieval.results import read_results, write_results
from cgisnet.scannetpr.config import PRESETS as BUILD_PRESETS
from cgisnet.scannetpr.config import BuildConfig
from cgisnet.scannetpr.ground_truth import ground_truth_document
from cgisnet.scannetpr.tuples import ScanKeyframes


def refused_in_one_line(capsys, argv: list[str], *named: str) -> str:
    """Run the command; assert exit 1 and one error line holding every `named` text.

    `--show-config` exits 0 through SystemExit when the config resolves: that is a failure here."""
    try:
        rc = main(argv)
    except SystemExit as exc:  # the config was accepted and printed
        rc = exc.code
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 1, f"exit {rc}, stderr: {err}"
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"cgisnet {argv[0]}: error: "), lines[0]
    for text in named:
        assert text in lines[0], f"{text!r} not in {lines[0]!r}"
    return lines[0]


def show_config(command: str, tmp_path: Path, assignment: str) -> list[str]:
    """`cgisnet COMMAND --dataset X --out Y --set ASSIGNMENT --show-config` (no dataset read)."""
    return [command, "--dataset", str(tmp_path / "none"), "--out", str(tmp_path / "out"),
            "--set", assignment, "--show-config"]  # fmt: skip


def named_parts(assignment: str) -> list[str]:
    """The section(s) and field an assignment names: each must appear in the error line."""
    return assignment.partition("=")[0].split(".")


PLACE_VALUES = [
    "max_tuples_per_epoch=0",
    "max_tuples_per_epoch=-1",
    "head_init.sample_clouds=0",
    "head_init.rows_per_level=0",
    "cache.chunk_keyframes=0",
    "optimiser.lr=0",
    "optimiser.lr=-1e-3",
    "optimiser.weight_decay=-0.1",
    "optimiser.lr_decay=0",
    "optimiser.lr_decay=1.5",
    "loss.margin=-0.1",
    "loss.second_margin=-0.2",
    "head.num_clusters=0",
    "head.out_dim=0",
    "head.levels=[-1, 2]",
    "head.levels=[2, 2, 3]",
    "head.level_dims=[64, 0, 128, 256, 512]",
]


@pytest.mark.parametrize("assignment", PLACE_VALUES)
def test_stage2_refuses_odd_values(assignment, tmp_path, capsys):
    argv = show_config("train-place", tmp_path, assignment)
    refused_in_one_line(capsys, argv, *named_parts(assignment))


SEGMENTATION_VALUES = [
    "network.first_features_dim=0",
    "network.first_features_dim=3",  # its bottleneck blocks would be 3 // 4 = 0 channels wide
    "network.num_kernel_points=0",
    "network.num_classes=0",
    "network.first_subsampling_dl_m=0",
    "network.first_subsampling_dl_m=-0.04",
    "network.conv_radius=0",
    "network.deform_radius=-1",
    "network.kp_extent=0",
    "network.neighbor_limits=[30, 30, 0, 30, 30]",  # the small network has 5 levels
    "optimiser.lr=0",
    "optimiser.momentum=1",
    "optimiser.momentum=-0.5",
    "optimiser.weight_decay=-1e-3",
    "optimiser.lr_decay_per_epoch=0",
    "optimiser.lr_decay_per_epoch=1.01",
    "optimiser.grad_clip_value=0",  # clipping every gradient to 0 trains nothing
    "batches.neighbor_untouched_ratio=0",
    "batches.neighbor_untouched_ratio=1.5",
    "loop.epochs=0",  # stage 1 of 0 epochs trains nothing and writes no last.pt
]


@pytest.mark.parametrize("assignment", SEGMENTATION_VALUES)
def test_stage1_refuses_odd_values(assignment, tmp_path, capsys):
    argv = show_config("train-segmentation", tmp_path, assignment)
    refused_in_one_line(capsys, argv, *named_parts(assignment))


EVALUATE_VALUES = [
    "protocol.ks=[]",
    "protocol.ks=[0]",
    "protocol.ks=[1, -2]",
    "protocol.store_k=0",
]


@pytest.mark.parametrize("assignment", EVALUATE_VALUES)
def test_evaluate_refuses_odd_protocol_values(assignment, tmp_path, capsys):
    argv = show_config("evaluate", tmp_path, assignment)
    refused_in_one_line(capsys, argv, *named_parts(assignment))


def test_library_calls_are_refused_too():
    """The checks live in the dataclasses, so code that builds a config directly is refused."""
    with pytest.raises(ValueError, match=r"loop\.epochs"):
        replace(SEGMENTATION_PRESETS["small"], loop=replace(SEGMENTATION_PRESETS["small"].loop,
                                                            epochs=0))  # fmt: skip
    with pytest.raises(ValueError, match="num_kernel_points"):
        KPConvConfig(num_kernel_points=0)
    with pytest.raises(ValueError, match="num_clusters"):
        PlaceHeadConfig(num_clusters=0)
    with pytest.raises(ValueError, match="store_k"):
        ProtocolConfig(store_k=0)


ALL_PRESETS = [
    (cls, name, preset)
    for cls, presets in [
        (PlaceConfig, PLACE_PRESETS),
        (SegmentationConfig, SEGMENTATION_PRESETS),
        (KPConvConfig, NETWORK_PRESETS),
        (EvaluateConfig, EVALUATE_PRESETS),
        (BuildConfig, BUILD_PRESETS),
    ]
    for name, preset in presets.items()
]


@pytest.mark.parametrize(
    "cls, name, preset", ALL_PRESETS, ids=[f"{c.__name__}-{n}" for c, n, _ in ALL_PRESETS]
)
def test_every_preset_still_loads(cls, name, preset):
    """The checks refuse no shipped preset (each goes through the strict loader, as `--preset`)."""
    assert config_from_dict(cls, config_to_dict(preset), f"preset {name}") == preset


# ---------------------------------------------------------------- the device


@pytest.mark.parametrize("name", ["mps", "meta", "xpu:0"])
def test_resolve_device_refuses_types_other_than_cpu_and_cuda(name):
    """torch knows these types; a run on them would fail deep inside (or run on nothing)."""
    with pytest.raises(ConfigError, match=rf"{name!r}.*auto, cpu, cuda or cuda:N"):
        resolve_device(name)


def test_resolve_device_refuses_such_a_torch_device_too():
    with pytest.raises(ConfigError, match="'meta'"):
        resolve_device(torch.device("meta"))


def test_resolve_device_keeps_cpu():
    assert resolve_device("cpu").type == "cpu"
    assert resolve_device("cpu:0").type == "cpu"
    assert resolve_device(torch.device("cpu")).type == "cpu"


# ---------------------------------------------------------------- atomic folders


def test_replace_folder_refuses_a_foreign_folder_as_an_output_error(tmp_path):
    foreign = tmp_path / "thesis"
    foreign.mkdir()
    (foreign / "chapter1.tex").write_text("precious")
    with pytest.raises(OutputExistsError, match="thesis"):
        replace_folder(foreign, lambda tmp, checkpoint: None, is_ours=lambda p: False)
    assert (foreign / "chapter1.tex").read_text() == "precious"


def test_resolve_folder_names_a_missing_folder_as_a_missing_input(tmp_path):
    with pytest.raises(MissingInputError, match="nowhere"):
        resolve_folder(tmp_path / "nowhere", is_complete=lambda p: True)


# ---------------------------------------------------------------- results.json query entries


def tiny_results(tmp_path: Path) -> Path:
    """A valid results.json of 12 keyframes in 2 scans (no clouds on disk: the report skips
    figures it cannot draw)."""
    rng = np.random.default_rng(0)
    keyframes, members = [], []
    for s in range(2):
        scan, walk = f"scene{s:04d}_00", np.cumsum(rng.normal(0, 1.5, (6, 3)), axis=0)
        for k in range(6):
            keyframes.append(Keyframe(
                id=f"{scan}/{15 * k}", split="test", scene=f"scene{s:04d}", scan=scan,
                frame=15 * k, index=k, cloud=f"clouds/{scan}/{15 * k:06d}.ply",
                centroid_world=walk[k], camera_centre=walk[k], pose=np.eye(4), num_points=10,
                recipe="official",
            ))  # fmt: skip
        members.append(ScanKeyframes(scan, f"scene{s:04d}", [15 * k for k in range(6)], walk))
    truth = GroundTruth.from_doc(ground_truth_document("test", members, 3.0, 3.0))
    x = rng.normal(size=(len(keyframes), 8)).astype(np.float32)
    results = evaluate_descriptors(
        x / np.linalg.norm(x, axis=1, keepdims=True), keyframes, truth, method="cgisnet",
        dataset={"root": str(tmp_path / "data"), "split": "test"}, cfg=ProtocolConfig(store_k=3),
    )  # fmt: skip
    return write_results(tmp_path / "results.json", results)


QUERY_EDITS = [
    ("retrieved", None, "a list of keyframe ids"),
    ("retrieved", [1, 2, 3], "a list of keyframe ids"),
    ("id", 7, "a keyframe id"),
    ("success", None, "a list of booleans"),
    ("success", ["yes", "no", "no"], "a list of booleans"),
    ("descriptor_l2", None, "a list of numbers"),
    ("descriptor_l2", [0.1, None, 0.3], "a list of numbers"),
    ("centroid_m", "far", "a list of numbers or nulls"),
    ("centroid_m", [1.0], "one per retrieved"),
    ("first_correct_rank", "1", "an integer >= 1 or null"),
    ("first_correct_rank", 0, "an integer >= 1 or null"),
    ("answerable", "yes", "a boolean"),
]


@pytest.mark.parametrize("field, value, expected", QUERY_EDITS)
def test_read_results_checks_each_query_entry(field, value, expected, tmp_path):
    path = tiny_results(tmp_path)
    doc = json.loads(path.read_text())
    doc["queries"][1][field] = value
    path.write_text(json.dumps(doc))
    with pytest.raises(FormatError) as err:
        read_results(path)
    assert err.value.field == f"queries[1].{field}"
    assert expected in err.value.expected


def test_report_of_a_query_without_retrievals_is_one_line(tmp_path, capsys):
    path = tiny_results(tmp_path)
    doc = json.loads(path.read_text())
    doc["queries"][0]["retrieved"] = None
    path.write_text(json.dumps(doc))
    argv = ["report", str(path), "--out", str(tmp_path / "report")]
    refused_in_one_line(capsys, argv, "results.json", "queries[0].retrieved")
