"""The pre-commit hooks are valid and run what ``make test`` runs before the suite."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]


def test_pre_commit_config_is_valid_and_matches_make_test() -> None:
    config = REPO / ".pre-commit-config.yaml"
    exe = shutil.which("pre-commit", path=str(Path(sys.executable).parent))
    assert exe is not None, "pre-commit is a test dependency"
    subprocess.run([exe, "validate-config", str(config)], check=True, timeout=60)
    hooks = [h for repo in yaml.safe_load(config.read_text())["repos"] for h in repo["hooks"]]
    entries = {h["entry"].removeprefix(".venv/bin/") for h in hooks}
    make = (REPO / "Makefile").read_text(encoding="utf-8")
    recipe = make.split("\ntest:", 1)[1].split("\n\n", 1)[0]
    tools = {
        re.sub(r"\s+(planner|sim|mavlink_bridge|dcaswarm|tests|benchmarks)\b.*", "", line)
        for line in (ln.strip().removeprefix("$(BIN)/") for ln in recipe.splitlines()[1:])
        if "pytest" not in line
    }
    assert tools == entries
