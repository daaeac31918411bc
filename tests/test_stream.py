"""mavlink_bridge.stream: setpoint streaming to N vehicles over real UDP on 127.0.0.1.

The vehicles here are :class:`fake_vehicle.FakeVehicle`, a minimal PX4-like MAVLink peer
written with pymavlink (a fake peer, allowed because no simulated vehicle existed yet; the
end-to-end tests against ``sim/mavlink_vehicles.py`` are in test_fly_e2e.py). It records every
SET_POSITION_TARGET_LOCAL_NED and COMMAND_LONG it receives.
"""

from __future__ import annotations

import functools
import json
import time
from pathlib import Path

import numpy as np
import pytest
from concurrently import Concurrent
from fake_vehicle import FakeVehicle, fleet
from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.errors import CommandFailedError, ValidationMissingError, VehicleNotFoundError
from mavlink_bridge.flight_log import FLIGHT_FORMAT, StreamPhase
from mavlink_bridge.frames import VehicleOrigin
from mavlink_bridge.missions import Autopilot
from mavlink_bridge.stream import (
    TYPE_MASK,
    StreamOptions,
    pymavlink_url,
    stream_swarm,
    write_flight_json,
)
from planner.trajectory import stream_sha256

RATE_HZ = 20.0
BASE_PORT = 17540


def make_streams(n: int, rate_hz: float = RATE_HZ):
    """n vehicles 4 m apart (north), each flies 2 m east in 3 s (ZOH, 1 kg, ΔT = 1 s): the
    streams of :func:`validated_plan.lane_plan`."""
    from validated_plan import lane_streams

    return lane_streams(n, rate_hz)


def write_validation(out: Path, streams) -> None:
    """A real plan.json + validation.json (sim.validate) for ``make_streams(n, rate)``."""
    from validated_plan import write_stream_validation

    write_stream_validation(out, streams)


ORIGIN2 = VehicleOrigin.from_enu_offset([1.0, -2.0, 0.5])


def two_endpoints(port: int) -> dict[str, str]:
    """uav1, uav2 on ``port``, ``port + 1`` with system ids 1, 2 (outside the SITL layout)."""
    return {"uav1": f"udpin://127.0.0.1:{port}@1", "uav2": f"udpin://127.0.0.1:{port + 1}@2"}


def below_start(i: int, origin: VehicleOrigin | None = None) -> tuple[float, float, float]:
    """Local NED (its EKF origin's level) below vehicle ``i``'s start in :func:`make_streams`."""
    off = np.zeros(3) if origin is None else origin.offset
    return (4.0 * i - off[1], 0.0 - off[0], 0.0)


# -- the flights: each on its own ports, all flown at once by the `flights` fixture ---------
def _flight(out: Path) -> dict:
    """One 2-vehicle flight: vehicle 2 with an origin offset; MAVSDK- and pymavlink-style URLs."""
    streams = make_streams(2)
    write_validation(out, streams)
    endpoints = {
        "uav1": f"udpin://127.0.0.1:{BASE_PORT}@11",
        "uav2": f"udpin:127.0.0.1:{BASE_PORT + 1}@12",
    }
    with fleet(
        FakeVehicle(BASE_PORT, 11),
        FakeVehicle(BASE_PORT + 1, 12, position_ned=below_start(1, ORIGIN2)),
    ) as fakes:
        report = stream_swarm(
            streams,
            endpoints,
            origins={"uav2": ORIGIN2},
            options=StreamOptions(separation_m=1.0),
            out_dir=out,
        )
        time.sleep(0.1)
    doc = json.loads((out / "flight.json").read_text())
    return {"streams": streams, "fakes": fakes, "report": report, "doc": doc}


def _heartbeat_loss(out: Path) -> dict:
    streams = make_streams(2)
    port = BASE_PORT + 10
    bad = FakeVehicle(port + 1, 2, stop_heartbeat_after_offboard_s=0.3, position_ned=below_start(1))
    with fleet(FakeVehicle(port, 1), bad) as fakes:
        report = stream_swarm(streams, two_endpoints(port), options=StreamOptions(separation_m=1.0))
        write_flight_json(report, out)
        time.sleep(0.1)
    return {
        "streams": streams,
        "fakes": fakes,
        "bad": bad,
        "doc": json.loads((out / "flight.json").read_text()),
    }


