"""Retrieval: the place database (faiss), the paper's evaluation protocol, `results.json`.

- `database.PlaceDatabase` — build / add / search / save / load (the only faiss user).
- `describer` — the `Describer` contract (what a describer reads and returns).
- `describe` — the one descriptor loop over a split's keyframes.
- `protocol` — Recall@K against the builder's true matches, `evaluate_retrieval` (pure numpy).
- `evaluate` — descriptors of a split → the results document (`evaluate_split`: the whole step).
- `extract` — descriptors of a split saved to a file (and a database).
- `results` — the `results.json` layout, writer and validating reader.

Names are imported lazily, so reading results (e.g. for a report) does not load faiss.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "PlaceDatabase": "cgisnet.retrieval.database",
    "Describer": "cgisnet.retrieval.describer",
    "describe_keyframes": "cgisnet.retrieval.describe",
    "ProtocolConfig": "cgisnet.retrieval.evaluate",
    "evaluate_descriptors": "cgisnet.retrieval.evaluate",
    "evaluate_split": "cgisnet.retrieval.evaluate",
    "KeyframeTable": "cgisnet.retrieval.protocol",
    "recall_at_k": "cgisnet.retrieval.protocol",
    "evaluate_retrieval": "cgisnet.retrieval.protocol",
    "exact_search": "cgisnet.retrieval.protocol",
    "extract_split": "cgisnet.retrieval.extract",
    "make_results": "cgisnet.retrieval.results",
    "write_results": "cgisnet.retrieval.results",
    "read_results": "cgisnet.retrieval.results",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
