"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def missions_dir() -> Path:
    """The repository's ``missions/`` folder."""
    return REPO_ROOT / "missions"
