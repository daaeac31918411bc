"""Static obstacles in the planner: refused inputs, plans that keep every clearance at every
instant in every planner mode, checked independently of the planner's geometry (shapely for
the footprints, dense sampling plus a bounded per-step minimisation), and the geometry itself.
"""

from __future__ import annotations

import copy
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from scipy.optimize import minimize_scalar
from shapely.geometry import Point, Polygon

from mavlink_bridge.fence import fly_overs
from planner import PlanResult, PlanStatus, plan, scenario_from_dict
from planner.errors import ScenarioError
from planner.obstacle_geometry import hull_lower_bound, separating_planes
from planner.trajectory import SwarmTrajectory

#: Two vehicles crossing a field with one obstacle in the middle (each test adds its shape).
_FIELD: dict[str, Any] = {
    "name": "field",
    "separation_m": 4.0,
    "horizon": {"steps": 16, "dt_s": 1.0},
    "bounds_m": {"min": [-30.0, -30.0, 0.0], "max": [30.0, 30.0, 20.0]},
    "vehicles": [
        {"id": "west", "start_m": [-20.0, 1.0, 6.0], "goal_m": [20.0, -1.0, 6.0]},
        {"id": "south", "start_m": [2.0, -20.0, 7.0], "goal_m": [-1.0, 20.0, 7.0]},
    ],
}
_SHAPES: dict[str, dict[str, Any]] = {
    "box": {"id": "hall", "box": {"min_m": [-4, -3, 0], "max_m": [4, 3, 12], "yaw_deg": 20}},
    "cylinder": {
        "id": "mast",
        "cylinder": {"center_m": [0.5, 0.0], "radius_m": 2.5, "z_min_m": 0, "z_max_m": 30},
    },
    "prism": {
        "id": "depot",
        "prism": {
            "polygon_m": [[-5, -3], [4, -4], [5, 3], [-2, 4]],
            "z_min_m": 0,
            "z_max_m": 25,
        },
        "clearance_m": 3.0,
    },
}


def _scenario_doc(shape: str, **planner: Any) -> dict[str, Any]:
    doc = copy.deepcopy(_FIELD)
    doc["obstacles"] = [copy.deepcopy(_SHAPES[shape])]
    doc["planner"] = planner
    return doc


# -- an independent distance: shapely footprints, own box corners ----------------------------
def _footprint(spec: dict[str, Any]) -> Polygon | tuple[np.ndarray, float]:
    if "box" in spec:
        lo, hi = np.array(spec["box"]["min_m"], float), np.array(spec["box"]["max_m"], float)
        c = 0.5 * (lo[:2] + hi[:2])
        yaw = math.radians(spec["box"].get("yaw_deg", 0.0))
        rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
        corners = [lo[:2], [hi[0], lo[1]], hi[:2], [lo[0], hi[1]]]
        return Polygon([c + rot @ (np.asarray(q) - c) for q in corners])
    if "prism" in spec:
        return Polygon(spec["prism"]["polygon_m"])
    cyl = spec["cylinder"]
    return np.asarray(cyl["center_m"], float), float(cyl["radius_m"])


def _z_range(spec: dict[str, Any]) -> tuple[float, float]:
    if "box" in spec:
        return float(spec["box"]["min_m"][2]), float(spec["box"]["max_m"][2])
    part = spec.get("prism") or spec["cylinder"]
    return float(part["z_min_m"]), float(part["z_max_m"])


def _distance(spec: dict[str, Any], q: np.ndarray) -> np.ndarray:
    """Distances of points (M, 3) to the obstacle ``spec``, computed without the planner."""
    foot = _footprint(spec)
    if isinstance(foot, Polygon):
        dxy = np.array([foot.distance(Point(x, y)) for x, y in q[:, :2]])
    else:
        centre, radius = foot
        dxy = np.maximum(np.linalg.norm(q[:, :2] - centre, axis=1) - radius, 0.0)
    z0, z1 = _z_range(spec)
    dz = np.maximum.reduce([z0 - q[:, 2], np.zeros(len(q)), q[:, 2] - z1])
    return np.hypot(dxy, dz)


