"""A PLY header, read on its own before plyfile parses the body.

It lets the reader refuse a header that cannot describe the file, before plyfile allocates the
elements: an element count the file is too small to hold (a binary record has a known size; an
ASCII value needs at least one character and one separator) or a property of an unknown type. It
also finds the ASCII value plyfile's `OverflowError` is about, which plyfile does not name.
"""

from __future__ import annotations

import io
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cgisnet.io.errors import FormatError

TYPE_CODES = {
    **dict.fromkeys(("char", "int8", "i1"), "i1"),
    **dict.fromkeys(("uchar", "uint8", "u1", "b1"), "u1"),
    **dict.fromkeys(("short", "int16", "i2"), "i2"),
    **dict.fromkeys(("ushort", "uint16", "u2"), "u2"),
    **dict.fromkeys(("int", "int32", "i4"), "i4"),
    **dict.fromkeys(("uint", "uint32", "u4"), "u4"),
    **dict.fromkeys(("float", "float32", "f4"), "f4"),
    **dict.fromkeys(("double", "float64", "f8"), "f8"),
}
"""Every property type name plyfile accepts → its numpy type code."""

FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")
MAX_HEADER_BYTES = 1 << 20
"""A header is searched for in the file's first MiB (ScanNet's are a few hundred bytes)."""


@dataclass(frozen=True)
class HeaderProperty:
    name: str
    types: tuple[str, ...]
    """(value type,) for a scalar, (length type, value type) for a list."""

    @property
    def is_list(self) -> bool:
        return len(self.types) == 2

    @property
    def fixed_bytes(self) -> int:
        """Binary bytes of the property with an empty list (a scalar, or a list's length)."""
        return np.dtype(TYPE_CODES[self.types[0]]).itemsize


@dataclass(frozen=True)
class HeaderElement:
    name: str
    count: int
    properties: tuple[HeaderProperty, ...]

    @property
    def has_lists(self) -> bool:
        return any(p.is_list for p in self.properties)

    def least_record_bytes(self, binary: bool) -> int:
        """Bytes one record takes at least (binary: exactly, without lists); ASCII: a character and
        a separator per value, with one value per scalar and per list length."""
        if binary:
            return sum(p.fixed_bytes for p in self.properties)
        return 2 * len(self.properties)


@dataclass(frozen=True)
class PlyHeader:
    format: str
    size: int
    """Bytes up to and including the `end_header` line."""
    elements: tuple[HeaderElement, ...]

    @property
    def binary(self) -> bool:
        return self.format != "ascii"


def scan_header(path: Path) -> PlyHeader | None:
    """The header of `path`; None where it is not one this scan understands (plyfile's own parser
    then says what is wrong). A property of an unknown type is a FormatError naming it."""
    with open(path, "rb") as f:
        head = f.read(4096)  # a header is a few hundred bytes: read more only if it is longer
        if not head.startswith(b"ply"):
            return None
        nl = b"\r\n" if head[3:5] == b"\r\n" else head[3:4]
        if nl not in (b"\n", b"\r", b"\r\n"):
            return None
        end_line = re.compile(re.escape(nl) + rb"end_header[ \t]*" + re.escape(nl))
        end = end_line.search(head)
        if end is None:
            head += f.read(MAX_HEADER_BYTES - len(head))
            end = end_line.search(head)
    if end is None:
        return None
    try:
        lines = head[: end.start()].decode("ascii").splitlines()[1:]
    except UnicodeDecodeError:
        return None
    return _parse_lines(path, lines, end.end())


def _parse_lines(path: Path, lines: list[str], size: int) -> PlyHeader | None:
    fmt, elements = None, []
    for line in lines:
        words = line.split()
        keyword = words[0] if words else ""
        if keyword == "format" and len(words) == 3 and words[1] in FORMATS:
            fmt = words[1]
        elif keyword == "element" and len(words) == 3 and _is_int(words[2]):
            elements.append((words[1], int(words[2]), []))
        elif keyword == "property" and elements and len(words) in (3, 5):
            types = tuple(words[2:4] if words[1] == "list" else words[1:2])
            if (words[1] == "list") != (len(words) == 5):
                return None
            elements[-1][2].append(_property(path, elements[-1][0], words[-1], types))
        elif keyword not in ("", "comment", "obj_info"):
            return None
    if fmt is None:
        return None
    for name, count, _ in elements:
        if count < 0:
            raise FormatError(path, f"element {name} count", "a count >= 0", str(count))
    return PlyHeader(fmt, size, tuple(HeaderElement(n, c, tuple(p)) for n, c, p in elements))


def _is_int(word: str) -> bool:
    """An optionally signed decimal integer ("--1", "1-" and "²" are not)."""
    digits = word.removeprefix("-")
    return digits.isascii() and digits.isdigit()


def _property(path: Path, element: str, name: str, types: tuple[str, ...]) -> HeaderProperty:
    for t in types:
        if t not in TYPE_CODES:
            raise FormatError(
                path, f"element {element} property {name}", "a PLY type (char, uchar … double)", t
            )
    return HeaderProperty(name, types)


def check_counts(path: Path, header: PlyHeader) -> None:
    """Refuse element counts the file is too small to hold, before anything is allocated."""
    body = os.path.getsize(path) - header.size
    needed = 0
    for e in header.elements:
        per_record = e.least_record_bytes(header.binary)
        left = body - needed
        needed += e.count * per_record
        # An ASCII file may end without a separator after its last value.
        if needed - (0 if header.binary else 1) > body:
            least = "" if header.binary and not e.has_lists else "at least "
            raise FormatError(
                path,
                f"element {e.name} count",
                f"no more records than the file holds ({least}{per_record} bytes per record)",
                f"{e.count} records declared, {max(left, 0)} bytes left for them",
            )


def first_bad_ascii_value(path: Path, header: PlyHeader | None) -> tuple[str, str, str] | None:
    """(where, expected, text) of the first ASCII value that does not fit its property's type
    (plyfile's OverflowError names only the value), or None if none is found."""
    if header is None or header.binary:
        return None
    with open(path, "rb") as f:
        f.seek(header.size)
        text = io.TextIOWrapper(f, "ascii", errors="replace")
        for element in header.elements:
            for row in range(element.count):
                words = iter(text.readline().split())
                for prop in element.properties:
                    bad = _bad_value(prop, words)
                    if bad is not None:
                        where = f"element {element.name} row {row} property {prop.name}"
                        return where, *bad
    return None


def _bad_value(prop: HeaderProperty, words) -> tuple[str, str] | None:
    """(expected, text) if the property's next words do not fit its types."""
    count = 1
    for k, type_name in enumerate(prop.types):
        n = 1 if prop.is_list and k == 0 else count
        for _ in range(n):
            word = next(words, None)
            if word is None:
                return None  # plyfile reports a short row itself
            try:
                value = np.dtype(TYPE_CODES[type_name]).type(word)
            except (OverflowError, ValueError):
                return _expected(type_name), word
            if prop.is_list and k == 0:
                count = int(value)
    return None


def _expected(type_name: str) -> str:
    code = np.dtype(TYPE_CODES[type_name])
    if code.kind in "iu":
        info = np.iinfo(code)
        return f"a {type_name} value ({info.min}..{info.max})"
    return f"a {type_name} value"
