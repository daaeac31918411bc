"""The streamer's protocol timing on a virtual clock: exact, deterministic, no real seconds.

:func:`mavlink_bridge.stream.stream_swarm` runs with :class:`virtual_swarm.VirtualSwarm` as its
clock, against the simulated PX4 vehicles of :mod:`sim.mavlink_vehicle` over real UDP on
127.0.0.1. Checked: setpoints leave on the absolute rate grid, our heartbeat at 1 Hz; ARM and
OFFBOARD only after ``start_stream_s`` of start setpoints; the loss rule (nothing from a
vehicle, or no telemetry, for more than ``heartbeat_timeout_s``) aborts after the limit and not
before; on abort every vehicle is commanded to hold at once, an unanswered command is resent
every ``ack_timeout_s`` at most ``command_attempts`` times; a completed flight ends holding.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as m2
from validated_plan import lane_streams
from virtual_swarm import TICK_S, VirtualSwarm, free_udp_ports

from mavlink_bridge.flight_log import FlightReport
from mavlink_bridge.stream import StreamOptions, stream_swarm
from sim.px4_modes import MAIN_AUTO, SUB_AUTO_LOITER

RATE_HZ = 20.0
OPTIONS = StreamOptions(separation_m=1.0)


@pytest.fixture
def streams():
    return lane_streams(2, RATE_HZ)


@pytest.fixture
def swarm(streams) -> Iterator[VirtualSwarm]:
    starts = [[s.position_m[0][0], s.position_m[0][1], 0.0] for s in streams]
    sw = VirtualSwarm(starts, free_udp_ports(len(streams)))
    yield sw
    sw.close()


def _fly(swarm: VirtualSwarm, streams, options: StreamOptions = OPTIONS) -> FlightReport:
    """Fly ``streams``; the report's times are on the stream clock (0 = this call)."""
    ids = [s.vehicle_id for s in streams]
    swarm.mark_s = swarm.t  # the stream clock's origin
    return stream_swarm(
        streams,
        swarm.endpoints(ids),
        origins=swarm.origins(ids),
        options=options,
        clock=swarm,
    )


def _stream_start(swarm: VirtualSwarm, streams) -> float:
    """When a flight like ``swarm``'s starts streaming (stream clock): flown once on a copy.

    The stream starts on a tick after the climb; faults are scheduled from it, since the run
    is deterministic and the flight under test starts streaming at the same time.
    """
    probe = VirtualSwarm([v.vehicle.cfg.start_enu for v in swarm.vehicles], free_udp_ports(2))
    try:
        start = _fly(probe, streams).stream_start_t_s
    finally:
        probe.close()
    assert start is not None
    return start


def _received(swarm: VirtualSwarm, index: int, kind: str) -> list[tuple[float, object]]:
    """(stream-clock time, message) of every ``kind`` vehicle ``index`` received."""
    t0 = swarm.mark_s
    return [(t - t0, m) for t, m in swarm.vehicles[index].received if m.get_type() == kind]


def _mode_commands(swarm: VirtualSwarm, index: int) -> list[tuple[float, object]]:
    return [
        (t, m)
        for t, m in _received(swarm, index, "COMMAND_LONG")
        if m.command == m2.MAV_CMD_DO_SET_MODE  # type: ignore[attr-defined]
    ]


def test_setpoints_on_the_rate_grid_heartbeat_at_1_hz_and_arm_after_the_start_stream(
    swarm: VirtualSwarm, streams
) -> None:
    report = _fly(swarm, streams)
    assert report.completed and not report.aborted
    start = report.stream_start_t_s
    assert start is not None
    for i in range(2):
        setpoints = _received(swarm, i, "SET_POSITION_TARGET_LOCAL_NED")
        # time_boot_ms is the send time on the stream clock: every tick exactly 1/rate apart
        boot_ms = np.array([m.time_boot_ms for _, m in setpoints])  # type: ignore[attr-defined]
        assert np.all(np.abs(np.diff(boot_ms) - 1000.0 / RATE_HZ) <= 1)
        streamed = [m for t, m in setpoints if t >= start - 1e-9]
        # the stream's samples, in order, then the last sample until the hold's ACK
        east = [m.y for m in streamed][: len(streams[0].t_s)]  # type: ignore[attr-defined]
        np.testing.assert_allclose(east, streams[i].position_m[:, 0], atol=1e-5)
        gcs_hb = [t for t, m in _received(swarm, i, "HEARTBEAT")]
        assert np.allclose(np.diff(gcs_hb), 1.0, atol=TICK_S + 1e-9)
        first_sp = setpoints[0][0]
        arm = next(
            t
            for t, m in _received(swarm, i, "COMMAND_LONG")
            if m.command == m2.MAV_CMD_COMPONENT_ARM_DISARM  # type: ignore[attr-defined]
        )
        # PX4 needs > 1 s of setpoints before OFFBOARD: the arm waits start_stream_s
        assert arm - first_sp >= OPTIONS.start_stream_s - TICK_S
        v = swarm.vehicles[i].vehicle
        assert (v.main, v.sub) == (MAIN_AUTO, SUB_AUTO_LOITER) and v.armed  # ended holding
    assert report.send_jitter_ms["max"] < 1e-6  # type: ignore[index]


