"""`cgisnet demo`'s preset and flags (the run itself is measured, not tested: README)."""

from __future__ import annotations

import argparse

from cgisnet.demo import DEMO, add_arguments, pipeline_config
from cgisnet.pipeline import point_inputs, point_runs


def parse(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(list(argv))


def test_the_demo_trains_pointnetvlad_on_the_builders_4096_point_clouds():
    cfg = pipeline_config(parse(), DEMO)
    assert cfg.point_baselines == ("pointnetvlad:demo",)
    assert point_inputs(point_runs(cfg)) == {"points4096"}  # the 8,192-point clouds are not built


def test_point_baselines_flag_alone_leaves_them_out_and_takes_others():
    assert pipeline_config(parse("--point-baselines"), DEMO).point_baselines == ()
    cfg = pipeline_config(parse("--point-baselines", "pointnetvlad:tiny", "dh3d:demo"), DEMO)
    assert point_runs(cfg) == {"pointnetvlad": "tiny", "dh3d": "demo"}
