"""Shared fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_data_dir(name: str) -> Path:
    """A data folder in ../shared/data (or $CGISNET_SHARED_DATA); skips the test when absent."""
    base = Path(os.environ.get("CGISNET_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))
    path = base / name
    if not path.is_dir():
        pytest.skip(
            f"real data folder {path} is absent (a user's clone has no ../shared; "
            "set CGISNET_SHARED_DATA to a folder holding it)"
        )
    return path


@pytest.fixture(scope="module")
def one_torch_thread():
    """One intra-op torch thread for a module (`pytestmark = usefixtures("one_torch_thread")`):
    on a shared 2-core machine two threads mostly wait on each other, and the training tests'
    bit-identical comparisons assume one thread."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def hololens_office() -> Path:
    """The real HoloLens RGB-D sequence of ../shared/data/hololens-office (read-only)."""
    return shared_data_dir("hololens-office")


@pytest.fixture(scope="session")
def tiny_world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small synthetic world in ScanNet's layout (`cgisnet.synth.presets.tiny_config()`: 3 scenes
    × 2 scans, one scene per split, 15 exported frames per scan, 96 × 72 colour, 64 × 48 depth),
    generated once per session; returns its root (scans/, scans_test/, tsv, split files).
    Treat it as read-only."""
    from cgisnet.synth import generate_world
    from cgisnet.synth.presets import tiny_config

    root = tmp_path_factory.mktemp("tiny_world")
    generate_world(tiny_config(), root)
    return root


@pytest.fixture(scope="session")
def tiny_build(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`tiny_world` built into ScanNetPR with the default BuildConfig, once per session; returns
    the build folder. Treat it as read-only (copy it to break it)."""
    from cgisnet.scannetpr import BuildConfig, run_build

    out = tmp_path_factory.mktemp("tiny_build")
    run_build(tiny_world, out, BuildConfig(), progress=False)
    return out


TRAINABLE_SPLIT_OF = {
    "scene0000_00": "train",
    "scene0001_00": "train",
    "scene0000_01": "val",
    "scene0001_01": "val",
}
"""Rescans of two scenes moved into train and val, so train holds 3 scenes (the tuple sampler's
other negative needs 3) and val has queries with rescans: `trainable_build`'s splits."""


@pytest.fixture(scope="session")
def trainable_build(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`tiny_world` built with `frame_step=10` and `TRAINABLE_SPLIT_OF`, once per session: the
    build the training tests train on (`tiny_build`'s train split has one scene). Read-only."""
    from cgisnet.scannetpr import BuildConfig, run_build

    out = tmp_path_factory.mktemp("trainable_build")
    run_build(tiny_world, out, BuildConfig(frame_step=10), split_of=TRAINABLE_SPLIT_OF,
              progress=False)  # fmt: skip
    return out


class Processes:
    """Linux /proc queries for the kill -9 tests (psutil is not a dependency)."""

    @staticmethod
    def children(pid: int) -> list[int]:
        """Live processes whose parent is `pid`."""
        found = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid and fields[0] != "Z":
                found.append(int(stat.parent.name))
        return found

    @staticmethod
    def alive(pid: int) -> bool:
        try:
            state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            return False
        return state != "Z"  # a zombie has exited (nobody may reap orphans in a container)


@pytest.fixture(scope="session")
def processes() -> Processes:
    """Children and liveness of processes, from /proc."""
    return Processes()
