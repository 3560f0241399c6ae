"""A killed and resumed run writes the same `last.pt` / `best.pt` as an uninterrupted one (every
tensor and field but wall-clock timings), and a `last.pt` it cannot resume from is a FormatError
naming it, never a traceback or a fresh start over it."""

from __future__ import annotations

import math
import random
import shutil
import zipfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from cgisnet.io.config import config_from_dict
from cgisnet.io.errors import FormatError
from cgisnet.methods.cgisnet.stage1 import PRESETS, SegmentationTask
from cgisnet.models import KPFCNN
from cgisnet.models.checkpoint import load_checkpoint, save_checkpoint
from cgisnet.models.config import KPConvConfig
from cgisnet.train.loop import LoopConfig, run_training
from cgisnet.train.runtime import rng_state, seed_epoch, set_rng_state

TIMINGS = {"metrics.epoch_s", "metrics.train_seconds", "metrics.train_points_per_s",
           "metrics.val_s"}  # fmt: skip
"""The only fields allowed to differ: wall-clock seconds and the throughput derived from them."""


class Killed(Exception):
    """What the test raises to stop a run in the middle of an epoch (as a SIGKILL would)."""


def leaves(value: Any, prefix: str = "") -> dict[str, Any]:
    """Every leaf of a checkpoint by dotted path (tensors are leaves)."""
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(leaves(item, f"{prefix}{key}."))
        return out
    if isinstance(value, list | tuple):
        out = {f"{prefix}#len": len(value)}
        for i, item in enumerate(value):
            out.update(leaves(item, f"{prefix}{i}."))
        return out
    return {prefix[:-1]: value}


def assert_identical_checkpoints(a_path: Path, b_path: Path) -> None:
    a, b = leaves(load_checkpoint(a_path)), leaves(load_checkpoint(b_path))
    assert a.keys() == b.keys(), (a_path.name, sorted(a.keys() ^ b.keys()))
    assert TIMINGS & a.keys()  # the exclusions exist, and are all that is excluded
    for key in sorted(a.keys() - TIMINGS):
        x, y = a[key], b[key]
        if isinstance(x, torch.Tensor):
            assert isinstance(y, torch.Tensor) and x.dtype == y.dtype, key
            assert torch.equal(x, y), f"{a_path.name}: {key}"
        elif isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), key
        else:
            assert type(x) is type(y) and x == y, f"{a_path.name}: {key}: {x!r} != {y!r}"


def disturb_global_rngs() -> None:
    """What a new process (or other code before the run) does to the global RNGs."""
    random.random()
    np.random.rand(3)  # noqa: NPY002
    torch.rand(11)


# ---------------------------------------------------------------- a task of a few parameters


@dataclass(frozen=True)
class LineConfig:
    loop: LoopConfig = field(default_factory=lambda: LoopConfig(epochs=4, seed=3))


class LineTask:
    """A linear model trained on inputs drawn from the *global* RNGs (torch, NumPy, Python): only
    a loop that seeds them per epoch resumes such a task exactly."""

    name = "line"
    best_metric = "val_score"
    curve_keys = ("loss",)
    validate_untrained = True
    resumable: tuple[str, ...] = ()

    def __init__(self, kill_in_epoch: int | None = None) -> None:
        self.kill_in_epoch = kill_in_epoch

    def setup(self, device, dist, resumed) -> None:
        self.model = torch.nn.Linear(3, 2)
        with torch.no_grad():
            gen = torch.Generator().manual_seed(1)
            for p in self.model.parameters():
                p.copy_(torch.randn(p.shape, generator=gen))
        self.optimizer = torch.optim.SGD(self.model.parameters(), lr=0.1, momentum=0.9)
        self.scheduler = torch.optim.lr_scheduler.ExponentialLR(self.optimizer, gamma=0.5)

    def can_validate(self) -> bool:
        return True

    def train_epoch(self, epoch: int) -> dict[str, Any]:
        x = torch.randn(8, 3) * float(np.random.rand()) + random.random()  # noqa: NPY002
        if epoch == self.kill_in_epoch:
            raise Killed
        loss = (self.model(x) - 1).pow(2).mean()
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        return {"loss": float(loss.detach()), "train_seconds": 0.01 * random.random()}

    def validate(self, epoch: int) -> dict[str, Any]:
        return {"val_score": float(torch.rand(())), "val_s": 0.0}

    def checkpoint_fields(self) -> dict[str, Any]:
        return {"model": self.model.state_dict()}

    def load_checkpoint_fields(self, state: dict[str, Any]) -> None:
        self.model.load_state_dict(state["model"])

    def check_resumable(self, state, path) -> None:
        pass

    def run_info(self) -> dict[str, Any]:
        return {"stage": "line"}

    def summary(self) -> dict[str, Any]:
        return {}


