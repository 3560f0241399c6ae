"""The readers `scripts/fuzz.py` fuzzes: for each format, a seed, the file mutated in it, and the
call a command makes on it (see docs/reliability.md).

`call(folder)` is what a user's command does with the folder (e.g. `cgisnet build` opens a scan,
reads its info, poses, frames and reconstruction); `check(result)` states what a successful read
must hold (finite poses, positive radii …), so a reader that returns garbage silently is caught
too; `fixup(folder)` runs after the mutation (a database's checksums re-signed, so the parser
behind them is reached).
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import random
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import fuzz_seeds as seeds
import numpy as np
from fuzz_mutators import Mutation, Target, bit_flips

from cgisnet.io.layout import BuildLayout
from cgisnet.scannet.labels import TSV_FILE_NAME

SCAN = seeds.SCAN


@dataclass
class Reader:
    """One format and the public call that reads it."""

    name: str
    what: str
    """The format, in a few words."""
    owner: str
    """The source file(s) whose reader this exercises (where a finding is fixed)."""
    seed: Callable[[Path], None]
    target: str
    """The mutated file, relative to the seed folder."""
    call: Callable[[Path], object]
    target_spec: Callable[[bytes], Target]
    check: Callable[[object], str | None] | None = None
    fixup: Callable[[Path], None] | None = None
    tags: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- calls


def read_scan(folder: Path) -> dict:
    """What the builder reads of a scan: info, cameras, poses, every frame decoded and checked
    against the cameras, and the labelled reconstruction. Returns what came back, in counts."""
    from cgisnet.scannet import Scan

    scan = Scan(seeds.scan_dir(folder))
    out: dict = {}
    if scan.source != "none":
        _ = scan.info, scan.color_intrinsics, scan.depth_intrinsics
        scan.poses()
        out["valid_poses"] = len(scan.valid_frame_ids())
        out["frames"] = sum(1 for _ in scan.frames())
    if scan.files.mesh("high").is_file():
        recon = scan.reconstruction("high")
        out["vertices"] = len(recon.xyz)
        bad = int((~np.isfinite(recon.xyz).all(axis=1)).sum())
        if bad:
            out["non-finite vertices"] = bad
        if recon.nyu40 is not None:
            out["labelled vertices"] = int((recon.nyu40 > 0).sum())
    return out


def read_build(folder: Path, clouds: bool = False) -> dict:
    """What every step after the build reads: the manifest, then per split its keyframes, ground
    truth, tuples and stage-1 cloud list (and, with `clouds`, every listed cloud)."""
    from cgisnet.io.cloud import read_cloud_ply
    from cgisnet.io.manifest import Manifest

    manifest = Manifest.read(folder / "build")
    out = {"keyframes": manifest.keyframes, "truth": [], "tuples": [], "segmentation": []}
    _ = manifest.grid_m
    for split in manifest.splits:
        manifest.split_keyframes(split)
        out["truth"].append(manifest.ground_truth(split))
        out["tuples"].append(manifest.tuples(split))
        out["segmentation"].append(manifest.segmentation_clouds(split))
    if clouds:
        listed = [*manifest.keyframes, *(c for s in out["segmentation"] if s for c in s)]
        out["clouds"] = [read_cloud_ply(manifest.cloud_path(entry)) for entry in listed]
    return out


def rebuild_manifest(folder: Path) -> dict:
    """What a re-run of `cgisnet build` does once every scan record is current: the split-level
    artifacts and the manifest from the records, then the build read back."""
    from cgisnet.scannetpr.config import BuildConfig
    from cgisnet.scannetpr.manifest import finish_build

    finish_build(folder / "build", BuildConfig(), seeds.BUILD_SCANS, {"scans": "fuzz seed"})
    return read_build(folder)


def resume_build(folder: Path) -> bool:
    """What a re-run of `cgisnet build` does with an existing record: decide whether it is
    current (`is_up_to_date`, which looks at every listed cloud); if it is, make the manifest
    from it. A record found not current is rebuilt (also an acceptable outcome)."""
    from cgisnet.io.jsonio import read_json_or_none
    from cgisnet.scannetpr.clouds import is_up_to_date

    record = read_json_or_none(folder / "build" / BuildLayout.scan_record_rel("scene0000_00"))
    stamp = seeds.RECORD_STAMP
    if not is_up_to_date(record, folder / "build", stamp, stamp, frames=True):
        return False
    rebuild_manifest(folder)
    return True


def load_stage1(folder: Path):
    from cgisnet.models.checkpoint import load_kpfcnn

    return load_kpfcnn(folder / "runs" / "stage1" / "best.pt")


def load_place(folder: Path):
    from cgisnet.methods.cgisnet.checkpoint import load_cgisnet

    return load_cgisnet(folder / "runs" / "place" / "best.pt")


def load_descriptor_file(folder: Path):
    """What `cgisnet evaluate --descriptors FILE` reads of the file."""
    from cgisnet.retrieval.descriptor_file import load_descriptors

    return load_descriptors(folder / "descriptors.npz")


def resolve_overrides(folder: Path):
    """What `cgisnet train-place --preset demo --config config.json --set LINE …` resolves, each
    line of `overrides.txt` one `--set` (decoded as the shell hands argv over). A ConfigError
    names the key, not a file: the harness puts the vehicle file's name in front of it."""
    import os

    from cgisnet.io.config import resolve_config
    from cgisnet.io.errors import ConfigError
    from cgisnet.methods.cgisnet.presets import PRESETS, PlaceConfig

    path = folder / "overrides.txt"
    data = path.read_bytes() if path.is_file() else b""  # no file: no --set (the harness's)
    sets = [os.fsdecode(line) for line in data.splitlines() if line.strip()]
    try:
        return resolve_config(PlaceConfig, PRESETS["demo"], folder / "config.json", sets)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


