"""Shared fixtures."""

import os
from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The learning-rom recordings in ../shared beside the repository, or in
    ``$REACH_DRAKE_TEST_DATA`` (e.g. from a git worktree elsewhere); skip without them."""
    d = Path(os.environ.get("REACH_DRAKE_TEST_DATA")
             or Path(__file__).parents[1].parent / "shared/data/learning_rom")
    if not d.is_dir():
        pytest.skip(f"learning-rom data not found at {d}")
    return d
