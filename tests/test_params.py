"""Autopilot parameter files and ``upload --set-params``.

(1) The records: firmware defaults and units (PX4 m, m/s; ArduPilot cm, cm/s, cm/s²).
(2) The files: QGC's ``.params`` (PX4) and Mission Planner's ``.param`` (ArduPilot) against
golden files and strict readers of the loaders' own rules; the export writes them per vehicle,
records them in the manifest and derives the values from the plan.
(3) Setting them over MAVLink: real MAVSDK (the ``param`` plugin) against the simulated
vehicles' parameter servers on 127.0.0.1, PX4 (bytewise) and ArduPilot (C cast) encodings; a
vehicle that does not know a parameter or clamps it fails with its name and the parameter's.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path

import numpy as np
import pytest
from test_cli_inputs import run
from validated_plan import RATE_HZ, lane_plan, lane_streams, write_validated

from mavlink_bridge.autopilot_params import (
    ArduPilotNavParams,
    FenceAction,
    NavLimits,
    ParamType,
    Px4NavParams,
    nav_params,
    out_of_range,
)
from mavlink_bridge.errors import ParamFileError, ParamRefusedError
from mavlink_bridge.export import export_missions
from mavlink_bridge.missions import Autopilot
from mavlink_bridge.param_export import (
    FIRMWARE_ACCEL_FRACTION,
    FIRMWARE_JERK_M_S3,
    VehicleParams,
    read_param_files,
)
from mavlink_bridge.param_files import parse_mission_planner_params, parse_qgc_params
from mavlink_bridge.upload import upload_missions_sync
from sim.mavlink_swarm import SimSwarm

pytest.importorskip("mavsdk")

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = Path(__file__).parent / "golden"
#: A fixed set of limits for the golden files (cruise 3.5 m/s, 1 m/s², 0.3 m radius, 48 m up).
LIMITS = NavLimits(
    cruise_speed_m_s=3.5,
    climb_speed_m_s=1.2,
    descent_speed_m_s=2.0,
    accel_m_s2=1.0,
    acceptance_radius_m=0.3,
    fence_alt_max_m=48.0,
    fence_max_horizontal_m=70.71,
)
_next_base = [21540]


def free_base(count: int) -> int:
    """A SimSwarm base port whose client ports (base + i) and vehicle ports (base + 40 + i)
    are all bindable now."""
    while True:
        base = _next_base[0]
        _next_base[0] += 100
        ports = [base + i for i in range(count)] + [base + 40 + i for i in range(count)]
        try:
            for port in ports:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                    s.bind(("127.0.0.1", port))
        except OSError:
            continue
        return base


# -- (1) records ---------------------------------------------------------------------------------
def test_defaults_are_the_firmwares_and_units_are_theirs() -> None:
    px4 = Px4NavParams().to_firmware()
    assert px4["NAV_ACC_RAD"] == 10.0 and px4["MPC_XY_CRUISE"] == 5.0
    assert px4["MPC_ACC_HOR"] == 3.0 and px4["MPC_JERK_AUTO"] == 4.0
    assert px4["COM_OF_LOSS_T"] == 1.0 and px4["GF_ACTION"] == 2 and px4["COM_OBL_RC_ACT"] == 0
    ap = ArduPilotNavParams().to_firmware()
    assert ap["WPNAV_SPEED"] == 1000.0 and ap["WPNAV_RADIUS"] == 200.0
    assert ap["WPNAV_ACCEL"] == 250.0 and ap["WPNAV_JERK"] == 1.0 and ap["FENCE_ENABLE"] == 0
    derived = ArduPilotNavParams.from_limits(LIMITS)
    assert derived.wpnav_speed_cm_s == 350.0 and derived.cruise_speed_m_s == 3.5  # cm/s
    assert derived.wpnav_accel_cm_s2 == derived.wpnav_accel_c_cm_s2 == 100.0  # cm/s²
    assert derived.corner_accel_m_s2 == 1.0 and derived.acceptance_radius_m(5.0) == 0.3
    assert derived.wpnav_speed_dn_cm_s == 200.0 and derived.wpnav_speed_up_cm_s == 250.0
    assert derived.fence_type == 5 and derived.fence_action is FenceAction.HOLD
    p = Px4NavParams.from_limits(LIMITS)
    assert p.acceptance_radius_m(0.0) == 0.3 and p.acceptance_radius_m(0.7) == 0.7
    assert p.mpc_xy_vel_max_m_s == 12.0 and p.mpc_z_v_auto_dn_m_s == 2.0
    assert p.mpc_z_vel_max_dn_m_s == 2.0 and p.gf_max_ver_dist_m == 48.0
    assert p.to_firmware()["COM_OBL_RC_ACT"] == 5  # hold
    types = {q.name: q.type for q in ArduPilotNavParams().params()}
    assert types["FENCE_ACTION"] is ParamType.INT8 and types["WPNAV_SPEED"] is ParamType.REAL32
    assert all(q.type in (ParamType.INT32, ParamType.REAL32) for q in Px4NavParams().params())
    with pytest.raises(ValueError, match="nav_acc_rad_m"):
        Px4NavParams(nav_acc_rad_m=float("nan"))


def test_out_of_documented_range_is_kept_and_noted() -> None:
    notes = out_of_range(Px4NavParams.from_limits(LIMITS).params())
    assert any(
        n.startswith("MPC_ACC_HOR = 1 m/s^2 is outside the documented range 2 to 15") for n in notes
    )  # PX4 min 2
    assert out_of_range(Px4NavParams().params()) == []
    assert out_of_range(ArduPilotNavParams().params()) == []


# -- (2) files -------------------------------------------------------------------------------------
GOLDEN_FILES = [("px4", "params_px4.params"), ("ardupilot", "params_ardupilot.param")]


@pytest.mark.parametrize(("autopilot", "golden"), GOLDEN_FILES)
def test_files_match_golden_and_read_back_strictly(autopilot: str, golden: str) -> None:
    params = nav_params(autopilot, LIMITS)
    vp = VehicleParams("uav3", 3, autopilot, params, tuple(out_of_range(params.params())))
    text = vp.text()
    assert text == (GOLDEN / golden).read_text(encoding="utf-8")
    rows = parse_qgc_params(text) if autopilot == "px4" else parse_mission_planner_params(text)
    assert {r.name: r.value for r in rows} == pytest.approx(params.to_firmware(), rel=1e-7)
    if autopilot == "px4":
        assert {(r.system_id, r.component_id) for r in rows} == {(3, 1)}
        assert {r.name: r.type for r in rows} == {q.name: q.type for q in params.params()}
        assert all("\t" not in line for line in text.splitlines() if line.startswith("#"))
    else:
        assert all(r.type is None for r in rows) and "nan" not in text.lower()


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("1\t1\tNAV_ACC_RAD\t0.3\n", "4 tab-separated fields"),  # QGC would skip it silently
        ("1\t1\tNAV_ACC_RAD\tnan\t9\n", "not a number"),
        ("1\t1\tGF_ACTION\t2.5\t6\n", "needs a whole number"),
        ("1\t1\tA\t1\t9\n1\t1\tA\t2\t9\n", "appears twice"),
        ("1\t1\tA\t1\t9\n2\t1\tB\t2\t9\n", "more than one vehicle"),
        ("1\t1\tA\t1\t7\n", "MAV_PARAM_TYPE 7"),
        ("1\t1\tnav_acc\t1\t9\r\n", "CR line ends"),
    ],
)
def test_qgc_reader_refuses_what_qgc_would_not_load(text: str, needle: str) -> None:
    with pytest.raises(ParamFileError, match=needle):
        parse_qgc_params("# header\n" + text)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("WPNAV_SPEED,350 # cm/s\n", "4 parts"),  # Mission Planner skips it: 4 parts
        ("WPNAV_SPEED,nan\n", "not a number"),
        ("WPNAV_SPEED\n", "1 parts"),
        ("WPNAV_SPEED,1\nWPNAV_SPEED,2\n", "appears twice"),
        ("wpnav,1\n", "not a parameter name"),
    ],
)
def test_mission_planner_reader_refuses(text: str, needle: str) -> None:
    with pytest.raises(ParamFileError, match=needle):
        parse_mission_planner_params(text)
    assert parse_mission_planner_params("#c\nA 1\nB\t2.5\nC,-3\n\n")[1].value == 2.5


def _export(tmp: Path, autopilot: Autopilot, n: int = 2):
    plan = lane_plan(n)
    write_validated(tmp, plan)
    streams = lane_streams(n, RATE_HZ)
    return plan, export_missions(
        tmp, plan, streams, formats={"plan", "params"}, autopilot=autopilot
    )


@pytest.mark.parametrize("autopilot", list(Autopilot))
def test_export_writes_each_vehicles_file_from_the_plan(tmp_path: Path, autopilot) -> None:
    plan, result = _export(tmp_path, autopilot)
    suffix = ".params" if autopilot is Autopilot.PX4 else ".param"
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    for i, vid in enumerate(plan.scenario.ids):
        rel = f"params/{vid}{suffix}"
        assert rel in result.files and rel in manifest["files"]
        entry = manifest["vehicles"][i]
        assert entry["files"]["params"] == rel and entry["params"]["system_id"] == i + 1
        values = entry["params"]["values"]
        mission = result.missions[vid]
        top = float(np.max(mission.commanded_speeds_m_s))
        radius = min(it.param2 for it in mission.items if it.command == 16 and it.param2 > 0)
        accel = FIRMWARE_ACCEL_FRACTION * 5.0 / 1.0  # of max_force / mass
        if autopilot is Autopilot.PX4:
            rows = parse_qgc_params((tmp_path / rel).read_text())
            assert values["MPC_XY_CRUISE"] == pytest.approx(top)
            assert values["MPC_JERK_AUTO"] == FIRMWARE_JERK_M_S3
            assert values["MPC_ACC_HOR"] == accel and values["GF_MAX_VER_DIST"] == 50.0
            assert values["NAV_ACC_RAD"] == pytest.approx(radius)
            assert values["GF_MAX_HOR_DIST"] == pytest.approx(np.hypot(50, 50))
            assert {r.system_id for r in rows} == {i + 1}
        else:
            rows = parse_mission_planner_params((tmp_path / rel).read_text())
            assert values["WPNAV_SPEED"] == pytest.approx(100 * top)
            assert values["WPNAV_ACCEL"] == 100 * accel and values["FENCE_ALT_MAX"] == 50.0
            assert values["WPNAV_JERK"] == FIRMWARE_JERK_M_S3
            assert values["WPNAV_RADIUS"] == pytest.approx(100 * radius)
        assert {r.name: r.value for r in rows} == pytest.approx(values, rel=1e-6)
    recorded = {rel: doc["sha256"] for rel, doc in manifest["files"].items()}
    read = read_param_files(tmp_path, plan.scenario.ids, autopilot.value, recorded)
    assert [p.name for p in read["uav1"]] == sorted(values)
    (tmp_path / f"params/uav2{suffix}").write_text("# edited\n")
    with pytest.raises(ParamFileError, match="changed since the export"):
        read_param_files(tmp_path, ["uav2"], autopilot.value, recorded)


# -- (3) setting them on the simulated vehicles ----------------------------------------------------
def _swarm(n: int, firmware: str) -> tuple[SimSwarm, int]:
    base = free_base(n)
    return SimSwarm(n, base_port=base, firmware=firmware), base


def _upload(tmp: Path, autopilot: Autopilot, swarm: SimSwarm, base: int):
    plan, result = _export(tmp, autopilot, len(swarm.vehicles))
    ids = plan.scenario.ids
    manifest = json.loads((tmp / "manifest.json").read_text())
    recorded = {rel: doc["sha256"] for rel, doc in manifest["files"].items()}
    params = read_param_files(tmp, ids, autopilot.value, recorded)
    endpoints = {vid: f"udpin://127.0.0.1:{base + i}" for i, vid in enumerate(ids)}
    missions = {vid: result.missions[vid] for vid in ids}
    res = upload_missions_sync(missions, endpoints, autopilot, timeout_s=40, params=params)
    return params, res


@pytest.mark.parametrize("autopilot", list(Autopilot))
def test_set_params_sets_and_reads_back_every_value(tmp_path: Path, autopilot) -> None:
    swarm, base = _swarm(2, autopilot.value)
    with swarm:
        params, res = _upload(tmp_path, autopilot, swarm, base)
        for i, (vid, r) in enumerate(res.items()):
            assert r.ok, r.error
            assert (
                r.params_verified == len(params[vid]) == len(nav_params(autopilot, LIMITS).params())
            )
            store = swarm.vehicles[i].params
            for p in params[vid]:
                assert np.float32(store.value(p.name)) == np.float32(p.value), p.name
            assert store.sets >= len(params[vid]) and r.items_verified == r.items_sent > 0


def test_a_vehicle_that_refuses_fails_naming_it_and_the_parameter(tmp_path: Path) -> None:
    swarm, base = _swarm(2, "px4")
    swarm.vehicles[0].params.limit("MPC_XY_CRUISE", high=0.5)  # clamps
    swarm.vehicles[1].params.remove("GF_MAX_VER_DIST")  # unknown: no answer
    with swarm:
        _, res = _upload(tmp_path, Autopilot.PX4, swarm, base)
    clamped, unknown = res["uav1"].exception, res["uav2"].exception
    assert isinstance(clamped, ParamRefusedError) and isinstance(unknown, ParamRefusedError)
    assert clamped.name == "MPC_XY_CRUISE" and clamped.received == pytest.approx(0.5)
    assert unknown.name == "GF_MAX_VER_DIST" and unknown.received is None
    assert res["uav1"].error.startswith("uav1: parameter MPC_XY_CRUISE: set to ")
    assert "uav2: parameter GF_MAX_VER_DIST" in res["uav2"].error
    assert all(r.items_sent == 0 for r in res.values())  # no mission without its parameters


def test_cli_upload_set_params(tmp_path: Path) -> None:
    from dcaswarm.delivery import MissionOptions, export_plan

    out = tmp_path / "out"
    write_validated(out, lane_plan(2))
    export_plan(out, options=MissionOptions(autopilot=Autopilot.PX4))
    swarm, base = _swarm(2, "px4")
    args = [f"--vehicle=uav{i + 1}=udpin://127.0.0.1:{base + i}" for i in range(2)]
    with swarm:
        proc = run("upload", out, *args, "--set-params", "--timeout", "40", cwd=ROOT)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        doc = json.loads((out / "upload.json").read_text())
        assert all(v["params_verified"] == 15 for v in doc["vehicles"].values())
        swarm.vehicles[1].params.remove("NAV_ACC_RAD")
        proc = run("upload", out, *args, "--set-params", "--timeout", "40", cwd=ROOT)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "FAILED uav2: parameter NAV_ACC_RAD" in " ".join(proc.stdout.split())


def test_set_params_refused_when_it_cannot_be_done_as_asked(tmp_path: Path) -> None:
    """Signed uploads go through pymavlink, not MAVSDK; files of another firmware do not fit."""
    from dcaswarm.commands_deliver import params_for_upload
    from dcaswarm.errors import InputError

    _export(tmp_path, Autopilot.PX4)
    ids = ["uav1", "uav2"]
    with pytest.raises(InputError, match="not available with --signing-key-file"):
        params_for_upload(tmp_path, ids, Autopilot.PX4, signed=True)
    with pytest.raises(InputError, match="the parameter files are for px4"):
        params_for_upload(tmp_path, ids, Autopilot.ARDUPILOT, signed=False)
    assert len(params_for_upload(tmp_path, ids, Autopilot.PX4, signed=False)["uav2"]) == 15


def test_cli_sim_vehicles_act_as_the_chosen_firmware() -> None:
    """``sim-vehicles --autopilot ardupilot``: ArduPilot's heartbeat and parameters (WPNAV_SPEED
    answers with ArduPilot's default, 1000 cm/s, sent as a C-cast float)."""
    import subprocess
    import sys

    from pymavlink import mavutil

    base = free_base(1)
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{base}", source_system=255)
    cmd = [sys.executable, "-m", "dcaswarm", "sim-vehicles", "--count", "1"]
    cmd += ["--base-port", str(base), "--duration", "6", "--autopilot", "ardupilot"]
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
        assert hb is not None and hb.autopilot == 3  # MAV_AUTOPILOT_ARDUPILOTMEGA
        conn.mav.param_request_read_send(1, 1, b"WPNAV_SPEED", -1)
        value = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
        assert value is not None and value.param_id == "WPNAV_SPEED"
        assert value.param_value == pytest.approx(1000.0)
    finally:
        conn.close()
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err.decode()
