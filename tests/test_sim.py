"""Physics facts about the pybullet replay and validation (sim package)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from planner.plan import Method, PlanResult, PlanStatus, VehicleTrajectory
from planner.scenario import scenario_from_dict
from planner.trajectory import SwarmTrajectory, stream_sha256
from sim.controller import ControllerGains, held_samples, saturate
from sim.disturbances import Disturbances
from sim.errors import ReplayInputError, SimError
from sim.monte_carlo import monte_carlo
from sim.replay import ReplayMode, ReplayOptions, replay
from sim.report import subsample, write_figures, write_report
from sim.validate import validate


def make_plan(
    forces,
    starts,
    dt=1.0,
    disc="zoh",
    m=1.0,
    fmax=2.0,
    vmax=4.0,
    d=1.0,
    v0=None,
    bounds=((-50, -50, 0), (50, 50, 30)),
) -> PlanResult:
    """A hand-made plan: roll the chosen (N, K, 3) forces out with the plan's own model."""
    forces = np.asarray(forces, dtype=float)
    n, k, _ = forces.shape
    p, v = np.zeros((n, k, 3)), np.zeros((n, k, 3))
    p[:, 0] = starts
    if v0 is not None:
        v[:, 0] = v0
    for s in range(k - 1):
        v[:, s + 1] = v[:, s] + dt * forces[:, s] / m
        p[:, s + 1] = p[:, s] + dt * v[:, s]
        if disc == "zoh":
            p[:, s + 1] += dt * dt / (2 * m) * forces[:, s]
    doc = {
        "name": "hand",
        "separation_m": d,
        "horizon": {"steps": k, "dt_s": dt},
        "discretization": disc,
        "bounds_m": {"min": list(bounds[0]), "max": list(bounds[1])},
        "vehicle_defaults": {"mass_kg": m, "max_speed_m_s": vmax, "max_force_n": fmax},
        "vehicles": [
            {
                "id": f"u{i}",
                "start_m": p[i, 0].tolist(),
                "goal_m": p[i, -1].tolist(),
                "start_velocity_m_s": v[i, 0].tolist(),
                "goal_velocity_m_s": v[i, -1].tolist(),
            }
            for i in range(n)
        ],
    }
    trajectories = tuple(VehicleTrajectory(f"u{i}", p[i], v[i], forces[i]) for i in range(n))
    return PlanResult(
        scenario=scenario_from_dict(doc),
        method=Method.DCA,
        status=PlanStatus.CONVERGED,
        trajectories=trajectories,
        iterations=1,
        wall_time_s=0.0,
    )


def bang_bang(k=11, steps=2, f=1.5, dirs=((1.0, 0.0, 0.0), (0.6, 0.8, 0.0))) -> np.ndarray:
    """Accelerate for ``steps`` steps, decelerate as long, then rest: ends at rest."""
    out = np.zeros((len(dirs), k, 3))
    for i, u in enumerate(dirs):
        out[i, :steps] = f * np.asarray(u)
        out[i, steps : 2 * steps] = -f * np.asarray(u)
    return out


STARTS = [[0.0, 0.0, 10.0], [0.0, 5.0, 10.0]]


def streams_of(plan, rate=20.0):
    return SwarmTrajectory.from_plan(plan).sample(rate)


def check(report, name):
    return next(c for c in report.checks if c.name == name)


@pytest.mark.parametrize("dt", [1.0, 0.5])
def test_forces_replay_of_zoh_plan_matches_plan_points(dt):
    plan = make_plan(bang_bang(), STARTS, dt=dt)
    run = replay(plan, streams_of(plan), ReplayOptions(mode=ReplayMode.FORCES, physics_hz=240))
    at_points = run.positions_m[:, run.plan_point_steps]
    assert np.abs(at_points - plan.positions_m).max() < 1e-6
    assert np.abs(run.velocities_m_s[:, run.plan_point_steps] - plan.velocities_m_s).max() < 1e-6
    # ... and in between, the exact zoh motion (not the O(h) semi-implicit Euler drift).
    assert run.tracking_error_m.max() < 1e-6
    report = validate(plan, streams_of(plan), ReplayOptions(mode=ReplayMode.FORCES))
    assert report.passed and report.max_model_drift_m < 1e-6


def test_forces_replay_of_euler_plan_shows_model_drift():
    forces = bang_bang()
    zoh, euler = make_plan(forces, STARTS), make_plan(forces, STARTS, disc="euler")
    assert np.abs(zoh.positions_m - euler.positions_m).max() > 0.1
    report = validate(euler, streams_of(euler), ReplayOptions(mode=ReplayMode.FORCES))
    assert report.max_model_drift_m > 0.1
    # Physics under the held forces is the zoh motion, whatever the plan's model said.
    assert (
        np.abs(report.run.positions_m[:, report.run.plan_point_steps] - zoh.positions_m).max()
        < 1e-6
    )
    assert check(report, "tracking_error").informational is True
    assert check(report, "tracking_error").passed is True


