"""A fake PX4-like MAVLink peer for the streaming tests (pymavlink over loopback UDP).

:class:`FakeVehicle` behaves like a PX4 quadrotor at the protocol level: HEARTBEAT
(MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4; ArduCopter-like with ``ardupilot=True``) at 4 Hz,
COMMAND_ACK for arm and mode commands (OFFBOARD temporarily rejected until it has seen > 1 s
of setpoints), a perfect follower (position := last position setpoint) and LOCAL_POSITION_NED
at 30 Hz. It records every SET_POSITION_TARGET_LOCAL_NED and COMMAND_LONG it receives.

It stands at ``position_ned`` (its local NED, default the origin) until setpoints move it, so
the streamer's identity check sees it where its plan starts. ``hold_ack_delay_s`` holds back
the COMMAND_ACK of a hold (AUTO.LOITER) command that long (``hold_seen`` is set when the first
one arrives); ``telemetry=False`` sends no LOCAL_POSITION_NED.
"""

from __future__ import annotations

import select
import threading
import time
from contextlib import contextmanager

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink

from mavlink_bridge.px4_modes import px4_custom_mode


class FakeVehicle(threading.Thread):
    """A PX4-like MAVLink peer on ``udpout:127.0.0.1:port`` (see the module docstring)."""

    def __init__(
        self,
        port: int,
        sysid: int,
        *,
        deny_arm: bool = False,
        stop_heartbeat_after_offboard_s: float | None = None,
        offset_after_offboard_s: float | None = None,
        signing_key: bytes | None = None,
        ardupilot: bool = False,
        position_ned=(0.0, 0.0, 0.0),
        hold_ack_delay_s: float = 0.0,
        telemetry: bool = True,
    ):
        super().__init__(daemon=True)
        self.ardupilot = ardupilot  # ArduCopter-like: custom_mode is the mode number (GUIDED 4)
        self.port, self.sysid, self.deny_arm = port, sysid, deny_arm
        self.stop_hb_s, self.offset_s = stop_heartbeat_after_offboard_s, offset_after_offboard_s
        self.signing_key = signing_key
        self.stop_event = threading.Event()
        self.setpoints: list[tuple[float, object]] = []  # (receive time, message)
        self.commands: list[tuple[float, object]] = []
        self.pos = np.array(position_ned, dtype=float)
        self.hold_ack_delay_s, self.telemetry = hold_ack_delay_s, telemetry
        self.hold_seen = threading.Event()
        self.streaming = threading.Event()  # set after 10 setpoints received in OFFBOARD
        self._sp_at_offboard = 0
        self._deferred: list[tuple[float, int, int]] = []  # (due, command, result) ACKs
        self.vel = np.zeros(3)
        self.armed = False
        self.mode = (0, 0)
        self.offboard_t: float | None = None
        self.hb_stopped_t: float | None = None

    def run(self) -> None:
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{self.port}", source_system=self.sysid, source_component=1
        )
        conn.mav = mavlink.MAVLink(conn, srcSystem=self.sysid, srcComponent=1)
        conn.WIRE_PROTOCOL_VERSION = "2.0"
        if self.signing_key:
            conn.setup_signing(self.signing_key, sign_outgoing=True)
        self.conn = conn
        next_hb = next_tel = time.monotonic()
        try:
            while not self.stop_event.is_set():
                now = time.monotonic()
                if now >= next_hb:
                    next_hb += 0.25
                    if self._heartbeat_on(now):
                        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0
                        )
                        autopilot = (
                            mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
                            if self.ardupilot
                            else mavlink.MAV_AUTOPILOT_PX4
                        )
                        custom = self.mode[0] if self.ardupilot else px4_custom_mode(*self.mode)
                        conn.mav.heartbeat_send(
                            mavlink.MAV_TYPE_QUADROTOR,
                            autopilot,
                            base,
                            custom,
                            mavlink.MAV_STATE_ACTIVE,
                        )
                if now >= next_tel:
                    next_tel += 1 / 30
                    pos = self.pos + (self._offset(now))
                    if self._heartbeat_on(now) and self.telemetry:  # stopped heartbeats: silent
                        conn.mav.local_position_ned_send(
                            int(now * 1000) & 0xFFFFFFFF, *pos, *self.vel
                        )
                for item in [d for d in self._deferred if d[0] <= now]:
                    self._deferred.remove(item)
                    conn.mav.command_ack_send(item[1], item[2])
                select.select([conn.fd], [], [], max(0.0, min(next_hb, next_tel) - now))
                while (msg := conn.recv_match(blocking=False)) is not None:
                    self._handle(msg)
        finally:
            conn.close()

    def _heartbeat_on(self, now: float) -> bool:
        if self.stop_hb_s is not None and self.offboard_t is not None:
            if now - self.offboard_t > self.stop_hb_s:
                self.hb_stopped_t = self.hb_stopped_t or now
                return False
        return True

    def _offset(self, now: float) -> np.ndarray:
        if self.offset_s is not None and self.offboard_t and now - self.offboard_t > self.offset_s:
            return np.array([10.0, 0.0, 0.0])
        return np.zeros(3)

    def _handle(self, msg) -> None:
        now = time.monotonic()
        kind = msg.get_type()
        if kind == "SET_POSITION_TARGET_LOCAL_NED":
            self.setpoints.append((now, msg))
            if msg.target_system == self.sysid:
                self.pos = np.array([msg.x, msg.y, msg.z])
                if self.offboard_t is not None and len(self.setpoints) > 10 + self._sp_at_offboard:
                    self.streaming.set()
        elif kind == "COMMAND_LONG" and msg.target_system == self.sysid:
            self.commands.append((now, msg))
            result = mavlink.MAV_RESULT_ACCEPTED
            if msg.command == mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                if self.deny_arm:
                    result = mavlink.MAV_RESULT_DENIED
                else:
                    self.armed = msg.param1 == 1
            elif msg.command == mavlink.MAV_CMD_DO_SET_MODE:
                main, sub = int(msg.param2), int(msg.param3)
                if main == 6 and not self.ardupilot:
                    seen = [t for t, _ in self.setpoints]
                    fresh = bool(seen) and now - seen[-1] < 0.5
                    if not (self.armed and fresh and seen[-1] - seen[0] > 1.0):
                        result = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
                if result == mavlink.MAV_RESULT_ACCEPTED:
                    self.mode = (main, sub)
                    if main == 6 and self.offboard_t is None:
                        self.offboard_t, self._sp_at_offboard = now, len(self.setpoints)
                if (main, sub) == (4, 3) and self.hold_ack_delay_s > 0:
                    self.hold_seen.set()
                    self._deferred.append((now + self.hold_ack_delay_s, msg.command, result))
                    return
            self.conn.mav.command_ack_send(msg.command, result)

    def mode_commands(self, main: int, sub: int = 0) -> list[float]:
        return [
            t
            for t, m in self.commands
            if m.command == mavlink.MAV_CMD_DO_SET_MODE
            and int(m.param2) == main
            and int(m.param3) == sub
        ]


@contextmanager
def fleet(*vehicles: FakeVehicle):
    for v in vehicles:
        v.start()
    try:
        yield vehicles
    finally:
        for v in vehicles:
            v.stop_event.set()
        for v in vehicles:
            v.join(timeout=2.0)
