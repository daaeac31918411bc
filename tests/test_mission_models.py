"""Physics facts of the per-firmware mission-mode models (sim.mission_models), in pybullet,
and the export/gate path that records and checks which model validated."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from test_pipeline import dcaswarm
from test_sim import make_plan

from dcaswarm.delivery import missions_for_upload, validated_streams
from mavlink_bridge.errors import RecordFieldError, ValidationGateError
from mavlink_bridge.gate import require_mission_validated
from mavlink_bridge.missions import Autopilot
from planner.plan import PlanResult
from planner.trajectory import SwarmTrajectory
from sim.mission_params import ArduPilotNavParams, MissionModel, Px4NavParams
from sim.mission_replay import WaypointRoute, validate_missions
from sim.scurve import SCurve

ROOT = Path(__file__).resolve().parents[1]
Z = 10.0
CORNER = np.array([20.0, 0.0, Z])
L_ROUTE = [[0.0, 0.0, Z], CORNER, [20.0, 20.0, Z]]  # 20 m east, then a 90° turn north
PX4 = Px4NavParams(
    nav_acc_rad_m=0.5,
    mpc_xy_cruise_m_s=3.0,
    mpc_acc_hor_m_s2=1.0,
    mpc_jerk_auto_m_s3=2.0,
    mpc_xy_traj_p=1.0,
    mpc_acc_up_max_m_s2=1.0,
    mpc_acc_down_max_m_s2=1.0,
)
AP = ArduPilotNavParams(
    wpnav_speed_m_s=3.0,
    wpnav_radius_m=1.0,
    wpnav_accel_m_s2=1.0,
    wpnav_accel_c_m_s2=0.0,  # ArduPilot default: corners at 2 × WPNAV_ACCEL
    wpnav_jerk_m_s3=1.0,
    wpnav_accel_z_m_s2=1.0,
)
PARAMS = {MissionModel.PX4: PX4, MissionModel.ARDUPILOT: AP}
ACCEL = {MissionModel.PX4: PX4.mpc_acc_hor_m_s2, MissionModel.ARDUPILOT: AP.wpnav_accel_m_s2}
JERK = {MissionModel.PX4: PX4.mpc_jerk_auto_m_s3, MissionModel.ARDUPILOT: AP.wpnav_jerk_m_s3}
#: Tolerances on the *vehicle's* (not the target's) finite-difference acceleration and jerk:
#: the position loop adds its corrections on top of the firmware's feed-forward.
ACCEL_TOL, JERK_TOL = 1.10, 1.5
FIRMWARES = [MissionModel.PX4, MissionModel.ARDUPILOT]
#: Parameter file name → the model's field, per firmware (WPNAV_* but JERK in cm).
FILE_FIELDS = {
    "px4": {
        "NAV_ACC_RAD": "nav_acc_rad_m",
        "NAV_MC_ALT_RAD": "nav_mc_alt_rad_m",
        "MPC_XY_CRUISE": "mpc_xy_cruise_m_s",
        "MPC_ACC_HOR": "mpc_acc_hor_m_s2",
        "MPC_JERK_AUTO": "mpc_jerk_auto_m_s3",
        "MPC_Z_V_AUTO_UP": "mpc_z_v_auto_up_m_s",
        "MPC_Z_V_AUTO_DN": "mpc_z_v_auto_dn_m_s",
    },
    "ardupilot": {
        "WPNAV_SPEED": "wpnav_speed_m_s",
        "WPNAV_RADIUS": "wpnav_radius_m",
        "WPNAV_ACCEL": "wpnav_accel_m_s2",
        "WPNAV_ACCEL_C": "wpnav_accel_c_m_s2",
        "WPNAV_JERK": "wpnav_jerk_m_s3",
        "WPNAV_SPEED_UP": "wpnav_speed_up_m_s",
        "WPNAV_SPEED_DN": "wpnav_speed_dn_m_s",
    },
}


def fly(model, points, speeds, radius=1.0, holds=None):
    """One vehicle flies the route (param2 ``radius`` at every waypoint but the goal); its plan
    rests at the route's end (the goal)."""
    n = len(points)
    plan = make_plan(np.zeros((1, 13, 3)), [points[-1]], bounds=((-50, -50, 0), (50, 50, 30)))
    streams = SwarmTrajectory.from_plan(plan).sample(20.0)
    radii = [radius] * (n - 1) + [0.2]  # the goal's own small radius, as the exports write
    route = WaypointRoute("u0", points, speeds, radii, holds or [0.0] * n)
    return validate_missions(plan, streams, [route], model=model, params=[PARAMS[model]])


