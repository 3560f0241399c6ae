"""Damaged or hostile descriptor files (`evaluate --descriptors`) and database files that are not
regular files are refused as a `FormatError` naming the file (issue #24, items 4 and 5)."""

from __future__ import annotations

import io
import os
import struct
import zipfile

import numpy as np
import pytest

from cgisnet.io.errors import FormatError
from cgisnet.retrieval.database import PlaceDatabase
from cgisnet.retrieval.descriptor_file import load_descriptors, save_descriptors


def good(tmp_path, name="d.npz", x=None):
    x = np.eye(3, 4, dtype=np.float32) if x is None else x
    keys = [f"scene0000_00/{i}" for i in range(len(x))]
    return save_descriptors(tmp_path / name, keys, x, method="m", config={"a": 1})


def rewrite(path, member, data, compress=zipfile.ZIP_STORED):
    """The .npz with `member`'s bytes replaced (the rest as they were)."""
    with zipfile.ZipFile(path) as z:
        members = {i.filename: z.read(i) for i in z.infolist()}
    members[member] = data
    with zipfile.ZipFile(path, "w", compress) as z:
        for name, value in members.items():
            z.writestr(name, value)


def npy_bytes(array) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array)
    return buf.getvalue()


def test_a_huge_declared_shape_is_refused_before_it_is_allocated(tmp_path):
    path = good(tmp_path)
    data = npy_bytes(np.zeros((3, 4), np.float32)).replace(b"(3, 4)", b"(3, 40000000000000)")
    rewrite(path, "descriptors.npy", data)
    with pytest.raises(FormatError, match=r"d\.npz: descriptors: expected .* bytes of data"):
        load_descriptors(path)


def test_nan_descriptors_name_the_row(tmp_path):
    x = np.eye(3, 4, dtype=np.float32)
    x[1, 2] = np.nan
    with pytest.raises(FormatError, match=r"descriptors row 1 .*finite"):
        load_descriptors(good(tmp_path, x=x))


def test_deep_config_json_and_a_pickled_member_are_refused(tmp_path):
    path = good(tmp_path)
    rewrite(path, "config.npy", npy_bytes(np.array("[" * 5000 + "]" * 5000)))
    with pytest.raises(FormatError, match="config: expected JSON within"):
        load_descriptors(path)
    path = good(tmp_path, "p.npz")
    rewrite(path, "keys.npy", npy_bytes(np.array([object()], dtype=object)))
    with pytest.raises(FormatError, match="keys: expected an array of numbers or text"):
        load_descriptors(path)


def test_unknown_compression_and_a_truncated_zip_are_refused(tmp_path):
    path = good(tmp_path)
    data = bytearray(path.read_bytes())
    for offset in range(len(data) - 4):  # the compression method of every member: 99 (AES)
        if data[offset : offset + 4] in (b"PK\x03\x04", b"PK\x01\x02"):
            at = offset + (8 if data[offset + 2] == 3 else 10)
            data[at : at + 2] = struct.pack("<H", 99)
    path.write_bytes(bytes(data))
    with pytest.raises(FormatError, match=r"d\.npz"):
        load_descriptors(path)
    cut = good(tmp_path, "cut.npz")
    cut.write_bytes(cut.read_bytes()[:-30])
    with pytest.raises(FormatError, match=r"cut\.npz: file"):
        load_descriptors(cut)


@pytest.mark.parametrize("kind", ["dev_zero", "fifo", "folder"])
def test_descriptors_that_are_not_a_regular_file_are_refused_at_once(tmp_path, kind):
    path = tmp_path / "d.npz"
    if kind == "dev_zero":
        path.symlink_to("/dev/zero")
    elif kind == "fifo":
        os.mkfifo(path)  # reading it would wait forever for a writer
    else:
        path.mkdir()
    with pytest.raises(FormatError, match=r"d\.npz: file: expected a (regular file|descriptors)"):
        load_descriptors(path)


@pytest.mark.parametrize("name", ["index.faiss", "metadata.jsonl", "database.json"])
@pytest.mark.parametrize("kind", ["dev_zero", "fifo"])
def test_database_files_that_are_not_regular_files_are_refused(tmp_path, name, kind):
    db = PlaceDatabase.build(np.eye(3, 4, dtype=np.float32), [{"k": i} for i in range(3)])
    db.save(tmp_path / "db")
    target = tmp_path / "db" / name
    target.unlink()
    if kind == "dev_zero":
        target.symlink_to("/dev/zero")
    else:
        os.mkfifo(target)
    with pytest.raises(FormatError, match=name.replace(".", r"\.")):
        PlaceDatabase.load(tmp_path / "db")


def test_a_database_path_that_is_not_utf8_saves_and_loads(tmp_path):
    folder = tmp_path / os.fsdecode(b"db\xff")
    db = PlaceDatabase.build(np.eye(3, 4, dtype=np.float32), [{"k": i} for i in range(3)])
    db.save(folder)
    assert len(PlaceDatabase.load(folder)) == 3
