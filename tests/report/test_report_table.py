"""Table I: our runs beside the paper's figures, matched by method name."""

from __future__ import annotations

import pytest

from cgisnet.report.table import (
    PAPER_TABLE_I,
    machines_line,
    markdown_report,
    paper_key,
    per_scene_table,
    settings_list,
    table_one,
)
from cgisnet.retrieval.results import read_results


@pytest.mark.parametrize(
    "name, key",
    [
        ("cgisnet", "cgisnet"),
        ("CGiS-Net", "cgisnet"),
        ("CGiS-Net (default)".split(" ")[0], "cgisnet"),
        ("CGiS-Net w/o colour", "cgisnet_no_colour"),
        ("no_color", "cgisnet_no_colour"),
        ("cgisnet-no-geometry", "cgisnet_no_geometry"),
        ("no_semantics", "cgisnet_no_semantics"),
        ("fixed_density", "cgisnet_fixed_density"),
        ("SIFT+BoW", "sift_bow"),
        ("PointNetVLAD", "pointnetvlad"),
        ("Indoor DH3D", "indoor_dh3d"),
        ("MinkLoc3D", "minkloc3d"),
        ("SIFT + BoW", "sift_bow"),
        ("NetVLAD (VGG16-HED, 256-d, lazy quadruplet)", "netvlad"),
        ("NetVLAD (VGG16-HED, 32768-d, triplet)", "netvlad_triplet"),
        ("NetVLAD", "netvlad"),
        ("CGiS-Net (demo)", "cgisnet"),
        ("CGiS-Net (demo, w/o semantics)", "cgisnet_no_semantics"),
        ("CGiS-Net (bench, w/o colour)", "cgisnet_no_colour"),
        ("PointNetVLAD (tiny)", "pointnetvlad"),
        ("MinkLoc3D (demo)", "minkloc3d"),
        ("Indoor DH3D (demo)", "indoor_dh3d"),
        ("my_new_method", None),
    ],
)
def test_paper_key(name, key):
    assert paper_key(name) == key


def test_paper_rows_are_the_papers():
    rows = {r.key: r.recall_percent for r in PAPER_TABLE_I}
    assert rows["cgisnet"] == (61.12, 70.23, 75.06)
    assert rows["netvlad"] == (21.77, 33.81, 41.49)
    assert rows["cgisnet_fixed_density"] == (31.58, 42.29, 48.93)
    assert len(rows) == 10


def test_table_from_two_results_files(evaluated):
    paths, _ = evaluated
    runs = [read_results(p) for p in paths]
    table = table_one(runs)
    lines = table.splitlines()
    # header, rule, one row per paper method and one for the authors'-log NetVLAD (both runs
    # match a row)
    assert len(lines) == 2 + 10 + 1
    ours = [line for line in lines if "(ours:" in line]
    assert len(ours) == 2
    for run, line in zip(runs, ours, strict=True):
        for k in ("1", "2", "3"):
            assert f"{100 * run['recall_at_k'][k]:.2f}" in line
        assert "tiny / test" in line
    assert "61.12 | 70.23 | 75.06" in ours[0] and "39.62 | 50.92 | 56.14" in ours[1]
    assert any(
        line.startswith("| SIFT + BoW | RGB images | — | — | — | — | 16.16") for line in lines
    )
    assert "Paper R@1" in lines[0]


def test_authors_log_rows_are_marked_as_not_the_papers(evaluated):
    paths, _ = evaluated
    run = read_results(paths[0])
    run["method"] = "NetVLAD (VGG16-HED, 32768-d, triplet)"
    lines = table_one([run]).splitlines()
    (ours,) = [line for line in lines if "(ours:" in line]
    assert "authors' log, not in the paper" in ours and "40.57 | 52.55 | 60.14" in ours
    (paper,) = [line for line in lines if line.startswith("| NetVLAD |")]
    assert "21.77 | 33.81 | 41.49" in paper


def test_settings_list_says_how_each_run_was_obtained(evaluated):
    paths, _ = evaluated
    run = read_results(paths[0])
    learned = {**run, "method": "SIFT + BoW"}
    learned["config"] = {
        "describer": {
            "provenance": "vocabulary learnt here on tiny/train (12 images)",
            "settings": {"words": 64, "rootsift": True},
        }
    }
    plain = {**run, "method": "histogram", "config": {"method_spec": "histogram"}}
    text = settings_list([learned, plain])
    first, second = text.splitlines()
    assert first.startswith("- `SIFT + BoW` (tiny / test): vocabulary learnt here on tiny/train")
    assert "words = 64, rootsift = True" in first
    assert "no learning" in second
    assert "How each of our runs was obtained" in markdown_report([learned, plain])


def test_the_report_says_which_machine_evaluated_the_runs(evaluated):
    paths, _ = evaluated
    run = read_results(paths[0])
    assert machines_line([run]) == machines_line([run, {**run, "method": "other"}])
    assert run["machine"]["cpu"] in machines_line([run])
    old = {k: v for k, v in run.items() if k != "machine"}  # a file written before `machine`
    mixed = machines_line([run, {**old, "method": "old"}])
    assert "not recorded (`old`)" in mixed and run["machine"]["cpu"] in mixed
    assert machines_line([run]) in markdown_report([run])


def test_unmatched_method_gets_its_own_row_and_page_labels_datasets(evaluated):
    paths, _ = evaluated
    run = read_results(paths[0])
    run["method"] = "my_new_method"
    table = table_one([run])
    assert "`my_new_method` (no paper row)" in table
    page = markdown_report([run], ["recall_at_k.png"])
    assert "ScanNetPR test (paper, Table I)" in page and "**tiny / test**" in page
    assert "![recall_at_k.png](recall_at_k.png)" in page
    assert "R@25" in page and "Search s/query" in page
    scenes = per_scene_table(run)
    assert scenes.count("\n| scene") == len(run["per_scene"])
