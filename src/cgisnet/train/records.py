"""A run's records: the JSON-lines metrics log and the curves plot."""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from cgisnet.io.atomic import atomic_save_png, atomic_write_text
from cgisnet.io.errors import FormatError, InputError

log = logging.getLogger(__name__)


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
        """The records; a torn last line (a run killed while appending it) is left out, any
        other line that is not a JSON object is a FormatError naming the file and line."""
        if not self.path.is_file():
            return []
        lines = [line for line in self.path.read_bytes().splitlines() if line.strip()]
        records = []
        for n, line in enumerate(lines, 1):
            try:
                record = json.loads(line)
                if not isinstance(record, dict):
                    raise ValueError(f"a {type(record).__name__}")
            except (ValueError, RecursionError) as exc:
                if n == len(lines):
                    log.warning(
                        "%s: line %d is torn (the run was killed mid-write); left out", self.path, n
                    )
                    break
                raise FormatError(self.path, f"line {n}", "a JSON object", str(exc)[:80]) from None
            records.append(record)
        return records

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


class TrainingDiverged(InputError):
    """An epoch's loss (or another number it records) came out NaN or infinite."""


def check_finite(record: dict[str, Any], epoch: int, run: Path) -> None:
    """Stop a run whose epoch recorded a NaN or infinite number (a diverged loss, NaN weights
    resumed from), before it is written as a checkpoint."""
    bad = [k for k, v in record.items() if isinstance(v, float) and not math.isfinite(v)]
    if bad:
        raise TrainingDiverged(
            f"{run}: epoch {epoch}: {', '.join(f'{k} = {record[k]}' for k in bad)}: the "
            "training diverged (or its weights hold NaN); nothing of this epoch was saved: "
            "lower the learning rate, or start over with --no-resume"
        )
