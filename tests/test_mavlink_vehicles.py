"""The simulated MAVLink vehicles over real UDP on 127.0.0.1 (ports 16540+, not the defaults).

The real-time tests run at the same time (fixture ``bodies``), each on its own block of ports:
clients ``P + i``, vehicles ``P + 40 + i`` for P = 16540, 16600, 16650, … 16950.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from concurrently import Concurrent
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as m2

from sim.faults import FaultConfigError, Faults, VehicleFaults, VehicleFaultState
from sim.mavlink_vehicles import (
    DEFAULT_HOME,
    SimSwarm,
    SwarmConfigError,
    decode_px4_custom_mode,
    load_signing_key,
    px4_custom_mode,
    run_swarm_until_interrupted,
)

OFFBOARD = (6, 0)
LOITER = (4, 3)
SPT_MASK = 3072  # yaw + yaw rate ignored: position, velocity and acceleration used


def client(port: int):
    """A pymavlink GCS-side endpoint listening where the vehicle sends (udpin)."""
    conn = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=255, source_component=190
    )
    # MAVLink 2 common parser on this connection only, whatever dialect mavutil was imported
    # with (setting MAVLINK20 in os.environ here would leak into other tests' mavutil use)
    conn.mav = m2.MAVLink(conn, srcSystem=255, srcComponent=190)
    conn.first_byte = False
    return conn


def drain(conn, seconds: float, sysid: int | None = None) -> list:
    """Every message received within ``seconds`` (optionally from one system only)."""
    out, t_end = [], time.monotonic() + seconds
    while time.monotonic() < t_end:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and (sysid is None or m.get_srcSystem() == sysid):
            out.append(m)
    return out


def wait_for(conn, mtype: str, timeout: float, pred=lambda m: True, sysid: int = 1):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        m = conn.recv_match(type=mtype, blocking=True, timeout=0.1)
        if m is not None and m.get_srcSystem() == sysid and pred(m):
            return m
    return None


def command(conn, cmd: int, *params: float, sysid: int = 1, timeout: float = 2.0):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(sysid, 1, cmd, 0, *p)
    return wait_for(conn, "COMMAND_ACK", timeout, lambda a: a.command == cmd, sysid)


def send_setpoint(conn, north: float, east: float, down: float, sysid: int = 1) -> None:
    conn.mav.set_position_target_local_ned_send(
        0, sysid, 1, m2.MAV_FRAME_LOCAL_NED, SPT_MASK, north, east, down, 0, 0, 0, 0, 0, 0, 0, 0
    )


def stream(conn, seconds: float, ned: tuple[float, float, float], until=None):
    """Send setpoints at 20 Hz for ``seconds`` (or until ``until(msg)`` is true)."""
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        send_setpoint(conn, *ned)
        t_next = time.monotonic() + 0.05
        while time.monotonic() < t_next:
            m = conn.recv_match(blocking=True, timeout=max(0.0, t_next - time.monotonic()))
            if m is not None and until is not None and until(m):
                return m
    return None


def test_custom_mode_encoding():
    assert px4_custom_mode(6) == 6 << 16
    assert decode_px4_custom_mode(px4_custom_mode(4, 3)) == (4, 3)


def _heartbeats_from_two_vehicles_on_px4_sitl_ports():
    with SimSwarm(2, base_port=16540) as swarm:
        conns = [client(16540), client(16541)]
        try:
            for i, conn in enumerate(conns):
                hb = wait_for(conn, "HEARTBEAT", 3.0, sysid=i + 1)
                assert hb is not None, f"no heartbeat from vehicle {i + 1}"
                assert hb.get_srcComponent() == 1
                assert hb.type == m2.MAV_TYPE_QUADROTOR
                assert hb.autopilot == m2.MAV_AUTOPILOT_PX4
                assert hb.base_mode & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                assert not hb.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED
                assert hb.system_status == m2.MAV_STATE_STANDBY
                assert decode_px4_custom_mode(hb.custom_mode) == LOITER
                assert ("127.0.0.1", 16580 + i) in conn.clients  # source port base_port + 40 + i
                assert hb.get_msgbuf()[0] == 0xFD  # MAVLink 2 framing
            gp = wait_for(conns[1], "GLOBAL_POSITION_INT", 2.0, sysid=2)
            assert gp is not None and abs(gp.lat * 1e-7 - 47.397742) < 1e-3
        finally:
            for c in conns:
                c.close()
        assert swarm.stats()[0]["mode"] == "AUTO.LOITER"


def _arm_offboard_track_and_hold_on_setpoint_loss():
    target_ned = (5.0, 0.0, -3.0)
    with SimSwarm(1, base_port=16600) as swarm:
        conn = client(16600)
        try:
            assert wait_for(conn, "HEARTBEAT", 3.0) is not None
            ack = command(conn, m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert ack is not None and ack.result == m2.MAV_RESULT_ACCEPTED
            ack = command(conn, m2.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            assert ack is not None and ack.result in (
                m2.MAV_RESULT_DENIED,
                m2.MAV_RESULT_TEMPORARILY_REJECTED,
            )
            stream(conn, 1.5, target_ned)
            conn.mav.command_long_send(1, 1, m2.MAV_CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)
            ack = stream(conn, 2.0, target_ned, lambda m: m.get_type() == "COMMAND_ACK")
            assert ack is not None and ack.result == m2.MAV_RESULT_ACCEPTED
            hb = stream(conn, 2.0, target_ned, lambda m: m.get_type() == "HEARTBEAT")
            assert hb.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED
            assert decode_px4_custom_mode(hb.custom_mode) == OFFBOARD

            def converged(m) -> bool:
                return (
                    m.get_type() == "LOCAL_POSITION_NED"
                    and np.linalg.norm(np.array([m.x, m.y, m.z]) - target_ned) < 0.2
                )

            lp = stream(conn, 15.0, target_ned, converged)
            assert lp is not None, "LOCAL_POSITION_NED did not converge to the setpoint"
            pos = swarm.positions_enu()[0]
            assert np.allclose(pos, [0.0, 5.0, 3.0], atol=0.3)  # ENU: east, north, up
            # the loss time itself is checked on a virtual clock (test_vehicle_clock.py); here
            # only the outcome, over real UDP
            hb = wait_for(
                conn, "HEARTBEAT", 10.0, lambda m: decode_px4_custom_mode(m.custom_mode) == LOITER
            )
            assert hb is not None
            st = swarm.stats()[0]
            assert st["mode"] == "AUTO.LOITER" and st["armed"] and st["setpoints_received"] > 60
            drain(conn, 0.5)
            assert np.allclose(swarm.positions_enu()[0], [0.0, 5.0, 3.0], atol=0.3)  # holds
        finally:
            conn.close()


def _upload(conn, items: list[tuple], skip_first_request: bool = False) -> int:
    conn.mav.mission_count_send(1, 1, len(items), 0)
    seen_first = False
    t_end = time.monotonic() + 10
    while time.monotonic() < t_end:
        m = conn.recv_match(type=["MISSION_REQUEST_INT", "MISSION_ACK"], blocking=True, timeout=0.2)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            return m.type
        if skip_first_request and not seen_first:
            seen_first = True  # "lose" the first request: the vehicle must ask again
            continue
        seq, frame, cmd, p1, p2, x, y, z = items[m.seq]
        conn.mav.mission_item_int_send(1, 1, seq, frame, cmd, 0, 1, p1, p2, 0, 0, x, y, z, 0)
    raise AssertionError("no MISSION_ACK")


def _mission_upload_download_round_trip_and_clear():
    items = [
        (
            0,
            m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            m2.MAV_CMD_NAV_TAKEOFF,
            0.0,
            0.0,
            473977420,
            85455940,
            5.0,
        ),
        (
            1,
            m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            m2.MAV_CMD_NAV_WAYPOINT,
            1.0,
            0.5,
            473978420,
            85456940,
            6.0,
        ),
        (
            2,
            m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            m2.MAV_CMD_NAV_LAND,
            0.0,
            0.0,
            473978420,
            85456940,
            0.0,
        ),
    ]
    with SimSwarm(1, base_port=16650) as swarm:
        conn = client(16650)
        try:
            assert wait_for(conn, "HEARTBEAT", 3.0) is not None
            assert _upload(conn, items, skip_first_request=True) == m2.MAV_MISSION_ACCEPTED
            assert swarm.stats()[0]["mission_items"] == 3
            conn.mav.mission_request_list_send(1, 1, 0)
            count = wait_for(conn, "MISSION_COUNT", 2.0)
            assert count is not None and count.count == 3
            got = []
            for seq in range(3):
                conn.mav.mission_request_int_send(1, 1, seq, 0)
                it = wait_for(conn, "MISSION_ITEM_INT", 2.0, lambda m, s=seq: m.seq == s)
                assert it is not None
                got.append((it.seq, it.frame, it.command, it.param1, it.param2, it.x, it.y, it.z))
            conn.mav.mission_ack_send(1, 1, m2.MAV_MISSION_ACCEPTED, 0)
            assert got == items
            conn.mav.mission_clear_all_send(1, 1, 0)
            ack = wait_for(conn, "MISSION_ACK", 2.0)
            assert ack is not None and ack.type == m2.MAV_MISSION_ACCEPTED
            assert swarm.stats()[0]["mission_items"] == 0
        finally:
            conn.close()


def _fault_drop_and_kill():
    faults = Faults(
        seed=3, per_vehicle={1: VehicleFaults(kill_at_s=2.5), 2: VehicleFaults(drop_out=1.0)}
    )
    with SimSwarm(2, base_port=16700, faults=faults) as swarm:
        c1, c2 = client(16700), client(16701)
        try:
            early1 = [m for m in drain(c1, 2.0, 1) if m.get_type() == "HEARTBEAT"]
            early2 = drain(c2, 0.1, 2)
            assert len(early1) >= 1 and early2 == []
            while swarm.sim_time_s() < 2.6:
                time.sleep(0.05)
            drain(c1, 0.2)  # what was already in flight before the kill
            late1 = drain(c1, 1.5, 1)
            assert late1 == []
            st = swarm.stats()
            assert st[0]["killed"] and not st[1]["killed"]
            assert st[1]["datagrams_dropped_out"] > 10
            assert drain(c2, 0.1, 2) == []
        finally:
            c1.close()
            c2.close()


def test_fault_state_is_seeded_and_validated():
    draws = []
    for _ in range(2):
        fs = VehicleFaultState(VehicleFaults(drop_in=0.3), seed=7, sysid=2)
        draws.append([fs.drop_incoming() for _ in range(200)])
    assert draws[0] == draws[1] and 20 < sum(draws[0]) < 100
    with pytest.raises(FaultConfigError):
        Faults(per_vehicle={1: VehicleFaults(drop_out=1.5)}).validate(2)
    with pytest.raises(FaultConfigError):
        Faults(per_vehicle={3: VehicleFaults()}).validate(2)


def _signing_rejects_unsigned_and_accepts_signed(tmp_path):
    key = bytes(range(32))
    key_file = tmp_path / "swarm.key"
    key_file.write_text(key.hex() + "\n")
    raw_file = tmp_path / "raw.key"
    raw_file.write_bytes(key)
    assert load_signing_key(key_file) == key == load_signing_key(raw_file)
    bad = tmp_path / "bad.key"
    bad.write_text("1234")
    with pytest.raises(SwarmConfigError):
        load_signing_key(bad)
    with SimSwarm(1, base_port=16750, signing_key=key_file) as swarm:
        conn = client(16750)
        try:
            assert wait_for(conn, "HEARTBEAT", 3.0) is not None
            assert command(conn, m2.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=1.0) is None
            send_setpoint(conn, 1.0, 0.0, -1.0)
            drain(conn, 0.3)
            st = swarm.stats()[0]
            assert not st["armed"] and st["rejected_unsigned"] >= 2
            assert st["setpoints_received"] == 0
        finally:
            conn.close()
        wrong = client(16750)
        try:
            wrong.setup_signing(
                bytes(32), sign_outgoing=True, allow_unsigned_callback=lambda *_: True
            )  # reads ours
            assert wait_for(wrong, "HEARTBEAT", 3.0) is not None  # (udpin learns the peer)
            before = swarm.stats()[0]["rejected_unsigned"]
            wrong.mav.command_long_send(
                1, 1, m2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0
            )
            drain(wrong, 0.5)
            st = swarm.stats()[0]
            assert not st["armed"] and st["rejected_unsigned"] == before + 1
        finally:
            wrong.close()
        signed = client(16750)
        try:
            signed.setup_signing(key, sign_outgoing=True)
            assert wait_for(signed, "HEARTBEAT", 3.0) is not None  # the vehicle signs too
            ack = command(signed, m2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            assert ack is not None and ack.result == m2.MAV_RESULT_ACCEPTED
            assert swarm.stats()[0]["armed"]
        finally:
            signed.close()


def _config_errors_and_clean_stop():
    with pytest.raises(SwarmConfigError):
        SimSwarm(2, starts_enu=[[0, 0, 0]])
    with pytest.raises(SwarmConfigError):
        SimSwarm(0)
    swarm = SimSwarm(1, base_port=16800).start()
    try:
        with pytest.raises(SwarmConfigError):
            SimSwarm(1, base_port=16800).start()  # port taken
    finally:
        swarm.stop()
    assert not swarm.running
    swarm.stop()  # idempotent


def _mavsdk_discovers_a_simulated_vehicle():
    mavsdk = pytest.importorskip("mavsdk")
    from mavsdk.plugins.telemetry.telemetry import Telemetry

    with SimSwarm(1, base_port=16850):
        sdk = mavsdk.Mavsdk(
            mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
        )
        try:
            assert (
                sdk.add_any_connection("udpin://0.0.0.0:16850") == mavsdk.ConnectionResult.SUCCESS
            )
            system = sdk.first_autopilot(5.0)
            assert system is not None and system.is_connected()
            assert system.get_system_id() == 1
            telemetry = Telemetry(system)
            t_end = time.monotonic() + 5.0
            lat = float("nan")
            while time.monotonic() < t_end and not np.isfinite(lat):
                lat = telemetry.position().latitude_deg
                time.sleep(0.2)
            assert abs(lat - 47.397742) < 1e-4
        finally:
            sdk.destroy()


def _takeoff_then_mission_flown_at_five_times_real_time():
    import pymap3d

    lat0, lon0, alt0 = DEFAULT_HOME
    lat, lon, _ = pymap3d.enu2geodetic(0.0, 4.0, 0.0, lat0, lon0, alt0)  # 4 m north
    x, y = int(round(lat * 1e7)), int(round(lon * 1e7))
    items = [
        (0, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m2.MAV_CMD_NAV_WAYPOINT, 0.0, 0.3, x, y, 2.0),
        (1, m2.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, m2.MAV_CMD_NAV_LAND, 0.0, 0.0, x, y, 0.0),
    ]
    with SimSwarm(1, base_port=16900, speed_factor=5.0) as swarm:
        conn = client(16900)
        try:
            assert wait_for(conn, "HEARTBEAT", 2.0) is not None
            assert _upload(conn, items) == m2.MAV_MISSION_ACCEPTED
            ack = command(conn, m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt0 + 2.0)
            assert ack.result == m2.MAV_RESULT_TEMPORARILY_REJECTED  # disarmed
            assert command(conn, m2.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == 0
            ack = command(conn, m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt0 + 2.0)
            assert ack.result == m2.MAV_RESULT_ACCEPTED
            hb = wait_for(
                conn, "HEARTBEAT", 6.0, lambda m: decode_px4_custom_mode(m.custom_mode) == LOITER
            )
            assert hb is not None
            assert abs(swarm.positions_enu()[0][2] - 2.0) < 0.15
            ack = command(conn, m2.MAV_CMD_DO_SET_MODE, 1, 4, 4)
            assert ack.result == m2.MAV_RESULT_ACCEPTED
            assert wait_for(conn, "MISSION_ITEM_REACHED", 6.0, lambda m: m.seq == 0) is not None
            hb = wait_for(
                conn, "HEARTBEAT", 10.0, lambda m: not m.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED
            )
            assert hb is not None, "the mission did not land and disarm"
            assert np.allclose(swarm.positions_enu()[0], [0.0, 4.0, 0.0], atol=0.2)
        finally:
            conn.close()


@pytest.fixture(scope="module")
def bodies(tmp_path_factory) -> Concurrent:
    """The real-time test bodies above, run at the same time (each on its own ports).

    Each test below takes its own body's outcome: the body's assertion error is raised there.
    (``run_swarm_until_interrupted`` installs signal handlers, so its test runs on the main
    thread, after these.)
    """
    tmp = tmp_path_factory.mktemp("signing")
    return Concurrent(
        {  # longest first, four swarms at a time at most
            "offboard": _arm_offboard_track_and_hold_on_setpoint_loss,
            "faults": _fault_drop_and_kill,
            "signing": lambda: _signing_rejects_unsigned_and_accepts_signed(tmp),
            "takeoff": _takeoff_then_mission_flown_at_five_times_real_time,
            "mavsdk": _mavsdk_discovers_a_simulated_vehicle,
            "mission": _mission_upload_download_round_trip_and_clear,
            "heartbeats": _heartbeats_from_two_vehicles_on_px4_sitl_ports,
            "config": _config_errors_and_clean_stop,
        },
        at_most=4,
    )


def test_heartbeats_from_two_vehicles_on_px4_sitl_ports(bodies):
    bodies["heartbeats"]


def test_arm_offboard_track_and_hold_on_setpoint_loss(bodies):
    bodies["offboard"]


def test_mission_upload_download_round_trip_and_clear(bodies):
    bodies["mission"]


def test_fault_drop_and_kill(bodies):
    bodies["faults"]


def test_signing_rejects_unsigned_and_accepts_signed(bodies):
    bodies["signing"]


def test_config_errors_and_clean_stop(bodies):
    bodies["config"]


def test_mavsdk_discovers_a_simulated_vehicle(bodies):
    bodies["mavsdk"]


def test_takeoff_then_mission_flown_at_five_times_real_time(bodies):
    bodies["takeoff"]


def test_run_swarm_until_interrupted_for_a_duration():
    t0 = time.monotonic()
    stats = run_swarm_until_interrupted(2, base_port=16950, duration_s=0.6)
    assert time.monotonic() - t0 >= 0.6 - 0.05  # it ran for its duration (no upper bound)
    assert [s["sysid"] for s in stats] == [1, 2]
    assert all(s["messages_out"] > 0 for s in stats)


def test_no_simulator_threads_left():
    import threading

    assert not [t for t in threading.enumerate() if t.name == "sim-swarm"]
