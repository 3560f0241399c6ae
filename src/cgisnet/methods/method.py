"""What the registry knows of a method (`Method`), and a row of the paper's Table I (`PaperRow`).

A method is everything that turns keyframes into place descriptors and is compared in Table I:
CGiS-Net and every baseline. Its module makes one `Method` and `methods.registry` lists it; the
commands, the pipeline and the report find a method only through the registry, by its `name`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class PaperRow:
    """A reference row of Table I: the paper's figures (or the authors' logs) for one method."""

    key: str
    """Canonical method name our results use (`results["method"]`)."""
    label: str
    """The method as the paper's table names it."""
    inputs: str
    """What the method sees."""
    recall_percent: tuple[float, float, float]
    """The paper's Average Recall @1, @2, @3 (%), ScanNetPR test."""
    source: str = "paper"
    """Where the figures come from: "paper" (Table I) or "authors' log" (the authors' result
    logs, `VLAD results/Summary.txt` of their repository: measured by them, not in the paper)."""


@dataclass(frozen=True)
class Method:
    """One method: how to get its describer, and how to train it when it learns."""

    name: str
    """Registry key: `--method NAME`, `train-point --method NAME`, the pipeline's "NAME:PRESET",
    results' file names; e.g. "pointnetvlad"."""
    title: str
    """How people name it, e.g. "PointNetVLAD"."""
    describer: Callable[[], Any] | None = None
    """A describer that needs no training (e.g. the histogram); None for a learned method."""
    kinds: tuple[str, ...] = ()
    """The `kind` of the checkpoints (or the format of the files) its `load` reads."""
    load: Callable[[dict[str, Any], Path, Any], Any] | None = None
    """(checkpoint state, its path, device) → the describer of a trained checkpoint."""
    file_suffix: str | None = None
    """A method whose trained artifact is a file of its own format (not a checkpoint): its
    suffix, e.g. ".npz"; `load_file` reads it."""
    load_file: Callable[[Path, Any], Any] | None = None
    """(path, device) → the describer of such a file."""
    config_cls: type | None = None
    """Its training config (a frozen dataclass), None when it does not train."""
    presets: Mapping[str, Any] = field(default_factory=dict)
    """Named training configs of `config_cls`."""
    default_preset: str | None = None
    """The preset a command starts from when none is given."""
    train: Callable[..., Any] | None = None
    """(dataset_dir, out_dir, cfg, device=, resume=, progress=, **inputs) → summary: train into
    `out_dir`, leaving `artifact` there for evaluation."""
    artifact: str = "best.pt"
    """The file `train` leaves in its folder for `cgisnet evaluate --method`."""
    reads: Callable[[Any], str] | None = None
    """(training config) → what its describer reads ("clouds", "images", "points4096", …;
    `retrieval.describer.INPUTS`), so the build knows which inputs to make."""
    paper_rows: tuple[PaperRow, ...] = ()
    """Its rows of Table I, in the table's order."""
    check_available: Callable[[], Any] | None = None
    """Raises a clear error when an optional package it needs is missing (the pipeline asks
    before any work)."""

    def preset(self, name: str | None) -> Any:
        """The training config of preset `name` (None: the default)."""
        from cgisnet.io.errors import ConfigError

        name = self.default_preset if name is None else name
        if name not in self.presets:
            choices = ", ".join(sorted(self.presets)) or "none"
            raise ConfigError(f"{self.name}: unknown preset {name!r}; choose from {choices}")
        return self.presets[name]
