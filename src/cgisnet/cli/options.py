"""The options every command shares, generated from the typed configs (`cgisnet.io.config`).

- `add_config_arguments(parser, presets, default)` / `config_from_args(args, cls, presets)`:
  `--preset`, `--config FILE` and `--set a.b=value`, plus `--show-config` (the resolved config as
  JSON) and `--help-config` (every field with its type, default, preset value and docstring).
  Both `--show-config` and `--help-config` work without a command's other required arguments
  (`relax_required`).
- `add_run_arguments` (`--device`, `--no-resume`, `--quiet`: the training commands),
  `add_method_arguments` (`--method`, `--device`, `--no-progress`: extract, evaluate, query),
  `check_device`.
- `print_error`: the one-line form of a user's error.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from cgisnet.io.config import config_to_dict, field_help, resolve_config
from cgisnet.io.errors import ConfigError

CONFIG_ONLY_FLAGS = ("--help-config", "--show-config")
"""Flags that print a config and exit: the command's other required arguments are not needed."""


def add_config_arguments(
    parser: argparse.ArgumentParser, presets: Mapping[str, Any] | None, default: str | None
) -> None:
    """`--preset` (when there are presets), `--config`, `--set`, `--show-config`, `--help-config`."""
    if presets:
        parser.add_argument(
            "--preset",
            choices=sorted(presets),
            default=default,
            help=f"starting configuration (default {default})",
        )
    parser.add_argument(
        "--config", type=Path, help="JSON config (or a run's config.json) applied on the preset"
    )
    parser.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="change one field, e.g. --set optimiser.lr=1e-3 (repeatable; --help-config lists "
        "every field)",
    )
    parser.add_argument(
        "--show-config", action="store_true", help="print the resolved config as JSON and exit"
    )
    parser.add_argument(
        "--help-config", action="store_true", help="list every config field and exit"
    )


def config_from_args(args: argparse.Namespace, cls: type, presets: Mapping[str, Any]) -> Any:
    """The config the options ask for; prints it (or the field list) and exits when asked."""
    name = getattr(args, "preset", None)
    base = presets[name] if name is not None else cls()
    if getattr(args, "help_config", False):
        print(field_help(cls, preset=(name, base) if name is not None else None))
        raise SystemExit(0)
    cfg = resolve_config(cls, base, args.config, args.set)
    if getattr(args, "show_config", False):
        print(json.dumps(config_to_dict(cfg), indent=2, sort_keys=True))
        raise SystemExit(0)
    return cfg


def print_error(command: str, exc: BaseException) -> None:
    """The one-line form every command prints for a user's error."""
    print(f"cgisnet {command}: error: {exc}", file=sys.stderr)


def relax_required(parser: argparse.ArgumentParser) -> None:
    """Make every argument of `parser` optional (for `--help-config` / `--show-config`, which
    print and exit before anything else is read)."""
    for action in parser._actions:
        if action.option_strings:
            action.required = False
        elif action.nargs in ("+", None) and action.dest not in ("help",):
            action.nargs = "?" if action.nargs is None else "*"
            action.default = [] if action.nargs == "*" else None
    for group in parser._mutually_exclusive_groups:
        group.required = False


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """--device, --no-resume, --quiet (the training commands)."""
    parser.add_argument("--device", default="auto", help="auto, cpu or cuda[:i] (default auto)")
    parser.add_argument(
        "--no-resume", action="store_true", help="start over even if RUN/last.pt exists"
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def add_method_arguments(parser: argparse.ArgumentParser, required: bool = True) -> None:
    """--method, --device, --no-progress (shared by extract, evaluate and query)."""
    parser.add_argument(
        "--method",
        required=required,
        help="'random', 'histogram', a SIFT + BoW vocabulary (.npz) or a trained checkpoint",
    )
    parser.add_argument("--device", default="auto", help="cpu, cuda, cuda:N or auto (checkpoints)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def check_device(name: str) -> str:
    """`--device` as given, when it is one the commands can run on (auto, cpu, cuda, cuda:N);
    torch knows more device types (mps, meta, …) that would fail deep in a run."""
    kind, _, index = name.partition(":")
    if name in ("auto", "cpu", "cuda") or (kind == "cuda" and index.isdigit()):
        return name
    raise ConfigError(f"--device {name!r}: expected auto, cpu, cuda or cuda:N")


def with_rerank_k(cfg: Any, k: int) -> Any:
    """`cfg` (a config with a `rerank` section) with `rerank.k = k`: what `--rerank K` means,
    checked as `--set rerank.k=K` would be."""
    from dataclasses import replace

    try:
        return replace(cfg, rerank=replace(cfg.rerank, k=k))
    except ValueError as exc:
        raise ConfigError(f"--rerank {k}: {exc}") from None