@pytest.mark.parametrize("mode", ["track", "forces"])
def test_conflict_between_plan_points_fails_separation(mode):
    # Two vehicles cross the origin at t = 0.5 s; at the plan points they are 2.83 m > d apart.
    d = 2.0
    plan = make_plan(
        np.zeros((2, 2, 3)),
        [[-2.0, 0.0, 10.0], [0.0, -2.0, 10.0]],
        v0=[[4.0, 0.0, 0.0], [0.0, 4.0, 0.0]],
        vmax=5.0,
        d=d,
    )
    assert plan.feasible  # the plan points alone look fine
    report = validate(plan, streams_of(plan), ReplayOptions(mode=mode))
    sep = check(report, "separation")
    assert not sep.passed and sep.margin < 0
    assert report.min_separation_m < 0.05
    worst = report.worst_pair
    assert worst is not None and (worst.vehicle_a, worst.vehicle_b) == ("u0", "u1")
    assert abs(worst.t_s - 0.5) < 0.01
    assert report.pybullet_agrees and check(report, "pybullet_crosscheck").passed
    contacts = [q for q in report.run.queries if q.pybullet_m is not None and q.pybullet_m < d]
    assert contacts, "pybullet saw the overlap"
    # Collision response is off: the spheres passed through each other undisturbed.
    assert report.max_tracking_error_m < 1e-9
    assert not report.passed


def test_force_limit_too_low_fails_max_force_and_tracking():
    plan = make_plan(bang_bang(), STARTS)
    weak_doc = plan.scenario.model_dump(mode="json")
    weak_doc["vehicle_defaults"]["max_force_n"] = 0.75  # the plan needs 1.5 N
    weak = dataclasses.replace(plan, scenario=scenario_from_dict(weak_doc))
    report = validate(weak, streams_of(weak), ReplayOptions(mode=ReplayMode.TRACK))
    assert not check(report, "max_force").passed
    assert report.max_force_ratio == pytest.approx(2.0)
    # The controller saturates: the produced force never exceeds the limit ...
    assert report.run.force_ratio.max() <= 1.0 + 1e-9
    # ... so the vehicle falls behind its setpoints.
    assert not check(report, "tracking_error").passed
    assert report.max_demand_ratio > 1.0
    # The same plan with its true limit passes.
    assert validate(plan, streams_of(plan)).passed


def test_geofence_excursion_fails():
    forces = np.zeros((1, 10, 3))
    forces[0, :2, 0], forces[0, 2:6, 0], forces[0, 6:8, 0] = 1.5, -1.5, 1.5  # out to 6 m, back
    plan = make_plan(forces, [[0.0, 0.0, 10.0]], bounds=((-5, -5, 0), (5, 5, 30)))
    report = validate(plan, streams_of(plan))
    geo = check(report, "geofence")
    assert not geo.passed and geo.value > 0
    assert geo.details["max_excursion_m"] == pytest.approx(1.0, abs=1e-6)
    assert report.geofence_violations == geo.value
    assert report.min_separation_m == float("inf")  # one vehicle
    json.dumps(report.to_dict(), allow_nan=False)


@pytest.mark.parametrize("rate", [20.0, 50.0])
def test_track_mode_passes_feasible_plan(rate):
    # dt = 0.75 s: plan points fall between 50 Hz setpoint samples.
    rng = np.random.default_rng(3)
    forces = bang_bang(k=14, steps=3, f=1.2)
    forces[:, 7:11] += rng.uniform(-0.3, 0.3, size=(2, 4, 3))
    forces[:, 11:13] = 0.0
    plan = make_plan(forces, STARTS, dt=0.75)
    report = validate(plan, streams_of(plan, rate), ReplayOptions(mode=ReplayMode.TRACK))
    assert report.passed, report.failed_checks
    assert report.max_tracking_error_m < 0.1
    assert report.rate_hz == rate and report.physics_hz == 240.0


def test_monte_carlo_is_reproducible():
    plan = make_plan(bang_bang(), STARTS)
    streams = streams_of(plan)
    dist = Disturbances(
        wind_n=(0.1, -0.05, 0.0), force_noise_std_n=0.2, latency_s=0.05, drop_probability=0.2
    )
    a = monte_carlo(
        plan, streams, runs=3, seed=7, options=ReplayOptions(disturbances=dist)
    ).to_dict()
    b = monte_carlo(
        plan, streams, runs=3, seed=7, options=ReplayOptions(disturbances=dist)
    ).to_dict()
    c = monte_carlo(
        plan, streams, runs=3, seed=8, options=ReplayOptions(disturbances=dist)
    ).to_dict()
    assert json.dumps(a, allow_nan=False) == json.dumps(b, allow_nan=False)
    assert a != c
    mc = a["monte_carlo"]
    assert mc["runs"] == 3 and [r["seed"] for r in mc["per_run"]] == [7, 8, 9]
    margins = [r["separation_margin_m"] for r in mc["per_run"]]
    assert a["min_separation_m"] - a["required_separation_m"] == pytest.approx(min(margins))
    assert a["disturbances"]["seed"] == 7 + mc["worst_run"]
    assert check_dict(a, "monte_carlo")["passed"] == a["passed"]


