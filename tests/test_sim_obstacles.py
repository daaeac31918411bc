"""Physics facts about obstacles in the pybullet validation (real pybullet, real planner).

The scenario: two vehicles crossing a turned block, with a mast (cylinder) and a shed (prism)
nearby. Planned with its obstacles, the plan keeps every clearance; planned with them removed,
both vehicles fly straight through the block, and validating that plan against the scenario
with obstacles must fail, naming the vehicle, the obstacle and the time.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from validated_plan import lane_plan, write_validated

import planner
from mavlink_bridge.errors import ValidationFailedError, VerdictError
from mavlink_bridge.gate import require_validated
from planner.figures import plot_plan
from planner.obstacle_geometry import ConvexObstacle, ObstacleShape
from planner.plan import PlanResult, write_json_atomic
from planner.scenario import Scenario, scenario_from_dict
from planner.trajectory import SwarmTrajectory
from sim.mission_replay import WaypointRoute, validate_missions
from sim.monte_carlo import monte_carlo
from sim.obstacle_bodies import ObstacleBody
from sim.obstacle_check import OBSTACLE_CROSSCHECK_TOL_M, measure_obstacles
from sim.report import write_figures
from sim.validate import ValidationReport, validate
from sim.world import World

RATE_HZ = 20.0
PNG = b"\x89PNG\r\n\x1a\n"
SCENARIO: dict[str, Any] = {
    "name": "obstacle_cross",
    "separation_m": 2.0,
    "horizon": {"steps": 16, "dt_s": 1.0},
    "discretization": "zoh",
    "bounds_m": {"min": [-30, -30, 0], "max": [30, 30, 20]},
    "vehicle_defaults": {"mass_kg": 1.0, "max_speed_m_s": 4.0, "max_force_n": 2.0},
    "home": {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0},
    "obstacle_clearance_m": 1.5,
    "obstacles": [
        {"id": "block", "box": {"min_m": [-3, -3, 0], "max_m": [3, 3, 14], "yaw_deg": 20}},
        {
            "id": "mast",
            "cylinder": {"center_m": [9, 9], "radius_m": 0.5, "z_min_m": 0, "z_max_m": 18},
        },
        {
            "id": "shed",
            "prism": {"polygon_m": [[-14, 6], [-8, 5], [-9, 11]], "z_min_m": 0, "z_max_m": 9},
            "clearance_m": 2.0,
        },
    ],
    "vehicles": [
        {"id": "east", "start_m": [-20, 0.5, 6], "goal_m": [20, 0.5, 6]},
        {"id": "north", "start_m": [-0.5, -20, 8], "goal_m": [-0.5, 20, 8]},
    ],
}


def streams(plan: PlanResult) -> tuple:
    return SwarmTrajectory.from_plan(plan).sample(RATE_HZ)


def check(report: ValidationReport, name: str):
    return next(c for c in report.checks if c.name == name)


@pytest.fixture(scope="module")
def scenario() -> Scenario:
    return scenario_from_dict(SCENARIO)


@pytest.fixture(scope="module")
def clear_plan(scenario: Scenario) -> PlanResult:
    plan = planner.plan(scenario)
    assert plan.flyable and plan.obstacle_clear
    return plan


@pytest.fixture(scope="module")
def planted_plan(scenario: Scenario) -> PlanResult:
    """Planned without the obstacles, then bound to the scenario with them."""
    doc = {k: v for k, v in SCENARIO.items() if k not in ("obstacles", "obstacle_clearance_m")}
    free = planner.plan(scenario_from_dict(doc))
    assert free.feasible
    planted = dataclasses.replace(free, scenario=scenario)
    assert not planted.obstacle_clear  # the straight paths cross the block
    return planted


@pytest.fixture(scope="module")
def clear_report(clear_plan: PlanResult) -> ValidationReport:
    return validate(clear_plan, streams(clear_plan))


@pytest.fixture(scope="module")
def planted_report(planted_plan: PlanResult) -> ValidationReport:
    return validate(planted_plan, streams(planted_plan))


def numpy_margins(report: ValidationReport, scenario: Scenario) -> np.ndarray:
    """(O, N, S+1) distance − clearance of every simulated sample, recomputed here."""
    pos = report.run.positions_m
    return np.stack([o.distance(pos) - o.clearance_m for o in scenario.convex_obstacles()])


# -- (1) a clear plan validates, numpy and pybullet agree -----------------------------------------


def test_clear_plan_passes_obstacle_clearance(clear_report, scenario):
    rep = clear_report
    assert rep.passed, rep.failed_checks
    c = check(rep, "obstacle_clearance")
    margins = numpy_margins(rep, scenario)
    assert c.passed and c.limit == 0.0
    assert c.value == pytest.approx(margins.min(), abs=1e-12)  # every physics sample counted
    assert c.value >= 0.0 and c.details["violations"] == 0
    o, i, s = np.unravel_index(np.argmin(margins), margins.shape)
    assert c.details["obstacle"] == scenario.convex_obstacles()[o].id
    assert c.details["vehicle"] == scenario.ids[i]
    assert c.details["t_s"] == pytest.approx(rep.run.t_s[s])
    doc = json.loads(json.dumps(rep.to_dict()))
    assert doc["obstacle_clearance"]["min_margin_m"] == c.value
    assert [r["id"] for r in doc["obstacle_clearance"]["per_obstacle"]] == ["block", "mast", "shed"]
    assert all(v["obstacle_violations"] == 0 for v in doc["per_vehicle"])


def test_pybullet_distances_agree_with_numpy(clear_report, scenario):
    c = check(clear_report, "obstacle_crosscheck")
    measure = clear_report.run.obstacle_measure
    n, o = len(scenario.ids), len(scenario.obstacles)
    assert c.passed and c.value == 0 and c.details["queries"] == n * o
    # One query per vehicle–obstacle pair, at its closest sample, measured by pybullet.
    assert {(q.vehicle, q.obstacle) for q in measure.queries} == {
        (i, k) for i in range(n) for k in range(o)
    }
    for q in measure.queries:
        shape = measure.obstacles[q.obstacle].shape
        exact = shape is not ObstacleShape.PRISM  # boxes and cylinders: pybullet's exact shapes
        tol = OBSTACLE_CROSSCHECK_TOL_M if exact else q.tolerance_m
        assert q.pybullet_m is not None and abs(q.pybullet_m - q.numpy_m) <= tol
        assert q.numpy_m == pytest.approx(measure.distance_m[q.vehicle, q.obstacle])
    assert 0.0 < measure.hull_error_m[2] < 5e-3  # the prism's hull, as pybullet built it


def world_with(obstacles: list[ConvexObstacle], radius: float = 1.0) -> World:
    return World(np.ones(1), radius, np.zeros((1, 3)), np.zeros((1, 3)), 240.0, False, obstacles)


def test_pybullet_bodies_match_numpy_geometry_everywhere(scenario):
    """Random points around each shape, inside and out: pybullet's signed centre distance equals
    numpy's distance outside (within the tolerance) and is ≤ 0 inside."""
    obstacles = list(scenario.convex_obstacles())
    world = world_with(obstacles)
    rng = np.random.default_rng(3)
    try:
        for k, body in enumerate(world.obstacles):
            lo, hi = body.obstacle.bounding_box()
            tol = OBSTACLE_CROSSCHECK_TOL_M + body.hull_error_m
            points = rng.uniform(lo - 4.0, hi + 4.0, size=(300, 3))
            for q in points:
                world.place(q[None, :])
                d = float(body.obstacle.distance(q))
                pb = world.obstacle_distance(0, k, d)
                assert pb is not None
                assert (pb <= tol) if d == 0.0 else abs(pb - d) <= tol, (body.obstacle.id, q)
    finally:
        world.close()


