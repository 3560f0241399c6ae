"""`cgisnet import-checkpoint IN --out OUT`: an official CGiS-Net checkpoint → a cgisnet one.

    cgisnet import-checkpoint results/Log_2021-06-16_02-42-30 --out stage1.pt
    cgisnet import-checkpoint results/Recog_Log_2021-07-29_17-53-02 --out cgisnet.pt

IN is an official log folder (its `checkpoints/current_chkp.tar`, else its last `chkp_*.tar`) or
a `.tar` in one; its `parameters.txt` is read beside it. A stage-1 log gives a stage-1 checkpoint
(`train-place --stage1`), a stage-2 log a place checkpoint (`evaluate --method`), its encoder
from the stage-1 log its parameters name (`KPlog`) or `--stage1`. Only tensors and plain
containers are unpickled (`methods.cgisnet.authors_import`).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("source", type=Path, metavar="IN", help="official log folder or .tar")
    parser.add_argument("--out", type=Path, required=True, help="cgisnet checkpoint to write")
    parser.add_argument(
        "--stage1",
        type=Path,
        help="stage 2 only: the stage-1 log folder or .tar of its encoder (default: the KPlog "
        "its parameters.txt names, looked for beside its log)",
    )
    parser.add_argument(
        "--neighbor-limits",
        type=Path,
        metavar="PKL",
        help="the release's neighbors_limits.pkl: cut neighbourhoods to its calibrated limits, "
        "as the official test batches were (default: keep every neighbour in the radius)",
    )


def run(args: argparse.Namespace) -> int:
    from cgisnet.methods.cgisnet.authors_import import import_checkpoint, summary_line

    done = import_checkpoint(args.source, args.out, args.stage1, args.neighbor_limits)
    print(summary_line(done))
    return 0
