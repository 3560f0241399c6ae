"""Text helpers shared by the ScanNet writers."""

from __future__ import annotations


def format_matrix(matrix) -> str:
    """A matrix as text, one row per line, numbers that read back to the same float64.

    `repr(float)` is the shortest text that round-trips, and it writes `-inf` / `nan` as ScanNet's
    SensReader does for lost-tracking poses.
    """
    return "".join(" ".join(repr(float(v)) for v in row) + "\n" for row in matrix)
