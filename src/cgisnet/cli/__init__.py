"""The `cgisnet` command: one subcommand per step.

Each subcommand lives in its own module, which exposes `add_arguments(parser)` and `run(args) -> int`;
this file only wires them up (modules are imported lazily so `cgisnet --help` stays fast) and is
the one error path: a `CgisnetError` (bad input, bad config, missing file) becomes one line on
stderr and exit code 1, and so does what the machine does to a run (a full disk, a worker killed
by the system); Ctrl-C exits 130 with one line; anything else is a bug and raises with its
traceback.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
from concurrent.futures.process import BrokenProcessPool

from cgisnet.cli.options import CONFIG_ONLY_FLAGS, print_error, relax_required
from cgisnet.io.atomic import DISK_FULL_ERRNOS
from cgisnet.io.errors import CgisnetError, ResourceError, disk_full

# name -> (module, one-line help)
COMMANDS: dict[str, tuple[str, str]] = {
    "synth": ("cgisnet.cli.synth", "generate a synthetic indoor world in ScanNet's layout"),
    "import-rgbd": (
        "cgisnet.cli.import_rgbd",
        "import a posed RGB-D sequence as a ScanNet-layout scan",
    ),
    "build": ("cgisnet.cli.build", "build the ScanNetPR place-recognition dataset from scans"),
    "import-checkpoint": (
        "cgisnet.cli.import_checkpoint",
        "convert an official CGiS-Net checkpoint (stage 1 or 2) into a cgisnet one",
    ),
    "train-segmentation": (
        "cgisnet.cli.train_segmentation",
        "stage 1: train the KPConv encoder-decoder for semantic segmentation",
    ),
    "train-place": (
        "cgisnet.cli.train_place",
        "stage 2: train the CGiS-Net place head on the frozen encoder",
    ),
    "train-bow": (
        "cgisnet.cli.train_bow",
        "baseline: learn the SIFT + BoW vocabulary on a split's keyframe images",
    ),
    "train-netvlad": (
        "cgisnet.cli.train_netvlad",
        "baseline: train NetVLAD on the keyframe images (VGG16 trunk, cached conv5 maps)",
    ),
    "train-point": (
        "cgisnet.cli.train_point",
        "baseline: train a point-cloud baseline (PointNetVLAD, MinkLoc3D, Indoor DH3D)",
    ),
    "extract": ("cgisnet.cli.extract", "descriptors of a split's keyframes"),
    "evaluate": ("cgisnet.cli.evaluate", "the paper's protocol -> results.json"),
    "query": ("cgisnet.cli.query", "top-k places of a cloud from a saved database"),
    "upgrade-database": (
        "cgisnet.cli.upgrade_database",
        "store a place database's registration keypoints (a database saved before re-ranking)",
    ),
    "demo": ("cgisnet.cli.demo", "run the whole pipeline on a generated world"),
    "bench": ("cgisnet.cli.bench", "the pipeline at benchmark scale (results document)"),
    "study": ("cgisnet.cli.study", "the data-scaling study: the pipeline at growing train sets"),
    "report": ("cgisnet.cli.report", "tables, plots and figures from results.json"),
}


def build_parser(command: str | None = None, config_only: bool = False) -> argparse.ArgumentParser:
    """The parser; only the module of `command` (if any) is imported to add its arguments. With
    `config_only` (`--help-config` / `--show-config` given) none of its arguments is required."""
    parser = argparse.ArgumentParser(
        prog="cgisnet", description="Indoor place recognition from RGB point clouds (CGiS-Net)."
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument(
        "--threads",
        type=int,
        default=DEFAULT_THREADS,
        metavar="N",
        help=f"torch CPU threads outside the training loops (default {DEFAULT_THREADS}; "
        "training uses its config's loop.num_threads)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        p.set_defaults(_module=module)
        if name == command:
            importlib.import_module(module).add_arguments(p)
            if config_only:
                relax_required(p)
    return parser


DEFAULT_THREADS = 1
"""The CPU thread policy: one torch thread unless asked for more. OpenMP threads wait for each
other: beside one busy process a 2-thread stage-2 epoch ran 13x slower on 2 cores, a 1-thread one
0.98x (`benchmarks/bench_threads.py`, docs/benchmarks.md)."""


def _chosen_command(argv: list[str]) -> str | None:
    """The first word that is neither an option nor the value of `--threads`."""
    words = iter(argv)
    for word in words:
        if word == "--threads":
            next(words, None)
        elif not word.startswith("-"):
            return word
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    config_only = any(flag in argv for flag in CONFIG_ONLY_FLAGS)
    parser = build_parser(_chosen_command(argv), config_only)
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(levelname)s %(name)s: %(message)s",
    )
    logging.getLogger("faiss.loader").setLevel(logging.WARNING)  # "Loading faiss with AVX2…"
    if args.threads < 1:
        parser.error(f"--threads must be >= 1, got {args.threads}")
    import torch

    torch.set_num_threads(args.threads)
    try:
        return int(importlib.import_module(args._module).run(args) or 0)
    except CgisnetError as exc:  # the user's input, config or paths: one line, not a traceback
        print_error(args.command, exc)
        return 1
    except OSError as exc:  # a full disk met outside the atomic writers (faiss, a folder swap)
        if exc.errno not in DISK_FULL_ERRNOS:
            raise
        print_error(args.command, disk_full(exc.filename or _out_of(args)))
        return 1
    except BrokenProcessPool:  # a worker killed by the system (the OOM killer, kill -9)
        print_error(args.command, WORKER_DIED)
        return 1
    except KeyboardInterrupt:  # Ctrl-C: what was written is whole (atomic writes); no traceback
        print(
            f"cgisnet {args.command}: interrupted; files written so far are complete, "
            "and running the command again resumes or redoes the rest",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED


EXIT_INTERRUPTED = 130
"""The shell's status for a command stopped by SIGINT (128 + 2)."""

WORKER_DIED = ResourceError(
    "a worker process died (killed by a signal, e.g. the out-of-memory killer); what was "
    "finished is kept: run the command again, with fewer --workers if memory is short"
)


def _out_of(args: argparse.Namespace) -> str:
    """The output the command was writing (its --out, else the current folder)."""
    return str(getattr(args, "out", None) or getattr(args, "database", None) or ".")
