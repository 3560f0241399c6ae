"""The config options of the training commands, from the method registry.

A training command trains one registered method (`train-place`: cgisnet, `train-netvlad`: netvlad,
`train-point --method M`: a point baseline); its `--preset` names one of that method's presets and
`--config` / `--set` / `--help-config` / `--show-config` act on the method's config class.
"""

from __future__ import annotations

import argparse
from typing import Any

from cgisnet.cli.options import add_config_arguments, config_from_args
from cgisnet.io.errors import ConfigError
from cgisnet.methods.method import Method
from cgisnet.methods.registry import get_method


def add_method_config_arguments(parser: argparse.ArgumentParser, name: str) -> None:
    """`--preset` (the method's presets, its default), `--config`, `--set`, `--help-config`…"""
    method = get_method(name)
    add_config_arguments(parser, method.presets, method.default_preset)


def add_choice_config_arguments(parser: argparse.ArgumentParser, names: tuple[str, ...]) -> None:
    """`--method` (one of `names`) and `--preset` (one of that method's presets), `--config`,
    `--set`, `--help-config`, `--show-config`."""
    parser.add_argument("--method", required=True, choices=names, help="which method to train")
    choices = "; ".join(f"{n}: {', '.join(sorted(get_method(n).presets))}" for n in sorted(names))
    parser.add_argument(
        "--preset", help=f"the method's starting configuration (default: its default; {choices})"
    )
    add_config_arguments(parser, None, None)


def method_config(args: argparse.Namespace, name: str | None = None) -> tuple[Method, Any]:
    """(method, resolved config) of the arguments: the method `name`, or the one `--method`
    names; prints and exits for --show-config / --help-config."""
    name = name or getattr(args, "method", None)
    if name is None:
        raise ConfigError("give --method")
    method = get_method(name)
    if getattr(args, "preset", None) is None:
        args.preset = method.default_preset
    if args.preset not in method.presets:
        raise ConfigError(
            f"--preset {args.preset!r}: {name} has the presets {', '.join(sorted(method.presets))}"
        )
    return method, config_from_args(args, method.config_cls, method.presets)
