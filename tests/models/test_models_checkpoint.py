"""Checkpoints: a KP-FCNN saved with its config is rebuilt identically; damaged or foreign files
are refused with an error naming them."""

from __future__ import annotations

import pytest
import torch

from cgisnet.io.config import config_from_dict
from cgisnet.io.errors import ConfigError, FormatError, MissingInputError
from cgisnet.models.checkpoint import config_dict, load_checkpoint, load_kpfcnn, save_checkpoint
from cgisnet.models.config import KPConvConfig, preset
from cgisnet.models.segmentation import KPFCNN


def test_config_round_trip_and_unknown_keys():
    cfg = preset("small", neighbor_limits=(10, 11, 12, 13, 14))
    assert config_from_dict(KPConvConfig, config_dict(cfg)) == cfg
    with pytest.raises(ConfigError, match="unknown key 'bogus'"):
        config_from_dict(KPConvConfig, {**config_dict(cfg), "bogus": 1})


def test_load_kpfcnn_restores_weights(tmp_path):
    cfg = preset("small", seed=3)
    model = KPFCNN(cfg)
    with torch.no_grad():
        next(model.parameters()).add_(1.0)  # differ from a freshly built model
    path = save_checkpoint(
        tmp_path / "seg.pt", {"model": model.state_dict(), "kpconv_config": config_dict(cfg)}
    )
    loaded, loaded_cfg, _ = load_kpfcnn(path)
    assert loaded_cfg == cfg and not loaded.training
    for (name, a), (_, b) in zip(
        model.state_dict().items(), loaded.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name
    save_checkpoint(tmp_path / "other.pt", {"model": model.state_dict()})
    with pytest.raises(FormatError, match="kpconv_config"):
        load_kpfcnn(tmp_path / "other.pt")
    wrong = config_dict(preset("small", first_features_dim=8))
    save_checkpoint(tmp_path / "shape.pt", {"model": model.state_dict(), "kpconv_config": wrong})
    with pytest.raises(FormatError, match=r"shape\.pt: model"):
        load_kpfcnn(tmp_path / "shape.pt")


def test_damaged_and_missing_checkpoints_name_the_file(tmp_path):
    path = save_checkpoint(tmp_path / "a.pt", {"x": torch.zeros(3)})
    data = path.read_bytes()
    (tmp_path / "cut.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(FormatError, match=r"cut\.pt"):
        load_checkpoint(tmp_path / "cut.pt")
    torch.save({"x": 1}, tmp_path / "foreign.pt")
    with pytest.raises(FormatError, match=r"foreign\.pt: format"):
        load_checkpoint(tmp_path / "foreign.pt")
    with pytest.raises(MissingInputError, match=r"nope\.pt"):
        load_checkpoint(tmp_path / "nope.pt")
    assert not list(tmp_path.glob(".*.tmp"))  # atomic writes leave no temp file
