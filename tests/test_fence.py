"""Geofences of obstacle scenarios: the ``.plan`` geoFence, ``--fence-obstacles``, the fence
upload (MAVSDK and signed pymavlink) against the simulated vehicles, and their breach reports.

city_block is planned once for the module (~8 s); the rest uses the hand-rolled 3-vehicle plan
of ``test_missions_export`` with obstacles added (one low box under uav1's path). Real UDP on
127.0.0.1 only: ports 17850–17899 (never 14540–14600).
"""

from __future__ import annotations

import json
import logging
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m2
from test_cli_inputs import refused, run, snapshot
from test_mavlink_vehicles import client, wait_for
from test_missions_export import (
    GOLDEN,
    check_plan_structure,
    compare_plan_files,
    hand_plan,
    write_validation,
)
from test_upload import AutopilotPeer, assert_same_items, free_ports, missions_for

from mavlink_bridge.export import export_missions
from mavlink_bridge.fence import (
    FenceObstacles,
    fence_items,
    fly_overs,
    plan_geofence,
    zones_from_items,
)
from mavlink_bridge.frames import GeoPoint, geodetic_to_enu
from mavlink_bridge.mission_compare import first_mismatch
from mavlink_bridge.mission_upload_signed import upload_missions_signed
from mavlink_bridge.missions import Autopilot, MissionItem
from mavlink_bridge.upload import upload_missions_sync
from planner import PlanResult, load_scenario
from planner import plan as plan_scenario
from planner.plan import Method, PlanStatus
from planner.scenario import scenario_from_dict
from planner.trajectory import SwarmTrajectory
from sim.mavlink_swarm import SimSwarm

ROOT = Path(__file__).resolve().parents[1]
CITY = ROOT / "missions" / "city_block.yaml"
HOME = GeoPoint(47.397742, 8.545594, 488.0)
PORT = 17850
KEY = bytes(range(32))
#: The hand plan's obstacles: ``low`` lies under uav1's path (z 10 m), the others clear of it.
HAND_OBSTACLES = [
    {"id": "low", "box": {"min_m": [-11.5, -13.0, 0.0], "max_m": [-9.5, -11.0, 2.0]}},
    {"id": "shed", "prism": {"polygon_m": [[20, -35], [30, -35], [25, -28]], "z_min_m": 0,
                             "z_max_m": 8}},
    {"id": "pole", "cylinder": {"center_m": [-30.0, 30.0], "radius_m": 1.5, "z_min_m": 0,
                                "z_max_m": 25}},
]  # fmt: skip


def hand_obstacle_plan() -> PlanResult:
    """The hand plan of ``test_missions_export`` with :data:`HAND_OBSTACLES` in its scenario."""
    base = hand_plan()
    doc = base.scenario.normalised()
    doc.update(obstacles=HAND_OBSTACLES, name="hand3_obstacles")
    sc = scenario_from_dict(doc)
    return PlanResult(sc, Method.DCA, PlanStatus.CONVERGED, base.trajectories, 1, 0.0)


@pytest.fixture(scope="module")
def city() -> PlanResult:
    return plan_scenario(load_scenario(CITY))


@pytest.fixture(scope="module")
def hand() -> PlanResult:
    return hand_obstacle_plan()


def _export(plan: PlanResult, out: Path, choice: str) -> Path:
    streams = SwarmTrajectory.from_plan(plan).sample(5.0)
    write_validation(out, streams, plan=plan)
    export_missions(out, plan, streams, formats={"plan"}, fence_obstacles=choice)
    return out / "missions"


def _signed_area(xy: np.ndarray) -> float:
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _enu(lat_lon: list[list[float]]) -> np.ndarray:
    lat, lon = np.asarray(lat_lon, dtype=float).T
    return geodetic_to_enu(lat, lon, np.full_like(lat, HOME.alt_m), HOME)[:, :2]