def derivatives(run, stride: int = 6):
    """(x, horizontal speed, acceleration, jerk) from finite differences of the flown
    positions sampled every ``stride`` physics steps (40 Hz at 240 Hz); x where each is taken."""
    p = run.positions_m[0, ::stride]
    h = stride / run.physics_hz
    v = np.diff(p[:, :2], axis=0) / h
    a = np.diff(v, axis=0) / h
    j = np.diff(a, axis=0) / h
    x = p[:, 0]
    return [(x[k : k + len(d)], np.linalg.norm(d, axis=1)) for k, d in ((0, v), (1, a), (1, j))]


@pytest.fixture(scope="module", params=FIRMWARES, ids=lambda m: m.value)
def corner_flight(request):
    model = request.param
    return model, fly(model, L_ROUTE, [0.0, 2.0, 2.0])


def test_speed_accel_jerk_within_the_firmware_limits(corner_flight) -> None:
    model, report = corner_flight
    assert report.passed, report.failed_checks
    assert report.mission_model is model and report.to_dict()["mission_model"] == model.value
    (_, speed), (xa, accel), (xj, jerk) = derivatives(report.run)
    assert speed.max() <= 2.0 * 1.01  # never above the leg's DO_CHANGE_SPEED (< cruise 3 m/s)
    assert speed.max() >= 2.0 * 0.98  # the 20 m straight leg reaches it
    # A PX4 trajectory keeps its limits everywhere; ArduPilot's corner superposes the end of
    # one leg's S-curve on the start of the next, each within the limits: at most twice them.
    corner = 2.0 if model is MissionModel.ARDUPILOT else 1.0
    assert accel.max() <= ACCEL[model] * ACCEL_TOL * corner
    assert jerk.max() <= JERK[model] * JERK_TOL * corner
    # On the first leg, away from the corner, the single-leg limits hold for both.
    assert accel[xa < CORNER[0] - 5.0].max() <= ACCEL[model] * ACCEL_TOL
    assert jerk[xj < CORNER[0] - 5.0].max() <= JERK[model] * JERK_TOL
    assert report.per_vehicle[0]["nav_params"] == PARAMS[model].to_dict()


def test_corner_is_cut_within_the_firmware_radius(corner_flight) -> None:
    model, report = corner_flight
    run = report.run
    gap = np.linalg.norm(run.positions_m[0] - CORNER, axis=1)
    apex = int(np.argmin(gap))
    radius = AP.wpnav_radius_m if model is MissionModel.ARDUPILOT else 1.0  # param2 = 1 m
    assert 0.05 < gap[apex] <= radius + 0.1  # cut (no stop at the corner), within the radius
    assert np.linalg.norm(run.velocities_m_s[0, apex]) > 0.3  # flown through, not stopped


def test_ardupilot_ignores_param2_px4_honours_it() -> None:
    ap_small = fly(MissionModel.ARDUPILOT, L_ROUTE, [0.0, 2.0, 2.0], radius=0.3)
    ap_large = fly(MissionModel.ARDUPILOT, L_ROUTE, [0.0, 2.0, 2.0], radius=3.0)
    assert np.array_equal(ap_small.run.positions_m, ap_large.run.positions_m)
    px_small = fly(MissionModel.PX4, L_ROUTE, [0.0, 2.0, 2.0], radius=0.3)
    px_large = fly(MissionModel.PX4, L_ROUTE, [0.0, 2.0, 2.0], radius=3.0)
    cut = [
        np.linalg.norm(r.run.positions_m[0] - CORNER, axis=1).min() for r in (px_small, px_large)
    ]
    assert cut[0] <= 0.3 + 0.1 and 0.5 < cut[1] <= 3.0 + 0.1  # the larger radius cuts more


@pytest.mark.parametrize("model", FIRMWARES, ids=lambda m: m.value)
def test_do_change_speed_changes_the_speed(model) -> None:
    points = [[0.0, 0.0, Z], [12.0, 0.0, Z], [36.0, 0.0, Z]]
    report = fly(model, points, [0.0, 1.0, 2.5])
    assert report.passed, report.failed_checks
    x = report.run.positions_m[0, :, 0]
    speed = np.linalg.norm(report.run.velocities_m_s[0], axis=1)
    assert speed[x < 10.0].max() <= 1.0 * 1.01  # the first leg at its 1 m/s
    assert 2.5 * 0.98 <= speed[x > 14.0].max() <= 2.5 * 1.01  # the second at 2.5 m/s


