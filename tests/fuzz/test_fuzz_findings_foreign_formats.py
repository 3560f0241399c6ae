"""The fuzz inputs behind findings F1–F4 of docs/reliability.md (2,000 inputs per reader, seed
12), replayed: each was an `other` outcome (a traceback for the user) and must now be read or
refused naming the file."""

from __future__ import annotations

import pytest

FOUND = {
    "mesh_ply:66": "F1: PLY header count '--1' → ValueError",
    "mesh_ply_ascii:26": "F1",
    "labels_ply:124": "F1",
    "cloud_ply:98": "F1",
    "labels_ply:44": "F2: labels PLY with non-finite positions → cKDTree ValueError",
    "aggregation:140": "F3: objectId Infinity → OverflowError",
    "aggregation:163": "F3: id 1e400 → OverflowError",
    "scan_record:57": "F4: a record without 'scan' → KeyError",
}
SEED = 12


@pytest.mark.parametrize("case", sorted(FOUND))
def test_the_input_behind_a_finding_is_read_or_refused_naming_the_file(case, fuzz_folders):
    from fuzz_readers import READERS

    import fuzz

    name, index = case.split(":")
    seeds, inputs = fuzz_folders
    report = fuzz.run_reader(READERS[name], seeds, inputs, 1, SEED, start=int(index))
    assert report.counts["ok"] + report.counts["named"] == 1, (FOUND[case], report.to_dict())
