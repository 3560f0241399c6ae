"""Valid seed files for `scripts/fuzz.py`, each written with the project's own writers.

A seed is a small folder (a scan folder in a ScanNet root, a build folder, a run folder, a place
database) so the reader under test is called exactly as a command calls it; the fuzzer then
mutates one file inside it. Every seed reads back without an error (the harness checks that
before mutating it).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cgisnet.geometry import Intrinsics

SCAN = "scene0000_00"
"""The scan of every ScanNet seed (`scans/scene0000_00/`)."""

COLOR = Intrinsics(fx=20.0, fy=21.0, cx=7.5, cy=5.5, width=16, height=12)
DEPTH = Intrinsics(fx=10.0, fy=10.5, cx=3.5, cy=2.5, width=8, height=6)
NUM_FRAMES = 3


def scan_dir(folder: Path) -> Path:
    return folder / "scans" / SCAN


def _pose(k: int) -> np.ndarray:
    a = 0.3 * k
    pose = np.eye(4)
    pose[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    pose[:3, 3] = [0.4 * k, 0.1 * k, 1.2]
    return pose


def _frame_arrays(k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pose, colour uint8 (12, 16, 3), depth uint16 mm (6, 8)) of frame k."""
    v, u = np.mgrid[0 : COLOR.height, 0 : COLOR.width]
    color = np.stack([u * 12 + 9 * k, v * 16, np.full_like(u, 90 + k)], axis=2).astype(np.uint8)
    depth = (1500 + 40 * np.arange(DEPTH.width * DEPTH.height) + 7 * k).astype(np.uint16)
    return _pose(k), color, depth.reshape(DEPTH.height, DEPTH.width)


def sens_scan(folder: Path) -> None:
    """A scan folder holding only `<scan>.sens` (3 frames; info from the header)."""
    from cgisnet.scannet.sens_format import SensHeader
    from cgisnet.scannet.sens_writer import write_sens

    scan_dir(folder).mkdir(parents=True)
    header = SensHeader.from_intrinsics(COLOR, DEPTH, sensor_name="fuzz")
    frames = [_frame_arrays(k) for k in range(NUM_FRAMES)]
    write_sens(scan_dir(folder) / f"{SCAN}.sens", header, frames)


def sens_fields(data: bytes) -> list[tuple[str, int, str]]:
    """The binary fields of a `.sens` seed: header counts and sizes, frame 0's record header."""
    (name_len,) = np.frombuffer(data[4:12], "<u8")
    tail = 12 + int(name_len) + 256
    fields = [("header version", 0, "<I"), ("header sensor name length", 4, "<Q"),
              ("header colour compression", tail, "<i"), ("header depth compression", tail + 4, "<i"),
              ("header colour width", tail + 8, "<I"), ("header colour height", tail + 12, "<I"),
              ("header depth width", tail + 16, "<I"), ("header depth height", tail + 20, "<I"),
              ("header depth shift", tail + 24, "<f"), ("header frame count", tail + 28, "<Q")]  # fmt: skip
    frame = tail + 36
    for k in range(2):
        n_color, n_depth = (int(x) for x in np.frombuffer(data[frame + 80 : frame + 96], "<u8"))
        fields += [(f"frame {k} pose[0,3]", frame + 12, "<f"), (f"frame {k} pose[3,3]", frame + 60, "<f"),
                   (f"frame {k} colour size", frame + 80, "<Q"), (f"frame {k} depth size", frame + 88, "<Q")]  # fmt: skip
        frame += 96 + n_color + n_depth
    return fields