MAX_QUERY_DIM = 65536
"""A query of a database wider than this is not made (it would measure the harness's memory)."""


def load_database(folder: Path) -> dict:
    """What `cgisnet query` does with `--database`: load it, search it, read its metadata."""
    from cgisnet.retrieval.database import PlaceDatabase

    db = PlaceDatabase.load(folder / "db")
    if db.dim <= MAX_QUERY_DIM:
        xq = np.full((2, db.dim), 1.0 / math.sqrt(max(db.dim, 1)), np.float32)
        db.search(xq, 3)
    return {"count": len(db), "metadata": [db.metadata(i) for i in range(len(db))]}


# --------------------------------------------------------------------------- checks


def _finite(value) -> bool:
    return bool(np.all(np.isfinite(np.asarray(value, np.float64))))


def check_build(out: dict) -> str | None:
    """What the typed readers promise: finite keyframe geometry, non-negative counts, finite
    positive radii."""
    for kf in out["keyframes"]:
        if not (_finite(kf.pose) and _finite(kf.centroid_world) and _finite(kf.camera_centre)):
            return f"keyframe {kf.id}: non-finite pose or centroid accepted"
        if kf.frame < 0 or kf.index < 0 or kf.num_points < 0:
            return f"keyframe {kf.id}: negative frame/index/num_points accepted"
    for truth in out["truth"]:
        for name in ("database_m", "success_m"):
            value = getattr(truth, name)
            if not (math.isfinite(value) and value > 0):
                return f"ground truth {truth.split}: {name} = {value} accepted"
    for tup in out["tuples"]:
        for name in ("positive_m", "negative_m"):
            value = getattr(tup, name)
            if not (math.isfinite(value) and value >= 0):
                return f"tuples {tup.split}: {name} = {value} accepted"
        for scan in tup.scans.values():
            if any(f < 0 for f in scan.frames):
                return f"tuples {tup.split}: negative frame accepted"
    for clouds in out["segmentation"]:
        for c in clouds or []:
            if c.frame < 0 or c.num_points < 0:
                return f"segmentation cloud {c.id}: negative frame/num_points accepted"
    return None


