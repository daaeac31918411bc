"""Shared pytest fixtures."""

from __future__ import annotations

from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="session")
def missions_dir() -> Path:
    """The repository's ``missions/`` folder."""
    return REPO_ROOT / "missions"


MISSIONS = sorted((REPO_ROOT / "missions").glob("*.yaml"))


@pytest.fixture(scope="session")
def mission_plans(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Each shipped mission planned once with defaults: ``{stem: (PlanResult, plan.json path)}``.

    Planning the 10- and 15-vehicle missions is the slow part of the suite, so every test that
    needs a shipped mission's plan shares these.
    """
    from planner import load_scenario, plan

    out = {}
    for path in MISSIONS:
        result = plan(load_scenario(path))
        saved = result.save(tmp_path_factory.mktemp(path.stem))
        out[path.stem] = (result, saved)
    return out
