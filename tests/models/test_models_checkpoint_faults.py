"""Checkpoints that are damaged, foreign or inconsistent: every one is a `CgisnetError` naming the
file and what was wrong, never a raw torch / zip / pickle / KeyError traceback; a flipped bit in a
tensor is caught by the digest (torch does not check the zip's CRCs)."""

from __future__ import annotations

import logging
import struct
import zipfile
from pathlib import Path

import pytest
import torch

from cgisnet.data.inputs import InputConfig, InputPipeline
from cgisnet.io.errors import FormatError, MissingInputError
from cgisnet.methods.cgisnet.checkpoint import load_cgisnet, place_checkpoint_fields
from cgisnet.methods.cgisnet.network import CGiSNet, make_head
from cgisnet.methods.cgisnet.place_head import PlaceHeadConfig
from cgisnet.models import KPFCNN, preset
from cgisnet.models.checkpoint import (
    CHECKPOINT_FORMAT,
    config_dict,
    load_checkpoint,
    load_kpfcnn,
    save_checkpoint,
    state_digest,
)

KPCONV = preset("small", neighbor_limits=(12, 12, 12, 12, 12))
LOADERS = {"load_checkpoint": load_checkpoint, "load_kpfcnn": load_kpfcnn,
           "load_cgisnet": load_cgisnet}  # fmt: skip


@pytest.fixture(scope="module")
def stage1_state() -> dict:
    return {"model": KPFCNN(KPCONV).state_dict(), "kpconv_config": config_dict(KPCONV)}


@pytest.fixture(scope="module")
def place_state() -> dict:
    kpfcnn = KPFCNN(KPCONV)
    head = make_head(PlaceHeadConfig(num_clusters=4).with_level_dims(kpfcnn.encoder.level_dims), 0)
    pipeline = InputPipeline(InputConfig(max_points=500), grid_m=0.08, source_grid_m=0.04)
    return place_checkpoint_fields(CGiSNet(kpfcnn, head), pipeline, "faults")


def payload_offset(path: Path, entry_suffix: str) -> tuple[int, int]:
    """(offset in the raw file, size) of the stored bytes of the zip entry ending in the suffix."""
    with zipfile.ZipFile(path) as archive:
        info = next(i for i in archive.infolist() if i.filename.endswith(entry_suffix))
    assert info.compress_type == zipfile.ZIP_STORED  # torch stores entries uncompressed
    raw = path.read_bytes()
    name_len, extra_len = struct.unpack(
        "<HH", raw[info.header_offset + 26 : info.header_offset + 30]
    )
    return info.header_offset + 30 + name_len + extra_len, info.file_size


def flip_byte(path: Path, offset: int) -> None:
    raw = bytearray(path.read_bytes())
    raw[offset] ^= 0x10
    path.write_bytes(bytes(raw))


# ------------------------------------------------------------------ digest (finding 9)


def test_a_flipped_bit_inside_a_tensor_is_refused(tmp_path):
    path = save_checkpoint(tmp_path / "weights.pt", {"w": torch.arange(64, dtype=torch.float32)})
    start, size = payload_offset(path, "data/0")
    assert size == 64 * 4
    flip_byte(path, start + 4 * 10 + 1)  # one mantissa byte of w[10]: still a valid float
    assert torch.load(path, weights_only=True)["w"][10] != 10.0  # torch loads it silently
    with pytest.raises(FormatError, match=r"weights\.pt: digest") as err:
        load_checkpoint(path)
    assert err.value.path == path and err.value.field == "digest"


def test_a_changed_plain_value_is_refused(tmp_path):
    path = save_checkpoint(tmp_path / "plain.pt", {"config": {"name": "abcdef"}, "epoch": 3})
    start, size = payload_offset(path, "data.pkl")
    raw = path.read_bytes()
    at = raw.index(b"abcdef", start, start + size)
    flip_byte(path, at + 5)  # "abcdef" → "abcdev": the pickle still parses
    with pytest.raises(FormatError, match=r"plain\.pt: digest"):
        load_checkpoint(path)