def _tracking_error(out: Path) -> dict:
    port = BASE_PORT + 20
    with fleet(
        FakeVehicle(port, 1, offset_after_offboard_s=0.5),
        FakeVehicle(port + 1, 2, position_ned=below_start(1)),
    ) as f:
        report = stream_swarm(
            make_streams(2), two_endpoints(port), options=StreamOptions(separation_m=1.0)
        )
        time.sleep(0.1)
    return {"report": report, "fakes": f}


def _missing_vehicle(out: Path) -> dict:
    endpoints = two_endpoints(BASE_PORT + 30)
    with fleet(FakeVehicle(BASE_PORT + 30, 1)) as (only,):
        t = time.monotonic()
        try:
            stream_swarm(
                make_streams(2),
                endpoints,
                options=StreamOptions(separation_m=1.0, discovery_timeout_s=1.0),
            )
            err = None
        except VehicleNotFoundError as exc:
            err = exc
        elapsed = time.monotonic() - t
    return {"error": err, "elapsed_s": elapsed, "endpoints": endpoints, "only": only}


def _denied_arm(out: Path) -> dict:
    port = BASE_PORT + 40
    with fleet(FakeVehicle(port, 7, deny_arm=True)):
        try:
            stream_swarm(
                make_streams(1),
                {"uav1": f"udpin://127.0.0.1:{port}@7"},
                options=StreamOptions(separation_m=1.0, start_stream_s=1.1),
            )
            err = None
        except CommandFailedError as exc:
            err = exc
    return {"error": err}


def _offboard_retried(out: Path) -> dict:
    """Arming after only 0.5 s of setpoints: OFFBOARD is TEMPORARILY_REJECTED, then retried."""
    port = BASE_PORT + 80
    with fleet(FakeVehicle(port, 1)) as (fake,):
        report = stream_swarm(
            make_streams(1),
            {"uav1": f"udpin://127.0.0.1:{port}@1"},
            options=StreamOptions(separation_m=1.0, start_stream_s=0.5),
        )
    return {"report": report, "fake": fake}


def _ctrl_c(out: Path) -> dict:
    port = BASE_PORT + 90
    seen = []

    def monitor(snapshot):
        seen.append(snapshot)
        if snapshot["phase"] == "stream" and snapshot["sample"] > 10:
            raise KeyboardInterrupt

    with fleet(
        FakeVehicle(port, 1), FakeVehicle(port + 1, 2, position_ned=below_start(1))
    ) as fakes:
        report = stream_swarm(
            make_streams(2),
            two_endpoints(port),
            options=StreamOptions(separation_m=1.0),
            monitor=monitor,
        )
        time.sleep(0.1)
    return {"report": report, "fakes": fakes, "seen": seen}


def _separation(out: Path) -> dict:
    """Vehicles 4 m apart flown with d = 5 m: the telemetry separation aborts the flight."""
    port = BASE_PORT + 100
    with fleet(FakeVehicle(port, 1), FakeVehicle(port + 1, 2, position_ned=below_start(1))):
        report = stream_swarm(
            make_streams(2), two_endpoints(port), options=StreamOptions(separation_m=5.0)
        )
    return {"report": report}


def _signing(out: Path) -> dict:
    key = bytes(range(32))
    port = BASE_PORT + 60
    with fleet(FakeVehicle(port, 1, signing_key=key)) as (fake,):
        report = stream_swarm(
            make_streams(1),
            {"uav1": f"udpin://127.0.0.1:{port}@1"},
            signing_key=key,
            options=StreamOptions(separation_m=1.0),
        )
    return {"report": report, "fake": fake}


def _ardupilot(out: Path) -> dict:
    """ArduPilot: GUIDED (custom mode 4), arm, takeoff, stream, then LOITER (5) to hold."""
    streams = make_streams(2)
    port = BASE_PORT + 110
    with fleet(
        FakeVehicle(port, 1, ardupilot=True),
        FakeVehicle(port + 1, 2, ardupilot=True, position_ned=below_start(1)),
    ) as fakes:
        report = stream_swarm(
            streams,
            two_endpoints(port),
            autopilot=Autopilot.ARDUPILOT,
            options=StreamOptions(separation_m=1.0),
        )
        time.sleep(0.1)
    return {"streams": streams, "report": report, "fakes": fakes}


