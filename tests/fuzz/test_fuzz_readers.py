"""Every reader of a foreign or own format, fuzzed at a small count (scripts/fuzz.py): each input,
read in its own process under a memory and a time limit, is read or refused with a
`CgisnetError` naming the file. `scripts/fuzz.py --count 10000` runs the same at scale.

Readers still failing because their fix is another change's are `xfail(strict=True)` with the
finding: when the fix lands the test passes, strict turns that into a failure, and the mark is
removed (docs/reliability.md lists the findings)."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fuzz_readers import READERS, Reader
from fuzz_seeds import place_database

import fuzz
from cgisnet.io.errors import FormatError

COUNT = 12
SEED = 0

KNOWN_FAILURES: dict[str, str] = {}
"""Reader → the finding that still makes it fail at (COUNT, SEED), fixed in a file of another
change (see docs/reliability.md)."""


def _params() -> list:
    params = []
    for name in READERS:
        reason = KNOWN_FAILURES.get(name)
        marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
        params.append(pytest.param(name, marks=marks, id=name))
    return params


@pytest.mark.parametrize("name", _params())
def test_every_input_is_read_or_refused_naming_the_file(name, fuzz_folders):
    seeds, inputs = fuzz_folders
    report = fuzz.run_reader(READERS[name], seeds, inputs, COUNT, SEED, timeout=20.0)
    assert report.total == COUNT
    assert report.failures == 0, "\n" + fuzz.format_groups([report])


# ------------------------------------------------------------------ the harness itself


def _fake(call, name: str) -> Reader:
    """A reader of the database seed whose call is `call`."""
    return Reader(name, "fake", "tests", place_database, "db/database.json", call,
                  READERS["database"].target_spec)  # fmt: skip


def _crash(folder):
    os.abort()


def _hang(folder):
    time.sleep(60)


def _hog(folder):
    return bytearray(8 * 2**30)  # 8 GiB: over the child's address-space limit


def _bug(folder):
    raise KeyError("format")


def _unnamed(folder):
    raise FormatError("elsewhere.json", "field", "something")


def _named(folder):
    raise FormatError(folder / "db" / "database.json", "field", "something")


@pytest.mark.parametrize(
    ("call", "outcome"),
    [
        (_crash, "crash"),
        (_hang, "timeout"),
        (_hog, "memory"),
        (_bug, "other"),
        (_unnamed, "unnamed"),
        (_named, "named"),
    ],
)
def test_the_harness_attributes_each_outcome_to_its_input(call, outcome, fuzz_folders):
    seeds, inputs = fuzz_folders
    reader = _fake(call, f"fake_{outcome}")
    report = fuzz.run_reader(
        reader, seeds, inputs, 2, SEED, timeout=1.0, memory_mib=512, verify_seed=False
    )
    assert report.counts[outcome] == 2, report.to_dict()
    if outcome not in fuzz.ACCEPTABLE:
        (group,) = report.groups.values()
        assert group["count"] == 2 and len(group["examples"]) == 2
        assert group["examples"][0]["mutation"]  # the input can be rebuilt from its description


def test_inputs_are_reproducible_from_seed_and_index(fuzz_folders):
    seeds, _ = fuzz_folders
    reader = READERS["manifest"]
    folder = seeds.folder(reader)
    first = [fuzz.make_input(reader, folder, 7, i) for i in range(20)]
    assert first == [fuzz.make_input(reader, folder, 7, i) for i in range(20)]
    assert len({data for data, _ in first}) > 10  # and they differ from each other


OPENMP_PARENT = """
import sys, tempfile
from pathlib import Path
import numpy as np, faiss  # before the harness: the thread variables are not set
xb = np.random.default_rng(0).random((4000, 32), np.float32)
index = faiss.IndexFlatL2(32)
index.add(xb)
index.search(xb[:200], 3)  # starts the OpenMP pool
sys.path.insert(0, sys.argv[1])
import fuzz
if len(sys.argv) > 2:
    fuzz._one_thread = lambda: None  # the harness as it was before
tmp = Path(tempfile.mkdtemp())
(tmp / "inputs").mkdir()
report = fuzz.run_reader(fuzz.READERS["database_metadata"], fuzz.Seeds(tmp / "seeds"),
                         tmp / "inputs", 12, 0, timeout=5.0)
print("timeouts", report.counts["timeout"], "failures", report.failures)
"""


def test_children_do_not_wait_for_the_parents_openmp_threads():
    """A parent that ran faiss with an OpenMP pool (as a test session may) forks children in
    which that pool does not exist: without one thread set in the child, every search hangs."""
    env = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    scripts = str(Path(fuzz.__file__).parent)
    run = subprocess.run([sys.executable, "-c", OPENMP_PARENT, scripts], env=env,
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert run.stdout.strip().endswith("timeouts 0 failures 0"), run.stdout + run.stderr


# ------------------------------------------------------------------ the findings' inputs

FINDING_INPUTS = [
    # (finding, reader, seed, index, start of the mutation's description, still open in)
    ("F1", "mesh_ply", 12, 66, "number '20' at 51 -> '--1'", None),
    ("F2", "labels_ply", 12, 44, "bytes ffffffffffffffff written at offset 274", None),
    ("F3", "aggregation", 12, 140, "json ['segGroups'][0]['objectId'] = raw 'Infinity'", None),
    ("F4", "scan_record", 12, 234, "json ['scan'] deleted", None),
    ("F5", "scan_record_resume", 12, 40, "json ['frames'] = 0.5", None),
    ("F5", "scan_record_resume", 12, 57, "json ['keyframes'][1] = [[0.0", None),
    ("F5", "scan_record_resume", 12, 337, "bytes 1172..1176 deleted; json <root> = 1844", None),
]  # fmt: skip
"""The first fuzz input of each finding in files of other changes (docs/reliability.md): each
must now be read or refused naming the file; the open ones are xfail(strict)."""


def _finding_params() -> list:
    params = []
    for finding, reader, seed, index, mutation, open_in in FINDING_INPUTS:
        reason = f"finding {finding} ({open_in}) is not fixed yet" if open_in else None
        marks = [pytest.mark.xfail(strict=True, reason=reason)] if reason else []
        params.append(pytest.param(reader, seed, index, mutation, marks=marks,
                                   id=f"{finding}-{reader}-{index}"))  # fmt: skip
    return params


@pytest.mark.parametrize(("name", "seed", "index", "mutation"), _finding_params())
def test_the_inputs_of_each_finding_are_read_or_refused_naming_the_file(
    name, seed, index, mutation, fuzz_folders
):
    seeds, inputs = fuzz_folders
    reader = READERS[name]
    _, described = fuzz.make_input(reader, seeds.folder(reader), seed, index)
    assert described.startswith(mutation)  # the mutators still make the input of the finding
    report = fuzz.run_reader(reader, seeds, inputs, 1, seed, start=index)
    assert report.failures == 0, "\n" + fuzz.format_groups([report])
