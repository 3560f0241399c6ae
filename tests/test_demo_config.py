"""`cgisnet demo`'s preset and options (the run itself is measured, not tested: README)."""

from __future__ import annotations

import argparse

from cgisnet.cli.options import config_from_args
from cgisnet.cli.pipeline_options import add_pipeline_arguments
from cgisnet.pipeline.config import DEMO, PRESETS, PipelineConfig
from cgisnet.pipeline.training import baseline_inputs, baseline_runs


def config(*argv: str) -> PipelineConfig:
    parser = argparse.ArgumentParser()
    add_pipeline_arguments(parser, "demo")
    return config_from_args(parser.parse_args(list(argv)), PipelineConfig, PRESETS)


def test_the_demo_trains_pointnetvlad_on_the_builders_4096_point_clouds():
    cfg = config()
    assert cfg == DEMO and cfg.baselines == ("pointnetvlad:demo", "sift_bow:demo")
    # the 8,192-point clouds are not built; SIFT + BoW reads the keyframe images
    assert baseline_inputs(baseline_runs(cfg)) == {"points4096", "images"}


def test_baselines_are_set_as_method_preset_pairs_of_the_registry():
    assert config("--set", "baselines=[]").baselines == ()
    cfg = config("--set", 'baselines=["pointnetvlad:tiny", "dh3d"]')
    assert baseline_runs(cfg) == {"pointnetvlad": "tiny", "dh3d": "paper"}  # dh3d's default
    assert config("--set", "world.seed=3").world.seed == 3
