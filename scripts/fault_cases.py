"""The hand-made fault cases of issue #12, each made as a user would meet it and run as the
command (or the reader a command calls) runs it, isolated like a fuzz input (scripts/fuzz.py);
prints what each gets now as the Markdown table of docs/reliability.md ("Bad inputs tried").

    .venv/bin/python scripts/fault_cases.py [--only SUBSTRING] [--timeout 60] [--out table.md]

A reader case shows `read: <what came back>`, `FormatError …` (a CgisnetError, the input folder
shown as <input>) or `BUG: <exception> at <place>`; a command case shows its exit status and the
last line it printed (`cgisnet <command>: error: …` is the one-line refusal). Cases that need a
killed process or a long training point to the test that covers them.
"""

from __future__ import annotations

import argparse
import os
import shutil
import struct
import sys
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

# isort: off
import fuzz  # first: it sets the thread variables (before numpy loads) and sys.path

# isort: on
import fuzz_readers as readers
import fuzz_seeds as seeds
import numpy as np

from cgisnet.io.errors import CgisnetError

SCAN = seeds.SCAN
Prepare = Callable[[Path], object]
"""Breaks the copy of the seed in the folder; returns the reader call (a callable of the folder)
or the command line (a list) to run on it."""


@dataclass
class Case:
    name: str
    seed: Callable[[Path], None] | None
    prepare: Prepare | None = None
    note: str = ""
    """For a case not run here: what covers it."""


CASES: list[Case] = []


def case(name: str, seed: Callable[[Path], None] | None):
    def register(prepare: Prepare) -> Prepare:
        CASES.append(Case(name, seed, prepare))
        return prepare

    return register


def covered(name: str, note: str) -> None:
    CASES.append(Case(name, None, None, note))


def scan(folder: Path) -> Path:
    return seeds.scan_dir(folder)


# --------------------------------------------------------------------------- .sens


def _sens_field(folder: Path, name: str, value: int) -> None:
    path = scan(folder) / f"{SCAN}.sens"
    data = bytearray(path.read_bytes())
    (offset, fmt) = next((o, f) for n, o, f in seeds.sens_fields(bytes(data)) if n == name)
    data[offset : offset + struct.calcsize(fmt)] = struct.pack(fmt, value)
    path.write_bytes(bytes(data))


@case("truncated .sens (cut in the second frame)", seeds.sens_scan)
def _(folder):
    path = scan(folder) / f"{SCAN}.sens"
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * 0.55)])
    return readers.read_scan


for _count, _label in ((10**8, "10^8"), (2**40, "2^40"), (2**63, "2^63"), (1, "1 (3 present)")):

    @case(f".sens frame count {_label}", seeds.sens_scan)
    def _(folder, count=_count):
        _sens_field(folder, "header frame count", count)
        return readers.read_scan


# --------------------------------------------------------------------------- export, poses


def _pose_file(folder: Path, text: str) -> Callable:
    (scan(folder) / "pose" / "1.txt").write_text(text)
    return readers.read_scan


def _matrix(m) -> str:
    return "\n".join(" ".join(repr(float(v)) for v in row) for row in m) + "\n"


@case("NaN pose (pose/1.txt)", seeds.export_scan)
def _(folder):
    m = np.eye(4)
    m[0, 3] = np.nan
    return _pose_file(folder, _matrix(m))


@case("-inf pose (ScanNet's lost tracking)", seeds.export_scan)
def _(folder):
    return _pose_file(folder, _matrix(np.full((4, 4), -np.inf)))


@case("non-rigid pose (rotation scaled by 2)", seeds.export_scan)
def _(folder):
    m = np.eye(4)
    m[:3, :3] *= 2
    return _pose_file(folder, _matrix(m))


@case("garbage pose file", seeds.export_scan)
def _(folder):
    return _pose_file(folder, "garbage\n")


@case("3x4 pose file", seeds.export_scan)
def _(folder):
    return _pose_file(folder, _matrix(np.eye(4)[:3]))


@case("depth of another aspect ratio (8x8, camera 8x6)", seeds.export_scan)
def _(folder):
    from PIL import Image

    Image.fromarray(np.full((8, 8), 1500, np.uint16)).save(scan(folder) / "depth" / "1.png")
    return readers.read_scan


# --------------------------------------------------------------------------- meshes, PLY


