"""The whole pipeline as numbered, idempotent steps: what `cgisnet demo` and `cgisnet bench` run.

Every step calls the library function behind a `cgisnet` command (the same a user runs, with the
same presets) and skips or resumes what a previous run finished, so a run killed half-way and
started again completes the job with the same result:

1. `synth`               a synthetic world in ScanNet's layout, unless a ScanNet-layout folder of
                         the user's is given (then that folder is used as it is)
2. `build`               ScanNetPR from it (keyframes, crops, tuples, evaluation ground truth)
3. `train-segmentation`  stage 1 (and a second stage 1 without colour when an ablation needs one)
4. `train-place`         stage 2: CGiS-Net, "w/o semantics" and any ablation presets
5. baselines             each "METHOD:PRESET" of `baselines` trained through the method registry
                         (e.g. the SIFT + BoW vocabulary, PointNetVLAD)
6. `evaluate`            the paper's protocol on each split in `splits`: the baselines, CGiS-Net,
                         and the references that need no learning (a histogram, random)
7. `report`              Table I, Recall@K plot, top-1 figure, HTML browser (first split)
8. results document      with `results_md`: recalls on every split, learning curves, failures

`config` (`PipelineConfig` and the `demo` / `bench` presets), `steps` (timed steps), `training`,
`run` (`run_pipeline`).
"""