# -- (1) the .plan geoFence -----------------------------------------------------------------------
def test_city_block_plan_fences_every_footprint(city, tmp_path):
    doc = json.loads((_export(city, tmp_path, "all") / "uav01.plan").read_text())
    fence = doc["geoFence"]
    obstacles = {o.id: o for o in city.scenario.convex_obstacles()}
    names = fence["dcaswarmObstacles"]
    assert names["polygons"] == ["hall", "tower", "depot", "annex"]
    assert names["circles"] == ["mast"] and names["fence_obstacles"] == "all"
    assert len(fence["polygons"]) == 1 + 4 and len(fence["circles"]) == 1
    for poly, oid in zip(fence["polygons"][1:], names["polygons"], strict=True):
        assert set(poly) == {"inclusion", "polygon", "version"}
        assert poly["inclusion"] is False and poly["version"] == 1
        assert all(len(v) == 2 and all(isinstance(c, float) for c in v) for v in poly["polygon"])
        enu = _enu(poly["polygon"])
        assert _signed_area(enu) < 0, f"{oid}: not clockwise"  # QGC winding
        # the footprint itself (not inflated), vertex for vertex within 1 cm
        assert np.abs(enu - obstacles[oid].polygon_m[::-1]).max() < 0.01
    (circle,) = fence["circles"]
    assert set(circle) == {"circle", "inclusion", "version"} and set(circle["circle"]) == {
        "center",
        "radius",
    }
    assert circle["inclusion"] is False and circle["version"] == 1
    assert circle["circle"]["radius"] == pytest.approx(0.6)
    assert np.abs(_enu([circle["circle"]["center"]])[0] - obstacles["mast"].center_m).max() < 0.01
    assert _signed_area(_enu(fence["polygons"][0]["polygon"])) < 0  # the inclusion box too
    box_only = {**doc, "geoFence": {**fence, "polygons": fence["polygons"][:1], "circles": []}}
    check_plan_structure(box_only)  # everything else exactly as QGC needs it