def _mesh_path(folder: Path) -> Path:
    return scan(folder) / f"{SCAN}_vh_clean.ply"


@case("corrupt PLY (binary mesh cut in half)", seeds.export_scan)
def _(folder):
    data = _mesh_path(folder).read_bytes()
    _mesh_path(folder).write_bytes(data[: len(data) // 2])
    return readers.read_scan


@case("corrupt PLY (garbage vertex count in the header)", seeds.export_scan)
def _(folder):
    data = _mesh_path(folder).read_bytes().replace(b"element vertex 20", b"element vertex x7", 1)
    _mesh_path(folder).write_bytes(data)
    return readers.read_scan


def _ascii_edit(folder: Path, edit: Callable[[list[str]], None]) -> Callable:
    lines = _mesh_path(folder).read_text().split("\n")
    edit(lines)
    _mesh_path(folder).write_text("\n".join(lines))
    return readers.read_scan


@case("ASCII PLY out-of-range value (uchar red = 300)", seeds.ascii_mesh_scan)
def _(folder):
    def edit(lines):
        k = lines.index("end_header") + 1
        tokens = lines[k].split()
        tokens[3] = "300"
        lines[k] = " ".join(tokens)

    return _ascii_edit(folder, edit)


@case("ASCII PLY header count 2^31", seeds.ascii_mesh_scan)
def _(folder):
    def edit(lines):
        k = lines.index("element vertex 20")
        lines[k] = "element vertex 2147483648"

    return _ascii_edit(folder, edit)


def _mesh_with(folder: Path, nan_rows) -> Callable:
    from cgisnet.scannet.mesh import write_mesh_ply

    xyz, rgb, faces = seeds._mesh()
    xyz[nan_rows] = np.nan
    write_mesh_ply(_mesh_path(folder), xyz, rgb, faces)
    return readers.read_scan


@case("NaN mesh vertices (3 of 20)", seeds.export_scan)
def _(folder):
    return _mesh_with(folder, [2, 7, 11])


@case("all-NaN mesh", seeds.export_scan)
def _(folder):
    return _mesh_with(folder, slice(None))


# --------------------------------------------------------------------------- labels


@case("label tsv matching nothing", seeds.export_scan)
def _(folder):
    from cgisnet.scannet.labels import TSV_FILE_NAME, LabelRow, write_label_map

    rows = [LabelRow(1, "spaceship", "spaceship", 1, 3, "cabinet")]
    write_label_map(folder / "scans" / TSV_FILE_NAME, rows)
    return readers.read_scan


@case("aggregation labels absent from the table", seeds.export_scan)
def _(folder):
    from cgisnet.scannet.annotations import SegGroup, write_aggregation

    groups = [SegGroup(0, 0, [0, 1], "spaceship"), SegGroup(1, 1, [2], "teapot")]
    path = scan(folder) / f"{SCAN}_vh_clean.aggregation.json"
    write_aggregation(path, SCAN, groups, "segs.json")
    return readers.read_scan


@case("segs without aggregation", seeds.export_scan)
def _(folder):
    (scan(folder) / f"{SCAN}_vh_clean.aggregation.json").unlink()
    return readers.read_scan


@case("labels.ply ids 999", seeds.labels_ply_scan)
def _(folder):
    from cgisnet.scannet.mesh import write_labels_ply

    xyz, rgb, faces = seeds._mesh()
    path = scan(folder) / f"{SCAN}_vh_clean_2.labels.ply"
    write_labels_ply(path, xyz, rgb, np.full(len(xyz), 999), faces)
    return readers.read_scan


# --------------------------------------------------------------------------- build command


def _scans(folder: Path) -> str:
    return str(folder / "scans")


@case("build --out equal to --scans", seeds.export_scan)
def _(folder):
    return ["build", "--scans", _scans(folder), "--out", _scans(folder), "--no-progress"]


@case("build --workers -1", seeds.export_scan)
def _(folder):
    return ["build", "--scans", _scans(folder), "--out", str(folder / "out"), "--workers", "-1",
            "--no-progress"]  # fmt: skip


@case("build --config missing.json", seeds.export_scan)
def _(folder):
    return ["build", "--scans", _scans(folder), "--out", str(folder / "out"),
            "--config", str(folder / "missing.json"), "--no-progress"]  # fmt: skip


@case("build --out <existing file>", seeds.export_scan)
def _(folder):
    (folder / "a_file").write_text("not a folder\n")
    return ["build", "--scans", _scans(folder), "--out", str(folder / "a_file"), "--no-progress"]


covered("kill -9 of a single-worker build, then re-run",
        "tests/scannetpr/test_build_robustness.py::test_kill_9_half_way_then_rerun_is_byte_identical")  # fmt: skip
covered("kill -9 of a multi-worker build, then re-run",
        "tests/scannetpr/test_build_faults_workers.py")  # fmt: skip


# --------------------------------------------------------------------------- database


def _crash_then_load(folder: Path, stop: str) -> Callable:
    from cgisnet.retrieval.database import PlaceDatabase

    xb = np.eye(8, dtype=np.float32)[:5]
    PlaceDatabase.build(xb).save(folder / "db", _stop_at=stop)

    def load(folder):
        db = PlaceDatabase.load(folder / "db")
        return f"loads the {'old' if len(db) == 12 else 'new'} database ({len(db)} entries)"

    return load


for _stop in ("writing", "written", "old_moved", "new_moved"):

    @case(f"db save killed at '{_stop}' (between renames)", seeds.place_database)
    def _(folder, stop=_stop):
        return _crash_then_load(folder, stop)


@case("extract --database <non-db folder>", seeds.build_folder)
def _(folder):
    (folder / "mine").mkdir()
    (folder / "mine" / "notes.txt").write_text("keep me\n")
    return ["extract", "--dataset", str(folder / "build"), "--split", "test", "--method",
            "histogram", "--out", str(folder / "d.npz"), "--database", str(folder / "mine"),
            "--no-progress"]  # fmt: skip


# --------------------------------------------------------------------------- checkpoints


def build_and_stage1(folder: Path) -> None:
    """A build and a stage-1 checkpoint beside it (training commands need both)."""
    seeds.build_folder(folder)
    seeds.stage1_checkpoint(folder)


STAGE1 = "runs/stage1/best.pt"


def _stage1_state(folder: Path) -> dict:
    import torch

    state = torch.load(folder / STAGE1, weights_only=True)
    return {k: v for k, v in state.items() if k not in ("format", "digest")}


def _resave(folder: Path, state: dict) -> Callable:
    from cgisnet.models.checkpoint import save_checkpoint

    save_checkpoint(folder / STAGE1, state)
    return readers.load_stage1


@case("checkpoint bit flip (inside a tensor)", seeds.stage1_checkpoint)
def _(folder):
    path = folder / STAGE1
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))
    return readers.load_stage1


