"""Lazy collision pairs: exactly as safe as all pairs, on the benchmark's congested scenarios."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from planner import PlanStatus, plan, scenario_from_dict
from planner.dynamics import closest_approach
from planner.scenario import PairSelection
from planner.trajectory import SwarmTrajectory

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from scenarios import make  # noqa: E402

#: Sub-samples per step of the independent check (brute force over all pairs, no screening).
DENSE = 100


def dense_min_separation(result) -> float:
    """All pairs, every one of DENSE sub-samples per step: independent of the exact search."""
    traj = SwarmTrajectory.from_plan(result)
    t = np.linspace(0.0, traj.duration_s, DENSE * (traj.steps - 1) + 1)
    pos, _, _ = traj.state_at(t)
    return closest_approach(pos).distance_m


@pytest.mark.parametrize("family", ["circle_swap", "random_box"])
@pytest.mark.parametrize("n", [5, 10, 15])
def test_lazy_plan_is_collision_free_under_all_pairs_check(family: str, n: int) -> None:
    sc = scenario_from_dict(make(family, n, model="default"))
    result = plan(sc)
    assert result.status is PlanStatus.CONVERGED
    info = result.solver_info
    assert info["pairs"] == "lazy" and info["max_active_pair_steps"] < info["pair_steps"]
    d = sc.separation_m
    assert closest_approach(result.positions_m).distance_m >= d - 1e-6  # plan points
    assert dense_min_separation(result) >= d - 1e-6  # and between them


@pytest.mark.parametrize("family", ["circle_swap", "random_box"])
@pytest.mark.parametrize(("model", "n"), [("paper", 10), ("default", 5)])
def test_lazy_and_all_pairs_reach_the_same_plan(family: str, model: str, n: int) -> None:
    """Constraint generation is exact: same iterations, same objective as every pair cut."""
    sc = scenario_from_dict(make(family, n, model=model))
    lazy = plan(sc)
    full = plan(sc.model_copy(update={
        "planner": sc.planner.model_copy(update={"pairs": PairSelection.ALL})}))
    assert lazy.iterations == full.iterations
    assert lazy.objective.total == pytest.approx(full.objective.total, rel=1e-6)
    # Positions agree to solver accuracy along directions where the optimum is flat.
    assert np.abs(lazy.positions_m - full.positions_m).max() < 1e-2
