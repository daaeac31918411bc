"""The README's scenario example is a valid scenario that plans collision-free."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from planner import PlanStatus, load_scenario, plan

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_scenario_example_loads_and_plans(tmp_path: Path) -> None:
    blocks = re.findall(r"```yaml\n(.*?)```", README.read_text(encoding="utf-8"), re.S)
    assert blocks, "README has no yaml example"
    path = tmp_path / "readme.yaml"
    path.write_text(blocks[0], encoding="utf-8")
    sc = load_scenario(path)  # the loader users get (YAML 1.2 floats such as 1.0e4)
    assert sc.vehicles[0].origin_enu_m == (-20.0, -2.0, 0.0)
    result = plan(sc)
    assert result.status is PlanStatus.CONVERGED and result.flyable
    p = result.positions_m
    assert p[0, 0] == pytest.approx(sc.starts_m[0], abs=1e-6)
    assert p[0, -1] == pytest.approx(sc.goals_m[0], abs=1e-6)