def check_database(out: dict) -> str | None:
    if len(out["metadata"]) != out["count"]:
        return f"{out['count']} entries but {len(out['metadata'])} metadata records"
    return None


def check_descriptors(out) -> str | None:
    x = out.descriptors
    if x.ndim != 2 or len(x) != len(out.keys) or not np.isfinite(x).all():
        return f"descriptors {x.dtype} {x.shape} for {len(out.keys)} keys, or not finite"
    return None


def check_config(cfg) -> str | None:
    """A resolved config: every number finite, no bool where an integer is asked for."""
    from cgisnet.io.config import check_values

    try:
        check_values(cfg)
    except ValueError as exc:
        return f"accepted: {exc}"
    return None


# --------------------------------------------------------------------------- fix-ups


def resign(name: str) -> Callable[[Path], None]:
    """A fix-up writing the mutated `db/<name>`'s size and sha256 into `db/database.json`, as a
    file corrupted before `save` computed its checksum would be."""

    def fix(folder: Path) -> None:
        path, manifest_path = folder / "db" / name, folder / "db" / "database.json"
        if not path.is_file():
            return
        manifest = json.loads(manifest_path.read_text())
        data = path.read_bytes()
        manifest["files"][name] = {"sha256": hashlib.sha256(data).hexdigest(), "bytes": len(data)}
        manifest_path.write_text(json.dumps(manifest))

    return fix


# --------------------------------------------------------------------------- checkpoint edits

TENSOR_EDITS = ("nan", "shape", "dtype", "not a tensor", "delete", "empty")


def checkpoint_state_edit(data: bytes, rng: random.Random, target: Target) -> Mutation:
    """A checkpoint re-saved by `save_checkpoint` (so its digest is right) with one field
    changed: a config value (wrong type, huge, negative), a missing or extra field, a weight
    of the wrong shape or dtype, NaN weights."""
    import torch

    from cgisnet.models.checkpoint import save_checkpoint

    try:
        state = torch.load(io.BytesIO(data), weights_only=True)
    except Exception:  # the seed was already mutated into something torch cannot read
        return bit_flips(data, rng, target)
    state = {k: v for k, v in state.items() if k not in ("format", "digest")}
    dicts = [k for k, v in state.items() if isinstance(v, dict) and v]  # an earlier edit may
    configs = [k for k in dicts if k.endswith("config")]  # have emptied one: leave those out
    weights = [k for k in dicts if k not in configs]
    op = rng.choice(("config", "config", "config", "weights", "weights", "top"))
    if op == "config" and configs:
        desc = _edit_config(state, rng.choice(configs), rng)
    elif op == "weights" and weights:
        desc = _edit_weights(state, rng.choice(weights), rng, torch)
    elif not state:
        state["fuzz_extra"] = 1
        desc = "an extra field in an empty checkpoint"
    else:
        key = rng.choice(sorted(state))
        if rng.random() < 0.5:
            del state[key]
            desc = f"field {key!r} deleted"
        else:
            state[key] = rng.choice((None, 3, "garbage", [1, 2], {"a": 1}))
            desc = f"field {key!r} = {state[key]!r}"
    with tempfile.TemporaryDirectory() as tmp:
        path = save_checkpoint(Path(tmp) / "edited.pt", state)
        return path.read_bytes(), f"re-saved with {desc}"


CONFIG_VALUES = (None, True, "garbage", -1, 0, 2**31, 2**63, 1e308, float("nan"), float("inf"),
                 [], [1, 2, 3], {"a": 1}, 0.5, "resnetb")  # fmt: skip


