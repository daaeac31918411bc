"""The geofence holds at every instant, not only at the plan points.

With zoh a step's arc is a quadratic that can bulge past a wall between two plan points inside
it (6.6 mm on this 6-UAV swap in a 2 m-high slab, 11 cm on the 50-UAV benchmark circle swap
before the box also held each arc's middle Bézier point). These tests check the exact extremes
of every arc, on every backend and coupling, and the pybullet replay's geofence check.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from planner import PlanStatus, plan, scenario_from_dict
from planner.dynamics import hull_velocity_coefficient_s
from planner.plan import PlanResult
from planner.scenario import Scenario
from planner.trajectory import SwarmTrajectory
from sim.validate import validate

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from scenarios import make  # noqa: E402

#: Solver tolerance on a box row [m].
TOL_M = 1e-6


def slab_swap(n: int = 6, **planner: object) -> Scenario:
    """The benchmark circle swap (default model) squeezed into z ∈ [14, 16] m."""
    doc = make("circle_swap", n, model="default")
    doc["bounds_m"]["min"][2], doc["bounds_m"]["max"][2] = 14.0, 16.0
    doc["planner"] = {**doc["planner"], **planner}
    return scenario_from_dict(doc)


def excursion_m(res: PlanResult) -> float:
    """Largest distance by which any arc leaves the box (negative: inside) [m]."""
    low, high = SwarmTrajectory.from_plan(res).extent_m()
    lo = np.asarray(res.scenario.bounds_m.min)
    hi = np.asarray(res.scenario.bounds_m.max)
    return float(max((lo - low).max(), (high - hi).max()))


def test_extent_is_the_exact_extreme_of_the_arcs() -> None:
    res = plan(slab_swap())
    traj = SwarmTrajectory.from_plan(res)
    low, high = traj.extent_m()
    t = np.linspace(0.0, traj.duration_s, 200 * traj.steps + 1)
    pos, _, _ = traj.state_at(t)
    # dense samples never beyond the exact extremes, and within 1e-5 m of them
    assert np.all(pos.min(axis=1) >= low - 1e-12)
    assert np.all(pos.max(axis=1) <= high + 1e-12)
    np.testing.assert_allclose(pos.min(axis=1), low, atol=1e-5)
    np.testing.assert_allclose(pos.max(axis=1), high, atol=1e-5)


@pytest.mark.parametrize(
    "options",
    [{}, {"coupling": "split", "workers": 1}, {"backend": "cvxpy", "pairs": "all"}],
    ids=["clarabel-joint", "clarabel-split", "cvxpy"],
)
def test_every_arc_stays_inside_the_box(options: dict[str, object]) -> None:
    res = plan(slab_swap(**options))
    assert res.status is PlanStatus.CONVERGED
    assert excursion_m(res) <= TOL_M
    # the walls are used: the middle Bézier rows bind somewhere (else this test proves nothing)
    hull_s = hull_velocity_coefficient_s(res.scenario)
    assert hull_s is not None
    middle = res.positions_m[:, :-1, 2] + hull_s * res.velocities_m_s[:, :-1, 2]
    assert min(16.0 - middle.max(), middle.min() - 14.0) <= 1e-5


def test_pybullet_replay_of_a_wall_hugging_plan_passes_the_geofence() -> None:
    res = plan(slab_swap())
    report = validate(res, SwarmTrajectory.from_plan(res).sample(20.0))
    fence = next(c for c in report.checks if c.name == "geofence")
    assert fence.passed, fence
    assert report.passed, report.failed_checks