def _independent_clearance(result: PlanResult, spec: dict[str, Any]) -> float:
    """Each step sampled at 64 points, the best refined by bounded minimisation."""
    traj = SwarmTrajectory.from_plan(result)
    dt = traj.dt_s
    best = math.inf
    for i in range(traj.p.shape[0]):
        for k in range(traj.steps - 1):
            p, v, a = traj.p[i, k], traj.v[i, k], traj.a[i, k]

            def at(s: np.ndarray, p=p, v=v, a=a) -> np.ndarray:
                return p + np.outer(s, v) + 0.5 * np.outer(s**2, a)

            sigma = np.linspace(0.0, dt, 64)
            dist = _distance(spec, at(sigma))
            j = int(np.argmin(dist))
            lo, hi = sigma[max(j - 1, 0)], sigma[min(j + 1, 63)]
            fine = minimize_scalar(
                lambda s, at=at: float(_distance(spec, at(np.array([s])))[0]),
                bounds=(lo, hi),
                method="bounded",
                options={"xatol": 1e-9},
            )
            best = min(best, float(dist[j]), float(fine.fun))
    return best


_MODES: dict[str, dict[str, Any]] = {
    "joint": {},
    "split": {"coupling": "split", "workers": 1},
    "cvxpy": {"backend": "cvxpy"},
    "accumulate": {"cuts": "accumulate", "intersample": "off"},
    "all_rows": {"pairs": "all"},
    "plan_points": {"intersample": "off"},
    "straight_start": {"initial": "straight"},
}


@pytest.mark.parametrize("mode", sorted(_MODES))
@pytest.mark.parametrize("shape", sorted(_SHAPES))
def test_plan_keeps_clearance_at_every_instant(shape: str, mode: str) -> None:
    doc = _scenario_doc(shape, **_MODES[mode])
    sc = scenario_from_dict(doc)
    result = plan(sc)
    assert result.status is PlanStatus.CONVERGED, result.solver_info
    spec = doc["obstacles"][0]
    clearance = spec.get("clearance_m", 0.5 * doc["separation_m"])
    measured = _independent_clearance(result, spec)
    assert measured >= clearance - 1e-6, (shape, mode, measured)
    # The planner's own exact minimum agrees with the independent one.
    approach = result.obstacle_approach
    assert approach is not None
    assert approach.distance_m == pytest.approx(measured, abs=1e-5)
    assert approach.lower_bound_m <= measured + 1e-9
    assert result.obstacle_clear and result.flyable
    # Pairs keep d at every instant with intersample cuts, at the plan points without them
    # (obstacles are kept at every instant either way).
    continuous = _MODES[mode].get("intersample", "on") == "on"
    sep = result.min_separation_continuous_m if continuous else result.min_separation_m
    assert sep is not None and sep >= doc["separation_m"] - 1e-6


def test_euler_keeps_clearance() -> None:
    doc = _scenario_doc("box")
    doc["discretization"] = "euler"
    result = plan(scenario_from_dict(doc))
    assert result.status is PlanStatus.CONVERGED
    assert _independent_clearance(result, doc["obstacles"][0]) >= 2.0 - 1e-6


def test_obstacle_binds_and_costs() -> None:
    """The obstacle changes the plan: without it the straight crossing is cheaper, with it the
    closest approach sits at the clearance (the rows bind, within the hull's conservatism)."""
    doc = _scenario_doc("cylinder")
    free = copy.deepcopy(doc)
    free["obstacles"] = []
    with_obstacle = plan(scenario_from_dict(doc))
    without = plan(scenario_from_dict(free))
    assert with_obstacle.objective is not None and without.objective is not None
    assert with_obstacle.objective.total > without.objective.total
    approach = with_obstacle.obstacle_approach
    assert approach is not None
    assert 2.0 - 1e-6 <= approach.distance_m <= 2.0 + 0.3


def test_lazy_rows_match_all_rows() -> None:
    doc = _scenario_doc("prism")
    lazy = plan(scenario_from_dict(doc))
    every = plan(scenario_from_dict(_scenario_doc("prism", pairs="all")))
    assert lazy.objective is not None and every.objective is not None
    assert lazy.objective.total == pytest.approx(every.objective.total, rel=1e-3)


def test_split_deterministic_with_workers() -> None:
    one = plan(scenario_from_dict(_scenario_doc("box", coupling="split", workers=1)))
    two = plan(scenario_from_dict(_scenario_doc("box", coupling="split", workers=2)))
    np.testing.assert_array_equal(one.positions_m, two.positions_m)


