"""The fuzz harness (scripts/fuzz.py and its modules) made importable, and one seed folder set per
session."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

SCRIPTS = Path(__file__).resolve().parents[2] / "scripts"
if str(SCRIPTS) not in sys.path:
    sys.path.insert(0, str(SCRIPTS))


@pytest.fixture(scope="session")
def fuzz_folders(tmp_path_factory: pytest.TempPathFactory):
    """(Seeds, folder for inputs): seeds are written once per session, on first use."""
    import fuzz

    root = tmp_path_factory.mktemp("fuzz")
    (root / "inputs").mkdir()
    return fuzz.Seeds(root / "seeds"), root / "inputs"
