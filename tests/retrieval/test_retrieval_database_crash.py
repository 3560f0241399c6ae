"""Saving is atomic: a crash at any point leaves the old or the new database; corruption is named."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from cgisnet.io.atomic_folder import CRASH_POINTS, sibling
from cgisnet.io.errors import FormatError
from cgisnet.retrieval.database import PlaceDatabase


def version(v: int, n: int = 50) -> PlaceDatabase:
    rng = np.random.default_rng(v)
    x = rng.normal(size=(n + v, 8)).astype(np.float32)
    return PlaceDatabase.build(x, [{"version": v, "k": k} for k in range(n + v)])


def check_version(db: PlaceDatabase, allowed: set[int]) -> int:
    v = db.metadata(0)["version"]
    assert v in allowed
    assert len(db) == 50 + v
    assert all(db.metadata(k)["version"] == v for k in range(len(db)))
    x = np.random.default_rng(v).normal(size=(50 + v, 8)).astype(np.float32)
    assert (db.search(x[:5], 1)[1][:, 0] == np.arange(5)).all()  # the index matches its metadata
    return v


@pytest.mark.parametrize("point", CRASH_POINTS)
def test_crash_at_each_point_leaves_old_or_new(tmp_path, point):
    folder = tmp_path / "db"
    version(1).save(folder)
    version(2).save(folder, _stop_at=point)
    got = check_version(PlaceDatabase.load(folder), {1, 2})
    # Up to "written" the old folder is still in place; after the old one moved, the new one wins.
    assert got == (1 if point in ("writing", "written") else 2)
    assert folder.is_dir()
    version(3).save(folder)  # the next save cleans up whatever the crash left
    assert check_version(PlaceDatabase.load(folder), {3}) == 3
    assert sorted(p.name for p in tmp_path.iterdir()) == ["db"]


def test_crash_during_first_save_leaves_nothing_loadable(tmp_path):
    version(1).save(tmp_path / "db", _stop_at="writing")
    with pytest.raises(FileNotFoundError, match="no such database"):
        PlaceDatabase.load(tmp_path / "db")
    version(1).save(tmp_path / "db", _stop_at="written")  # complete but never moved in
    assert check_version(PlaceDatabase.load(tmp_path / "db"), {1}) == 1


def test_old_folder_is_recovered_when_new_is_incomplete(tmp_path):
    folder = tmp_path / "db"
    version(1).save(folder)
    version(2).save(folder, _stop_at="old_moved")
    (sibling(folder, "new") / "metadata.jsonl").write_text("broken\n")
    assert check_version(PlaceDatabase.load(folder), {1}) == 1


@pytest.mark.slow
def test_sigkill_mid_save_never_breaks_the_database(tmp_path):
    folder = tmp_path / "db"
    script = textwrap.dedent(
        f"""
        import numpy as np
        from cgisnet.retrieval.database import PlaceDatabase
        rng = np.random.default_rng(0)
        x = rng.normal(size=(20000, 64)).astype(np.float32)
        dbs = [PlaceDatabase.build(x[: 10000 + v], [{{"version": v}}] * (10000 + v)) for v in (0, 1)]
        v = 0
        while True:
            dbs[v % 2].save({str(folder)!r})
            if v == 0:
                print("saved", flush=True)
            v += 1
        """
    )
    for trial, delay in enumerate((0.0, 0.013, 0.037, 0.071, 0.11)):
        proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        try:
            assert proc.stdout.readline().strip() == "saved"
            time.sleep(delay)
        finally:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
        db = PlaceDatabase.load(folder)
        v = db.metadata(0)["version"]
        assert len(db) == 10000 + v, f"trial {trial}: count {len(db)} for version {v}"
        assert db.metadata(len(db) - 1)["version"] == v


def corrupt_cases(folder):
    index, meta, manifest = (
        folder / "index.faiss",
        folder / "metadata.jsonl",
        folder / "database.json",
    )
    m = json.loads(manifest.read_text())

    def flip():
        data = bytearray(index.read_bytes())
        data[len(data) // 2] ^= 0xFF
        index.write_bytes(bytes(data))

    return {
        "missing manifest": (lambda: manifest.unlink(), "database.json"),
        "bad json": (lambda: manifest.write_text("{not json"), "database.json: line 1"),
        "wrong format": (
            lambda: manifest.write_text(json.dumps({**m, "format": "x"})),
            "database.json: format",
        ),
        "bad dim": (
            lambda: manifest.write_text(json.dumps({**m, "dim": "8"})),
            "database.json: dim",
        ),
        "index flipped": (flip, "index.faiss: sha256"),
        "index truncated": (
            lambda: index.write_bytes(index.read_bytes()[:100]),
            "index.faiss: size",
        ),
        "index missing": (lambda: index.unlink(), "index.faiss: file"),
        "metadata edited": (
            lambda: meta.write_text(meta.read_text()[:-3] + "0}\n"),
            "metadata.jsonl",
        ),
    }


@pytest.mark.parametrize(
    "case",
    [
        "missing manifest",
        "bad json",
        "wrong format",
        "bad dim",
        "index flipped",
        "index truncated",
        "index missing",
        "metadata edited",
    ],
)
def test_corrupt_folder_names_the_file(tmp_path, case):
    folder = tmp_path / "db"
    version(1).save(folder)
    damage, message = corrupt_cases(folder)[case]
    damage()
    with pytest.raises(FormatError, match=message.replace(".", r"\.")):
        PlaceDatabase.load(folder)


def test_mismatched_count_and_bad_metadata_lines(tmp_path):
    folder = tmp_path / "db"
    version(1).save(folder)
    manifest = json.loads((folder / "database.json").read_text())
    lines = (folder / "metadata.jsonl").read_text().splitlines()
    # Consistent checksums but a wrong count: the index disagrees with the manifest.
    manifest["count"] = 7
    (folder / "database.json").write_text(json.dumps(manifest))
    with pytest.raises(FormatError, match=r"index\.faiss: dim/count"):
        PlaceDatabase.load(folder)
    from cgisnet.retrieval.database_files import parse_metadata

    data = ("\n".join([*lines[:-1], "[1, 2]"]) + "\n").encode()
    with pytest.raises(FormatError, match=rf"m\.jsonl: line {len(lines)}: expected a JSON object"):
        parse_metadata(data, tmp_path / "m.jsonl", len(lines))
    with pytest.raises(FormatError, match=r"m\.jsonl: lines: expected 51 metadata records"):
        parse_metadata(b"{}\n", tmp_path / "m.jsonl", 51)


def test_save_refuses_to_replace_a_foreign_folder(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("precious")
    with pytest.raises(FileExistsError, match="not a folder written by this program"):
        version(1).save(tmp_path / "mine")
    assert (tmp_path / "mine" / "thesis.tex").read_text() == "precious"
    (tmp_path / "empty").mkdir()
    version(1).save(tmp_path / "empty")  # an empty folder is fine
    assert len(PlaceDatabase.load(tmp_path / "empty")) == 51


def test_readers_during_live_saves_see_whole_versions(tmp_path):
    folder = tmp_path / "db"
    script = textwrap.dedent(
        f"""
        import numpy as np
        from cgisnet.retrieval.database import PlaceDatabase
        x = np.random.default_rng(0).normal(size=(3000, 16)).astype(np.float32)
        dbs = [PlaceDatabase.build(x[: 2000 + v], [{{"version": v}}] * (2000 + v)) for v in (0, 1)]
        v = 0
        while True:
            dbs[v % 2].save({str(folder)!r})
            if v == 0:
                print("saved", flush=True)
            v += 1
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "saved"
        seen = set()
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            db = PlaceDatabase.load(folder)
            v = db.metadata(0)["version"]
            assert len(db) == 2000 + v and db.metadata(len(db) - 1)["version"] == v
            seen.add(v)
        assert proc.poll() is None, "the writer died while readers were loading"
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert seen <= {0, 1} and seen
