"""RNG capture, the metrics log and curves, devices."""

from __future__ import annotations

import random

import pytest
import torch

from cgisnet.io.errors import ConfigError
from cgisnet.models.checkpoint import load_checkpoint, save_checkpoint
from cgisnet.models.device import resolve_device
from cgisnet.train.records import MetricsLog, plot_curves
from cgisnet.train.runtime import rng_state, set_rng_state, torch_threads


def test_checkpoint_round_trip_restores_rng_exactly(tmp_path):
    model = torch.nn.Linear(3, 2)
    state = {"model": model.state_dict(), "epoch": 3, "rng": rng_state(), "config": {"a": 1}}
    path = save_checkpoint(tmp_path / "ckpt.pt", state)
    want = (random.random(), torch.rand(3))
    random.random()
    torch.rand(5)
    loaded = load_checkpoint(path)
    set_rng_state(loaded["rng"])
    got = (random.random(), torch.rand(3))
    assert got[0] == want[0] and torch.equal(got[1], want[1])
    assert loaded["epoch"] == 3 and loaded["config"] == {"a": 1}
    fresh = torch.nn.Linear(3, 2)
    fresh.load_state_dict(loaded["model"])
    assert torch.equal(fresh.weight, model.weight)
    assert not list(tmp_path.glob(".*tmp*"))


def test_metrics_log_and_curves(tmp_path):
    log = MetricsLog(tmp_path / "metrics.jsonl")
    for epoch in range(4):
        log.append({"epoch": epoch, "loss": 1.0 / (epoch + 1)})
    log.truncate_after(1)
    assert [r["epoch"] for r in log.read()] == [0, 1]
    log.truncate_after(-1)
    assert log.read() == []
    png = plot_curves([{"epoch": 0, "loss": 1.0}], ["loss", "absent"], tmp_path / "curves.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_resolve_device_and_threads():
    assert resolve_device("cpu").type == "cpu"
    assert resolve_device("auto").type in {"cpu", "cuda"}
    with pytest.raises(ConfigError, match="expected auto"):
        resolve_device("tpu:0")
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match="CUDA"):
            resolve_device("cuda")
    before = torch.get_num_threads()
    with torch_threads(1):
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before
