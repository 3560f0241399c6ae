"""Seeded mutators for `scripts/fuzz.py`: bytes, text, JSON and binary header fields.

Every mutator takes the seed file's bytes, a `random.Random` and the reader's `Target` (what is
known about the file's structure) and returns `(new bytes or None, description)`; None means
"delete the file". Descriptions are short and exact enough to reproduce an input by hand
(offsets, values, JSON paths).
"""

from __future__ import annotations

import json
import random
import re
import struct
from collections.abc import Callable
from dataclasses import dataclass, field

Mutation = tuple[bytes | None, str]
Mutator = Callable[[bytes, random.Random, "Target"], Mutation]

INTERESTING_INTS = (0, 1, -1, 0x7F, 0x80, 0xFF, 0x7FFF, 0x8000, 0xFFFF, 2**31 - 1, 2**31,
                    2**32 - 1, 2**32, 10**8, 2**40, 2**63 - 1, 2**63, 2**64 - 1)  # fmt: skip
"""Values written into binary fields (as many low bytes as the field holds)."""

INTERESTING_BYTES = (b"\x00", b"\xff", b"\x7f", b"\x80", b"\x00\x00\x00\x80", b"\xff" * 4,
                     b"\xff\xff\xff\x7f", b"\x00" * 8, b"\xff" * 8,
                     b"\x00\x00\x00\x00\x00\x00\x00\x80", b"\x00\x00\x00\x00\x00\x01\x00\x00",
                     b"\x00\xe1\xf5\x05\x00\x00\x00\x00")  # fmt: skip
"""Byte strings overwritten at random offsets (0, 0xff, 0x7f, 0x80, 2^31, 2^63, 2^40, 10^8)."""

NUMBER_TOKENS = ("nan", "NaN", "inf", "-inf", "-1", "0", "-0", "2147483648", "4294967296",
                 "9223372036854775808", "18446744073709551616", "1e308", "1e400", "-1e400",
                 "1" + "0" * 30, "0.5", "3.7", "abc", "", "0x10", "1,5", "--1", "1e", "\u0661")  # fmt: skip
"""Replacements for a number in a text file (header counts, matrix entries, sizes)."""

JSON_VALUES = (None, True, False, "", "garbage", "../../../etc/passwd", -1, 0, 1, 2**31, 2**63,
               2**64, -(2**63) - 1, 1e308, -1e308, 0.5, float("nan"), float("inf"),
               float("-inf"), [], {}, [1, 2, 3], {"a": 1}, [[0.0] * 3] * 3, "x" * 10_000)  # fmt: skip
"""Replacements for a JSON value (wrong types, huge numbers, non-finite, empty containers)."""

RAW_JSON = ("1" + "0" * 5000, "1e999", "-1e999", "NaN", "Infinity", "[" * 5000 + "]" * 5000,
            '{"a":' * 3000 + "1" + "}" * 3000)  # fmt: skip
"""JSON texts put in place of a value as they are (5000 digits, overflow, deep nesting)."""

_NUMBER_RE = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf)", re.I)


@dataclass
class Target:
    """What the mutators know about a reader's target file."""

    kind: str
    """"binary", "text" (numbers and lines), "json", "ply" (text header + body)."""
    fields: list[tuple[str, int, str]] = field(default_factory=list)
    """Binary fields as (name, byte offset, struct format), e.g. ("frame count", 316, "<Q")."""
    extra: list[tuple[str, Mutator]] = field(default_factory=list)
    """Reader-specific mutators (e.g. a checkpoint's fields), chosen like the generic ones."""


# --------------------------------------------------------------------------- bytes


def bit_flips(data: bytes, rng: random.Random, _t: Target) -> Mutation:
    if not data:
        return b"\x00", "empty file -> one zero byte"
    buf = bytearray(data)
    flips = []
    for _ in range(rng.choice((1, 1, 2, 4, 8))):
        pos, bit = rng.randrange(len(buf)), rng.randrange(8)
        buf[pos] ^= 1 << bit
        flips.append(f"{pos}.{bit}")
    return bytes(buf), f"bit flips at byte.bit {', '.join(flips)}"


def overwrite_bytes(data: bytes, rng: random.Random, _t: Target) -> Mutation:
    value = rng.choice(INTERESTING_BYTES)
    pos = rng.randrange(max(len(data), 1))
    out = data[:pos] + value + data[pos + len(value) :]
    return out, f"bytes {value.hex()} written at offset {pos}"


