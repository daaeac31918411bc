"""The simulated vehicle's PX4 timing rules on a virtual clock: deterministic, no sockets.

:class:`sim.mavlink_vehicle.Vehicle` takes the time as an argument of every input and tick, so
here time is a number the test advances. Messages are real MAVLink 2 frames packed and parsed
by pymavlink on the ground-station side. Checked: OFFBOARD needs setpoints for more than
``OFFBOARD_PREFLIGHT_S``; a stream that stops switches OFFBOARD to AUTO.LOITER after
``COM_OF_LOSS_T_S`` (not before, and at the first tick after); telemetry leaves at its
configured rate.
"""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as m2

from sim.controller import ControllerGains
from sim.mavlink_vehicle import (
    COM_OF_LOSS_T_S,
    OFFBOARD_PREFLIGHT_S,
    Vehicle,
    VehicleConfig,
)
from sim.px4_modes import MAIN_AUTO, MAIN_OFFBOARD, SUB_AUTO_LOITER

#: Virtual tick of the vehicle loop [s].
TICK_S = 0.01
HOME = (47.397742, 8.545594, 488.0)


class VirtualVehicle:
    """A Vehicle, the virtual time, and the ground station's view of what it sent."""

    def __init__(self) -> None:
        self.sent: list[tuple[float, object]] = []
        self.t = 0.0
        self.last_setpoint_s = -1.0
        self.gcs = m2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.gcs.robust_parsing = True
        cfg = VehicleConfig(1, np.zeros(3), np.zeros(3), HOME)
        self.vehicle = Vehicle(cfg, self._received, ControllerGains())

    def _received(self, data: bytes) -> None:
        for msg in self.gcs.parse_buffer(data) or []:
            self.sent.append((self.t, msg))

    def send(self, msg: object) -> None:
        self.vehicle.handle_datagram(msg.pack(self.gcs), self.t)  # type: ignore[attr-defined]

    def setpoint(self) -> None:
        self.last_setpoint_s = self.t
        self.send(
            self.gcs.set_position_target_local_ned_encode(
                int(self.t * 1000),
                1,
                1,
                m2.MAV_FRAME_LOCAL_NED,
                0b110111111000,
                0,
                0,
                -2,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    def command(self, cmd: int, *params: float) -> int:
        """Send a COMMAND_LONG; return the result of its COMMAND_ACK."""
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        start = len(self.sent)
        self.send(self.gcs.command_long_encode(1, 1, cmd, 0, *p))
        acks = [m for _, m in self.sent[start:] if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == 1 and acks[0].command == cmd
        return int(acks[0].result)

    def offboard(self) -> int:
        return self.command(m2.MAV_CMD_DO_SET_MODE, 1, MAIN_OFFBOARD, 0)

    def run(self, until_s: float, setpoints_hz: float = 0.0) -> None:
        """Tick to ``until_s``, streaming setpoints at ``setpoints_hz`` (0: none)."""
        next_sp = self.t
        while self.t < until_s - 1e-9:
            if setpoints_hz and self.t >= next_sp - 1e-9:
                self.setpoint()
                next_sp += 1.0 / setpoints_hz
            self.vehicle.tick(self.t, self.vehicle.pos, self.vehicle.vel)
            self.t = round(self.t + TICK_S, 9)

    @property
    def mode(self) -> tuple[int, int]:
        return self.vehicle.main, self.vehicle.sub


def test_offboard_needs_a_stream_longer_than_the_preflight_time() -> None:
    v = VirtualVehicle()
    assert v.offboard() != m2.MAV_RESULT_ACCEPTED  # no setpoints at all
    v.run(OFFBOARD_PREFLIGHT_S - 0.1, setpoints_hz=20.0)
    assert v.offboard() != m2.MAV_RESULT_ACCEPTED  # streaming, but not yet long enough
    assert v.mode[0] == MAIN_AUTO
    v.run(OFFBOARD_PREFLIGHT_S + 0.2, setpoints_hz=20.0)
    assert v.offboard() == m2.MAV_RESULT_ACCEPTED
    assert v.mode[0] == MAIN_OFFBOARD


def test_a_stream_that_stops_falls_back_to_loiter_after_the_loss_time() -> None:
    v = VirtualVehicle()
    v.run(1.5, setpoints_hz=20.0)
    assert v.offboard() == m2.MAV_RESULT_ACCEPTED
    assert v.command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1) == m2.MAV_RESULT_ACCEPTED
    v.run(3.0, setpoints_hz=20.0)
    last_sp = v.last_setpoint_s
    v.run(last_sp + COM_OF_LOSS_T_S - TICK_S)  # silent, just under the loss time
    assert v.mode[0] == MAIN_OFFBOARD
    v.run(last_sp + COM_OF_LOSS_T_S + 2 * TICK_S)
    assert v.mode == (MAIN_AUTO, SUB_AUTO_LOITER)
    assert v.vehicle.armed  # holding, not disarmed


def test_telemetry_leaves_at_its_configured_rate() -> None:
    v = VirtualVehicle()
    v.run(10.0)
    rates = v.vehicle.cfg.rates_hz
    for name in ("HEARTBEAT", "LOCAL_POSITION_NED"):
        msg_id = getattr(m2, f"MAVLINK_MSG_ID_{name}")
        times = [t for t, m in v.sent if m.get_type() == name]
        assert abs(len(times) - 10.0 * rates[msg_id]) <= 1, (name, len(times))
        gaps = np.diff(times)
        assert np.allclose(gaps, 1.0 / rates[msg_id], atol=TICK_S + 1e-9), name
