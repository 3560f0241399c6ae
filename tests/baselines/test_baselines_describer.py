"""`load_describer`: built-in names, checkpoint paths, and clear errors."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from cgisnet.baselines import Describer, HistogramDescriptor, RandomDescriptor, load_describer
from cgisnet.baselines.describer import check_descriptors, is_checkpoint_spec


def test_builtin_methods_follow_the_contract():
    for spec, kind in (("random", RandomDescriptor), ("histogram", HistogramDescriptor)):
        d = load_describer(spec)
        assert isinstance(d, kind) and isinstance(d, Describer)
        assert d.name == spec and d.config()["method"] == spec
        assert not is_checkpoint_spec(spec)
    assert is_checkpoint_spec("runs/place/last.pt")


def test_missing_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"no such checkpoint file.*random, histogram"):
        load_describer(tmp_path / "nope.pt")


def test_checkpoint_without_the_stage2_model(tmp_path, monkeypatch):
    """Where `cgisnet.models.cgisnet` cannot be imported, the error says so."""
    ckpt = tmp_path / "place.pt"
    ckpt.write_bytes(b"not read")
    monkeypatch.setitem(sys.modules, "cgisnet.models.cgisnet", None)  # import now fails
    with pytest.raises(RuntimeError, match="stage-2 model not available"):
        load_describer(ckpt)


def test_check_descriptors():
    x = check_descriptors(np.ones((2, 3), np.float64), 2, 3, "m")
    assert x.dtype == np.float32 and x.flags.c_contiguous
    with pytest.raises(ValueError, match=r"shape \(2, 4\), expected \(2, 3\)"):
        check_descriptors(np.ones((2, 4)), 2, 3, "m")
    with pytest.raises(ValueError, match="non-finite"):
        check_descriptors(np.full((1, 3), np.nan), 1, 3, "m")
