"""A KP-FCNN saved with its config is rebuilt identically."""

from __future__ import annotations

import pytest
import torch

from cgisnet.models.checkpoint import kpconv_config_from_dict, kpconv_config_to_dict, load_kpfcnn
from cgisnet.models.config import preset
from cgisnet.models.segmentation import KPFCNN
from cgisnet.train.common import save_checkpoint


def test_config_round_trip_and_unknown_keys():
    cfg = preset("small", neighbor_limits=(10, 11, 12, 13, 14))
    assert kpconv_config_from_dict(kpconv_config_to_dict(cfg)) == cfg
    with pytest.raises(ValueError, match="unknown"):
        kpconv_config_from_dict({**kpconv_config_to_dict(cfg), "bogus": 1})


def test_load_kpfcnn_restores_weights(tmp_path):
    cfg = preset("small", seed=3)
    model = KPFCNN(cfg)
    with torch.no_grad():
        next(model.parameters()).add_(1.0)  # differ from a freshly built model
    path = save_checkpoint(
        tmp_path / "seg.pt",
        {"model": model.state_dict(), "kpconv_config": kpconv_config_to_dict(cfg)},
    )
    loaded, loaded_cfg, _ = load_kpfcnn(path)
    assert loaded_cfg == cfg and not loaded.training
    for (name, a), (_, b) in zip(
        model.state_dict().items(), loaded.state_dict().items(), strict=True
    ):
        assert torch.equal(a, b), name
    save_checkpoint(tmp_path / "other.pt", {"model": model.state_dict()})
    with pytest.raises(ValueError, match="kpconv_config"):
        load_kpfcnn(tmp_path / "other.pt")