def test_digest_covers_tensors_and_data_and_survives_a_re_save(tmp_path):
    state = {"w": torch.ones(3), "epoch": 1, "rng": {"python": (3, (1, 2), None)}}
    base = state_digest(state)
    assert state_digest({**state, "w": torch.ones(3, dtype=torch.float64)}) != base  # dtype
    assert state_digest({**state, "w": torch.ones(1, 3)}) != base  # shape
    assert state_digest({**state, "epoch": 1.0}) != base  # type of a plain value
    assert state_digest({**state, "epoch": True}) != base
    assert state_digest(dict(reversed(state.items()))) == base  # key order does not matter
    assert state_digest({**state, "w": torch.arange(6.0)[::2] * 0 + 1}) == base  # strided view
    loaded = load_checkpoint(save_checkpoint(tmp_path / "a.pt", state))
    assert "digest" not in loaded and loaded["format"] == CHECKPOINT_FORMAT
    again = load_checkpoint(save_checkpoint(tmp_path / "b.pt", loaded))  # a loaded state re-saved
    assert torch.equal(again["w"], state["w"]) and again["rng"] == state["rng"]


def test_a_checkpoint_without_digest_loads_with_a_warning(tmp_path, caplog):
    path = tmp_path / "old.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "w": torch.zeros(2)}, path)  # before digests
    with caplog.at_level(logging.WARNING, logger="cgisnet.models.checkpoint"):
        state = load_checkpoint(path)
    assert torch.equal(state["w"], torch.zeros(2))
    assert any("old.pt" in r.getMessage() and "digest" in r.getMessage() for r in caplog.records)


def test_a_digest_of_the_wrong_type_is_refused(tmp_path):
    path = tmp_path / "odd.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "digest": 7, "w": torch.zeros(2)}, path)
    with pytest.raises(FormatError, match=r"odd\.pt: digest"):
        load_checkpoint(path)


# ------------------------------------------------------------------ bad files (finding 5)