def _mesh() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xyz (20, 3), rgb (20, 3), faces (18, 3)): a strip of triangles."""
    xyz = np.array([[0.2 * (i // 2), 0.5 * (i % 2), 0.1 * i] for i in range(20)], np.float32)
    rgb = np.array([[10 * i, 200 - 5 * i, 77] for i in range(20)], np.uint8)
    faces = np.array([[i, i + 1, i + 2] for i in range(18)], np.int32)
    return xyz, rgb, faces


def _label_rows():
    from cgisnet.scannet.labels import LabelRow

    return [LabelRow(1, "wall", "wall", 10, 1, "wall"), LabelRow(2, "chair", "chair", 5, 5, "chair"),
            LabelRow(3, "office chair", "chair", 3, 5, "chair"), LabelRow(4, "lamp", "lamp", 2, 35, "lamp")]  # fmt: skip


def export_scan(folder: Path) -> None:
    """A scan folder as the SensReader export leaves it (colour, depth, pose, intrinsic/, info
    file), with the high-resolution mesh, its over-segmentation and aggregation, and the label
    table in the root."""
    from cgisnet.scannet.annotations import SegGroup, write_aggregation, write_segs
    from cgisnet.scannet.export import write_frame, write_intrinsics
    from cgisnet.scannet.info import ScanInfo, write_info
    from cgisnet.scannet.labels import TSV_FILE_NAME, write_label_map
    from cgisnet.scannet.mesh import write_mesh_ply

    d = scan_dir(folder)
    for k in range(NUM_FRAMES):
        pose, color, depth = _frame_arrays(k)
        write_frame(d, k, color, depth, pose)
    write_intrinsics(d, COLOR, DEPTH)
    info = ScanInfo(COLOR.width, COLOR.height, DEPTH.width, DEPTH.height, COLOR, DEPTH,
                    num_color_frames=NUM_FRAMES, num_depth_frames=NUM_FRAMES, scene_type="Office")  # fmt: skip
    write_info(d / f"{SCAN}.txt", info)
    xyz, rgb, faces = _mesh()
    write_mesh_ply(d / f"{SCAN}_vh_clean.ply", xyz, rgb, faces)
    write_segs(d / f"{SCAN}_vh_clean.segs.json", SCAN, np.arange(20) // 4)
    groups = [SegGroup(0, 0, [0, 1], "wall"), SegGroup(1, 1, [2], "office chair"),
              SegGroup(2, 2, [3, 4], "lamp")]  # fmt: skip
    write_aggregation(d / f"{SCAN}_vh_clean.aggregation.json", SCAN, groups, "segs.json")
    write_label_map(folder / "scans" / TSV_FILE_NAME, _label_rows())


def labels_ply_scan(folder: Path) -> None:
    """A reconstruction-only scan folder: the mesh and `_vh_clean_2.labels.ply`."""
    from cgisnet.scannet.mesh import write_labels_ply, write_mesh_ply

    scan_dir(folder).mkdir(parents=True)
    xyz, rgb, faces = _mesh()
    write_mesh_ply(scan_dir(folder) / f"{SCAN}_vh_clean.ply", xyz, rgb, faces)
    nyu40 = np.array([1, 5, 35, 0] * 5, np.int64)
    write_labels_ply(scan_dir(folder) / f"{SCAN}_vh_clean_2.labels.ply", xyz, rgb, nyu40, faces)


def ascii_mesh_scan(folder: Path) -> None:
    """A reconstruction-only scan folder whose mesh is ASCII PLY (the binary mesh, re-encoded by
    plyfile, the library the project reads PLY with)."""
    from plyfile import PlyData

    from cgisnet.scannet.mesh import write_mesh_ply

    scan_dir(folder).mkdir(parents=True)
    path = scan_dir(folder) / f"{SCAN}_vh_clean.ply"
    xyz, rgb, faces = _mesh()
    write_mesh_ply(path, xyz, rgb, faces)
    ply = PlyData.read(str(path), mmap=False)  # the file is rewritten in place below
    PlyData(ply.elements, text=True, comments=["fuzz seed"]).write(str(path))


# --------------------------------------------------------------------------- build


BUILD_SCANS = {"train": ["scene0000_00", "scene0000_01", "scene0001_00", "scene0002_00"],
               "val": ["scene0003_00"], "test": ["scene0004_00"]}  # fmt: skip
"""Three training scenes: the fewest stage 2 trains on, so a command gets past that check."""


def _keyframe_entry(scan: str, frame: int, index: int, rng: np.random.Generator) -> dict:
    from cgisnet.io.cloud import write_cloud_ply
    from cgisnet.io.layout import BuildLayout

    pose = _pose(index)
    centroid_camera = np.array([0.1, -0.2, 2.0 + 0.1 * index])
    n = 24
    return {
        "frame": frame, "index": index, "cloud": BuildLayout.cloud_rel(scan, frame),
        "camera_centre": pose[:3, 3].tolist(),
        "centroid_camera": centroid_camera.tolist(),
        "centroid_world": (pose[:3, :3] @ centroid_camera + pose[:3, 3]).tolist(),
        "pose": pose.tolist(), "num_points": n, "recipe": "official",
        "_cloud": (rng.normal(size=(n, 3)).astype(np.float32),
                   rng.integers(0, 256, (n, 3)).astype(np.uint8),
                   rng.choice([0, 1, 5, 35], n).astype(np.int32), centroid_camera, write_cloud_ply),
    }  # fmt: skip


RECORD_STAMP = "fuzz-seed"
"""The config hash and input fingerprint of the seed's records (what `is_up_to_date` compares)."""


def build_folder(folder: Path, scans: dict[str, list[str]] = BUILD_SCANS) -> None:
    """A finished build in `folder/build` (`finish_build` over hand-made per-scan records): the
    scans of `scans` in their splits, 3 keyframes each (so tuples and ground truth are not empty),
    one extra stage-1 frame per train/val scan, tiny keyframe clouds."""
    from cgisnet.io.artifacts import RECORD_FORMAT
    from cgisnet.io.jsonio import write_json
    from cgisnet.io.layout import BuildLayout
    from cgisnet.scannetpr.config import BuildConfig
    from cgisnet.scannetpr.manifest import finish_build

    out = folder / "build"
    layout = BuildLayout(out)
    rng = np.random.default_rng(0)
    for split, members in scans.items():
        for scan in members:
            keyframes = [_keyframe_entry(scan, 30 * i, i, rng) for i in range(3)]
            extra = [] if split == "test" else [_keyframe_entry(scan, 45, 3, rng)]
            for entry in extra:
                entry["cloud"] = layout.frame_cloud_rel(scan, entry["frame"])
            for entry in [*keyframes, *extra]:
                xyz, rgb, label, centroid, write = entry.pop("_cloud")
                write(layout.resolve(entry["cloud"]), xyz, rgb, label, centroid)
            record = {"format": RECORD_FORMAT, "scan": scan, "scene": scan[:9], "status": "ok",
                      "keyframes": keyframes, "frames": extra, "candidates": [], "skipped": {},
                      "has_labels": True, "config_hash": RECORD_STAMP, "inputs": RECORD_STAMP,
                      "frames_written": split != "test"}  # fmt: skip
            write_json(layout.scan_record(scan), record)
    finish_build(out, BuildConfig(), scans, {"scans": "fuzz seed", "format": "scannet"})


