"""The restricted unpickler: the authors' kinds of pickles load at every protocol; anything that
asks for another global is refused by name, and nothing it names is ever called."""

from __future__ import annotations

import collections
import os
import pickle

import numpy as np
import pytest

from cgisnet.io.errors import FormatError
from cgisnet.io.safe_pickle import load_pickle, loads_pickle

AUTHORS_LIKE = {
    # vlad_pcd.pkl, vlad_pos_neg.pkl, pcd_size.pkl, neighbors_limits.pkl as their scripts write
    "vlad_pcd": {"scene0000_00": ["scene0000_00_0_sub.ply", "scene0000_00_15_sub.ply"]},
    "vlad_pos_neg": {"scene0000_00": [([1], [np.int64(3)]), (np.array([0]), np.array([], int))]},
    "pcd_size": {"scene0000_00": [np.int64(9000), 812]},
    "limits": {"random_9000_0.040_0.100": np.int64(24), "random_1.000_0.040_8_9000": 1.5e5},
    "misc": (None, True, 2.5, b"", b"\x00\xff", {1, 2}, frozenset({3}), np.float32(1.25)),
    "arrays": [np.arange(6, dtype=np.float32).reshape(2, 3), np.asfortranarray(np.eye(3))],
    "objects": np.array([[1, 2], "x", None], dtype=object),
}


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return (
            isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
            and all(_same(x, y) for x, y in zip(a.ravel(), b.ravel(), strict=True))
        )  # fmt: skip
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return type(a) is type(b) and len(a) == len(b) and all(map(_same, a, b))
    return type(a) is type(b) and a == b


@pytest.mark.parametrize("protocol", range(6))
def test_the_authors_kinds_of_pickles_load_at_every_protocol(protocol, tmp_path):
    path = tmp_path / "lists.pkl"
    path.write_bytes(pickle.dumps(AUTHORS_LIKE, protocol=protocol))
    assert _same(load_pickle(path), AUTHORS_LIKE)


class _RunsCode:
    """A pickle that would create a file when loaded (what a malicious release could do)."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


@pytest.mark.parametrize("protocol", range(6))
def test_a_pickle_that_would_run_code_is_refused_without_running_it(protocol, tmp_path):
    marker = tmp_path / "ran"
    payload = {"scene0000_00": [["a", _RunsCode(marker)]]}  # deep inside accepted containers
    path = tmp_path / "vlad_pcd.pkl"
    path.write_bytes(pickle.dumps(payload, protocol=protocol))
    with pytest.raises(FormatError, match=r"vlad_pcd\.pkl.*(posix|os)\.system.*refused"):
        load_pickle(path)
    assert not marker.exists()


@pytest.mark.parametrize(
    "value, named",
    [
        (collections.OrderedDict(a=1), "collections.OrderedDict"),
        (eval, "builtins.eval"),
        (getattr, "builtins.getattr"),
        (np.load, "numpy.load"),
        (FormatError("x", "y", "z"), "cgisnet.io.errors.FormatError"),
    ],
)
def test_every_other_global_is_refused_by_its_name(value, named, tmp_path):
    data = pickle.dumps([value], protocol=2)
    with pytest.raises(FormatError, match=named.replace(".", r"\.")):
        loads_pickle(data, tmp_path / "x.pkl")


def test_bytes_through_another_codec_and_persistent_ids_are_refused():
    # protocol 2 spells bytes as _codecs.encode(text, "latin1"); any other codec is refused
    sneaky = b"\x80\x02c_codecs\nencode\nX\x03\x00\x00\x00abcX\x05\x00\x00\x00rot13\x86R."
    with pytest.raises(FormatError, match=r"_codecs\.encode"):
        loads_pickle(sneaky)
    with pytest.raises(FormatError, match="persistent id"):
        loads_pickle(b"\x80\x02X\x01\x00\x00\x00aQ.")


def test_damaged_and_missing_pickles_name_the_file(tmp_path):
    path = tmp_path / "cut.pkl"
    path.write_bytes(pickle.dumps(AUTHORS_LIKE, protocol=4)[:-40])
    with pytest.raises(FormatError, match=r"cut\.pkl: pickle: expected a readable pickle"):
        load_pickle(path)
    with pytest.raises(FileNotFoundError, match=r"absent\.pkl"):
        load_pickle(tmp_path / "absent.pkl")
