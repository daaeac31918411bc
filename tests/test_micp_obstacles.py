"""The MICP baseline with static obstacles: big-M face binaries on each step's control points."""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from planner import plan
from planner.errors import WorkLimitError
from planner.micp import solve_micp
from planner.micp_obstacles import CYLINDER_SIDES, check_size, obstacle_faces, polytope_planes
from planner.obstacle_cuts import OBSTACLE_MARGIN_M
from planner.plan import PlanResult, PlanStatus
from planner.scenario import Scenario, scenario_from_dict
from planner.solver_info import MicpInfo

R = 1.5  # obstacle clearance [m]
#: Head-on pair with a tall obstacle between their starts and goals.
HEAD_ON = [
    {"id": "a", "start_m": [-12.0, 1.0, 10.0], "goal_m": [12.0, 0.0, 10.0]},
    {"id": "b", "start_m": [12.0, -1.0, 10.0], "goal_m": [-12.0, 0.5, 10.0]},
]
BOX = {"id": "block", "box": {"min_m": [-3.0, -4.0, 0.0], "max_m": [3.0, 4.0, 20.0]}}
YAWED = {
    "id": "turned",
    "box": {"min_m": [-3.0, -3.0, 0.0], "max_m": [3.0, 3.0, 20.0], "yaw_deg": 30.0},
}
MAST = {
    "id": "mast",
    "cylinder": {"center_m": [0.0, 0.0], "radius_m": 3.0, "z_min_m": 0.0, "z_max_m": 20.0},
}


def _scenario(obstacles: list[dict[str, Any]], vehicles: list[dict[str, Any]]) -> Scenario:
    return scenario_from_dict(
        {
            "name": "micp-obstacles",
            "separation_m": 4.0,
            "horizon": {"steps": 12, "dt_s": 1.0},
            "bounds_m": {"min": [-20.0, -20.0, 0.0], "max": [20.0, 20.0, 20.0]},
            "vehicle_defaults": {"max_speed_m_s": 4.0, "max_force_n": 2.0},
            "obstacle_clearance_m": R,
            "obstacles": obstacles,
            "vehicles": vehicles,
        }
    )


def _check_pair(micp: PlanResult, dca: PlanResult) -> None:
    """Both plans keep the clearance at every instant; MICP optimal; DCA no worse than it."""
    assert micp.status is PlanStatus.OPTIMAL, micp.solver_info
    info = micp.solver_info
    assert isinstance(info, MicpInfo)
    assert micp.feasible and micp.obstacle_clear and micp.flyable
    approach = micp.obstacle_approach
    assert approach is not None and approach.shortfall_m <= 1e-6
    assert approach.lower_bound_m >= R - 1e-3
    assert info.obstacle_binaries == obstacle_faces(micp.scenario).binaries > 0
    assert info.mip_gap is not None and info.mip_gap <= 1e-4
    assert dca.flyable
    assert micp.objective is not None and dca.objective is not None
    # The DCA's plane may be any plane separating a step's triangle from the obstacle, the
    # MICP's must be a face plane, so near corners the MICP stays farther out: the DCA's
    # local optimum is below the MICP's proven optimum (numbers per test).
    assert dca.objective.total <= micp.objective.total + 1e-6 * abs(micp.objective.total)
    again = PlanResult.from_dict(json.loads(json.dumps(micp.to_dict(), allow_nan=False)))
    assert again.solver_info == info
    assert micp.to_dict()["solver_info"]["obstacle_binaries"] == info.obstacle_binaries


def test_box_between_start_and_goal() -> None:
    # measured: MICP optimal 118.99 (gap 0, dual 118.99, 22 nodes, 60 + 72 binaries, ~4 s),
    # closest approach 2.30 m (r = 1.5 m); DCA converged 111.31 (4 iterations), 1.60 m
    sc = _scenario([BOX], HEAD_ON)
    micp, dca = solve_micp(sc, time_limit_s=60.0), plan(sc)
    # 2 vehicles × steps 1..9 near the box (the reach bound drops steps 0 and 10) × its 4
    # side faces (top and bottom: no point of the geofence is r above or below the box)
    assert micp.solver_info.obstacle_binaries == 2 * 9 * 4
    _check_pair(micp, dca)