FLIGHTS = {
    "flight": _flight,
    "heartbeat_loss": _heartbeat_loss,
    "tracking": _tracking_error,
    "missing": _missing_vehicle,
    "denied_arm": _denied_arm,
    "offboard_retried": _offboard_retried,
    "ctrl_c": _ctrl_c,
    "separation": _separation,
    "signing": _signing,
    "ardupilot": _ardupilot,
}


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> Concurrent:
    """Every flight of :data:`FLIGHTS`, flown at the same time (each on its own ports).

    ``flights[name]`` is what the flight returned (its error is raised there, in its test).
    The jitter test flies on its own.
    """
    tmp = tmp_path_factory.mktemp("flights")
    for name in FLIGHTS:
        (tmp / name).mkdir()
    return Concurrent({name: functools.partial(job, tmp / name) for name, job in FLIGHTS.items()})


@pytest.fixture(scope="module")
def flight(flights):
    got = flights["flight"]
    return got["streams"], got["fakes"], got["report"], got["doc"]


def streamed(fake: FakeVehicle, report, n: int):
    """The setpoints of the streamed part (stream clock ms ≥ the common start)."""
    t0_ms = int(report.stream_start_t_s * 1000)
    msgs = [(t, m) for t, m in fake.setpoints if m.time_boot_ms >= t0_ms]
    return msgs[:n]


def test_wire_format(flight):
    streams, fakes, report, _ = flight
    for fake, s, origin in zip(fakes, streams, (VehicleOrigin(), ORIGIN2), strict=True):
        assert fake.setpoints, "no setpoints received"
        for _, m in fake.setpoints:
            assert m.get_msgId() == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED == 84
            assert m.coordinate_frame == mavlink.MAV_FRAME_LOCAL_NED == 1
            assert m.type_mask == TYPE_MASK == 3072 == 0b110000000000
            assert (m.target_system, m.target_component) == (fake.sysid, 1)
        ms = [m.time_boot_ms for _, m in fake.setpoints]
        assert all(b >= a for a, b in zip(ms, ms[1:], strict=False))
        sp = streamed(fake, report, len(s.t_s))
        assert len(sp) == len(s.t_s)
        got = np.array([[m.x, m.y, m.z] for _, m in sp])
        rel = s.position_m - origin.offset
        want = np.column_stack([rel[:, 1], rel[:, 0], -rel[:, 2]])  # N = y, E = x, D = −z
        np.testing.assert_allclose(got, want, atol=1e-5)
        vel = np.array([[m.vx, m.vy, m.vz] for _, m in sp])
        np.testing.assert_allclose(vel, s.velocity_m_s[:, [1, 0, 2]] * [1, 1, -1], atol=1e-5)
        acc = np.array([[m.afx, m.afy, m.afz] for _, m in sp])
        np.testing.assert_allclose(acc, s.acceleration_m_s2[:, [1, 0, 2]] * [1, 1, -1], atol=1e-5)
        # Sent on an absolute RATE_HZ grid (time_boot_ms is the stream clock at the send): the
        # typical lateness stays under a period and does not grow — no drift from first to
        # last quarter. Receive times are not used: other flights share these 2 cores.
        stamps = np.array([m.time_boot_ms for _, m in sp], dtype=float) / 1000.0
        lag = stamps - stamps[0] - np.arange(len(stamps)) / RATE_HZ
        quarter = len(lag) // 4
        assert abs(float(np.median(lag))) < 1.0 / RATE_HZ
        assert abs(float(np.median(lag[-quarter:]) - np.median(lag[:quarter]))) < 1.0 / RATE_HZ


