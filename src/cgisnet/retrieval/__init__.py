"""Retrieval: the place database (faiss), the paper's evaluation protocol, `results.json`.

- `database.PlaceDatabase` — build / add / search / save / load (the only faiss user).
- `protocol` — greedy 3 m database, true matches, Recall@K, `evaluate_retrieval` (pure numpy).
- `evaluate.evaluate_descriptors` — descriptors of a split → the results document.
- `extract` / `recognizer` — descriptors of a split; `PlaceRecognizer` (describe + query a database).
- `results` — the `results.json` layout, writer and validating reader.

Names are imported lazily, so reading results (e.g. for a report) does not load faiss.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "PlaceDatabase": "cgisnet.retrieval.database",
    "ProtocolConfig": "cgisnet.retrieval.evaluate",
    "evaluate_descriptors": "cgisnet.retrieval.evaluate",
    "KeyframeTable": "cgisnet.retrieval.protocol",
    "greedy_database": "cgisnet.retrieval.protocol",
    "split_database_queries": "cgisnet.retrieval.protocol",
    "true_matches": "cgisnet.retrieval.protocol",
    "recall_at_k": "cgisnet.retrieval.protocol",
    "evaluate_retrieval": "cgisnet.retrieval.protocol",
    "exact_search": "cgisnet.retrieval.protocol",
    "PlaceRecognizer": "cgisnet.retrieval.recognizer",
    "Match": "cgisnet.retrieval.recognizer",
    "extract_descriptors": "cgisnet.retrieval.extract",
    "make_results": "cgisnet.retrieval.results",
    "write_results": "cgisnet.retrieval.results",
    "read_results": "cgisnet.retrieval.results",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