def test_wall_across_the_field_is_infeasible_not_an_input_error(tmp_path: Path) -> None:
    doc = _scenario_doc("box", max_iterations=25)
    doc["obstacles"] = [{"id": "wall", "box": {"min_m": [-1, -30, 0], "max_m": [1, 30, 20]}}]
    doc["vehicles"] = doc["vehicles"][:1]  # west → east through the wall
    result = plan(scenario_from_dict(doc))
    assert result.status is PlanStatus.INFEASIBLE
    assert result.solver_info.to_dict()["max_slack_m"] > 0.1
    assert not result.flyable
    # Through the command line: a failed job, written with its status, exit 1.
    path = tmp_path / "wall.yaml"
    path.write_text(yaml.safe_dump(doc))
    proc = subprocess.run(
        [sys.executable, "-m", "dcaswarm", "plan", str(path), "-o", str(tmp_path / "out")],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert proc.returncode == 1, proc.stdout + proc.stderr
    written = json.loads((tmp_path / "out" / "plan.json").read_text())
    assert written["status"] == "infeasible"
    assert written["solver_info"]["max_slack_m"] > 0.1


def test_plan_json_records_clearance(tmp_path: Path) -> None:
    result = plan(scenario_from_dict(_scenario_doc("cylinder")))
    path = result.save(tmp_path)
    doc = json.loads(path.read_text())
    rec = doc["obstacle_clearance"]
    assert rec["obstacle"] == "mast" and rec["vehicle"] in ("west", "south")
    assert rec["min_margin_m"] >= -1e-6
    assert rec["distance_m"] == pytest.approx(rec["min_margin_m"] + 2.0)
    again = PlanResult.load(path)
    assert again.scenario.obstacles == result.scenario.obstacles
    assert again.obstacle_approach == result.obstacle_approach
    free = copy.deepcopy(_FIELD)
    assert plan(scenario_from_dict(free)).to_dict()["obstacle_clearance"] is None


# -- the geometry --------------------------------------------------------------------------
@pytest.mark.parametrize("shape", sorted(_SHAPES))
def test_separating_planes_are_valid_and_tight(shape: str) -> None:
    sc = scenario_from_dict(_scenario_doc(shape))
    obstacle = sc.convex_obstacles()[0]
    spec = _SHAPES[shape]
    rng = np.random.default_rng(7)
    tri = rng.normal(size=(300, 1, 3)) * 8 + [0, 0, 6] + rng.normal(size=(300, 3, 3))
    planes = separating_planes(obstacle, tri)
    lo, hi = obstacle.bounding_box()
    inside = rng.uniform(lo, hi, size=(20000, 3))
    inside = inside[_distance(spec, inside) == 0.0]
    # Valid: the whole obstacle on the inner side of every plane.
    assert np.max(inside @ planes.normal.T - planes.offset_m) <= 1e-9
    # Tight: for disjoint triangles the plane leaves the nearest control point at their
    # distance (dense barycentric sampling of the triangle bounds the distance from above).
    w = np.vstack([rng.dirichlet([1, 1, 1], size=2000), np.eye(3)])
    dense = np.einsum("sm,tmx->tsx", w, tri)
    true = np.array([_distance(spec, d).min() for d in dense])
    assert np.all(planes.separation_m <= true + 1e-9)
    disjoint = true > 0.05
    gap = true[disjoint] - planes.separation_m[disjoint]
    assert np.median(gap) < 0.02
    assert np.all(hull_lower_bound(obstacle, tri) <= true + 1e-9)


# -- refused inputs: exit 2, one line, nothing written ---------------------------------------
_REFUSED: list[tuple[str, dict[str, Any], tuple[str, ...]]] = [
    ("unknown shape", {"id": "x", "sphere": {"radius_m": 1}}, ("obstacles[0]", "sphere")),
    (
        "non-convex",
        {
            "id": "x",
            "prism": {
                "polygon_m": [[0, 0], [4, 0], [4, 4], [2, 1], [0, 4]],
                "z_min_m": 0,
                "z_max_m": 5,
            },
        },
        ("obstacles[0].prism.polygon_m", "not convex"),
    ),
    (
        "degenerate",
        {"id": "x", "prism": {"polygon_m": [[0, 0], [4, 0], [8, 0]], "z_min_m": 0, "z_max_m": 5}},
        ("obstacles[0].prism.polygon_m", "degenerate"),
    ),
    (
        "z order",
        {"id": "x", "cylinder": {"center_m": [0, 0], "radius_m": 1, "z_min_m": 5, "z_max_m": 5}},
        ("obstacles[0].cylinder.z_max_m", "greater than z_min_m"),
    ),
    (
        "radius",
        {"id": "x", "cylinder": {"center_m": [0, 0], "radius_m": 0, "z_min_m": 0, "z_max_m": 5}},
        ("obstacles[0].cylinder.radius_m",),
    ),
    (
        "box order",
        {"id": "x", "box": {"min_m": [0, 0, 0], "max_m": [1, -1, 5]}},
        ("obstacles[0].box.max_m[1]",),
    ),
    (
        "start inside",
        {"id": "hangar", "box": {"min_m": [-22, -1, 0], "max_m": [-18, 3, 10]}},
        ("vehicles[0].start_m", "'west'", "'hangar'", "inside"),
    ),
    (
        "goal too close",
        {
            "id": "pole",
            "cylinder": {"center_m": [22, -1], "radius_m": 0.5, "z_min_m": 0, "z_max_m": 9},
        },
        ("vehicles[0].goal_m", "'west'", "'pole'", "closer than its clearance"),
    ),
]


@pytest.mark.parametrize(("case", "obstacle", "needles"), _REFUSED, ids=[c[0] for c in _REFUSED])
def test_bad_obstacle_refused_by_cli(
    tmp_path: Path, case: str, obstacle: dict[str, Any], needles: tuple[str, ...]
) -> None:
    doc = copy.deepcopy(_FIELD)
    doc["obstacles"] = [obstacle]
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(doc))
    out = tmp_path / "out"
    env = {**os.environ, "COLUMNS": "60"}
    proc = subprocess.run(
        [sys.executable, "-m", "dcaswarm", "plan", str(path), "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=tmp_path,
    )
    assert "Traceback" not in proc.stdout + proc.stderr
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    assert not out.exists()


def test_duplicate_obstacle_id_refused() -> None:
    doc = copy.deepcopy(_FIELD)
    doc["obstacles"] = [copy.deepcopy(_SHAPES["box"]), copy.deepcopy(_SHAPES["box"])]
    with pytest.raises(ScenarioError, match=r"obstacles\[1\]\.id: duplicate id 'hall'"):
        scenario_from_dict(doc)


def test_default_and_own_clearance() -> None:
    doc = copy.deepcopy(_FIELD)
    doc["obstacles"] = [copy.deepcopy(_SHAPES["box"]), copy.deepcopy(_SHAPES["prism"])]
    doc["obstacles"][1]["prism"]["polygon_m"] = [[10, 10], [14, 10], [12, 14]]
    sc = scenario_from_dict(doc)
    assert [o.clearance_m for o in sc.convex_obstacles()] == [2.0, 3.0]
    doc["obstacle_clearance_m"] = 1.5
    assert [o.clearance_m for o in scenario_from_dict(doc).convex_obstacles()] == [1.5, 3.0]


def test_city_block_runs_end_to_end(tmp_path: Path) -> None:
    """The shipped obstacle mission: ``dcaswarm run`` plans, validates and exports it."""
    repo = Path(__file__).resolve().parents[1]
    out = tmp_path / "city"
    proc = subprocess.run(
        [sys.executable, "-m", "dcaswarm", "run", "missions/city_block.yaml", "-o", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
        cwd=repo,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    plan_doc = json.loads((out / "plan.json").read_text())
    assert plan_doc["status"] == "converged"
    assert plan_doc["obstacle_clearance"]["min_margin_m"] >= -1e-6
    validation = json.loads((out / "validation.json").read_text())
    checks = {c["name"]: c for c in validation["checks"]}
    assert validation["passed"] and checks["obstacle_clearance"]["passed"]
    assert checks["obstacle_crosscheck"]["passed"]
    fenced = json.loads((out / "missions" / "uav01.plan").read_text())["geoFence"]
    exclusions = [p for p in fenced["polygons"] if not p["inclusion"]]
    circles = [c for c in fenced["circles"] if not c["inclusion"]]
    # The default (auto) fences every obstacle no planned path passes over: the mast as a
    # circle, the boxes and the prism as polygons; the ones flown over are named as left out.
    result = PlanResult.load(out / "plan.json")
    flown = {
        f.obstacle_id
        for f in fly_overs(SwarmTrajectory.from_plan(result), result.scenario.convex_obstacles())
    }
    polygons = {"hall", "tower", "depot", "annex"} - flown
    assert len(circles) == int("mast" not in flown)
    assert len(exclusions) == len(polygons)
    for name in flown:
        assert name in proc.stdout