def bad_files(tmp_path: Path, good: Path) -> dict[str, Path]:
    """Every kind of unreadable file, named after what is wrong with it."""
    data = good.read_bytes()
    files = {
        "empty": b"",
        "garbage": bytes(range(256)) * 8,
        "text": b"not a checkpoint\n",
        "truncated_half": data[: len(data) // 2],
        "truncated_tail": data[:-10],
        "truncated_head": data[:100],
    }
    out = {}
    for name, content in files.items():
        out[name] = tmp_path / f"{name}.pt"
        out[name].write_bytes(content)
    out["folder"] = tmp_path / "folder.pt"
    out["folder"].mkdir()
    return out


@pytest.mark.parametrize("loader", LOADERS)
def test_unreadable_files_are_format_errors_naming_them(loader, stage1_state, tmp_path):
    good = save_checkpoint(tmp_path / "good.pt", stage1_state)
    for kind, path in bad_files(tmp_path, good).items():
        with pytest.raises(FormatError, match=rf"{path.name}: file") as err:
            LOADERS[loader](path)
        assert err.value.path == path, kind


@pytest.mark.parametrize("loader", LOADERS)
def test_a_missing_file_is_a_missing_input_error(loader, tmp_path):
    with pytest.raises(MissingInputError, match=r"nope\.pt"):
        LOADERS[loader](tmp_path / "nope.pt")


def test_a_foreign_pickle_is_refused(tmp_path):
    path = tmp_path / "pickle.pt"
    torch.save({"format": CHECKPOINT_FORMAT, "obj": Path("x")}, path)  # not weights_only-safe
    with pytest.raises(FormatError, match=r"pickle\.pt: file"):
        load_checkpoint(path)
    torch.save([1, 2], tmp_path / "list.pt")
    with pytest.raises(FormatError, match=r"list\.pt: format"):
        load_checkpoint(tmp_path / "list.pt")


BAD_KPCONV = {
    "unknown key": lambda c: {**c, "bogus": 1},
    "wrong type": lambda c: {**c, "num_classes": "twenty"},
    "wrong nested type": lambda c: {**c, "neighbor_limits": "many"},
    "not an object": lambda c: list(c),
    "inconsistent": lambda c: {**c, "neighbor_limits": [12, 12]},
    "bad value": lambda c: {**c, "in_features_dim": 3},
    "unbuildable": lambda c: {**c, "first_features_dim": -3},  # passes the checks, fails to build
}


@pytest.mark.parametrize("fault", BAD_KPCONV)
def test_a_bad_kpconv_config_names_the_file_and_field(fault, stage1_state, place_state, tmp_path):
    for name, state, loader in (("seg.pt", stage1_state, load_kpfcnn),
                                ("place.pt", place_state, load_cgisnet)):  # fmt: skip
        bad = {**state, "kpconv_config": BAD_KPCONV[fault](state["kpconv_config"])}
        path = save_checkpoint(tmp_path / name, bad)
        with pytest.raises(FormatError, match=rf"{name}: kpconv_config") as err:
            loader(path)
        assert err.value.path == path and err.value.field == "kpconv_config"


def test_bad_head_and_input_configs_name_the_field(place_state, tmp_path):
    faults = {
        "head_config": {**place_state["head_config"], "num_clusters": "four"},
        "input_config": {"nonsense": 1},
    }
    grids = {"grid_m": 0.08, "source_grid_m": 0.04}
    for value in ([1], {**grids, "max_points": "many"}, {**grids, "other": 1}, {"grid_m": 0.08}):
        path = save_checkpoint(tmp_path / "place.pt", {**place_state, "input_config": value})
        with pytest.raises(FormatError, match=r"place\.pt: input_config"):
            load_cgisnet(path)
    for field, value in faults.items():
        path = save_checkpoint(tmp_path / "place.pt", {**place_state, field: value})
        with pytest.raises(FormatError, match=rf"place\.pt: {field}"):
            load_cgisnet(path)
    levels = {**place_state["head_config"], "level_dims": [1, 2, 3, 4, 5]}  # not the encoder's
    path = save_checkpoint(tmp_path / "dims.pt", {**place_state, "head_config": levels})
    with pytest.raises(FormatError, match=r"dims\.pt: head"):
        load_cgisnet(path)


def test_weights_that_do_not_match_name_the_field(stage1_state, place_state, tmp_path):
    other = preset("small", first_features_dim=8, neighbor_limits=(12,) * 5)
    other_kpfcnn = KPFCNN(other)
    cases = [
        ("seg_shape.pt", {**stage1_state, "model": other_kpfcnn.state_dict()}, load_kpfcnn,
         "model"),
        ("seg_tensor.pt", {**stage1_state, "model": torch.zeros(3)}, load_kpfcnn, "model"),
        ("seg_keys.pt", {**stage1_state, "model": {"w": torch.zeros(1)}}, load_kpfcnn, "model"),
        ("place_encoder.pt", {**place_state, "encoder": other_kpfcnn.encoder.state_dict()},
         load_cgisnet, "encoder"),
        ("place_head.pt", {**place_state, "head": {"w": torch.zeros(1)}}, load_cgisnet, "head"),
    ]  # fmt: skip
    for name, state, loader, field in cases:
        path = save_checkpoint(tmp_path / name, state)
        with pytest.raises(FormatError, match=rf"{name}: {field}"):
            loader(path)


def test_missing_fields_and_the_wrong_stage_name_the_file(stage1_state, place_state, tmp_path):
    for field in ("model", "kpconv_config"):
        path = save_checkpoint(tmp_path / "seg.pt", {k: v for k, v in stage1_state.items()
                                                     if k != field})  # fmt: skip
        with pytest.raises(FormatError, match=rf"seg\.pt: {field}"):
            load_kpfcnn(path)
    for field in ("encoder", "head", "kpconv_config", "head_config", "input_config"):
        path = save_checkpoint(tmp_path / "place.pt", {k: v for k, v in place_state.items()
                                                       if k != field})  # fmt: skip
        with pytest.raises(FormatError, match=rf"place\.pt: {field}"):
            load_cgisnet(path)
    with pytest.raises(FormatError, match=r"stage1\.pt: kind"):
        load_cgisnet(save_checkpoint(tmp_path / "stage1.pt", stage1_state))
    with pytest.raises(FormatError, match=r"stage2\.pt: model"):
        load_kpfcnn(save_checkpoint(tmp_path / "stage2.pt", place_state))
