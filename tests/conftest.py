"""Shared fixtures."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]


def shared_data_dir(name: str) -> Path:
    """A data folder in ../shared/data (or $CGISNET_SHARED_DATA); skips the test when absent."""
    base = Path(os.environ.get("CGISNET_SHARED_DATA", REPO_ROOT.parent / "shared" / "data"))
    path = base / name
    if not path.is_dir():
        pytest.skip(
            f"real data folder {path} is absent (a user's clone has no ../shared; "
            "set CGISNET_SHARED_DATA to a folder holding it)"
        )
    return path


@pytest.fixture(scope="session")
def hololens_office() -> Path:
    """The real HoloLens RGB-D sequence of ../shared/data/hololens-office (read-only)."""
    return shared_data_dir("hololens-office")
