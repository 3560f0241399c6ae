"""What training and the scan readers do with numbers and files that cannot be right (#24): NaN
weights in a checkpoint with a valid digest, a diverged epoch, a torn metrics line, a
decompression bomb, an oversized pose file, and a tuple rule the split cannot satisfy."""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
import torch
from PIL import Image

from cgisnet.data.tuple_config import TupleConfig
from cgisnet.data.tuples import TupleSampler
from cgisnet.io.artifacts import PlaceTuples
from cgisnet.io.errors import CgisnetError, FormatError
from cgisnet.models import KPFCNN
from cgisnet.models.checkpoint import load_kpfcnn, save_checkpoint
from cgisnet.models.config import KPConvConfig
from cgisnet.scannet.export import read_depth_mm, read_matrix_txt
from cgisnet.scannetpr.tuples import ScanKeyframes, tuples_document
from cgisnet.train.loop import LoopConfig, run_training
from cgisnet.train.records import MetricsLog, TrainingDiverged


def test_nan_weights_with_a_valid_digest_are_refused_naming_the_tensor(tmp_path):
    cfg = KPConvConfig(in_features_dim=4)
    model = KPFCNN(cfg)
    state = model.state_dict()
    name = next(k for k, v in state.items() if v.is_floating_point() and v.numel() > 1)
    state[name] = state[name].clone()
    state[name].view(-1)[0] = float("nan")
    from cgisnet.models.checkpoint import config_dict

    path = save_checkpoint(tmp_path / "s1.pt", {"model": state, "kpconv_config": config_dict(cfg)})
    with pytest.raises(FormatError, match="finite weights") as err:
        load_kpfcnn(path)
    assert name in str(err.value) and str(path) in str(err.value)


@dataclass
class _DivergingTask:
    """The smallest task of the loop: one parameter, an epoch whose loss turns NaN."""

    nan_from_epoch: int
    best_metric: str = "val_score"
    curve_keys: tuple[str, ...] = ("loss",)
    validate_untrained: bool = False
    resumable: tuple[str, ...] = ()
    name: str = "diverging"

    def setup(self, device, dist, resumed) -> None:
        self.w = torch.nn.Parameter(torch.zeros(1))
        self.optimizer = torch.optim.SGD([self.w], lr=0.1)
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, 1.0)

    def can_validate(self) -> bool:
        return True

    def train_epoch(self, epoch: int) -> dict[str, Any]:
        return {"loss": math.nan if epoch >= self.nan_from_epoch else 1.0 / epoch}

    def validate(self, epoch: int) -> dict[str, Any]:
        return {"val_score": float(epoch)}

    def checkpoint_fields(self) -> dict[str, Any]:
        return {"w": self.w.detach().clone()}

    def load_checkpoint_fields(self, state) -> None:
        self.w.data.copy_(state["w"])

    def check_resumable(self, state, path) -> None:
        pass

    def run_info(self) -> dict[str, Any]:
        return {}

    def summary(self) -> dict[str, Any]:
        return {}


def test_a_diverged_epoch_stops_the_run_before_it_is_saved(tmp_path):
    task = _DivergingTask(nan_from_epoch=3)
    with pytest.raises(TrainingDiverged, match="epoch 3: loss = nan"):
        run_training(task, {"x": 1}, LoopConfig(epochs=5), tmp_path, "cpu", False, False)
    records = MetricsLog(tmp_path / "metrics.jsonl").read()
    assert [r["epoch"] for r in records] == [1, 2]  # epoch 3 was never recorded or saved
    assert torch.load(tmp_path / "last.pt", weights_only=True)["epoch"] == 2


def test_a_torn_last_metrics_line_is_left_out_with_a_warning(tmp_path, caplog):
    path = tmp_path / "metrics.jsonl"
    path.write_text(json.dumps({"epoch": 1, "loss": 0.5}) + "\n" + '{"epoch": 2, "lo')
    with caplog.at_level(logging.WARNING):
        records = MetricsLog(path).read()
    assert records == [{"epoch": 1, "loss": 0.5}] and "torn" in caplog.text


def test_a_decompression_bomb_is_a_format_error_naming_the_frame(tmp_path, monkeypatch):
    scan = tmp_path / "scene0000_00"
    (scan / "depth").mkdir(parents=True)
    Image.fromarray(np.zeros((48, 64), np.uint16)).save(scan / "depth" / "0.png")
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 100)  # the 3,072-pixel image is a "bomb" now
    with pytest.raises(FormatError, match=r"0\.png"):
        read_depth_mm(scan, 0)


def test_a_pose_file_too_large_to_be_a_matrix_is_refused_before_it_is_read(tmp_path):
    path = tmp_path / "0.txt"
    path.write_text("1 0 0 0\n" * 20_000)  # 160 KB
    with pytest.raises(FormatError, match=r"0\.txt"):
        read_matrix_txt(path)


def test_the_official_other_negative_on_two_scenes_is_refused_up_front_saying_what_to_change():
    """train-place's own hint (`tuples.other_negative=official` for a split of 2 scenes) must
    not end in "cannot draw 6 distinct negatives" mid-epoch."""
    rng = np.random.default_rng(0)
    scans = []
    for sc in range(2):
        xyz = np.zeros((3, 3))
        xyz[:, 0] = np.arange(3) * 0.5
        xyz[:, 1] = rng.normal(0, 0.05, 3)
        scans.append(ScanKeyframes(f"scene{sc:04d}_00", f"scene{sc:04d}", [0, 15, 30], xyz))
    doc = PlaceTuples.from_doc(tuples_document("train", scans, 2.0, 4.0))
    with pytest.raises(CgisnetError, match="num_negatives") as err:
        sampler = TupleSampler(doc, TupleConfig(num_positives=2, other_negative="official"))
        sampler.epoch_tuples(1)
    assert "cannot draw" not in str(err.value)


def test_synth_over_a_scan_folder_it_did_not_write_is_one_line_and_keeps_it(tmp_path, capsys):
    from cgisnet.cli import main

    foreign = tmp_path / "scans" / "scene0000_00"
    foreign.mkdir(parents=True)
    (foreign / "scene0000_00.sens").write_bytes(b"a real scan")
    argv = ["synth", "--out", str(tmp_path), "--preset", "tiny", "--set", "scenes=1"]
    assert main(argv) == 1
    errors = [ln for ln in capsys.readouterr().err.splitlines() if "error" in ln]
    assert len(errors) == 1 and "cgisnet synth: error:" in errors[0]  # after the progress bar
    assert "not written by cgisnet synth" in errors[0] and "Traceback" not in errors[0]
    assert (foreign / "scene0000_00.sens").read_bytes() == b"a real scan"