@pytest.mark.parametrize("fault", ["silence", "mute_telemetry"])
def test_the_loss_rule_aborts_after_the_timeout_and_not_before(
    swarm: VirtualSwarm, streams, fault: str
) -> None:
    limit = OPTIONS.heartbeat_timeout_s
    silent_after_stream_s = 0.7
    start = _stream_start(swarm, streams)
    at = swarm.t + start + silent_after_stream_s
    getattr(swarm, fault)(1, at)
    report = _fly(swarm, streams)
    assert report.stream_start_t_s == pytest.approx(start, abs=1e-9)
    reason = report.abort_reason
    assert report.aborted and reason is not None and reason.vehicle == "uav2"
    # a silent vehicle trips whichever rule's clock started first: its last telemetry came
    # before its last message of any kind, so "telemetry lost" is the one that fires
    expected = {
        "silence": {"heartbeat lost", "telemetry lost"},
        "mute_telemetry": {"telemetry lost"},
    }
    assert reason.reason in expected[fault]
    t0 = swarm.mark_s
    kinds = {"LOCAL_POSITION_NED"} if reason.reason == "telemetry lost" else None
    last = max(t - t0 for t, m in swarm.vehicles[1].sent if kinds is None or m.get_type() in kinds)
    rates = swarm.vehicles[1].vehicle.cfg.rates_hz
    period = 1.0 / (rates[m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED] if kinds else max(rates.values()))
    assert at - t0 - period - TICK_S <= last < at - t0  # the last one before the fault
    # after the limit (strictly), within one vehicle tick of it
    assert limit < reason.t_s - last <= limit + TICK_S + 1e-9


def test_on_abort_every_vehicle_is_told_to_hold_at_once_and_resent_until_the_attempts(
    swarm: VirtualSwarm, streams
) -> None:
    """uav2 falls silent: it still hears us but never ACKs, so its hold is resent every
    ack_timeout_s, command_attempts times in all; uav1 ACKs its hold at once."""
    start = _stream_start(swarm, streams)
    swarm.silence(1, swarm.t + start + 0.5)
    report = _fly(swarm, streams)
    reason = report.abort_reason
    assert reason is not None and reason.vehicle == "uav2"
    holds = {i: [t for t, _ in _mode_commands(swarm, i) if t >= reason.t_s] for i in range(2)}
    # uav1: one hold command, sent at the abort (received on the vehicle's next tick)
    assert len(holds[0]) == 1 and 0 <= holds[0][0] - reason.t_s <= TICK_S + 1e-9
    v1 = swarm.vehicles[0].vehicle
    assert (v1.main, v1.sub) == (MAIN_AUTO, SUB_AUTO_LOITER)
    # uav2: resent every ack_timeout_s, command_attempts times in all, then given up
    assert len(holds[1]) == OPTIONS.command_attempts
    assert np.allclose(np.diff(holds[1]), OPTIONS.ack_timeout_s, atol=TICK_S + 1e-9)
    confirmations = [m.confirmation for t, m in _mode_commands(swarm, 1) if t >= reason.t_s]  # type: ignore[attr-defined]
    assert confirmations == list(range(OPTIONS.command_attempts))
    # the silent vehicle obeyed (only its ACKs were lost)
    v2 = swarm.vehicles[1].vehicle
    assert (v2.main, v2.sub) == (MAIN_AUTO, SUB_AUTO_LOITER)