def check_dict(doc, name):
    return next(c for c in doc["checks"] if c["name"] == name)


def test_report_document_and_stream_hash(tmp_path):
    plan = make_plan(bang_bang(), STARTS)
    streams = streams_of(plan)
    report = validate(plan, streams)
    doc = report.to_dict()
    assert doc["stream_sha256"] == stream_sha256(streams)
    for key in (
        "format",
        "passed",
        "mode",
        "rate_hz",
        "physics_hz",
        "min_separation_m",
        "required_separation_m",
        "worst_pair",
        "max_force_ratio",
        "max_speed_ratio",
        "geofence_violations",
        "max_tracking_error_m",
        "checks",
        "stream_sha256",
    ):
        assert key in doc
    assert doc["format"] == "dcaswarm-validation/1" and doc["mode"] == "track"
    assert {c["name"] for c in doc["checks"]} >= {
        "separation",
        "max_force",
        "max_speed",
        "geofence",
        "goal_error",
        "tracking_error",
        "pybullet_crosscheck",
    }
    units = {"separation": "m", "max_force": "ratio", "geofence": "count", "goal_error": "m"}
    for c in doc["checks"]:
        assert {"name", "passed", "value", "limit", "margin", "unit", "informational"} <= set(c)
        assert c["unit"] == units.get(c["name"], c["unit"])
        assert c["margin"] == pytest.approx(
            c["limit"] - c["value"] if c["name"] != "separation" else c["value"] - c["limit"]
        )
    assert doc["passed"] == all(c["passed"] for c in doc["checks"])
    assert [v["id"] for v in doc["per_vehicle"]] == ["u0", "u1"]
    path = write_report(report, tmp_path)
    assert json.loads(path.read_text()) == json.loads(json.dumps(doc))
    series = report.time_series()
    s = len(series["t_s"])
    assert series["positions_m"].shape == (2, s, 3)
    assert series["speed_ratio"].shape == series["force_ratio"].shape == (2, s)
    files = write_figures(report, tmp_path)
    assert len(files) == 5 and all(
        f.parent == tmp_path / "figures" and f.stat().st_size for f in files
    )


def test_gravity_needs_hover_thrust_from_the_same_limit():
    plan = make_plan(bang_bang(), STARTS, fmax=12.0)
    report = validate(plan, streams_of(plan), ReplayOptions(gravity=True))
    assert report.passed and report.gravity and report.max_tracking_error_m < 1e-6
    assert report.max_force_ratio == pytest.approx(np.hypot(1.5, 9.80665) / 12.0)
    weak = make_plan(bang_bang(), STARTS, fmax=2.0)  # cannot even hover
    bad = validate(weak, streams_of(weak), ReplayOptions(gravity=True))
    assert not check(bad, "max_force").passed and not bad.passed


def test_bad_inputs_are_refused():
    plan = make_plan(bang_bang(), STARTS, dt=1.0)
    streams = streams_of(plan)
    with pytest.raises(ReplayInputError) as err:
        replay(plan, streams, ReplayOptions(mode=ReplayMode.FORCES, physics_hz=250.7))
    assert err.value.field == "physics_hz" and isinstance(err.value, SimError)
    with pytest.raises(ReplayInputError) as err:
        replay(plan, streams[::-1])
    assert err.value.field == "streams[0].vehicle_id"
    with pytest.raises(ReplayInputError):
        ReplayOptions(mode="fly")  # type: ignore[arg-type]
    # the options are checked once, when made: nothing is replayed with bad ones
    for bad, field in (
        ({"physics_hz": 5.0}, "physics_hz"),
        ({"physics_hz": float("nan")}, "physics_hz"),
        ({"settle_s": -1.0}, "settle_s"),
    ):
        with pytest.raises(ReplayInputError) as err:
            ReplayOptions(**bad)  # type: ignore[arg-type]
        assert err.value.field == field
    assert ReplayOptions(mode="forces").mode is ReplayMode.FORCES  # type: ignore[arg-type]
    with pytest.raises(ReplayInputError) as err:
        Disturbances(drop_probability=1.5)
    assert err.value.field == "disturbances.drop_probability"
    with pytest.raises(ReplayInputError):
        monte_carlo(plan, streams, runs=0)


def test_setpoint_hold_latency_and_drops():
    t_samples = np.arange(5) * 0.1
    received = np.array([[True, True, False, False, True]])
    idx, age = held_samples(np.array([0.0, 0.12, 0.25, 0.35, 0.45]), t_samples, received, 0.02)
    assert idx.tolist() == [[0, 1, 1, 1, 4]]
    assert age[0, 2] == pytest.approx(0.25 - 0.12)
    f = saturate(np.array([[3.0, 4.0, 0.0], [0.1, 0.0, 0.0]]), np.array([2.0, 2.0]))
    assert np.linalg.norm(f[0]) == pytest.approx(2.0) and f[1].tolist() == [0.1, 0.0, 0.0]
    assert ControllerGains().kp == pytest.approx(6.25)
    idx = subsample(10_000, keep=4321)
    assert len(idx) <= 2000 and 4321 in idx and idx[0] == 0 and idx[-1] == 9999
