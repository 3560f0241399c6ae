"""A restricted unpickler for the pickles the authors' scripts write (docs/paper.md E.5).

The official ScanNetPR ships its lists and calibrations as pickles (`VLAD_triplets/*.pkl`,
`neighbors_limits.pkl`, …): `pickle.dump` of dicts, lists and tuples of strings, numbers and NumPy
arrays. A pickle can name any importable callable and call it while loading (`os.system` through
`__reduce__`), so `pickle.load` on a downloaded file runs whatever it says. `load_pickle` reads
only what those files need and refuses every other global **before** anything is called, naming
the module and name it asked for (`UnsafePickleError`).

What is accepted (every protocol 0–5, written by NumPy 1.x or 2.x):

- the containers and scalars pickle encodes without a global (dict, list, tuple, str, bytes, int,
  float, bool, None, set, frozenset), and the `builtins` of those names (protocol 0–2 spell
  some of them as globals, Python 2 as `__builtin__`);
- `_codecs.encode(text, "latin1")`, how protocol 0–2 write bytes (any other codec is refused);
- NumPy arrays and scalars: `numpy.ndarray`, `numpy.dtype`, `numpy.core.multiarray._reconstruct`
  and `.scalar`, `numpy.core.numeric._frombuffer` (protocol 5), also under `numpy._core`;
  object arrays only of accepted values.

Nothing else: no `collections.OrderedDict`, no class of any package, no persistent ids.
"""

from __future__ import annotations

import codecs
import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from cgisnet.io.errors import FormatError, MissingInputError

MAX_PICKLE_BYTES = 1 << 30
"""The largest pickle read (the official ones are a few MB)."""

_BUILTINS = frozenset(
    {"dict", "list", "tuple", "str", "bytes", "bytearray", "int", "float", "bool", "set"}
    | {"frozenset"}
)


def _numpy_function(module: str, name: str):
    """`numpy._core.<module>.<name>` (NumPy 2) or `numpy.core.<module>.<name>` (NumPy 1)."""
    import importlib

    for prefix in ("numpy._core", "numpy.core"):
        try:
            return getattr(importlib.import_module(f"{prefix}.{module}"), name)
        except (ImportError, AttributeError):
            continue
    raise AttributeError(f"numpy has no {module}.{name}")  # pragma: no cover - every NumPy has


_NUMPY = {
    ("multiarray", "_reconstruct"),
    ("multiarray", "scalar"),
    ("numeric", "_frombuffer"),
}


def _latin1_encode(text: str, encoding: str = "utf-8") -> bytes:
    """`_codecs.encode` as protocol 0–2 use it for bytes; only the latin-1 codec."""
    if codecs.lookup(encoding).name != "iso8859-1":
        raise UnsafePickleError("_codecs", f"encode(…, {encoding!r})")
    return codecs.encode(text, "latin1")


class UnsafePickleError(pickle.UnpicklingError):
    """The pickle asked for a global outside the accepted set (never called)."""

    def __init__(self, module: str, name: str) -> None:
        self.module, self.name = module, name
        super().__init__(f"{module}.{name}")


class RestrictedUnpickler(pickle.Unpickler):
    """`pickle.Unpickler` whose globals are the accepted set only (see the module docstring)."""

    def find_class(self, module: str, name: str) -> Any:
        mod = {"__builtin__": "builtins", "copy_reg": "copyreg"}.get(module, module)
        if mod == "builtins" and name in _BUILTINS:
            return getattr(__import__("builtins"), name)
        if mod == "_codecs" and name == "encode":
            return _latin1_encode
        if mod == "numpy" and name in ("ndarray", "dtype"):
            return getattr(np, name)
        for prefix in ("numpy.core.", "numpy._core."):
            if mod.startswith(prefix) and (mod[len(prefix) :], name) in _NUMPY:
                return _numpy_function(mod[len(prefix) :], name)
        raise UnsafePickleError(mod, name)

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError("<persistent id>", repr(pid)[:40])


def loads_pickle(data: bytes, source: str | Path = "pickle") -> Any:
    """The object pickled in `data`, restricted as `RestrictedUnpickler`; a refused global or a
    damaged pickle is a `FormatError` naming `source`."""
    try:
        return RestrictedUnpickler(io.BytesIO(data)).load()
    except UnsafePickleError as exc:
        raise FormatError(
            source,
            "pickle",
            "only containers, numbers, strings and NumPy arrays (the authors' lists and "
            "calibrations)",
            f"a request for {exc.module}.{exc.name}, refused without running it",
        ) from None
    # a damaged pickle raises any of these (truncated, bad opcode, bad NumPy state, recursion)
    except (
        pickle.UnpicklingError,
        EOFError,
        ValueError,
        TypeError,
        KeyError,
        IndexError,
        AttributeError,
        RecursionError,
        MemoryError,
        OverflowError,
    ) as exc:
        raise FormatError(
            source, "pickle", "a readable pickle", f"{type(exc).__name__}: {str(exc)[:200]}"
        ) from None


def load_pickle(path: str | Path) -> Any:
    """`loads_pickle` of the file at `path` (a regular file of at most `MAX_PICKLE_BYTES`)."""
    path = Path(path)
    if not path.exists():
        raise MissingInputError(f"{path} does not exist")
    if not path.is_file():
        raise FormatError(path, "file", "a pickle file", "a folder or other non-file")
    size = path.stat().st_size
    if size > MAX_PICKLE_BYTES:
        raise FormatError(path, "size", f"at most {MAX_PICKLE_BYTES} bytes", f"{size} bytes")
    return loads_pickle(path.read_bytes(), path)