def _edit_config(state: dict, key: str, rng: random.Random) -> str:
    cfg = dict(state[key])
    name = rng.choice(sorted(cfg))
    op = rng.random()
    if op < 0.15:
        del cfg[name]
        desc = f"{key}.{name} deleted"
    elif op < 0.25:
        cfg["fuzz_extra"] = 1
        desc = f"{key}: extra key"
    elif isinstance(cfg[name], list) and cfg[name] and op < 0.5:
        items = list(cfg[name])
        k = rng.randrange(len(items))
        items[k] = rng.choice(CONFIG_VALUES)
        cfg[name] = items
        desc = f"{key}.{name}[{k}] = {items[k]!r}"
    else:
        cfg[name] = rng.choice(CONFIG_VALUES)
        desc = f"{key}.{name} = {cfg[name]!r}"
    state[key] = cfg
    return desc


def _edit_weights(state: dict, key: str, rng: random.Random, torch) -> str:
    weights = dict(state[key])
    name = rng.choice(sorted(weights))
    op = rng.choice(TENSOR_EDITS)
    t = weights[name]
    if op == "delete":
        del weights[name]
    elif op == "nan" and torch.is_tensor(t) and t.is_floating_point():
        weights[name] = torch.full_like(t, float("nan"))
    elif op == "shape" and torch.is_tensor(t):
        weights[name] = torch.zeros(*(s + 1 for s in t.shape)) if t.dim() else torch.zeros(2)
    elif op == "dtype" and torch.is_tensor(t):
        weights[name] = t.to(torch.int64 if t.is_floating_point() else torch.float64)
    elif op == "empty":
        weights.clear()
    else:
        weights[name] = [1.0, 2.0]
    state[key] = weights
    return f"{key}[{name!r}]: {op}"


def checkpoint_container_edit(data: bytes, rng: random.Random, target: Target) -> Mutation:
    """A checkpoint whose plain data holds hostile containers: nesting 60 to 5,000 deep, a long
    list, a tuple, non-string keys, a container where a config value is; re-saved with a right
    digest where the digest can be computed (a deeper one is saved with a stale digest, which
    the reader's depth check meets first)."""
    import sys

    import torch

    from cgisnet.models.checkpoint import save_checkpoint

    try:
        state = torch.load(io.BytesIO(data), weights_only=True)
    except Exception:
        return bit_flips(data, rng, target)
    state = {k: v for k, v in state.items() if k not in ("format", "digest")}
    depth = rng.choice((60, 64, 65, 100, 900, 5000))
    nested: object = rng.choice((1, "x", None))
    for _ in range(depth):
        nested = [nested] if rng.random() < 0.5 else {"k": nested}
    value = rng.choice((nested, nested, list(range(rng.choice((10, 10**5)))), (1, 2, 3),
                        {1: "a", (2, 3): "b"}, {"a": {"b": {"c": []}}}))  # fmt: skip
    configs = [k for k, v in state.items() if isinstance(v, dict) and k.endswith("config") and v]
    if configs and rng.random() < 0.5:
        key = rng.choice(configs)
        name = rng.choice(sorted(state[key], key=repr))  # stacked edits leave mixed key types
        state[key] = {**state[key], name: value}
        where = f"{key}.{name}"
    else:
        where = rng.choice([*sorted(state, key=repr), "fuzz_extra"])
        state[where] = value
    desc = f"{where} = a container ({type(value).__name__}, depth up to {depth})"
    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 30000))
    try:
        with tempfile.TemporaryDirectory() as tmp:
            try:
                path = save_checkpoint(Path(tmp) / "edited.pt", state)
            except ValueError:  # deeper than the digest goes: a stale digest
                path = Path(tmp) / "edited.pt"
                torch.save({**state, "format": 1, "digest": "0" * 64}, path)
            return path.read_bytes(), f"re-saved with {desc}"
    except RecursionError:
        return bit_flips(data, rng, target)
    finally:
        sys.setrecursionlimit(limit)