# --------------------------------------------------------------------------- checkpoints


def _tiny_kpconv():
    from cgisnet.models.config import preset

    return preset("small", first_features_dim=8, neighbor_limits=(8, 8, 8, 8, 8))


def stage1_checkpoint(folder: Path) -> None:
    """`runs/stage1/best.pt`: a tiny KP-FCNN with its config, as stage 1 saves it."""
    from cgisnet.models.checkpoint import config_dict, save_checkpoint
    from cgisnet.models.segmentation import KPFCNN

    cfg = _tiny_kpconv()
    state = {"model": KPFCNN(cfg).state_dict(), "kpconv_config": config_dict(cfg), "epoch": 1}
    save_checkpoint(folder / "runs" / "stage1" / "best.pt", state)


def place_checkpoint(folder: Path) -> None:
    """`runs/place/best.pt`: a tiny CGiS-Net with its configs, as stage 2 saves it."""
    from cgisnet.data.inputs import InputConfig, InputPipeline
    from cgisnet.methods.cgisnet.checkpoint import place_checkpoint_fields
    from cgisnet.methods.cgisnet.network import CGiSNet, make_head
    from cgisnet.methods.cgisnet.place_head import PlaceHeadConfig
    from cgisnet.models.checkpoint import save_checkpoint
    from cgisnet.models.segmentation import KPFCNN

    kpfcnn = KPFCNN(_tiny_kpconv())
    head_cfg = PlaceHeadConfig(num_clusters=4, out_dim=16).with_level_dims(
        kpfcnn.encoder.level_dims
    )
    pipeline = InputPipeline(InputConfig(max_points=500), grid_m=0.08, source_grid_m=0.04)
    fields = place_checkpoint_fields(CGiSNet(kpfcnn, make_head(head_cfg, 0)), pipeline, "fuzz")
    save_checkpoint(folder / "runs" / "place" / "best.pt", {**fields, "epoch": 1})


# --------------------------------------------------------------------------- database


def place_database(folder: Path) -> None:
    """`db/`: 12 unit descriptors of 8 dimensions with metadata, saved by `PlaceDatabase.save`."""
    from cgisnet.retrieval.database import PlaceDatabase

    rng = np.random.default_rng(0)
    xb = rng.normal(size=(12, 8)).astype(np.float32)
    xb /= np.linalg.norm(xb, axis=1, keepdims=True)
    meta = [{"id": f"{SCAN}/{30 * i}", "scan": SCAN, "centroid_world": [0.1 * i, 0.0, 1.0]}
            for i in range(12)]  # fmt: skip
    PlaceDatabase.build(xb, meta).save(folder / "db")


# --------------------------------------------------------------------------- issue #24's readers


def descriptors_file(folder: Path) -> None:
    """`descriptors.npz`: 6 unit descriptors of 8 dimensions, as `cgisnet extract` saves them."""
    from cgisnet.retrieval.descriptor_file import save_descriptors

    rng = np.random.default_rng(0)
    x = rng.normal(size=(6, 8)).astype(np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    save_descriptors(folder / "descriptors.npz", [f"{SCAN}/{30 * i}" for i in range(6)], x,
                     method="fuzz", config={"method_spec": "random"}, split="test",
                     seconds_per_cloud=0.001)  # fmt: skip


CONFIG_OVERRIDES = (
    "optimiser.lr=1e-4", "optimiser.lr_decay=0.9", "loop.epochs=3", "loop.seed=7",
    "loop.num_threads=1", "tuples.num_negatives=6", "tuples.other_negative=intended",
    "input.max_points=9000", "head.num_clusters=64", "cache.chunk_keyframes=64",
    "encoder.train=false", "max_tuples_per_epoch=100",
)  # fmt: skip
"""`--set` lines of a stage-2 config (each one the user could type)."""


def config_overrides(folder: Path) -> None:
    """`overrides.txt`: one `--set` assignment per line, and `config.json`: a stage-2 config."""
    from cgisnet.io.config import config_to_dict
    from cgisnet.io.jsonio import write_json
    from cgisnet.methods.cgisnet.presets import PRESETS

    (folder / "overrides.txt").write_text("\n".join(CONFIG_OVERRIDES) + "\n")
    write_json(folder / "config.json", config_to_dict(PRESETS["demo"]))
