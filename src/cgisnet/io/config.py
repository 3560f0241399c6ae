"""Typed configs: one strict loader, dotted overrides, and the field list of `--help-config`.

Every step's configuration is a (nested) frozen dataclass with a docstring per field. This module
turns plain data into those dataclasses and back, for all of them:

- `config_to_dict(cfg)`: plain JSON-able data (tuples become lists);
- `config_from_dict(cls, data, source)`: the dataclass, built by `dacite` with strict typing; an
  unknown key, a wrong type or a value the dataclass refuses is a `ConfigError` naming the key;
- `apply_override(data, "a.b=value")`: one `--set` (the value is read as JSON when it parses,
  e.g. `3`, `1e-3`, `true`, `null`, `[2, 3, 4]`, else taken as a string);
- `resolve_config(cls, preset, file, sets)`: a preset, then a JSON file, then each `--set`;
- `field_help(cls)`: every field with its type, default and docstring (`--help-config`).

The command-line options that use them are `cgisnet.cli.options`'.

The resolution order is preset, then `--config` (merged key by key), then each `--set` in turn.
"""

from __future__ import annotations

import ast
import dataclasses
import inspect
import json
import math
import textwrap
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import dacite

from cgisnet.io.errors import ConfigError
from cgisnet.io.jsonio import JSON_LIMITS, read_json


def _int_as_float(value: Any) -> Any:
    """JSON writes 1e-3 as a float but 2 as an int: an int is a fine float; anything else is
    left for dacite to refuse with the field's name."""
    return float(value) if isinstance(value, int) and not isinstance(value, bool) else value


_DACITE = dacite.Config(strict=True, cast=[tuple, Path], type_hooks={float: _int_as_float})


def config_to_dict(cfg: Any) -> Any:
    """A config dataclass (or a value inside one) as plain JSON-able data."""
    if dataclasses.is_dataclass(cfg) and not isinstance(cfg, type):
        return {f.name: config_to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, list | tuple):
        return [config_to_dict(v) for v in cfg]
    if isinstance(cfg, Mapping):
        return {str(k): config_to_dict(v) for k, v in cfg.items()}
    if isinstance(cfg, Path):
        return cfg.as_posix()
    return cfg


def _nested_type(tp: Any) -> type | None:
    """The dataclass inside a field type (`X` or `X | None`), if any."""
    if dataclasses.is_dataclass(tp):
        return tp
    for arg in typing.get_args(tp):
        if dataclasses.is_dataclass(arg):
            return arg
    return None


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _check_keys(cls: type, data: Any, where: str, source: str) -> None:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{source}: {where or 'config'}: expected an object of {cls.__name__}")
    names = [f.name for f in dataclasses.fields(cls)]
    for key in data:
        if key not in names:
            raise ConfigError(f"{source}: unknown key {where}{key!r} (known: {', '.join(names)})")
    hints = _hints(cls)
    for key, value in data.items():
        nested = _nested_type(hints[key])
        if nested is not None and value is not None:
            _check_keys(nested, value, f"{where}{key}.", source)


def config_from_dict(cls: type, data: Any, source: str = "config") -> Any:
    """`cls` built from plain data, strictly (see the module docstring): every number finite,
    no `true` where an integer is asked for (`check_values`), then each section's own checks."""
    _check_keys(cls, data, "", source)
    try:
        _check_plain(cls, data, "")
        cfg = dacite.from_dict(cls, dict(data), _DACITE)
    except dacite.DaciteError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    except (ValueError, TypeError) as exc:  # a dataclass's own checks (__post_init__)
        where = _refusing_section(cls, data)
        raise ConfigError(f"{source}: {where + ': ' if where else ''}{exc}") from None
    return cfg


def _allows(tp: Any, kind: type) -> bool:
    """Whether a field type admits values of `kind` (bool: only where bool or Any is named)."""
    if tp is Any or tp is kind:
        return True
    return any(_allows(arg, kind) for arg in typing.get_args(tp) if arg is not Ellipsis)


def _items_type(tp: Any) -> Any:
    """The element type of a `tuple[X, ...]` / `list[X]` field (Any when unknown)."""
    for option in (tp, *typing.get_args(tp)):
        if typing.get_origin(option) in (tuple, list):
            args = [a for a in typing.get_args(option) if a is not Ellipsis]
            return args[0] if len(args) == 1 else Any
    return Any


def _check_leaf(tp: Any, value: Any, name: str) -> None:
    if isinstance(value, bool):
        if not _allows(tp, bool):
            kind = str(getattr(tp, "__name__", None) or tp).replace("typing.", "")
            raise ValueError(f"{name}: expected {kind}, found {json.dumps(value)}")
    elif isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, found {value}")
    elif isinstance(value, list | tuple):
        for i, item in enumerate(value):
            _check_leaf(_items_type(tp), item, f"{name}[{i}]")
    elif isinstance(value, Mapping):
        for key, item in value.items():
            _check_leaf(Any, item, f"{name}.{key}")


def _check_plain(cls: type, data: Mapping, where: str) -> None:
    """`check_values` on plain data, before it is built (naming section and field)."""
    hints = _hints(cls)
    for key, value in data.items():
        nested = _nested_type(hints[key])
        if nested is not None and isinstance(value, Mapping):
            _check_plain(nested, value, f"{where}{key}.")
        else:
            _check_leaf(hints[key], value, f"{where}{key}")


def check_values(cfg: Any) -> None:
    """Every number of a config dataclass finite, no bool where the field is none (JSON `true`
    is a Python int): a ValueError naming the field (`config_from_dict` checks the plain data
    the same way; a `__post_init__` calls this for configs built in code)."""
    hints = _hints(type(cfg))
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            check_values(value)
        else:
            _check_leaf(hints[f.name], value, f.name)