def truncate(data: bytes, rng: random.Random, _t: Target) -> Mutation:
    keep = rng.choice((0, 1, rng.randrange(len(data) + 1), len(data) - 1, len(data) // 2))
    keep = max(0, min(keep, len(data) - 1))
    return data[:keep], f"truncated to {keep} of {len(data)} bytes"


def duplicate_chunk(data: bytes, rng: random.Random, _t: Target) -> Mutation:
    if not data:
        return data + b"\x00", "one byte appended"
    start = rng.randrange(len(data))
    size = min(rng.choice((1, 4, 16, 256, 4096)), len(data) - start)
    at = rng.randrange(len(data) + 1)
    chunk = data[start : start + size]
    return data[:at] + chunk + data[at:], f"bytes {start}..{start + size} copied to offset {at}"


def delete_chunk(data: bytes, rng: random.Random, _t: Target) -> Mutation:
    if not data:
        return data, "empty file kept"
    start = rng.randrange(len(data))
    size = min(rng.choice((1, 4, 16, 256, 4096)), len(data) - start)
    return data[:start] + data[start + size :], f"bytes {start}..{start + size} deleted"


def empty_file(_data: bytes, _rng: random.Random, _t: Target) -> Mutation:
    return b"", "empty file"


def missing_file(_data: bytes, _rng: random.Random, _t: Target) -> Mutation:
    return None, "file deleted"


def field_edit(data: bytes, rng: random.Random, target: Target) -> Mutation:
    """An interesting value in one known binary field (a count, a size, a compression code)."""
    name, offset, fmt = rng.choice(target.fields)
    size = struct.calcsize(fmt)
    if fmt[-1] in "fd":
        value = rng.choice((float("nan"), float("inf"), float("-inf"), -1.0, 0.0, 1e30, 1e-30))
        packed = struct.pack(fmt, value)
    else:
        value = rng.choice(INTERESTING_INTS)
        packed = (value % 2 ** (8 * size)).to_bytes(size, "little")
    if offset + size > len(data):
        return data, f"{name}: beyond the end, file kept"
    return data[:offset] + packed + data[offset + size :], f"{name} (offset {offset}) = {value!r}"


# --------------------------------------------------------------------------- text


def _header_end(data: bytes, target: Target) -> int:
    """Where the text part ends: the whole file, or the PLY header."""
    if target.kind != "ply":
        return len(data)
    end = data.find(b"end_header")
    return len(data) if end < 0 else end


def number_edit(data: bytes, rng: random.Random, target: Target) -> Mutation:
    """One number of the text replaced (of a binary PLY: a number of its header)."""
    header_end = _header_end(data, target)
    binary_body = target.kind == "ply" and b"format binary" in data[:header_end]
    limit = header_end if binary_body or rng.random() < 0.5 else len(data)
    matches = list(_NUMBER_RE.finditer(data, 0, limit))
    if not matches:
        return bit_flips(data, rng, target)
    m = rng.choice(matches)
    new = rng.choice(NUMBER_TOKENS).encode()
    out = data[: m.start()] + new + data[m.end() :]
    return out, f"number {m.group().decode(errors='replace')!r} at {m.start()} -> {new.decode()!r}"


def _lines(data: bytes) -> list[bytes]:
    return data.split(b"\n")


def line_edit(data: bytes, rng: random.Random, target: Target) -> Mutation:
    """A line deleted, duplicated, swapped with the next, or replaced by garbage."""
    lines = _lines(data[: _header_end(data, target)]) if target.kind == "ply" else _lines(data)
    rest = data[_header_end(data, target) :] if target.kind == "ply" else b""
    if not lines:
        return bit_flips(data, rng, target)
    k = rng.randrange(len(lines))
    op = rng.choice(("delete", "duplicate", "swap", "garbage", "tabs"))
    if op == "delete":
        del lines[k]
    elif op == "duplicate":
        lines.insert(k, lines[k])
    elif op == "swap" and k + 1 < len(lines):
        lines[k], lines[k + 1] = lines[k + 1], lines[k]
    elif op == "garbage":
        lines[k] = rng.choice((b"garbage", b"= =", b"\x00\x01\x02", b"\xff\xfe", b"a" * 10_000))
    else:
        lines[k] = lines[k].replace(b" ", b"\t").replace(b"=", b"\t")
    joined = b"\n".join(lines)
    if target.kind == "ply" and rest and not joined.endswith(b"\n"):
        joined += b"\n"
    return joined + rest, f"line {k + 1}: {op}"


def bad_encoding(data: bytes, rng: random.Random, _t: Target) -> Mutation:
    pos = rng.randrange(len(data) + 1)
    return data[:pos] + b"\xff\xfe\xc3" + data[pos:], f"invalid UTF-8 bytes inserted at {pos}"


# --------------------------------------------------------------------------- JSON


def _paths(node, path=()):
    """Every (path, value) of a parsed JSON document, the root included."""
    yield path, node
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node[:50]):  # long lists: their first entries stand for them
            yield from _paths(v, (*path, i))


def _get(doc, path):
    for p in path:
        doc = doc[p]
    return doc


def _path_text(path) -> str:
    return "".join(f"[{p!r}]" for p in path) or "<root>"


def json_edit(data: bytes, rng: random.Random, target: Target) -> Mutation:
    """One structural edit of the document: a wrong type, a missing or extra key, a huge
    number, a non-finite float, a raw text (5000 digits, deep nesting) in place of a value."""
    if target.kind == "jsonl":
        return _jsonl_edit(data, rng, target)
    try:
        doc = json.loads(data)
    except (ValueError, RecursionError):
        return bit_flips(data, rng, target)
    paths = list(_paths(doc))
    path, value = rng.choice(paths)
    op = rng.choice(("replace",) * 4 + ("delete", "extra", "list", "string", "raw"))
    applicable = {"delete": bool(path), "extra": isinstance(value, dict),
                  "list": isinstance(value, list) and bool(value),
                  "string": isinstance(value, str) and bool(path)}  # fmt: skip
    if not applicable.get(op, True):
        op = "replace"
    raw = None
    parent = _get(doc, path[:-1]) if path else None
    if op == "replace":
        new = rng.choice(JSON_VALUES)
        if path:
            parent[path[-1]] = new
        else:
            doc = new
        desc = f"{_path_text(path)} = {_short(new)}"
    elif op == "delete":
        del parent[path[-1]]
        desc = f"{_path_text(path)} deleted"
    elif op == "extra":
        value["fuzz_extra_key"] = rng.choice(JSON_VALUES)
        desc = f"{_path_text(path)}: extra key"
    elif op == "list":
        choice = rng.choice(("empty", "duplicate", "reverse", "append-null"))
        if choice == "empty":
            value.clear()
        elif choice == "duplicate":
            value.extend(value[: max(1, len(value) // 2)])
        elif choice == "reverse":
            value.reverse()
        else:
            value.append(None)
        desc = f"{_path_text(path)}: list {choice}"
    elif op == "string":
        parent[path[-1]] = rng.choice(("", value * 2, value + "/..", "/" + value, value[:-1]))
        desc = f"{_path_text(path)}: string {_short(parent[path[-1]])}"
    else:
        raw = rng.choice(RAW_JSON)
        if path:
            parent[path[-1]] = "\x00RAW\x00"
        else:
            doc = "\x00RAW\x00"
        desc = f"{_path_text(path)} = raw {_short(raw)}"
    text = json.dumps(doc)
    if raw is not None:
        text = text.replace('"\\u0000RAW\\u0000"', raw)
    return text.encode(), f"json {desc}"


def _jsonl_edit(data: bytes, rng: random.Random, target: Target) -> Mutation:
    """`json_edit` of one line of a JSON-lines file."""
    lines = data.split(b"\n")
    candidates = [k for k, line in enumerate(lines) if line.strip()]
    if not candidates:
        return bit_flips(data, rng, target)
    k = rng.choice(candidates)
    new, desc = json_edit(lines[k], rng, Target("json"))
    lines[k] = new
    return b"\n".join(lines), f"line {k + 1}: {desc}"


def _short(value, n: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= n else f"{text[:n]}… ({len(text)} chars)"


# --------------------------------------------------------------------------- choice

BYTE_MUTATORS: list[tuple[str, Mutator]] = [
    ("bit_flips", bit_flips),
    ("overwrite_bytes", overwrite_bytes),
    ("truncate", truncate),
    ("duplicate_chunk", duplicate_chunk),
    ("delete_chunk", delete_chunk),
]
TEXT_MUTATORS: list[tuple[str, Mutator]] = [
    ("number_edit", number_edit),
    ("number_edit", number_edit),
    ("line_edit", line_edit),
    ("bad_encoding", bad_encoding),
]
RARE_MUTATORS: list[tuple[str, Mutator]] = [("empty_file", empty_file), ("missing", missing_file)]


def mutators_for(target: Target) -> list[tuple[str, Mutator]]:
    """The mutators that apply to `target`, repeated to weight them."""
    chosen = list(BYTE_MUTATORS)
    if target.kind in ("text", "ply", "json", "jsonl"):
        chosen += TEXT_MUTATORS
    if target.kind in ("json", "jsonl"):
        chosen += [("json_edit", json_edit)] * 6
    if target.fields:
        chosen += [("field_edit", field_edit)] * 4
    chosen += target.extra * 3
    return chosen


def mutate(data: bytes, rng: random.Random, target: Target) -> Mutation:
    """One input: usually one mutation, sometimes two or three stacked, rarely empty/missing."""
    if rng.random() < 0.02:
        _name, fn = rng.choice(RARE_MUTATORS)
        return fn(data, rng, target)
    options = mutators_for(target)
    steps = 1 if rng.random() < 0.75 else rng.choice((2, 3))
    descriptions = []
    out: bytes | None = data
    for _ in range(steps):
        _name, fn = rng.choice(options)
        out, desc = fn(out, rng, target)
        descriptions.append(desc)
        if out is None:
            break
    return out, "; ".join(descriptions)
