"""Physics facts about the ``mission`` replay (sim.mission_replay)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_sim import make_plan  # the same hand-rolled plans (zoh by default)

from planner.plan import PlanResult
from planner.trajectory import SwarmTrajectory, stream_sha256
from sim.errors import ReplayInputError
from sim.mission_replay import (
    MISSION_OPTIONS,
    MissionGains,
    WaypointRoute,
    pass_speeds,
    routes_sha256,
    validate_missions,
)
from sim.replay import ReplayMode, ReplayOptions, replay

Z = 10.0
R = 0.5  # acceptance radius [m]
A_MAX = 2.0  # default max_force / mass [m/s²]


def line_plan(starts, dirs) -> PlanResult:
    """Each vehicle flies 20 m along its unit direction in 12 s: 1 m/s² for 2 s, 2 m/s for 8 s,
    −1 m/s² for 2 s (then at rest at its goal)."""
    forces = np.zeros((len(dirs), 13, 3))
    for i, u in enumerate(dirs):
        forces[i, :2], forces[i, 10:12] = np.asarray(u), -np.asarray(u)
    return make_plan(forces, starts)


def straight_route(vid, start, u, speed=2.0, hold0=0.0) -> WaypointRoute:
    start, u = np.asarray(start, dtype=float), np.asarray(u, dtype=float)
    return WaypointRoute(
        vid,
        [start, start + 10 * u, start + 20 * u],
        [0.0, speed, speed],
        [R] * 3,
        [hold0, 0.0, 0.0],
    )


def streams_of(plan, rate=20.0):
    return SwarmTrajectory.from_plan(plan).sample(rate)


def check(report, name):
    return next(c for c in report.checks if c.name == name)


def crossing(hold0=0.0):
    """u0 along +x and u1 along +y, both through the origin at the same time (unless u1 first
    holds ``hold0`` at its start)."""
    starts, dirs = [[-10.0, 0.0, Z], [0.0, -10.0, Z]], [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)]
    plan = line_plan(starts, dirs)
    routes = [
        straight_route("u0", starts[0], dirs[0]),
        straight_route("u1", starts[1], dirs[1], hold0=hold0),
    ]
    return plan, streams_of(plan), routes


def test_straight_route_reaches_goal_within_speed_and_force():
    plan = line_plan([[0.0, 0.0, Z]], [(1.0, 0.0, 0.0)])
    route = straight_route("u0", [0.0, 0.0, Z], (1.0, 0.0, 0.0), speed=2.0)
    report = validate_missions(plan, streams_of(plan), [route])
    assert report.mode is ReplayMode.MISSION and report.to_dict()["mode"] == "mission"
    assert report.passed, report.failed_checks
    run = report.run
    goal_err = np.linalg.norm(run.positions_m[0, -1] - route.positions_m[-1])
    assert goal_err < R + 0.01
    assert report.max_goal_error_m < R + 0.01
    # Speed never above the commanded 2 m/s by more than 1 %; force never above the limit.
    assert run.speeds_m_s.max() <= 2.0 * 1.01
    assert run.speeds_m_s.max() > 1.99  # it does cruise at the commanded speed
    assert run.force_ratio.max() <= 1.0 + 1e-9
    # Cruise legs take ≈ length / speed (±10 %, plus the time to accelerate or brake).
    pv = report.per_vehicle[0]
    t = pv["waypoint_reached_s"]
    assert pv["reached_final_waypoint"] and pv["waypoints_reached"] == 3 and t[0] == 0.0
    accel_s = 2.0 / A_MAX
    for leg_s in (t[1] - t[0], t[2] - t[1]):
        assert abs(leg_s - 10.0 / 2.0) <= 0.1 * 5.0 + accel_s
    # The run ends ~2 s after the last waypoint is reached.
    assert run.t_s[-1] == pytest.approx(t[2] + 2.0, abs=2 / 240)
    # Straight line: no lateral motion at all.
    assert np.abs(run.positions_m[0, :, 1:] - [0.0, Z]).max() < 1e-9
    # Schedule lag is informational in mission mode.
    track = check(report, "tracking_error")
    assert track.informational is True and track.passed is True
    assert report.max_tracking_error_m == pytest.approx(pv["max_tracking_error_m"])
    assert report.max_tracking_error_m > 0.0


def test_crossing_routes_fail_separation_and_pybullet_agrees():
    plan, streams, routes = crossing()
    report = validate_missions(plan, streams, routes)
    sep = check(report, "separation")
    assert not sep.passed and sep.margin < 0
    assert report.min_separation_m < 0.1  # identical timing: they meet at the origin
    assert report.worst_pair is not None and list(report.worst_pair[:2]) == ["u0", "u1"]
    assert report.pybullet_agrees and check(report, "pybullet_crosscheck").passed
    contacts = [q for q in report.run.queries if q.pybullet_m is not None and q.pybullet_m < 1.0]
    assert contacts, "pybullet saw the overlap"
    assert not report.passed and "separation" in report.failed_checks


def test_crossing_routes_with_delayed_start_pass():
    plan, streams, routes = crossing(hold0=6.0)
    report = validate_missions(plan, streams, routes)
    assert report.passed, report.failed_checks
    assert report.min_separation_m > 3.0
    assert report.pybullet_agrees
    # u1 held at its start for 6 s: it left no earlier and arrives about 6 s later than u0.
    run = report.run
    moved = np.linalg.norm(run.positions_m[1] - routes[1].positions_m[0], axis=-1) > 1e-9
    assert run.t_s[np.argmax(moved)] == pytest.approx(6.0, abs=2 / 240)
    t0, t1 = (pv["waypoint_reached_s"][-1] for pv in report.per_vehicle)
    assert t1 - t0 == pytest.approx(6.0, abs=0.05)
    delays = [pv["arrival_delay_s"] for pv in report.per_vehicle]
    assert delays[1] == pytest.approx(delays[0] + 6.0, abs=0.05)


@pytest.mark.parametrize("radius", [0.5, 3.0])
def test_corner_cutting_conflict(radius):
    # u0 turns 90° at (10, 0); u1 holds 1.5 m inside the corner, 1.5 m from both legs (> d).
    # A large acceptance radius makes u0 turn early and cut the corner right through u1.
    inside = [8.5, 1.5, Z]
    plan = make_plan(np.zeros((2, 13, 3)), [[10.0, 10.0, Z], inside])  # goals = the routes' ends
    corner = WaypointRoute(
        "u0",
        [[0.0, 0.0, Z], [10.0, 0.0, Z], [10.0, 10.0, Z]],
        [0.0, 2.0, 2.0],
        [radius] * 3,
        [0.0] * 3,
    )
    holder = WaypointRoute("u1", [inside], [0.0], [0.5], [0.0])
    report = validate_missions(plan, streams_of(plan), [corner, holder])
    run = report.run
    assert run.speeds_m_s.max() <= 2.0 * 1.01 and run.force_ratio.max() <= 1.0 + 1e-9
    assert report.pybullet_agrees and check(report, "pybullet_crosscheck").passed
    assert check(report, "goal_error").passed
    cut = np.linalg.norm(run.positions_m[0, :, :2] - [10.0, 0.0], axis=-1).min()
    if radius == 0.5:
        assert cut < 0.3 and report.passed, report.failed_checks
    else:
        assert cut > 1.0  # never came near the corner waypoint itself
        assert report.failed_checks == ["separation"]
        assert report.min_separation_m < 0.5


def test_densely_sampled_feasible_plan_passes():
    # Two vehicles 5 m apart, fanning out; accelerate 1.5 m/s² for 2 s, brake as long, rest.
    forces = np.zeros((2, 11, 3))
    for i, u in enumerate([(1.0, 0.0, 0.0), (0.6, 0.8, 0.0)]):
        forces[i, :2], forces[i, 2:4] = 1.5 * np.asarray(u), -1.5 * np.asarray(u)
    plan = make_plan(forces, [[0.0, 0.0, Z], [0.0, 5.0, Z]])
    streams = streams_of(plan)
    routes = []
    for s in streams:
        pts = s.position_m[::20]  # one waypoint a second (20 Hz stream)
        assert np.allclose(s.t_s[::20], np.arange(len(pts)))
        legs = np.r_[0.0, np.linalg.norm(np.diff(pts, axis=0), axis=1)]
        routes.append(
            WaypointRoute(s.vehicle_id, pts, legs / 1.0, [0.25] * len(pts), [0.0] * len(pts))
        )
    report = validate_missions(plan, streams, routes)
    assert report.passed, report.failed_checks
    assert report.min_separation_m > 4.0
    assert report.max_speed_ratio <= 3.0 * 1.01 / 4.0
    assert report.max_tracking_error_m < 1.5  # the missions keep roughly to the plan's clock
    assert report.stream_sha256 == stream_sha256(streams)
    assert report.to_dict()["routes_sha256"] == routes_sha256(routes)


def test_same_inputs_same_report():
    plan, streams, routes = crossing(hold0=6.0)
    a = validate_missions(plan, streams, routes).to_dict()
    b = validate_missions(plan, streams, routes).to_dict()
    assert json.dumps(a, allow_nan=False) == json.dumps(b, allow_nan=False)


def test_wind_and_noise_are_seeded_and_resisted():
    from sim.disturbances import Disturbances

    plan = line_plan([[0.0, 0.0, Z]], [(1.0, 0.0, 0.0)])
    route = straight_route("u0", [0.0, 0.0, Z], (1.0, 0.0, 0.0))
    dist = Disturbances(wind_n=(0.0, 0.2, 0.0), force_noise_std_n=0.1, seed=3)
    opts = MISSION_OPTIONS.with_disturbances(dist)
    a = validate_missions(plan, streams_of(plan), [route], opts)
    b = validate_missions(plan, streams_of(plan), [route], opts)
    c = validate_missions(
        plan, streams_of(plan), [route], opts.with_disturbances(dist.with_seed(4))
    )
    assert a.to_dict() == b.to_dict() and a.to_dict() != c.to_dict()
    lateral = np.abs(a.run.positions_m[0, :, 1]).max()
    assert 0.0 < lateral < 0.5  # pushed sideways, pulled back on course
    assert a.passed, a.failed_checks


def test_unreached_final_waypoint_fails_goal_error():
    plan = line_plan([[0.0, 0.0, Z]], [(1.0, 0.0, 0.0)])
    route = WaypointRoute(
        "u0", [[0.0, 0.0, Z], [10.0, 0.0, Z], [20.0, 0.0, Z]], [0.0, 2.0, 0.0], [R] * 3, [0.0] * 3
    )  # speed 0 on the last leg
    report = validate_missions(plan, streams_of(plan), [route])
    goal = check(report, "goal_error")
    assert not goal.passed and goal.details["unreached"] == ["u0"]
    assert report.per_vehicle[0]["reached_final_waypoint"] is False
    assert report.per_vehicle[0]["waypoint_reached_s"][2] is None
    assert report.run.t_s[-1] == pytest.approx(2 * 12.0 + 30.0)  # stopped by the time cap
    assert not report.passed


def test_pass_speeds_brake_for_stops_and_turns():
    a_b = 1.0
    pts = [[0, 0, Z], [10, 0, Z], [20, 0, Z], [20, 10, Z], [20, 10, Z], [30, 10, Z]]
    route = WaypointRoute("u0", pts, [0, 2, 2, 2, 0, 2], [R] * 6, [0, 0, 0, 0, 1.0, 0])
    v = pass_speeds(route, a_b)
    assert v[1] == pytest.approx(2.0)  # straight through
    assert v[2] == pytest.approx(math.sqrt(a_b * R / math.tan(math.pi / 4)))  # 90° turn
    assert v[3] == 0.0  # followed by a zero-length leg to a hold waypoint: stop
    assert v[4] == 0.0 and v[5] == 0.0  # hold, last


def test_routes_hash_and_input_errors():
    plan, streams, routes = crossing()
    h = routes_sha256(routes)
    assert h == routes_sha256(list(routes)) and len(h) == 64
    moved = WaypointRoute(
        "u1",
        routes[1].positions_m + [0.0, 0.0, 1e-9],
        routes[1].speeds_m_s,
        routes[1].acceptance_radius_m,
        routes[1].hold_s,
    )
    assert routes_sha256([routes[0], moved]) != h
    assert routes_sha256(routes[::-1]) != h
    with pytest.raises(ReplayInputError, match="routes"):
        validate_missions(plan, streams, routes[:1])
    with pytest.raises(ReplayInputError, match="vehicle_id"):
        validate_missions(plan, streams, routes[::-1])
    with pytest.raises(ReplayInputError, match="acceptance_radius_m"):
        WaypointRoute("u0", [[0, 0, 0], [1, 0, 0]], [0, 1], [0.5, -0.1], [0, 0])
    # param2 = 0 means "the firmware's default": a route may say so, the generic model (which
    # has no default) refuses it before flying.
    no_radius = WaypointRoute("u0", [[-10, 0, Z], [10, 0, Z]], [0, 1], [0.5, 0.0], [0, 0])
    with pytest.raises(ReplayInputError, match="generic model"):
        validate_missions(plan, streams, [no_radius, routes[1]])
    with pytest.raises(ReplayInputError, match="speeds_m_s"):
        WaypointRoute("u0", [[0, 0, 0], [1, 0, 0]], [0, -1], [0.5, 0.5], [0, 0])
    with pytest.raises(ReplayInputError, match="positions_m"):
        WaypointRoute("u0", [[0, 0], [1, 0]], [0, 1], [0.5, 0.5], [0, 0])
    with pytest.raises(ReplayInputError, match="physics_hz"):
        ReplayOptions(mode=ReplayMode.MISSION, physics_hz=1.0)
    with pytest.raises(ReplayInputError, match="gravity"):
        ReplayOptions(mode=ReplayMode.MISSION, gravity=True)
    with pytest.raises(ReplayInputError, match="mode"):
        validate_missions(plan, streams, routes, ReplayOptions(mode=ReplayMode.TRACK))
    with pytest.raises(ReplayInputError, match="validate_missions"):
        replay(plan, streams, ReplayOptions(mode=ReplayMode.MISSION))


def test_mission_builder_and_replay_assume_the_same_cornering_share() -> None:
    """Acceptance radii are sized for the braking/cornering share the replay's autopilot uses."""
    from mavlink_bridge.missions import CORNER_ACCEL_FRACTION

    assert CORNER_ACCEL_FRACTION == MissionGains().brake_fraction