def test_crosscheck_catches_a_body_off_by_one_centimetre(scenario):
    """A pybullet body 1 cm from where numpy thinks the obstacle is: every query disagrees."""
    block = scenario.convex_obstacles()[0]
    world = world_with([block])
    try:
        moved = dataclasses.replace(block, polygon_m=block.polygon_m + [0.01, 0.0])
        world.obstacles[0] = ObstacleBody(moved, world.obstacles[0].body, 0.0)
        path = np.linspace([-10.0, 0.0, 6.0], [-6.0, 0.0, 6.0], 5)[None]  # west of the block
        measure = measure_obstacles(world, path)
    finally:
        world.close()
    assert measure is not None and measure.queries
    assert not any(q.agrees() for q in measure.queries)


# -- (2) the planted case: a plan through the block fails, naming who, what and when ------------


def test_plan_through_obstacle_fails_naming_vehicle_obstacle_time(planted_report, scenario):
    rep = planted_report
    assert not rep.passed
    assert rep.failed_checks == ["obstacle_clearance"]  # separation etc. still hold
    c = check(rep, "obstacle_clearance")
    assert c.value < -1.0 and c.details["violations"] > 0
    msg = c.details["message"]
    assert c.details["vehicle"] in msg and "obstacle block" in msg
    t_msg = float(re.search(r"t = ([0-9.]+) s", msg).group(1))
    # At that time the named vehicle really is inside the block's clearance in the simulation.
    s = int(np.argmin(np.abs(rep.run.t_s - t_msg)))
    i = scenario.ids.index(c.details["vehicle"])
    block = scenario.convex_obstacles()[0]
    assert block.distance(rep.run.positions_m[i, s]) < block.clearance_m - 1.0
    assert check(rep, "obstacle_crosscheck").passed  # pybullet sees the same penetration
    assert rep.to_dict()["obstacle_clearance"]["obstacle"] == "block"


