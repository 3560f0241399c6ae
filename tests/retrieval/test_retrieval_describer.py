"""`load_describer`: built-in names, checkpoint paths, and clear errors."""

from __future__ import annotations

import numpy as np
import pytest

from cgisnet.io.errors import FormatError, InputError, MissingInputError
from cgisnet.methods.histogram import HistogramDescriptor
from cgisnet.methods.random import RandomDescriptor
from cgisnet.methods.registry import is_checkpoint_spec, load_describer
from cgisnet.retrieval.describer import Describer, check_descriptors, describer_input


def test_builtin_methods_follow_the_contract():
    for spec, kind in (("random", RandomDescriptor), ("histogram", HistogramDescriptor)):
        d = load_describer(spec)
        assert isinstance(d, kind) and isinstance(d, Describer)
        assert d.name == spec and d.config()["method"] == spec
        assert not is_checkpoint_spec(spec) and describer_input(d) == "clouds"
    assert is_checkpoint_spec("runs/place/last.pt")


def test_missing_or_unreadable_checkpoint_is_a_clear_error(tmp_path):
    with pytest.raises(MissingInputError, match=r"no such checkpoint file.*random, histogram"):
        load_describer(tmp_path / "nope.pt")
    junk = tmp_path / "place.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(FormatError, match=r"place\.pt"):
        load_describer(junk, "cpu")


def test_check_descriptors():
    x = check_descriptors(np.ones((2, 3), np.float64), 2, 3, "m")
    assert x.dtype == np.float32 and x.flags.c_contiguous
    with pytest.raises(ValueError, match=r"shape \(2, 4\), expected \(2, 3\)"):
        check_descriptors(np.ones((2, 4)), 2, 3, "m")
    with pytest.raises(InputError, match="non-finite"):
        check_descriptors(np.full((1, 3), np.nan), 1, 3, "m")