def test_yawed_box() -> None:
    # measured: MICP optimal 114.23 (gap 0, 10 nodes, 72 obstacle binaries, ~3 s), closest
    # approach 2.56 m; DCA converged 107.75, 1.75 m
    sc = _scenario([YAWED], HEAD_ON)
    _check_pair(solve_micp(sc, time_limit_s=60.0), plan(sc))


def test_cylinder_as_circumscribed_polygon() -> None:
    # measured: MICP optimal 90.59 (gap 0, 124 nodes, 216 obstacle binaries, ~6 s), closest
    # approach 1.79 m; DCA converged 89.10
    lanes = [
        {"id": "a", "start_m": [-12.0, 2.0, 10.0], "goal_m": [12.0, 2.0, 10.0]},
        {"id": "b", "start_m": [-12.0, -3.0, 10.0], "goal_m": [12.0, -3.0, 10.0]},
    ]
    sc = _scenario([MAST], lanes)
    micp = solve_micp(sc, time_limit_s=60.0)
    assert micp.solver_info.obstacle_binaries == 2 * 9 * CYLINDER_SIDES
    _check_pair(micp, plan(sc))


def test_cylinder_polygon_contains_the_disk() -> None:
    obstacle = _scenario([MAST], HEAD_ON).convex_obstacles()[0]
    normals, offsets = polytope_planes(obstacle)
    assert normals.shape == (CYLINDER_SIDES + 2, 3)
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0)
    sides = normals[:CYLINDER_SIDES, :2]
    # every side is tangent to the disk, so the polygon contains it ...
    np.testing.assert_allclose(offsets[:CYLINDER_SIDES] - sides @ obstacle.center_m, 3.0)
    # ... and reaches at most R / cos(π/n) from the axis, at its corners
    angles = 2 * np.pi * (np.arange(CYLINDER_SIDES) + 0.5) / CYLINDER_SIDES
    corners = (
        3.0 / math.cos(math.pi / CYLINDER_SIDES) * np.column_stack([np.cos(angles), np.sin(angles)])
    )
    np.testing.assert_allclose((corners @ sides.T).max(axis=1), offsets[:CYLINDER_SIDES])


def test_big_m_reach_bound_and_pruned_faces() -> None:
    low_box = {"id": "low", "box": {"min_m": [-3.0, -4.0, 0.0], "max_m": [3.0, 4.0, 8.0]}}
    sc = _scenario([low_box], HEAD_ON)
    faces = obstacle_faces(sc)
    normals, offsets, big_m = faces.normals[0], faces.offsets_m[0], faces.big_m[0]
    # four sides and the top can be chosen; the bottom (at the geofence floor) cannot
    assert len(normals) == 5 and not np.any(np.all(normals == [0.0, 0.0, -1.0], axis=1))
    corners = np.array(np.meshgrid([-20, 20], [-20, 20], [0, 20])).reshape(3, -1).T
    worst = (offsets[:, None] + R + OBSTACLE_MARGIN_M - normals @ corners.T).max(axis=1)
    np.testing.assert_allclose(big_m, worst)  # the least M valid over the whole geofence
    # reach bound: 12 m from the box at 4 m/s, steps 0 and 10 cannot come within r of it
    assert sorted(set(faces.triples[:, 1])) == list(range(1, 10))
    far = {"id": "far", "box": {"min_m": [-3.0, 16.0, 0.0], "max_m": [3.0, 19.0, 20.0]}}
    assert obstacle_faces(_scenario([far], HEAD_ON)).binaries < faces.binaries
    assert obstacle_faces(_scenario([], HEAD_ON)).binaries == 0


def test_too_many_binaries_are_refused() -> None:
    faces = obstacle_faces(_scenario([BOX], HEAD_ON))
    check_size(0, faces)
    with pytest.raises(WorkLimitError, match="obstacle binaries"):
        check_size(200_000, faces)