def test_gate_refuses_the_planted_record_and_one_without_the_check(
    tmp_path, planted_plan, planted_report, clear_plan, clear_report
):
    bad = tmp_path / "planted"
    bad.mkdir()
    planted_plan.save(bad)
    write_json_atomic(bad / "validation.json", planted_report.to_dict())
    with pytest.raises(ValidationFailedError):
        require_validated(bad, streams(planted_plan))
    good = tmp_path / "clear"
    good.mkdir()
    clear_plan.save(good)
    doc = clear_report.to_dict()
    write_json_atomic(good / "validation.json", doc)
    require_validated(good, streams(clear_plan))  # the honest record passes the gate
    stripped = copy.deepcopy(doc)
    stripped["checks"] = [c for c in doc["checks"] if c["name"] != "obstacle_clearance"]
    write_json_atomic(good / "validation.json", stripped)
    with pytest.raises(VerdictError, match="obstacle_clearance missing"):
        require_validated(good, streams(clear_plan))
    other = copy.deepcopy(doc)
    next(c for c in other["checks"] if c["name"] == "obstacle_clearance")["clearances_m"][
        "shed"
    ] = 1.0
    write_json_atomic(good / "validation.json", other)
    with pytest.raises(VerdictError, match="clearances"):
        require_validated(good, streams(clear_plan))


def test_gate_accepts_an_old_record_of_a_scenario_without_obstacles(tmp_path):
    plan = lane_plan(2)
    report = write_validated(tmp_path, plan)
    assert not [c for c in report.checks if c.name.startswith("obstacle")]
    doc = report.to_dict()
    del doc["obstacle_clearance"]  # written before obstacles existed
    for row in doc["per_vehicle"]:
        assert "obstacle_margin_m" not in row
    write_json_atomic(tmp_path / "validation.json", doc)
    require_validated(tmp_path, SwarmTrajectory.from_plan(plan).sample(20.0))


def test_monte_carlo_fails_every_run_of_the_planted_plan(planted_plan):
    rep = monte_carlo(planted_plan, streams(planted_plan), runs=2, seed=1)
    assert not rep.passed and "monte_carlo" in rep.failed_checks
    for run in rep.monte_carlo["per_run"]:
        assert "obstacle_clearance" in run["failed_checks"] and run["obstacle_margin_m"] < -1.0


# -- (3) mission mode --------------------------------------------------------------------------


def routes(plan: PlanResult) -> list[WaypointRoute]:
    """Waypoints at the plan points, each leg at the plan's average speed over it."""
    out = []
    for i, vid in enumerate(plan.scenario.ids):
        p = plan.positions_m[i]
        legs = np.linalg.norm(np.diff(p, axis=0), axis=1) / plan.scenario.horizon.dt_s
        speeds = np.concatenate([[0.0], np.clip(legs, 0.5, 4.0)])
        out.append(WaypointRoute(vid, p, speeds, np.full(len(p), 0.5), np.zeros(len(p))))
    return out


def test_mission_replay_reports_obstacle_checks(clear_plan, planted_plan):
    clear = validate_missions(clear_plan, streams(clear_plan), routes(clear_plan))
    c = check(clear, "obstacle_clearance")
    assert check(clear, "obstacle_crosscheck").passed
    assert clear.to_dict()["mode"] == "mission"
    assert c.value == pytest.approx(clear.to_dict()["obstacle_clearance"]["min_margin_m"])
    planted = validate_missions(planted_plan, streams(planted_plan), routes(planted_plan))
    assert not planted.passed and "obstacle_clearance" in planted.failed_checks
    bad = check(planted, "obstacle_clearance")
    assert bad.details["obstacle"] == "block" and "t = " in bad.details["message"]
    assert check(planted, "obstacle_crosscheck").passed


# -- (4) figures --------------------------------------------------------------------------------


def test_figures_draw_obstacles_and_clearance(tmp_path: Path, clear_plan, clear_report):
    sim_files = write_figures(clear_report, tmp_path / "sim")
    plan_files = plot_plan(clear_plan, tmp_path / "plan")
    names = {p.name for p in sim_files + plan_files}
    assert {"sim_obstacle_clearance.png", "obstacle_clearance.png"} <= names
    for p in sim_files + plan_files:
        data = p.read_bytes()
        assert data.startswith(PNG) and len(data) > 5000
    # The obstacles are drawn: the top view differs from the same run drawn without them.
    bare = dataclasses.replace(clear_report.run, obstacle_measure=None)
    bare_files = write_figures(bare, tmp_path / "bare")
    assert "sim_obstacle_clearance.png" not in {p.name for p in bare_files}
    top = (tmp_path / "sim" / "figures" / "sim_trajectories_top.png").read_bytes()
    assert top != (tmp_path / "bare" / "figures" / "sim_trajectories_top.png").read_bytes()
