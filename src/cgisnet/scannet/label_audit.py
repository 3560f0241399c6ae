"""The account of a scan's labels (`LabelAudit`): where they came from, how many vertices carry one,
and how many of those map to nothing (a raw category the tsv does not know, an id that is no NYU40
class), with the check that refuses labels leaving no ScanNet-20 point.

`reconstruction.load_reconstruction` makes it while reading the labels (the one label-source order),
so the builder can count, warn and refuse instead of storing clouds whose every point is silently
ignored.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from cgisnet.io.errors import FormatError
from cgisnet.io.labels import NUM_NYU40

UNMAPPED_WARN_FRACTION = 0.5
"""A scan is warned about when more than this fraction of its labelled vertices map to nothing."""
MAX_EXAMPLES = 10
"""Unmapped labels recorded per scan (the rest are only counted)."""


@dataclass(frozen=True)
class LabelAudit:
    """What a scan's label source gave (see the module docstring)."""

    source: Path | None = None
    """The file the labels came from (aggregation JSON or labels PLY); None = unlabelled."""
    table: Path | None = None
    """The raw-category table the aggregation's categories were looked up in."""
    labelled_points: int = 0
    """Vertices the source labels: in an annotated segment, or with a non-zero id."""
    unmapped_points: int = 0
    """Labelled vertices whose label maps to no NYU40 class (they end up ignored, as 0)."""
    benchmark_points: int = 0
    """Vertices left with a ScanNet-20 label."""
    unmapped_labels: tuple[str, ...] = ()
    """The labels that mapped to nothing (raw categories or ids), sorted, at most MAX_EXAMPLES."""
    unlabelled: str | None = None
    """Why a scan with some annotation files has no labels (names the missing file)."""

    @property
    def unmapped_fraction(self) -> float:
        return self.unmapped_points / self.labelled_points if self.labelled_points else 0.0

    def to_json(self) -> dict:
        return {
            "source": None if self.source is None else self.source.name,
            "labelled_points": self.labelled_points,
            "unmapped_points": self.unmapped_points,
            "benchmark_points": self.benchmark_points,
            "unmapped_labels": list(self.unmapped_labels),
            "unlabelled": self.unlabelled,
        }

    def check_usable(self) -> None:
        """Raise a FormatError naming the source when its labels leave no ScanNet-20 point."""
        if self.source is None or self.benchmark_points > 0:
            return
        examples = ", ".join(repr(x) for x in self.unmapped_labels)
        if self.table is not None:
            field, expected = "segGroups[].label", f"raw categories listed in {self.table}"
        else:
            field, expected = "vertex property 'label'", f"NYU40 ids 1..{NUM_NYU40}"
        if self.unmapped_points:
            found = (
                f"all labels map to nothing ({self.unmapped_points} of {self.labelled_points} "
                f"labelled vertices, e.g. {examples})"
            )
        elif self.labelled_points:
            found = (
                f"no label of the ScanNet-20 set on its {self.labelled_points} labelled vertices"
            )
        else:
            found = "no labelled vertex"
        raise FormatError(self.source, field, f"{expected} on ScanNet-20 classes", found)
