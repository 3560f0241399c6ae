"""Plot, figure, thumbnails, HTML page and the `cgisnet report` command write real files."""

from __future__ import annotations

import re

import numpy as np
from PIL import Image

from cgisnet.cli import main
from cgisnet.report.figures import cloud_raster, top1_figure, view_coordinates
from cgisnet.report.html import write_query_page
from cgisnet.report.plots import plot_recall_at_k, recall_curve
from cgisnet.report.write import pick_pairs
from cgisnet.retrieval.results import read_results


def is_png(path, min_side=50):
    with Image.open(path) as img:
        return img.format == "PNG" and min(img.size) >= min_side


def test_recall_plot(evaluated, tmp_path):
    runs = [read_results(p) for p in evaluated[0]]
    ks, rec = recall_curve(runs[0])
    assert ks == [1, 2, 3, 5, 10, 25] and rec[0] == 100 * runs[0]["recall_at_k"]["1"]
    path = plot_recall_at_k(runs, tmp_path / "plot.png")
    assert path.stat().st_size > 5000 and is_png(path, 300)


def test_raster_zbuffer_vs_loop():
    rng = np.random.default_rng(0)
    xyz = rng.uniform(-1, 1, (400, 3))
    rgb = rng.integers(0, 256, (400, 3)).astype(np.uint8)
    img = cloud_raster(xyz, rgb, size_px=24, splat_px=1)
    # Reference: per point, nearest (smallest depth) wins each pixel.
    u, v, depth, _ = view_coordinates(xyz, None)
    span = max(u.max() - u.min(), v.max() - v.min())
    scale = (24 - 1 - 4) / span
    off = (23 - scale * np.array([u.max() - u.min(), v.max() - v.min()])) / 2
    best = {}
    for k in range(400):
        c = int(np.clip(np.round((u[k] - u.min()) * scale + off[0]), 0, 23))
        r = int(np.clip(np.round((v[k] - v.min()) * scale + off[1]), 0, 23))
        if (r, c) not in best or depth[k] < depth[best[(r, c)]]:
            best[(r, c)] = k
    want = np.full((24, 24, 3), 255, np.uint8)
    for (r, c), k in best.items():
        want[r, c] = rgb[k]
    assert (img == want).all()


def test_perspective_view_puts_far_points_closer_to_centre():
    xyz = np.array([[1.0, 0, -1.0], [1.0, 0, 1.0]])  # same x, the second 2 m farther
    u, _, depth, shrink = view_coordinates(xyz, np.array([0, 0, 2.0]))
    assert u[0] == 1.0 and u[1] == 1.0 / 3.0 and depth.tolist() == [1.0, 3.0]
    assert shrink.tolist() == [1.0, 3.0]  # splats of far points are drawn smaller


def test_top1_figure(evaluated, tmp_path):
    paths, _root = evaluated
    r = read_results(paths[1])
    pairs = pick_pairs(r, 2)
    assert {p.success for p in pairs} == {True, False}  # the noisy run has both
    path = top1_figure(pairs, tmp_path / "top1.png", title="t")
    assert path.stat().st_size > 5000 and is_png(path, 300)


def test_html_lists_every_query_failures_first(evaluated, tmp_path):
    paths, _root = evaluated
    r = read_results(paths[1])
    page = write_query_page(r, tmp_path / "page", thumbnail_limit=4).read_text()
    rows = re.findall(r'<tr class="query (success|failure)" id="q(\d+)">', page)
    assert sorted(int(i) for _, i in rows) == list(range(len(r["queries"])))
    kinds = [k for k, _ in rows]
    assert kinds == sorted(kinds)  # "failure" < "success": failures first
    n_fail = sum(1 for q in r["queries"] if not q["success"][0])
    assert kinds.count("failure") == n_fail > 0
    for q in r["queries"]:
        assert f'<div class="qid">{q["id"]}</div>' in page
    thumbs = list((tmp_path / "page" / "thumbs").glob("*.png"))
    assert 4 <= len(thumbs) <= 4 * 6 and all(is_png(t, 90) for t in thumbs)
    assert page.count('class="missing"') > 0  # queries past the limit have placeholders


def test_report_command(evaluated, tmp_path):
    paths, _root = evaluated
    out = tmp_path / "report"
    args = ["report", *map(str, paths), "--out", str(out), "--set", "thumbnail_limit=2"]
    assert main(args) == 0
    md = (out / "report.md").read_text()
    assert "61.12" in md and "cgisnet_no_colour" in md
    assert is_png(out / "recall_at_k.png")
    for name in ("cgisnet_tiny_test", "cgisnet_no_colour_tiny_test"):
        assert is_png(out / name / "top1.png")
        assert (out / name / "index.html").stat().st_size > 1000
        assert f"{name}/top1.png" in md


def test_report_without_clouds_still_writes_tables(evaluated, tmp_path):
    paths, _ = evaluated
    out = tmp_path / "report"
    assert (
        main(["report", str(paths[0]), "--out", str(out), "--set", f"data_root={tmp_path / 'x'}"])
        == 0
    )
    assert (out / "report.md").is_file() and is_png(out / "recall_at_k.png")
    assert not (out / "cgisnet_tiny_test" / "top1.png").exists()
    assert "no cloud" in (out / "cgisnet_tiny_test" / "index.html").read_text()