# --------------------------------------------------------------------------- registry


def _spec(kind: str, fields=None, extra=()) -> Callable[[bytes], Target]:
    return lambda data: Target(kind, fields(data) if fields else [], list(extra))


_SCAN = f"scans/{SCAN}"
_SCAN_OWNER = "scannet/scan.py + "
_CHECKPOINT_EXTRA = [("checkpoint_state_edit", checkpoint_state_edit)]


def _build_reader(name: str, what: str, owner: str, target: str, **kw) -> Reader:
    return Reader(name, what, owner, seeds.build_folder, f"build/{target}", read_build,
                  _spec("json"), check=check_build, **kw)  # fmt: skip


READERS: dict[str, Reader] = {
    r.name: r
    for r in [
        Reader("sens", ".sens (header, frame records, JPEG/zlib images)",
               _SCAN_OWNER + "scannet/sens_format.py, sens_reader.py", seeds.sens_scan,
               f"{_SCAN}/{SCAN}.sens", read_scan, _spec("binary", seeds.sens_fields)),
        Reader("export_pose", "export pose/<i>.txt (4x4 text matrix)",
               _SCAN_OWNER + "scannet/export.py", seeds.export_scan, f"{_SCAN}/pose/1.txt",
               read_scan, _spec("text")),
        Reader("export_depth", "export depth/<i>.png (16-bit PNG, mm)",
               _SCAN_OWNER + "scannet/export.py", seeds.export_scan, f"{_SCAN}/depth/1.png",
               read_scan, _spec("binary")),
        Reader("export_color", "export color/<i>.jpg", _SCAN_OWNER + "scannet/export.py",
               seeds.export_scan, f"{_SCAN}/color/1.jpg", read_scan, _spec("binary")),
        Reader("export_intrinsic", "export intrinsic/intrinsic_depth.txt",
               _SCAN_OWNER + "scannet/export.py", seeds.export_scan,
               f"{_SCAN}/intrinsic/intrinsic_depth.txt", read_scan, _spec("text")),
        Reader("info", "info file <scan>.txt (key = value)", _SCAN_OWNER + "scannet/info.py",
               seeds.export_scan, f"{_SCAN}/{SCAN}.txt", read_scan, _spec("text")),
        Reader("mesh_ply", "binary PLY mesh _vh_clean.ply (with segs/aggregation labels)",
               _SCAN_OWNER + "io/ply.py, scannet/mesh.py, scannet/reconstruction.py",
               seeds.export_scan, f"{_SCAN}/{SCAN}_vh_clean.ply", read_scan, _spec("ply")),
        Reader("mesh_ply_ascii", "ASCII PLY mesh _vh_clean.ply",
               _SCAN_OWNER + "io/ply.py, scannet/mesh.py", seeds.ascii_mesh_scan,
               f"{_SCAN}/{SCAN}_vh_clean.ply", read_scan, _spec("ply")),
        Reader("labels_ply", "_vh_clean_2.labels.ply (NYU40 per vertex)",
               _SCAN_OWNER + "io/ply.py, scannet/mesh.py, scannet/reconstruction.py",
               seeds.labels_ply_scan, f"{_SCAN}/{SCAN}_vh_clean_2.labels.ply", read_scan,
               _spec("ply")),
        Reader("label_tsv", "scannetv2-labels.combined.tsv", _SCAN_OWNER + "scannet/labels.py",
               seeds.export_scan, f"scans/{TSV_FILE_NAME}", read_scan, _spec("text")),
        Reader("aggregation", "<scan>_vh_clean.aggregation.json",
               _SCAN_OWNER + "scannet/annotations.py, scannet/labels.py", seeds.export_scan,
               f"{_SCAN}/{SCAN}_vh_clean.aggregation.json", read_scan, _spec("json")),
        Reader("segs", "<scan>_vh_clean.segs.json",
               _SCAN_OWNER + "scannet/annotations.py, scannet/reconstruction.py",
               seeds.export_scan, f"{_SCAN}/{SCAN}_vh_clean.segs.json", read_scan, _spec("json")),
        _build_reader("manifest", "build manifest.json", "io/manifest.py", "manifest.json"),
        _build_reader("eval", "build eval/<split>.json", "io/artifacts.py", "eval/val.json"),
        _build_reader("tuples", "build tuples/<split>.json", "io/artifacts.py",
                      "tuples/train.json"),
        _build_reader("segmentation", "build segmentation/<split>.json", "io/artifacts.py",
                      "segmentation/train.json"),
        Reader("scan_record", "build scans/<scan>/keyframes.json (re-run of the build)",
               "io/artifacts.py (read_scan_record), scannetpr/manifest.py", seeds.build_folder,
               f"build/{BuildLayout.scan_record_rel('scene0000_00')}", rebuild_manifest,
               _spec("json"), check=check_build),
        Reader("scan_record_resume", "build scans/<scan>/keyframes.json (is it current?)",
               "scannetpr/clouds.py (is_up_to_date, damaged_clouds)", seeds.build_folder,
               f"build/{BuildLayout.scan_record_rel('scene0000_00')}", resume_build,
               _spec("json")),
        Reader("cloud_ply", "keyframe cloud clouds/<scan>/<frame>.ply", "io/ply.py, io/cloud.py",
               seeds.build_folder, f"build/{BuildLayout.cloud_rel('scene0000_00', 30)}",
               lambda folder: read_build(folder, clouds=True), _spec("ply")),
        Reader("checkpoint", "stage-1 checkpoint (load_kpfcnn)", "models/checkpoint.py",
               seeds.stage1_checkpoint, "runs/stage1/best.pt", load_stage1,
               _spec("binary", extra=_CHECKPOINT_EXTRA)),
        Reader("checkpoint_place", "stage-2 checkpoint (load_cgisnet)", "models/checkpoint.py",
               seeds.place_checkpoint, "runs/place/best.pt", load_place,
               _spec("binary", extra=_CHECKPOINT_EXTRA)),
        Reader("database", "place database db/database.json",
               "retrieval/database.py, retrieval/database_files.py", seeds.place_database,
               "db/database.json", load_database, _spec("json"), check=check_database),
        Reader("database_index", "place database db/index.faiss (checksum re-signed)",
               "retrieval/database.py (faiss)", seeds.place_database, "db/index.faiss",
               load_database, _spec("binary"), check=check_database,
               fixup=resign("index.faiss")),
        Reader("database_metadata", "place database db/metadata.jsonl (checksum re-signed)",
               "retrieval/database_files.py", seeds.place_database, "db/metadata.jsonl",
               load_database, _spec("jsonl"), check=check_database,
               fixup=resign("metadata.jsonl")),
        Reader("descriptors", "descriptors .npz of `cgisnet extract` (evaluate --descriptors)",
               "retrieval/descriptor_file.py", seeds.descriptors_file, "descriptors.npz",
               load_descriptor_file, _spec("binary"), check=check_descriptors),
        Reader("config_overrides", "`--set` assignments (one per line) over a stage-2 config",
               "io/config.py + the configs' __post_init__", seeds.config_overrides,
               "overrides.txt", resolve_overrides, _spec("text"), check=check_config),
        Reader("config_file", "`--config` JSON of a stage-2 config", "io/config.py",
               seeds.config_overrides, "config.json", resolve_overrides, _spec("json"),
               check=check_config),
        Reader("checkpoint_containers", "stage-1 checkpoint with hostile plain containers",
               "models/checkpoint.py", seeds.stage1_checkpoint, "runs/stage1/best.pt",
               load_stage1, _spec("binary", extra=[("checkpoint_container_edit",
                                                    checkpoint_container_edit)] * 4)),
    ]
}  # fmt: skip
