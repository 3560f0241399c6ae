"""Checkpoints, RNG capture and the metrics log."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from cgisnet.train.common import (
    MetricsLog,
    load_checkpoint,
    plot_curves,
    resolve_device,
    rng_state,
    save_checkpoint,
    set_rng_state,
)


def test_checkpoint_round_trip_restores_rng_exactly(tmp_path):
    model = torch.nn.Linear(3, 2)
    rng = np.random.default_rng(5)
    rng.random()
    state = {"model": model.state_dict(), "epoch": 3, "rng": rng_state(rng), "config": {"a": 1}}
    path = save_checkpoint(tmp_path / "ckpt.pt", state)
    want = (random.random(), torch.rand(3), rng.random())

    other = np.random.default_rng(99)
    random.random()
    torch.rand(5)
    loaded = load_checkpoint(path)
    set_rng_state(loaded["rng"], other)
    got = (random.random(), torch.rand(3), other.random())
    assert got[0] == want[0] and torch.equal(got[1], want[1]) and got[2] == want[2]
    assert loaded["epoch"] == 3 and loaded["config"] == {"a": 1}
    fresh = torch.nn.Linear(3, 2)
    fresh.load_state_dict(loaded["model"])
    assert torch.equal(fresh.weight, model.weight)
    assert not list(tmp_path.glob(".*tmp*"))


def test_damaged_or_foreign_checkpoint_is_refused(tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match=r"bad\.pt"):
        load_checkpoint(bad)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(1)}, foreign)
    with pytest.raises(ValueError, match="format"):
        load_checkpoint(foreign)
    with pytest.raises(FileNotFoundError):
        load_checkpoint(tmp_path / "missing.pt")


def test_metrics_log_and_curves(tmp_path):
    log = MetricsLog(tmp_path / "metrics.jsonl")
    for epoch in range(4):
        log.append({"epoch": epoch, "loss": 1.0 / (epoch + 1)})
    log.truncate_after(1)
    assert [r["epoch"] for r in log.read()] == [0, 1]
    png = plot_curves(log.read(), ["loss", "absent"], tmp_path / "curves.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_resolve_device():
    assert resolve_device("cpu").type == "cpu"
    assert resolve_device("auto").type in {"cpu", "cuda"}
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="CUDA"):
            resolve_device("cuda")