@case("garbage checkpoint", seeds.stage1_checkpoint)
def _(folder):
    (folder / STAGE1).write_bytes(b"garbage\n")
    return readers.load_stage1


@case("truncated checkpoint", seeds.stage1_checkpoint)
def _(folder):
    data = (folder / STAGE1).read_bytes()
    (folder / STAGE1).write_bytes(data[: len(data) // 2])
    return readers.load_stage1


for _key, _value in (("first_features_dim", -1), ("first_features_dim", 2**31),
                     ("num_kernel_points", "many"), ("no_such_field", 1)):  # fmt: skip

    @case(f"bad kpconv_config ({_key} = {_value!r})", seeds.stage1_checkpoint)
    def _(folder, key=_key, value=_value):
        state = _stage1_state(folder)
        state["kpconv_config"] = {**state["kpconv_config"], key: value}
        return _resave(folder, state)


@case("shape mismatch (weights of a wider network)", seeds.stage1_checkpoint)
def _(folder):
    from dataclasses import replace

    from cgisnet.models.segmentation import KPFCNN

    state = _stage1_state(folder)
    state["model"] = KPFCNN(replace(seeds._tiny_kpconv(), first_features_dim=16)).state_dict()
    return _resave(folder, state)


class _Payload:
    """Unpickling this runs `touch <marker>` (what a malicious checkpoint would do)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@case("malicious pickle checkpoint (runs a shell command when unpickled)", seeds.stage1_checkpoint)
def _(folder):
    import torch

    marker = folder / "PAYLOAD_RAN"
    torch.save({"format": 1, "model": _Payload(marker)}, folder / STAGE1)

    def load(folder):
        try:
            return readers.load_stage1(folder)
        finally:
            if marker.exists():
                raise RuntimeError("the pickle payload ran")

    return load


# --------------------------------------------------------------------------- training commands


def _train(folder: Path, *extra: str, command: str = "train-segmentation") -> list[str]:
    return [command, "--dataset", str(folder / "build"), "--out", str(folder / "run"),
            "--quiet", "--preset", "small" if command == "train-segmentation" else "demo",
            *extra]  # fmt: skip


@case("train-segmentation without --dataset", build_and_stage1)
def _(folder):
    return ["train-segmentation", "--out", str(folder / "run"), "--quiet"]


@case("train-segmentation --device cuda on a CPU machine", build_and_stage1)
def _(folder):
    return _train(folder, "--device", "cuda")


@case("train-segmentation --set loop.epochs=-1", build_and_stage1)
def _(folder):
    return _train(folder, "--set", "loop.epochs=-1", "--device", "cpu")


@case("train-segmentation --set batches.epoch_steps=-3", build_and_stage1)
def _(folder):
    return _train(folder, "--set", "batches.epoch_steps=-3", "--device", "cpu")


@case("train-segmentation --set loop.num_workers=-1", build_and_stage1)
def _(folder):
    return _train(folder, "--set", "loop.num_workers=-1", "--device", "cpu")


def _run_file(folder: Path, name: str, data: bytes) -> None:
    (folder / "run").mkdir(exist_ok=True)
    (folder / "run" / name).write_bytes(data)


@case("train-segmentation resuming a garbage last.pt", build_and_stage1)
def _(folder):
    _run_file(folder, "last.pt", b"garbage\n")
    return _train(folder, "--device", "cpu", "--set", "loop.epochs=1")


@case("train-segmentation resuming a truncated last.pt", build_and_stage1)
def _(folder):
    data = (folder / STAGE1).read_bytes()
    _run_file(folder, "last.pt", data[: len(data) // 2])
    return _train(folder, "--device", "cpu", "--set", "loop.epochs=1")


def _place(folder: Path, stage1: str) -> list[str]:
    return _train(folder, "--stage1", stage1, "--device", "cpu", command="train-place")


def one_scene_and_stage1(folder: Path) -> None:
    """A build whose train split holds two scans of one scene, and a stage-1 checkpoint."""
    seeds.build_folder(folder, {"train": ["scene0000_00", "scene0000_01"],
                                "val": ["scene0003_00"], "test": ["scene0004_00"]})  # fmt: skip
    seeds.stage1_checkpoint(folder)


@case("train-place on too few training scenes (one scene)", one_scene_and_stage1)
def _(folder):
    return _place(folder, str(folder / STAGE1))


@case("train-place --stage1 garbage", build_and_stage1)
def _(folder):
    (folder / "garbage.pt").write_bytes(b"garbage\n")
    return _place(folder, str(folder / "garbage.pt"))


@case("train-place --stage1 truncated", build_and_stage1)
def _(folder):
    data = (folder / STAGE1).read_bytes()
    (folder / "cut.pt").write_bytes(data[: len(data) // 3])
    return _place(folder, str(folder / "cut.pt"))


@case("train-place --stage1 missing", build_and_stage1)
def _(folder):
    return _place(folder, str(folder / "missing.pt"))


covered("resume restores the RNG states (same result as an uninterrupted run)",
        "tests/train/test_train_resume_exact.py")  # fmt: skip


# --------------------------------------------------------------------------- report, query


@case("report with a missing results.json", seeds.build_folder)
def _(folder):
    return ["report", str(folder / "results.json"), "--out", str(folder / "report")]


@case("report with a garbage results.json", seeds.build_folder)
def _(folder):
    (folder / "results.json").write_text("{garbage\n")
    return ["report", str(folder / "results.json"), "--out", str(folder / "report")]


def _query(folder: Path, cloud_xyz: np.ndarray, *extra: str) -> Callable:
    """A histogram database of the test split (made in the child), then `cgisnet query`."""
    from cgisnet.io.cloud import write_cloud_ply

    n = len(cloud_xyz)
    write_cloud_ply(folder / "q.ply", cloud_xyz, np.full((n, 3), 120, np.uint8), np.zeros(n))

    def run(folder):
        extract = ["extract", "--dataset", str(folder / "build"), "--split", "test", "--method",
                   "histogram", "--out", str(folder / "d.npz"), "--database",
                   str(folder / "db"), "--no-progress"]  # fmt: skip
        if _cli_main(extract) != 0:
            raise RuntimeError("set-up failed: cgisnet extract did not make the database")
        return _cli_main(["query", "--database", str(folder / "db"), "--method", "histogram",
                          "--cloud", str(folder / "q.ply"), "--no-progress", *extra])  # fmt: skip

    return run


def _points(n: int = 64) -> np.ndarray:
    return np.random.default_rng(0).normal(size=(n, 3)).astype(np.float32)


@case("query a cloud with a NaN point", seeds.build_folder)
def _(folder):
    xyz = _points()
    xyz[5] = np.nan
    return _query(folder, xyz)


for _size in ("-1", "0"):

    @case(f"query --set batch_size={_size}", seeds.build_folder)
    def _(folder, size=_size):
        return _query(folder, _points(), "--set", f"batch_size={size}")


# --------------------------------------------------------------------------- running


def _cli_main(argv: list[str]) -> int:
    from cgisnet.cli import main

    try:
        return int(main(argv) or 0)
    except SystemExit as exc:  # argparse
        return exc.code if isinstance(exc.code, int) else 2


def _task(call, work: Path) -> fuzz.Task:
    def task():
        try:
            result = _cli_main(call) if isinstance(call, list) else call(work)
        except CgisnetError as exc:
            return "error", fuzz._line(exc, work), fuzz._where(exc)
        except BaseException as exc:  # what a command would show as a traceback
            return "BUG", fuzz._line(exc, work), fuzz._where(exc)
        if isinstance(call, list) or isinstance(result, int):
            return "exit", str(result), ""
        return "read", _short(result, work), ""

    return task


def _short(value, work: Path, limit: int = 120) -> str:
    text = str(value).replace(str(work), "<input>")
    return text if len(text) <= limit else text[:limit] + "…"


def _last_line(output: Path, work: Path) -> str:
    """The command's refusal if it printed one, else its last log line."""
    try:
        lines = [ln.strip() for ln in output.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    errors = [ln for ln in lines if ln.startswith("cgisnet") and ": error:" in ln]
    shown = errors[-1] if errors else (lines[-1] if lines else "")
    return _short(shown, work, 200)


def describe(result: fuzz.Result, work: Path, output: Path) -> str:
    if result.outcome == "exit":
        code = result.message
        line = _last_line(output, work)
        return f"exit {code}" + (f": {line}" if line else "")
    if result.outcome == "read":
        logged = _last_line(output, work)
        return f"read: {result.message}" + (f"; last warning: {logged}" if logged else "")
    if result.outcome == "error":
        return result.message
    if result.outcome in ("BUG", "other"):
        return f"BUG: {result.message} (at {result.where})"
    return f"{result.outcome.upper()}: {result.message}".rstrip(": ")


def run_cases(only: str, timeout: float) -> list[tuple[str, str]]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="cgisnet-faults-") as tmp:
        made: dict[str, Path] = {}
        for k, c in enumerate(CASES):
            if only and only not in c.name:
                continue
            if c.prepare is None:
                rows.append((c.name, f"not run here: covered by {c.note}"))
                continue
            key = c.seed.__name__
            if key not in made:
                made[key] = Path(tmp) / "seeds" / key
                made[key].mkdir(parents=True)
                c.seed(made[key])
            work = Path(tmp) / f"case{k}"
            shutil.copytree(made[key], work)
            call = c.prepare(work)
            output = Path(tmp) / f"case{k}.out"
            result = fuzz.run_isolated(_task(call, work), timeout, output=output)
            rows.append((c.name, describe(result, work, output)))
            print(f"{c.name}: {rows[-1][1]}", file=sys.stderr)
    return rows


def markdown(rows: list[tuple[str, str]]) -> str:
    out = ["| bad input | what it gets now |", "|---|---|"]
    for name, got in rows:
        out.append(f"| {name} | {got.replace('|', '/')} |")
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--only", default="", help="run the cases whose name contains this")
    p.add_argument("--timeout", type=float, default=90.0, help="seconds per case")
    p.add_argument("--out", type=Path, help="write the Markdown table here too")
    args = p.parse_args(argv)
    table = markdown(run_cases(args.only, args.timeout))
    print(table)
    if args.out:
        args.out.write_text(table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
