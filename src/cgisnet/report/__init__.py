"""Reports from `results.json`: formatting only (numbers come from `cgisnet.retrieval`).

- `table` — Markdown Table I with the paper's figures beside ours, details, per-scene recall.
- `plots` — Recall@K curves (PNG).
- `figures` — top-1 retrieval figure (matplotlib) and cloud thumbnails.
- `html` — a static page to browse queries, their top-k results and the failures.
- `cli` — `cgisnet report RESULTS.json [...] --out DIR`.
"""