def test_sequence_and_common_start(flight):
    streams, fakes, report, _ = flight
    firsts = []
    for fake in fakes:
        names = [(m.command, m.param1, m.param2) for _, m in fake.commands]
        assert names[0] == (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
        assert (mavlink.MAV_CMD_DO_SET_MODE, 1.0, 6.0) in names
        assert fake.offboard_t is not None
        assert fake.mode == (4, 3)  # held (AUTO.LOITER) at the end
        start = streamed(fake, report, 1)[0][0]
        assert fake.offboard_t < start
        firsts.append(start)
    assert abs(firsts[0] - firsts[1]) < 1.0 / RATE_HZ
    for log in report.vehicles.values():
        results = {c["command"]: c["result"] for c in log.commands}
        assert results["MAV_CMD_COMPONENT_ARM_DISARM(arm)"] == "ACCEPTED"
        assert results["MAV_CMD_DO_SET_MODE(OFFBOARD)"] == "ACCEPTED"
        assert results["MAV_CMD_DO_SET_MODE(AUTO.LOITER)"] == "ACCEPTED"


def test_flight_json(flight):
    streams, fakes, report, doc = flight
    assert doc["format"] == FLIGHT_FORMAT
    assert doc["completed"] is True and doc["aborted"] is False and doc["abort_reason"] is None
    assert doc["stream_sha256"] == stream_sha256(streams)
    assert doc["rate_hz"] == RATE_HZ and doc["samples"] == len(streams[0].t_s)
    assert doc["send_rate_hz"]["achieved"] > 0  # the grid itself: test_stream_clock.py
    for key in ("p50", "p99", "max"):
        assert doc["send_jitter_ms"][key] is not None
    assert doc["min_separation"]["pair"] == ["uav1", "uav2"]
    assert doc["min_separation"]["m"] == pytest.approx(4.0, abs=0.3)
    assert doc["datagram_loss"]["lost"] == 0
    for vid, fake in zip(("uav1", "uav2"), fakes, strict=True):
        v = doc["vehicles"][vid]
        assert v["system_id"] == fake.sysid
        assert v["setpoints_sent"] == len(streams[0].t_s)
        assert v["start_setpoints_sent"] >= 1.5 * RATE_HZ - 1
        assert v["setpoints_sent"] + v["start_setpoints_sent"] <= len(fake.setpoints)
        assert v["telemetry_received"] > 0
        assert v["max_tracking_error_m"] < 0.25
        assert v["final_error_to_goal_m"] < 0.05
        assert v["heartbeat_gaps_max_s"] is not None  # the rate itself: test_stream_clock.py
        assert v["min_separation_m"] == pytest.approx(4.0, abs=0.3)
    assert doc["started_utc"] and doc["ended_utc"]


def test_heartbeat_loss_aborts_all(flights):
    got = flights["heartbeat_loss"]
    streams, fakes, bad, doc = got["streams"], got["fakes"], got["bad"], got["doc"]
    assert bad.hb_stopped_t is not None
    for fake in fakes:
        holds = fake.mode_commands(4, 3)
        assert holds and holds[0] - bad.hb_stopped_t < 2.0
    assert doc["aborted"] is True and doc["completed"] is False
    assert doc["abort_reason"]["vehicle"] == "uav2"
    assert doc["abort_reason"]["reason"] == "heartbeat lost"
    assert doc["vehicles"]["uav1"]["setpoints_sent"] < len(streams[0].t_s)


def test_tracking_error_aborts(flights):
    report, f = flights["tracking"]["report"], flights["tracking"]["fakes"]
    assert report.aborted
    assert report.abort_reason.vehicle == "uav1"
    assert report.abort_reason.reason == "tracking error"
    assert report.vehicles["uav1"].max_tracking_error_m > 9.0
    assert all(fake.mode_commands(4, 3) for fake in f)


def test_missing_vehicle(flights):
    got = flights["missing"]
    err, elapsed, endpoints, only = got["error"], got["elapsed_s"], got["endpoints"], got["only"]
    assert isinstance(err, VehicleNotFoundError), err
    assert err.vehicle_id == "uav2" and "uav2" in str(err)
    assert f"{err.endpoint}@2" == endpoints["uav2"]  # the URL, without the system id
    assert elapsed >= 1.0 and err.timeout_s == 1.0  # waited its whole discovery timeout
    assert only.commands == []  # nothing was armed, so nothing to hold


def test_denied_arm_names_vehicle_and_command(flights):
    err = flights["denied_arm"]["error"]
    assert isinstance(err, CommandFailedError), err
    assert err.vehicle_id == "uav1"
    assert "ARM" in err.command and err.result == "DENIED"


def test_jitter_three_vehicles():
    """Three vehicles paced on one absolute grid. The send jitter is *recorded* here and bounded
    only loosely (typical lateness under one period); its distribution on a quiet host is a
    benchmark (`benchmarks/stream_jitter.py`), not a timed assertion."""
    streams = make_streams(3)
    port = BASE_PORT + 50
    endpoints = {f"uav{i + 1}": f"udpin://127.0.0.1:{port + i}@{i + 1}" for i in range(3)}
    with fleet(*(FakeVehicle(port + i, i + 1, position_ned=below_start(i)) for i in range(3))):
        report = stream_swarm(streams, endpoints, options=StreamOptions(separation_m=1.0))
    assert report.completed and not report.aborted
    assert report.send_jitter_ms["count"] == 3 * len(streams[0].t_s)
    assert report.achieved_rate_hz > 0
    assert report.send_jitter_ms["p50"] >= 0.0
    assert report.send_jitter_ms["p50"] <= report.send_jitter_ms["p99"]


def test_offboard_retried_until_accepted(flights):
    """Arming after only 0.5 s of setpoints: OFFBOARD is TEMPORARILY_REJECTED, then retried."""
    report, fake = flights["offboard_retried"]["report"], flights["offboard_retried"]["fake"]
    assert report.completed
    offboard = [c for c in report.vehicles["uav1"].commands if "OFFBOARD" in c["command"]]
    assert offboard[0]["result"] == "ACCEPTED" and offboard[0]["attempts"] > 1
    assert len(fake.mode_commands(6)) == offboard[0]["attempts"]


def test_ctrl_c_holds_all_and_reports(flights):
    got = flights["ctrl_c"]
    report, fakes, seen = got["report"], got["fakes"], got["seen"]
    assert report.aborted and report.abort_reason.reason == "interrupted"
    assert all(fake.mode_commands(4, 3) for fake in fakes)
    assert {StreamPhase.DISCOVER, StreamPhase.START, StreamPhase.STREAM} <= {
        s["phase"] for s in seen
    }
    assert set(seen[-1]["vehicles"]) == {"uav1", "uav2"}


def test_separation_abort(flights):
    """Vehicles 4 m apart flown with d = 5 m: the telemetry separation aborts the flight."""
    report = flights["separation"]["report"]
    assert report.aborted and report.abort_reason.reason == "separation"
    assert report.min_separation_pair == ("uav1", "uav2")
    assert report.min_separation_m == pytest.approx(4.0, abs=0.1)


def test_signing(flights):
    report, fake = flights["signing"]["report"], flights["signing"]["fake"]
    assert report.completed
    assert fake.setpoints and all(m.get_signed() for _, m in fake.setpoints)


def test_gate_refuses(tmp_path):
    with pytest.raises(ValidationMissingError):
        stream_swarm(
            make_streams(1),
            {"uav1": f"udpin://127.0.0.1:{BASE_PORT + 70}"},
            options=StreamOptions(separation_m=1.0),
            out_dir=tmp_path,
        )


@pytest.mark.parametrize(
    ("given", "want"),
    [
        ("udpin://0.0.0.0:14540", "udpin:0.0.0.0:14540"),
        ("udpin:0.0.0.0:14540", "udpin:0.0.0.0:14540"),
        ("udpin://:14540", "udpin:0.0.0.0:14540"),
        ("udp://:14540", "udpin:0.0.0.0:14540"),
        ("udp://10.0.0.2:14540", "udpout:10.0.0.2:14540"),
        ("udpout://127.0.0.1:14580", "udpout:127.0.0.1:14580"),
        ("tcp://127.0.0.1:5760", "tcp:127.0.0.1:5760"),
        ("tcpout://127.0.0.1:5760", "tcp:127.0.0.1:5760"),
    ],
)
def test_endpoint_translation(given, want):
    assert pymavlink_url(given) == want


def test_ardupilot_guided_sequence(flights):
    """ArduPilot: GUIDED (custom mode 4), arm, takeoff, stream, then LOITER (5) to hold."""
    got = flights["ardupilot"]
    streams, report, fakes = got["streams"], got["report"], got["fakes"]
    assert report.completed and not report.aborted, report.abort_reason
    for fake in fakes:
        kinds = [(int(m.command), int(m.param2)) for _, m in fake.commands]
        assert (mavlink.MAV_CMD_DO_SET_MODE, 4) in kinds  # GUIDED
        arms = [m for _, m in fake.commands if m.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM]
        assert arms and arms[0].param1 == 1
        assert any(c == mavlink.MAV_CMD_NAV_TAKEOFF for c, _ in kinds)
        assert (mavlink.MAV_CMD_DO_SET_MODE, 5) in kinds  # LOITER at the end (hold)
        assert len([1 for _, m in fake.setpoints if m.target_system == fake.sysid]) >= len(
            streams[0].t_s
        )