def test_scurve_profile_limits_and_shape() -> None:
    c = SCurve(20.0, 2.0, 1.0, 1.0)
    t = np.linspace(0.0, c.duration_s, 2001)
    s, v, a = np.array([c.state(x) for x in t]).T
    assert s[-1] == pytest.approx(20.0) and v[-1] == 0.0 and np.all(np.diff(s) >= -1e-12)
    assert v.max() == pytest.approx(2.0) and np.abs(a).max() <= 1.0 + 1e-12
    assert np.abs(np.diff(a) / np.diff(t)).max() <= 1.0 + 1e-6
    assert c.accel_end_s == pytest.approx(3.0) and c.decel_start_s == pytest.approx(
        c.duration_s - 3.0
    )
    short = SCurve(1.0, 2.0, 1.0, 1.0)  # too short to reach 2 m/s
    assert short.peak_speed_m_s < 2.0 and short.state(short.duration_s)[0] == pytest.approx(1.0)


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, Path]:
    """``dcaswarm run missions/demo_3.yaml --autopilot X`` for both firmwares."""
    out = {}
    for fw in ("px4", "ardupilot"):
        folder = tmp_path_factory.mktemp(fw) / "demo"
        view = [] if fw == "px4" else ["--no-view"]
        proc = dcaswarm(
            "run", "missions/demo_3.yaml", "-o", str(folder), "--autopilot", fw, *view, cwd=ROOT
        )
        assert proc.returncode == 0, proc.stdout + proc.stderr
        # run writes the viewer last and prints its path, unless --no-view
        assert (folder / "view.html").exists() == (fw == "px4")
        assert (f"viewer {folder / 'view.html'}" in proc.stdout) == (fw == "px4")
        out[fw] = folder
    return out


@pytest.mark.parametrize("fw", ["px4", "ardupilot"])
def test_run_validates_with_the_firmware_model_and_exports(runs, fw) -> None:
    folder = runs[fw]
    record = json.loads((folder / "mission_validation.json").read_text())
    assert record["passed"] and record["mission_model"] == fw
    assert all(row["nav_params"] for row in record["per_vehicle"])
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["mission_validation"]["mission_model"] == fw
    assert manifest["autopilot"] == fw and any(k.startswith("missions/") for k in manifest["files"])
    # The model flew with exactly the values the parameter files carry.
    for row, vehicle in zip(record["per_vehicle"], manifest["vehicles"], strict=True):
        written, used = vehicle["params"]["values"], row["nav_params"]
        for name, field in FILE_FIELDS[fw].items():
            scale = 0.01 if name.startswith("WPNAV_") and name != "WPNAV_JERK" else 1.0
            assert used[field] == pytest.approx(written[name] * scale, rel=1e-6), name
    missions = missions_for_upload(folder, None)  # the gate passes the firmware's own model
    assert set(missions) == {"uav1", "uav2", "uav3"}


def _gate(folder: Path, mission_model: str | None):
    """The mission gate on ``folder``'s own record, asking for ``mission_model``."""
    plan = PlanResult.load(folder)
    ref = json.loads((folder / "manifest.json").read_text())["mission_validation"]
    streams = validated_streams(plan, folder)
    return require_mission_validated(
        folder, plan, streams, ref["routes_sha256"], ref["sha256"], mission_model
    )


