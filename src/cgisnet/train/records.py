"""A run's records: the JSON-lines metrics log and the curves plot."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from cgisnet.io.atomic import atomic_save_png, atomic_write_text


class MetricsLog:
    """Append-only JSON-lines log of per-epoch metrics (`metrics.jsonl`)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def append(self, record: dict[str, Any]) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "a") as f:
            f.write(json.dumps(record, sort_keys=True) + "\n")
            f.flush()
            os.fsync(f.fileno())

    def read(self) -> list[dict[str, Any]]:
        if not self.path.is_file():
            return []
        return [json.loads(line) for line in self.path.read_text().splitlines() if line.strip()]

    def truncate_after(self, epoch: int) -> None:
        """Drop records of epochs after `epoch` (a resumed or fresh run rewrites them)."""
        if not self.path.is_file():
            return
        kept = [r for r in self.read() if r.get("epoch", -1) <= epoch]
        atomic_write_text(self.path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in kept))


def plot_curves(
    records: Iterable[dict[str, Any]], keys: Iterable[str], out_png: str | Path
) -> Path:
    """One panel per metric key, value against epoch."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    records = list(records)
    keys = [k for k in keys if any(k in r for r in records)]
    fig, axes = plt.subplots(
        1, max(len(keys), 1), figsize=(4 * max(len(keys), 1), 3), squeeze=False
    )
    for ax, key in zip(axes[0], keys, strict=False):
        pts = [(r["epoch"], r[key]) for r in records if key in r and r[key] is not None]
        if pts:
            ax.plot(*zip(*pts, strict=True), marker="o")
        ax.set_title(key)
        ax.set_xlabel("epoch")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path = atomic_save_png(fig, out_png, dpi=110)
    plt.close(fig)
    return path