def test_plan_fence_reread_by_mavsdk_is_the_uploaded_fence(city, tmp_path):
    """MAVSDK's QGC .plan importer turns the geoFence into exactly :func:`fence_items`."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionRaw

    text = (_export(city, tmp_path, "all") / "uav05.plan").read_text()
    (port,) = free_ports(1)
    peer = AutopilotPeer(41, f"udpout://127.0.0.1:{port}")
    gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        gcs.add_any_connection_with_handle(f"udpin://127.0.0.1:{port}")
        found: list = []
        done = threading.Event()
        gcs.first_autopilot_async(10.0, lambda s, *_: (found.append(s), done.set()))
        assert done.wait(12.0) and found[0] is not None
        imported = MissionRaw(found[0]).import_qgroundcontrol_mission_from_string(text)
    finally:
        gcs.destroy()
        peer.close()
    ours = fence_items(plan_geofence(city, FenceObstacles.ALL))
    assert len(imported.geofence_items) == len(ours) == 4 + 4 + 4 + 4 + 4 + 1
    assert first_mismatch(ours, imported.geofence_items) is None
    assert all(it.mission_type == 1 for it in imported.geofence_items)


def test_hand_plan_file_golden(hand, tmp_path):
    path = _export(hand, tmp_path, "auto") / "uav1.plan"
    compare_plan_files(path, GOLDEN / "fence" / "uav1.plan")


# -- (2) which obstacles are fenced -------------------------------------------------------------
def test_auto_leaves_out_the_obstacle_flown_over(hand, caplog):
    with caplog.at_level(logging.WARNING, logger="mavlink_bridge.fence"):
        auto = plan_geofence(hand)
    assert auto.fenced == ("shed", "pole") and auto.left_out == ("low",)
    assert [(f.obstacle_id, f.vehicle_id) for f in auto.fly_overs] == [("low", "uav1")]
    assert "'low' not fenced: uav1 passes over it" in caplog.text
    assert [z.is_circle for z in auto.zones] == [False, False, True]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="mavlink_bridge.fence"):
        every = plan_geofence(hand, "all")
    assert every.fenced == ("low", "shed", "pole") and every.left_out == ()
    assert "'low' fenced although uav1 passes over it" in caplog.text
    assert "geofence breach" in every.notes()[0]
    none = plan_geofence(hand, FenceObstacles.NONE)
    assert none.fenced == () and none.left_out == ("low", "shed", "pole") and none.notes() == []
    assert [len(fence_items(f)) for f in (auto, every, none)] == [4 + 3 + 1, 4 + 4 + 3 + 1, 4]
    for f in (auto, every, none):  # the items read back as the same zones
        zones = zones_from_items(fence_items(f))
        assert [(z.inclusion, z.is_circle, len(z.polygon_deg)) for z in zones] == [
            (z.inclusion, z.is_circle, len(z.polygon_deg)) for z in f.zones
        ]


def test_city_block_auto_fences_all_but_the_obstacles_flown_over(city, tmp_path):
    """Exactly the obstacles some planned position is horizontally inside of (dense sampling
    agrees with the exact per-step test) are left out; the others are fenced."""
    traj = SwarmTrajectory.from_plan(city)
    pos, _, _ = traj.state_at(np.linspace(0.0, traj.duration_s, 20001))
    sampled = set()
    for ob in city.scenario.convex_obstacles():
        flat = pos.copy()
        flat[..., 2] = 0.5 * (ob.z_min_m + ob.z_max_m)
        if np.any(ob.contains(flat, 0.0)):
            sampled.add(ob.id)
    exact = {f.obstacle_id for f in fly_overs(traj, city.scenario.convex_obstacles())}
    # Whether a city_block path passes over an obstacle depends on the plan (the hand-made
    # plan above always does); the exact test must agree with the sampled one either way.
    assert exact == sampled
    doc = json.loads((_export(city, tmp_path, "auto") / "uav01.plan").read_text())
    names = doc["geoFence"]["dcaswarmObstacles"]
    assert set(names["left_out"]) == exact
    assert (
        set(names["polygons"]) | set(names["circles"])
        == {
            "hall",
            "tower",
            "depot",
            "annex",
            "mast",
        }
        - exact
    )
    assert {f["obstacle"] for f in names["flown_over"]} == exact


def test_cli_fence_obstacles_choices_and_bad_value(hand, tmp_path):
    out = tmp_path / "out"
    write_validation(out, SwarmTrajectory.from_plan(hand).sample(5.0), plan=hand)
    before = snapshot(out)
    refused(run("export", out, "--fence-obstacles", "bogus", cwd=ROOT), "--fence-obstacles")
    assert snapshot(out) == before
    upload = run("upload", out, "--vehicle=uav1=udpin://127.0.0.1:17899", "--fence-obstacles",
                 "some", cwd=ROOT)  # fmt: skip
    refused(upload, "--fence-obstacles")
    proc = run("export", out, "--formats", "plan", "--fence-obstacles", "none", cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "obstacles fenced: none; left out: low, shed, pole" in " ".join(proc.stdout.split())
    doc = json.loads((out / "missions" / "uav2.plan").read_text())
    assert len(doc["geoFence"]["polygons"]) == 1 and doc["geoFence"]["circles"] == []
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["geofence"]["fence_obstacles"] == "none"
    assert manifest["mission_options"]["fence_obstacles"] == "none"
    proc = run("export", out, "--formats", "plan", cwd=ROOT)  # default: auto
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "'low' not fenced: uav1 passes over it" in " ".join(proc.stdout.split())


# -- (3) upload and download-back against the simulated vehicles ----------------------------------
def test_fence_upload_round_trip_mavsdk_and_signed(hand):
    items = fence_items(plan_geofence(hand, "all"))
    ids = ["uav1", "uav2"]
    missions = missions_for(ids, Autopilot.PX4)
    endpoints = {vid: f"udpin://127.0.0.1:{PORT + i}" for i, vid in enumerate(ids)}
    with SimSwarm(2, base_port=PORT) as swarm:
        res = upload_missions_sync(
            missions, endpoints, Autopilot.PX4, timeout_s=30, fences={v: items for v in ids}
        )
        for i, vid in enumerate(ids):
            r = res[vid]
            assert r.ok, r.error
            assert r.fence_items_sent == r.fence_items_verified == len(items) == 12
            assert r.items_verified == len(missions[vid])
            stored = swarm.vehicles[i].missions
            assert_same_items(items, stored[1])  # the fence, item by item
            assert_same_items(missions[vid], stored[0])  # kept apart from the mission
    with SimSwarm(1, base_port=PORT + 4, signing_key=KEY) as swarm:
        res = upload_missions_signed(
            {"uav1": missions["uav1"]},
            {"uav1": f"udpin://127.0.0.1:{PORT + 4}"},
            KEY,
            timeout_s=30,
            fences={"uav1": items},
        )
        assert res["uav1"].ok, res["uav1"].error
        assert res["uav1"].fence_items_verified == len(items)
        assert_same_items(items, swarm.vehicles[0].missions[1])


# -- (4) breach reports ---------------------------------------------------------------------------
def _upload_fence_by_hand(conn, items: tuple[MissionItem, ...]) -> None:
    """The fence upload of the mission protocol, step by step with pymavlink."""
    conn.mav.mission_count_send(1, 1, len(items), m2.MAV_MISSION_TYPE_FENCE)
    for _ in range(len(items)):
        req = wait_for(conn, "MISSION_REQUEST_INT", 3.0, lambda m: m.mission_type == 1)
        assert req is not None
        it = items[req.seq]
        conn.mav.mission_item_int_send(
            1, 1, it.seq, it.frame, it.command, it.current, it.autocontinue, *it.params,
            it.x, it.y, it.z, m2.MAV_MISSION_TYPE_FENCE,
        )  # fmt: skip
    ack = wait_for(conn, "MISSION_ACK", 3.0, lambda m: m.mission_type == 1)
    assert ack is not None and ack.type == m2.MAV_MISSION_ACCEPTED


def _download_fence_by_hand(conn) -> list:
    conn.mav.mission_request_list_send(1, 1, m2.MAV_MISSION_TYPE_FENCE)
    count = wait_for(conn, "MISSION_COUNT", 3.0, lambda m: m.mission_type == 1)
    assert count is not None
    got = []
    for seq in range(count.count):
        conn.mav.mission_request_int_send(1, 1, seq, m2.MAV_MISSION_TYPE_FENCE)
        item = wait_for(conn, "MISSION_ITEM_INT", 3.0, lambda m, s=seq: m.seq == s)
        assert item is not None and item.mission_type == 1
        got.append(item)
    return got


def _breach_reports(conn, timeout_s: float = 3.0) -> tuple:
    """The FENCE_STATUS (breach_status 1) and STATUSTEXT of a breach, in whatever order."""
    status = text = None
    t_end = time.monotonic() + timeout_s
    while (status is None or text is None) and time.monotonic() < t_end:
        m = conn.recv_match(type=["FENCE_STATUS", "STATUSTEXT"], blocking=True, timeout=0.1)
        if m is None:
            continue
        if m.get_type() == "FENCE_STATUS" and m.breach_status == 1:
            status = m
        elif m.get_type() == "STATUSTEXT" and "Geofence breach" in m.text:
            text = m
    assert status is not None and text is not None, (status, text)
    return status, text


def _breach_status(conn, breached: int):
    return wait_for(conn, "FENCE_STATUS", 3.0, lambda m: m.breach_status == breached)


def test_breach_reported_on_entering_an_exclusion_zone(hand):
    items = fence_items(plan_geofence(hand, "all"))
    with SimSwarm(1, base_port=PORT + 10, starts_enu=[[-20.0, 20.0, 0.0]]) as swarm:
        conn = client(PORT + 10)
        try:
            assert wait_for(conn, "HEARTBEAT", 3.0) is not None
            _upload_fence_by_hand(conn, items)
            assert first_mismatch(items, _download_fence_by_hand(conn)) is None
            vehicle = swarm.vehicles[0]
            assert not vehicle.fence.status.breached and vehicle.missions[0] == []
            swarm.move_vehicle(0, [-10.5, -12.0, 10.0])  # above the low box: inside its zone
            status, text = _breach_reports(conn)
            assert status.breach_type == m2.FENCE_BREACH_BOUNDARY and status.breach_count == 1
            assert text.severity == m2.MAV_SEVERITY_CRITICAL
            assert text.text == "Geofence breach: exclusion polygon 1"
            assert vehicle.fence.status.breached and vehicle.fence.status.breach_count == 1
            swarm.move_vehicle(0, [-20.0, 20.0, 5.0])  # clear again
            assert _breach_status(conn, 0) is not None
            swarm.move_vehicle(0, [-30.5, 30.0, 5.0])  # inside the pole's circle
            status = _breach_status(conn, 1)
            assert status is not None and status.breach_count == 2
            assert vehicle.fence.status.zone == "exclusion circle 3"
            swarm.move_vehicle(0, [-20.0, 20.0, 5.0])
            assert _breach_status(conn, 0) is not None
            swarm.move_vehicle(0, [-20.0, 45.0, 5.0])  # north of the bounds box
            assert _breach_status(conn, 1) is not None
            time.sleep(0.1)
            assert vehicle.fence.status.zone == "outside inclusion polygon 0"
            assert vehicle.fence.status.breach_count == 3
        finally:
            conn.close()