def test_gate_refuses_missions_validated_with_another_firmware_model(runs, tmp_path) -> None:
    for fw, other in (("px4", "ardupilot"), ("ardupilot", "px4")):
        assert _gate(runs[fw], fw).path.name == "mission_validation.json"
        with pytest.raises(RecordFieldError, match="mission_model") as err:
            _gate(runs[fw], other)
        assert err.value.field == "mission_model" and f"the {fw} mission model" in str(err.value)
        with pytest.raises(ValidationGateError):  # upload for the other firmware: refused
            missions_for_upload(runs[fw], Autopilot(other))
    # A record written before the firmware models (no mission_model) is refused as well.
    folder = tmp_path / "old"
    shutil.copytree(runs["px4"], folder)
    path = folder / "mission_validation.json"
    doc = json.loads(path.read_text())
    del doc["mission_model"]
    path.write_text(json.dumps(doc, indent=1) + "\n")
    manifest_path = folder / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["mission_validation"]["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    manifest_path.write_text(json.dumps(manifest, indent=1) + "\n")
    with pytest.raises(RecordFieldError, match="generic mission model"):
        missions_for_upload(folder, None)


# -- the simulated vehicles fly AUTO.MISSION with the model and their stored parameters ------
STEP_S = 1.0 / 240.0
#: How closely the vehicle's reach times follow the model's [s]: two physics steps (the
#: vehicle starts its waypoints on the step its take-off item is reached).
REACH_TOL_S = 2 * STEP_S


def _vehicle(mission, plan, index, fw):
    """A simulated vehicle (sim.mavlink_vehicle.Vehicle, the code SimSwarm runs) at the plan's
    start, booted at the mission's origin and home, and the list its datagrams go to."""
    from sim.controller import ControllerGains
    from sim.mavlink_vehicle import Vehicle, VehicleConfig

    sc, home = plan.scenario, mission.vehicle_home
    cfg = VehicleConfig(
        index + 1,
        sc.starts_m[index].copy(),
        mission.origin.offset.copy(),
        (home.lat_deg, home.lon_deg, home.alt_m),
        float(sc.mass_kg[index]),
        float(sc.max_force_n[index]),
        float(sc.max_speed_m_s[index]),
        firmware=fw,
        step_s=STEP_S,
    )
    out: list[bytes] = []
    return Vehicle(cfg, out.append, ControllerGains()), out


def _fly_on_vehicle(mission, plan, index, fw, params, t_max_s=60.0):
    """The vehicle of :func:`_vehicle`, its parameters set with PARAM_SET and its exported
    items stored, armed and switched to AUTO.MISSION; stepped with the replay's force scheme.
    Returns the time at which each seq was reported reached (MISSION_ITEM_REACHED) [s]."""
    from pymavlink.dialects.v20 import common as m2

    vehicle, out = _vehicle(mission, plan, index, fw)
    gcs = m2.MAVLink(None, srcSystem=255, srcComponent=190)
    sysid, m = vehicle.sysid, vehicle.cfg.mass_kg
    for name, value in params.items():
        msg = gcs.param_set_encode(sysid, 1, name.encode(), value, m2.MAV_PARAM_TYPE_REAL32)
        vehicle.handle_datagram(msg.pack(gcs), 0.0)
    assert all(vehicle.params.value(n) == pytest.approx(v) for n, v in params.items())
    vehicle.mission_server.missions[0] = list(mission.items)
    for cmd, *args in ((m2.MAV_CMD_COMPONENT_ARM_DISARM, 1), (m2.MAV_CMD_DO_SET_MODE, 1, 4, 4)):
        msg = gcs.command_long_encode(sysid, 1, cmd, 0, *args, *[0.0] * (7 - len(args)))
        vehicle.handle_datagram(msg.pack(gcs), 0.0)
    assert vehicle.mission_run is not None, "AUTO.MISSION was refused"
    parser, reached = m2.MAVLink(None), dict[int, float]()
    pos, vb, f_prev = np.array(vehicle.pos), np.zeros(3), np.zeros(3)
    for s in range(int(t_max_s / STEP_S)):
        t = s * STEP_S
        vehicle.tick(t, pos.copy(), vb + STEP_S / (2 * m) * f_prev)
        for data in out:
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "MISSION_ITEM_REACHED":
                    reached.setdefault(msg.seq, t)
        out.clear()
        f = vehicle.force(t)
        vb = vb + 0.5 * (f + f_prev) / m * STEP_S
        pos, f_prev = pos + vb * STEP_S, f
    return reached


def _model_reach_times(folder, fw, overrides):
    """Per vehicle: its mission and the mission-mode model's waypoint reach times, flown with
    the exported parameters changed by ``overrides`` (model fields), to the waypoints as the
    vehicles decode them from the items (lat/lon to 1e-7°, ≤ 1.1 cm)."""
    import dataclasses

    from dcaswarm.delivery import MissionOptions, mission_nav_params, route_from_mission

    plan = PlanResult.load(folder)
    streams = validated_streams(plan, folder)
    missions = missions_for_upload(folder, None)
    nav = mission_nav_params(plan, streams, missions, MissionOptions(autopilot=Autopilot(fw)))
    params = [dataclasses.replace(nav[s.vehicle_id], **overrides) for s in streams]
    routes = []
    for i, s in enumerate(streams):
        mission = missions[s.vehicle_id]
        vehicle, _ = _vehicle(mission, plan, i, fw)
        nav_items = [it for it in mission.items if it.seq in mission.waypoint_seq]
        decoded = [vehicle._item_target(it) for it in nav_items]
        decoded[0] = np.array(plan.scenario.starts_m[i])  # the take-off climbs straight up
        route = route_from_mission(mission)
        routes.append(dataclasses.replace(route, positions_m=np.array(decoded)))
    report = validate_missions(plan, streams, routes, model=MissionModel(fw), params=params)
    return plan, missions, [row["waypoint_reached_s"] for row in report.per_vehicle]


@pytest.mark.parametrize(
    ("fw", "name", "value", "field"),
    [
        ("px4", None, None, None),
        ("px4", "MPC_ACC_HOR", 0.8, "mpc_acc_hor_m_s2"),
        ("ardupilot", None, None, None),
        ("ardupilot", "WPNAV_JERK", 1.0, "wpnav_jerk_m_s3"),
    ],
)
def test_simulated_vehicle_flies_the_mission_as_the_model_with_its_parameters(
    runs, fw, name, value, field
) -> None:
    """The simulated vehicle reaches every waypoint when the mission-mode model does with the
    parameters it stores — the exported ones, or one changed by PARAM_SET, which moves the
    reach times by far more."""
    folder = runs[fw]
    manifest = json.loads((folder / "manifest.json").read_text())
    overrides = {} if field is None else {field: value}
    plan, missions, expected = _model_reach_times(folder, fw, overrides)
    _, _, exported = _model_reach_times(folder, fw, {})
    for i, vid in enumerate(plan.scenario.ids):
        written = manifest["vehicles"][i]["params"]["values"]
        params = {n: float(written[n]) for n in FILE_FIELDS[fw]}
        if name is not None:
            params[name] = value * (
                100.0 if name.startswith("WPNAV_") and name != "WPNAV_JERK" else 1.0
            )
        reached = _fly_on_vehicle(missions[vid], plan, i, fw, params)
        seqs = missions[vid].waypoint_seq
        t0 = reached[seqs[0]]  # the take-off item: the waypoints start there
        flown = [reached[q] - t0 for q in seqs[1:]]
        assert flown == pytest.approx(expected[i][1:], abs=REACH_TOL_S), vid
        if name is not None:
            shift = np.max(np.abs(np.subtract(expected[i][1:], exported[i][1:])))
            assert shift > 10 * REACH_TOL_S, f"{name} = {value} does not change {vid}'s flight"


@pytest.fixture(scope="module")
def paper_15_px4(tmp_path_factory) -> dict[str, tuple[Path, object]]:
    """``dcaswarm run missions/paper_15.yaml --autopilot px4``, with and without margin replans."""
    out = {}
    for margin in ("off", "auto"):
        folder = tmp_path_factory.mktemp(f"p15{margin}") / "out"
        args = ["run", "missions/paper_15.yaml", "-o", str(folder), "--autopilot", "px4"]
        out[margin] = folder, dcaswarm(*args, "--mission-margin", margin, cwd=ROOT)
    return out


def test_run_keeps_the_closest_missions_record_when_every_bound_fails(paper_15_px4) -> None:
    """Without replans both bounds of the ladder fail; the record left is the closer one's."""
    folder, proc = paper_15_px4["off"]
    assert proc.returncode == 1, proc.stdout + proc.stderr
    record = json.loads((folder / "mission_validation.json").read_text())
    assert not record["passed"] and record["mission_model"] == "px4"
    text = " ".join((proc.stdout + proc.stderr).split())
    assert f"come within {record['min_separation_m']:.3f} m" in text
    assert "looser --max-deviation than 0.5 m" in text  # a firmware: not "tighter"
    assert not (folder / "missions").exists()


def test_run_paper_15_px4_exports_missions_the_px4_model_keeps_apart(paper_15_px4) -> None:
    """The README's paper_15 PX4 run: a looser bound and a margin replan make the missions
    keep d in PX4's mission mode; upload rebuilds exactly what was validated."""
    folder, proc = paper_15_px4["auto"]
    assert proc.returncode == 0, proc.stdout + proc.stderr
    record = json.loads((folder / "mission_validation.json").read_text())
    assert record["passed"] and record["min_separation_m"] >= record["required_separation_m"]
    manifest = json.loads((folder / "manifest.json").read_text())
    assert manifest["mission_options"]["max_deviation_m"] in (0.25, 0.5)
    missions = missions_for_upload(folder, None)
    assert sorted(missions) == sorted(PlanResult.load(folder).scenario.ids)