@contextmanager
def no_plots() -> Iterator[None]:
    """Plots are not under test and cost most of a tiny run's seconds (matplotlib)."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr("cgisnet.train.loop.plot_curves", lambda *args: None)
        patch.setattr("cgisnet.methods.cgisnet.stage1.plot_confusion", lambda *args: None)
        yield


def train_line(out: Path, kill_in_epoch: int | None = None) -> dict:
    cfg = LineConfig()
    with no_plots():
        return run_training(LineTask(kill_in_epoch), cfg, cfg.loop, out, "cpu", progress=False)


@pytest.fixture(scope="module")
def line_runs(tmp_path_factory) -> tuple[Path, Path]:
    """(uninterrupted run, run killed in epoch 3 and resumed), the global RNGs disturbed between."""
    full, part = tmp_path_factory.mktemp("line_full"), tmp_path_factory.mktemp("line_part")
    train_line(full)
    disturb_global_rngs()
    with pytest.raises(Killed):
        train_line(part, kill_in_epoch=3)
    assert load_checkpoint(part / "last.pt")["epoch"] == 2
    disturb_global_rngs()
    train_line(part)
    return full, part


def test_global_rng_draws_resume_exactly(line_runs):
    full, part = line_runs
    for name in ("last.pt", "best.pt"):
        assert_identical_checkpoints(full / name, part / name)


# ---------------------------------------------------------------- last.pt the loop cannot resume


def damaged(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "folder":
        path.unlink()
        path.mkdir()
    else:
        cut = {"empty": b"", "garbage": b"\x00\xff" * 300, "truncated": data[: len(data) // 2]}
        path.write_bytes(cut[how])


@pytest.mark.parametrize("how", ["empty", "garbage", "truncated", "folder"])
def test_an_unreadable_last_pt_is_refused(line_runs, tmp_path, how):
    run = tmp_path / "run"
    shutil.copytree(line_runs[0], run)
    damaged(run / "last.pt", how)
    metrics = (run / "metrics.jsonl").read_text()
    with pytest.raises(FormatError, match=r"last\.pt: file"):
        train_line(run)
    assert (run / "metrics.jsonl").read_text() == metrics  # nothing was started over


def without(d: dict, key: str) -> dict:
    return {k: v for k, v in d.items() if k != key}


FIELD_FAULTS = {
    "epoch": lambda s: without(s, "epoch"),
    "config": lambda s: {**s, "config": [1]},
    "best": lambda s: without(s, "best"),
    "best.value": lambda s: {**s, "best": {**s["best"], "value": "high"}},
    "best.epoch": lambda s: {**s, "best": {"value": None}},
    "rng.torch": lambda s: {**s, "rng": {"python": s["rng"]["python"]}},
    "rng": lambda s: {**s, "rng": {**s["rng"], "python": 3}},
    "optimizer": lambda s: {**s, "optimizer": {**s["optimizer"], "param_groups": []}},
    "scheduler": lambda s: without(s, "scheduler"),
    "network weights": lambda s: {**s, "model": {"weight": torch.zeros(5)}},
}


def wrong_momentum(state: dict) -> dict:
    opt = state["optimizer"]
    buffers = {k: {"momentum_buffer": torch.zeros(7)} for k in opt["state"]}
    return {**state, "optimizer": {**opt, "state": buffers}}


@pytest.mark.parametrize("broken", [*FIELD_FAULTS, "optimizer shape"])
def test_a_last_pt_with_wrong_fields_is_refused(line_runs, tmp_path, broken):
    run = tmp_path / "run"
    shutil.copytree(line_runs[0], run)
    state = load_checkpoint(run / "last.pt")
    fault = wrong_momentum if broken == "optimizer shape" else FIELD_FAULTS[broken]
    save_checkpoint(run / "last.pt", fault(state))  # a valid digest: only the fields are wrong
    with pytest.raises(FormatError, match=rf"last\.pt: {broken.removesuffix(' shape')}"):
        train_line(run)


def test_a_flipped_weight_in_last_pt_is_refused(line_runs, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(line_runs[0], run)
    path = run / "last.pt"
    with zipfile.ZipFile(path) as archive:
        entry = next(i for i in archive.infolist() if "/data/" in i.filename)
    raw = bytearray(path.read_bytes())
    name_len, extra_len = (int.from_bytes(raw[entry.header_offset + k : entry.header_offset + k + 2],
                                          "little") for k in (26, 28))  # fmt: skip
    raw[entry.header_offset + 30 + name_len + extra_len + 1] ^= 0x04
    path.write_bytes(bytes(raw))
    with pytest.raises(FormatError, match=r"last\.pt: digest"):
        train_line(run)


# ---------------------------------------------------------------- stage 1, killed and resumed

_SMALL = PRESETS["small"]
STAGE1 = replace(
    _SMALL,
    network=replace(_SMALL.network, seed=5),
    input=replace(_SMALL.input, max_points=300, seed=5),
    batches=replace(_SMALL.batches, epoch_steps=2, batch_num=2.0, calibration_clouds=6),
    loop=replace(_SMALL.loop, epochs=3, num_workers=0, seed=5),
)


class KilledSegmentationTask(SegmentationTask):
    def __init__(self, *args, kill_in_epoch: int, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.kill_in_epoch = kill_in_epoch

    def train_epoch(self, epoch: int) -> dict[str, Any]:
        if epoch == self.kill_in_epoch:
            torch.rand(5)  # the killed epoch drew from the global RNG before it died
            raise Killed
        return super().train_epoch(epoch)


def train_stage1(build: Path, out: Path, kill_in_epoch: int | None = None) -> dict:
    if kill_in_epoch is None:
        task = SegmentationTask(build, out, STAGE1, progress=False)
    else:
        task = KilledSegmentationTask(build, out, STAGE1, False, kill_in_epoch=kill_in_epoch)
    with no_plots():
        return run_training(task, STAGE1, STAGE1.loop, out, "cpu", progress=False)


@pytest.fixture(scope="module")
def stage1_runs(tiny_build, tmp_path_factory) -> tuple[Path, Path]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        full, part = tmp_path_factory.mktemp("seg_full"), tmp_path_factory.mktemp("seg_part")
        train_stage1(tiny_build, full)
        disturb_global_rngs()
        with pytest.raises(Killed):
            train_stage1(tiny_build, part, kill_in_epoch=2)
        assert load_checkpoint(part / "last.pt")["epoch"] == 1
        disturb_global_rngs()
        train_stage1(tiny_build, part)
    finally:
        torch.set_num_threads(threads)
    return full, part


@pytest.mark.slow
def test_stage1_killed_and_resumed_writes_identical_last_and_best(stage1_runs):
    full, part = stage1_runs
    for name in ("last.pt", "best.pt"):
        assert_identical_checkpoints(full / name, part / name)


@pytest.mark.slow
def test_stage1_last_pt_with_a_bad_network_config_is_refused(tiny_build, stage1_runs, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(stage1_runs[0], run)
    state = load_checkpoint(run / "last.pt")
    save_checkpoint(run / "last.pt", {**state, "kpconv_config": {**state["kpconv_config"], "x": 1}})
    with pytest.raises(FormatError, match=r"last\.pt: kpconv_config"):
        train_stage1(tiny_build, run)
    bad_type = {**state["kpconv_config"], "num_classes": "twenty"}
    save_checkpoint(run / "last.pt", {**state, "kpconv_config": bad_type})
    with pytest.raises(FormatError, match=r"last\.pt: kpconv_config"):
        train_stage1(tiny_build, run)
    network = config_from_dict(KPConvConfig, state["kpconv_config"])
    other = KPFCNN(replace(network, first_features_dim=8))  # the same config, other weights
    save_checkpoint(run / "last.pt", {**state, "model": other.state_dict()})
    with pytest.raises(FormatError, match=r"last\.pt: network weights"):
        train_stage1(tiny_build, run)


@pytest.mark.slow
@pytest.mark.parametrize(
    "calibration", [None, {}, {"max_in_points": "3000", "batch_limit_points": 7000},
                    {"max_in_points": 3000, "batch_limit_points": -1}],
)  # fmt: skip
def test_stage1_last_pt_with_a_bad_calibration_is_refused(
    tiny_build, stage1_runs, tmp_path, calibration
):
    run = tmp_path / "run"
    shutil.copytree(stage1_runs[0], run)
    state = load_checkpoint(run / "last.pt")
    state = {k: v for k, v in state.items() if k != "calibration"}
    save_checkpoint(
        run / "last.pt", state if calibration is None else {**state, "calibration": calibration}
    )
    with pytest.raises(FormatError, match=r"last\.pt: calibration"):
        train_stage1(tiny_build, run)


def test_rng_state_holds_numpy_and_seed_epoch_is_a_pure_function(tmp_path):
    state = rng_state()
    want = (np.random.rand(3), random.random(), torch.rand(2))  # noqa: NPY002
    path = save_checkpoint(tmp_path / "rng.pt", {"rng": state})
    disturb_global_rngs()
    set_rng_state(load_checkpoint(path)["rng"])
    got = (np.random.rand(3), random.random(), torch.rand(2))  # noqa: NPY002
    assert np.array_equal(got[0], want[0]) and got[1] == want[1] and torch.equal(got[2], want[2])
    set_rng_state({k: v for k, v in state.items() if k != "numpy"})  # an older checkpoint's
    draws = []
    for _ in range(2):
        disturb_global_rngs()
        seed_epoch(3, 7)
        draws.append((np.random.rand(), random.random(), float(torch.rand(()))))  # noqa: NPY002
    seed_epoch(3, 8)
    assert draws[0] == draws[1] != (np.random.rand(), random.random(), float(torch.rand(())))  # noqa: NPY002