def _refusing_section(cls: type, data: Mapping, where: str = "") -> str:
    """The dotted name of the innermost section whose own checks refuse its values ("" = the
    top level): a nested `__post_init__` does not know where it sits, the user needs to."""
    hints = _hints(cls)
    for key, value in data.items():
        nested = _nested_type(hints[key])
        if nested is None or not isinstance(value, Mapping):
            continue
        try:
            dacite.from_dict(nested, dict(value), _DACITE)
        except dacite.DaciteError:
            continue
        except (ValueError, TypeError):
            return _refusing_section(nested, value, f"{where}{key}.") or f"{where}{key}"
    return ""


def parse_value(text: str, name: str = "--set value") -> Any:
    """A `--set` value: JSON when it parses (numbers, true/false/null, lists, objects), else the
    string itself; `none` / `True` / `False` are accepted too."""
    lowered = {"none": None, "true": True, "false": False}
    if text.strip().lower() in lowered:
        return lowered[text.strip().lower()]
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text
    except (ValueError, RecursionError) as exc:  # valid JSON past Python's limits
        shown = f"{text[:20]!r}… ({len(text)} characters)" if len(text) > 40 else repr(text)
        raise ConfigError(f"{name}: expected {JSON_LIMITS}, found {shown}: {exc}"[:300]) from None


def apply_override(cls: type, data: dict, assignment: str) -> dict:
    """`data` with one `a.b=value` applied (a new dict); the path must name a field of `cls`."""
    path, sep, text = assignment.partition("=")
    if not sep or not path.strip():
        raise ConfigError(f"--set {assignment!r}: expected KEY=VALUE, e.g. optimiser.lr=1e-3")
    keys = path.strip().split(".")
    out = json.loads(json.dumps(data))  # a deep copy of plain data
    node, kind = out, cls
    for depth, key in enumerate(keys):
        names = [f.name for f in dataclasses.fields(kind)] if kind is not None else []
        if key not in names:
            where = ".".join(keys[:depth]) or "the config"
            raise ConfigError(
                f"--set {path}: {where} has no field {key!r} (fields: {', '.join(names)})"
            )
        if depth == len(keys) - 1:
            node[key] = parse_value(text, f"--set {path}")
            break
        kind = _nested_type(_hints(kind)[key])
        if kind is None:
            raise ConfigError(f"--set {path}: {'.'.join(keys[: depth + 1])} is not a section")
        if not isinstance(node.get(key), dict):
            node[key] = config_to_dict(kind())
        node = node[key]
    return out


def _merge(base: dict, update: Mapping) -> dict:
    out = dict(base)
    for key, value in update.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = value
    return out


def read_config_file(path: str | Path) -> dict:
    """The config held by a JSON file: a bare config object, or a run / build record whose
    `config` key holds it (so a run's `config.json` re-runs it)."""
    doc = read_json(path, "a config file")
    if isinstance(doc, dict) and isinstance(doc.get("config"), dict):
        return doc["config"]
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a JSON object holding a config")
    return doc


def resolve_config(
    cls: type, base: Any, config_file: str | Path | None = None, sets: Sequence[str] = ()
) -> Any:
    """`base` (a preset), then the file's keys, then each `--set`, checked strictly."""
    data = config_to_dict(base)
    source = "preset"
    if config_file is not None:
        data = _merge(data, read_config_file(config_file))
        source = str(config_file)
    for assignment in sets:
        data = apply_override(cls, data, assignment)
    return config_from_dict(cls, data, source if not sets else f"{source} + --set")


def field_docs(cls: type) -> dict[str, str]:
    """The docstring written under each field of a dataclass (empty where there is none)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs: dict[str, str] = {}
    for node, after in zip(body, [*body[1:], None], strict=True):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            if isinstance(after, ast.Expr) and isinstance(after.value, ast.Constant):
                docs[node.target.id] = " ".join(str(after.value.value).split())
    return docs


def field_help(
    cls: type, prefix: str = "", preset: tuple[str, Any] | None = None, defaults: Any = None
) -> str:
    """Every field of `cls` (nested sections flattened to dotted names) with type, default, doc;
    with `preset` = (name, config), also each field's value in that preset where it differs.
    `defaults`: the instance whose values are the defaults (None: `cls()`; a nested section's
    defaults are its parent's default value, not its own class's)."""
    lines = []
    defaults = cls() if defaults is None else defaults
    docs, hints = field_docs(cls), _hints(cls)
    for f in dataclasses.fields(cls):
        nested = _nested_type(hints[f.name])
        if nested is not None:
            lines.append(f"{prefix}{f.name}.  ({nested.__name__}) {docs.get(f.name, '')}".rstrip())
            inner = None if preset is None else (preset[0], getattr(preset[1], f.name))
            lines.append(field_help(nested, f"{prefix}{f.name}.", inner, getattr(defaults, f.name)))
            continue
        value = json.dumps(config_to_dict(getattr(defaults, f.name)))
        type_name = getattr(hints[f.name], "__name__", None) or str(hints[f.name])
        in_preset = ""
        if preset is not None:
            preset_value = json.dumps(config_to_dict(getattr(preset[1], f.name)))
            if preset_value != value:
                in_preset = f", preset {preset[0]}: {preset_value}"
        lines.append(
            f"{prefix}{f.name} ({type_name.replace('typing.', '')}, default {value}{in_preset})"
        )
        if docs.get(f.name):
            lines.append(
                textwrap.fill(docs[f.name], 96, initial_indent="    ", subsequent_indent="    ")
            )
    return "\n".join(lines)
