"""One simulated PX4-like multicopter: its MAVLink 2 state machine and position controller.

A :class:`Vehicle` is transport-free: :mod:`sim.mavlink_swarm` hands it the datagrams it
received (:meth:`Vehicle.handle_datagram`), asks it for telemetry every physics step
(:meth:`Vehicle.tick`) and for the force it applies (:meth:`Vehicle.force`); everything the
vehicle sends goes through the ``send`` callable it was built with.

PX4 behaviour modelled (numbers from PX4 sources/docs, see the module constants)
    * HEARTBEAT: ``MAV_TYPE_QUADROTOR``, ``MAV_AUTOPILOT_PX4``, base_mode
      ``CUSTOM_MODE_ENABLED`` (+ ``SAFETY_ARMED``), custom_mode from ``px4_custom_mode.h``
      (``main_mode << 16 | sub_mode << 24``), system_status STANDBY (disarmed) / ACTIVE.
    * Boots disarmed in AUTO.LOITER (HOLD). Manual modes (MANUAL, ALTCTL, POSCTL, ACRO,
      STABILIZED) are DENIED: there is no manual control input.
    * OFFBOARD is TEMPORARILY_REJECTED unless SET_POSITION_TARGET_LOCAL_NED has been arriving
      with gaps ≤ 0.5 s (≥ 2 Hz) for more than 1 s; in OFFBOARD, 1 s (``COM_OF_LOSS_T``)
      without a setpoint switches to AUTO.LOITER at the current position.
    * NAV_TAKEOFF climbs (≤ 1.5 m/s, ``MPC_TKO_SPEED``) to param7 (AMSL; NaN → 2.5 m above
      home, ``MIS_TAKEOFF_ALT``) and then holds; NAV_LAND / AUTO.LAND descends at 0.7 m/s
      (``MPC_LAND_SPEED``) to the ground (the start altitude) and disarms; AUTO.RTL flies to
      above home at the current altitude (at least 2.5 m above home), then lands.
    * Missions (type mission/fence/rally) are uploaded, downloaded and cleared with the MAVLink
      mission protocol (:mod:`sim.mission_server`); AUTO.MISSION (:mod:`sim.vehicle_mission`)
      flies NAV_TAKEOFF, NAV_LOITER_UNLIM and NAV_LAND items itself and every run of
      NAV_WAYPOINT / DO_CHANGE_SPEED items with the firmware's mission-mode model — the one
      the mission-mode validation flies — and the parameters the vehicle stores at that
      moment; the stored fence is checked every tick and a breach reported with FENCE_STATUS
      and STATUSTEXT (:mod:`sim.fence_monitor`, ``Vehicle.fence.status``).
    * Parameters (PARAM_REQUEST_LIST/READ, PARAM_SET → PARAM_VALUE) from a store with PX4's or,
      with ``VehicleConfig.firmware = "ardupilot"``, ArduPilot's defaults (:mod:`sim.param_server`,
      which also sets the heartbeat's autopilot).

Frames
    The world is ENU [m]. Each vehicle has a local origin (its EKF origin, ``origin_enu`` in
    the world) whose geodetic position is ``home`` (lat°, lon°, alt m AMSL); LOCAL_POSITION_NED
    and setpoints are relative to it (``x = north, y = east, z = -up``); GLOBAL_POSITION_INT
    comes from ``pymap3d.enu2geodetic`` around ``home`` (its altitude is treated as AMSL).
    HOME_POSITION is the local origin.

Signing
    With a secret key the vehicle signs what it sends and drops COMMAND_LONG, COMMAND_INT and
    SET_POSITION_TARGET_LOCAL_NED that are unsigned or wrongly signed (counted in
    ``rejected_unsigned``); other messages are accepted unsigned.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from mavlink_bridge.missions import MissionItem
from sim.controller import ControllerGains, saturate
from sim.fence_monitor import FenceMonitor
from sim.mission_params import MissionModel, from_firmware
from sim.mission_server import MissionServer
from sim.param_server import ParamServer
from sim.px4_modes import (
    MAIN_AUTO,
    MAIN_OFFBOARD,
    SUB_AUTO_LAND,
    SUB_AUTO_LOITER,
    SUB_AUTO_MISSION,
    SUB_AUTO_READY,
    SUB_AUTO_RTL,
    SUB_AUTO_TAKEOFF,
    mode_name,
)
from sim.telemetry import DEFAULT_RATES_HZ, send_telemetry
from sim.vehicle_mission import FlightLimits, MissionRun, Phase, item_position

log = logging.getLogger(__name__)

#: Offboard loss timeout [s] (PX4 parameter COM_OF_LOSS_T, default 1 s).
COM_OF_LOSS_T_S = 1.0
#: Largest setpoint gap [s] that still counts as a live ≥ 2 Hz stream.
OFFBOARD_MAX_GAP_S = 0.5
#: How long the stream must have been live before OFFBOARD is accepted [s].
OFFBOARD_PREFLIGHT_S = 1.0
MIS_TAKEOFF_ALT_M = 2.5
MPC_TKO_SPEED_M_S = 1.5
MPC_LAND_SPEED_M_S = 0.7
#: Magic param2 of MAV_CMD_COMPONENT_ARM_DISARM that forces a disarm in the air.
FORCE_DISARM_MAGIC = 21196
#: Within this height [m] of the ground (and slower than 0.3 m/s) the vehicle counts as landed.
LANDED_HEIGHT_M = 0.1

M = mavlink2
PROTECTED_MSG_IDS = frozenset(
    {
        M.MAVLINK_MSG_ID_COMMAND_LONG,
        M.MAVLINK_MSG_ID_COMMAND_INT,
        M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
        # mission writes: an unsigned peer must not replace the mission
        M.MAVLINK_MSG_ID_MISSION_COUNT,
        M.MAVLINK_MSG_ID_MISSION_ITEM,
        M.MAVLINK_MSG_ID_MISSION_ITEM_INT,
        M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL,
        M.MAVLINK_MSG_ID_MISSION_WRITE_PARTIAL_LIST,
        M.MAVLINK_MSG_ID_PARAM_SET,  # nor change a parameter
    }
)


@dataclass
class VehicleConfig:
    """Static description of one vehicle (ENU metres in the world frame)."""

    sysid: int
    start_enu: np.ndarray
    origin_enu: np.ndarray
    home: tuple[float, float, float]
    mass_kg: float = 1.0
    max_force_n: float = 2.0
    max_speed_m_s: float = 5.0
    rates_hz: dict[int, float] = field(default_factory=lambda: dict(DEFAULT_RATES_HZ))
    firmware: str = "px4"
    """"px4" or "ardupilot": parameter defaults and encoding, the heartbeat's autopilot, and
    which mission-mode model flies AUTO.MISSION (:mod:`sim.vehicle_mission`)."""
    step_s: float = 1.0 / 240.0
    """Physics step the vehicle is ticked and commanded at [s]."""


@dataclass
class _Setpoint:
    t_s: float
    pos: np.ndarray
    vel: np.ndarray
    acc: np.ndarray
    use_pos: np.ndarray
    use_vel: np.ndarray
    use_acc: np.ndarray


class _Sink:
    """The file-like object pymavlink writes packed messages to."""

    def __init__(self, send: Callable[[bytes], None]) -> None:
        self._send = send

    def write(self, buf: bytes | bytearray) -> None:
        self._send(bytes(buf))


class Vehicle:
    """One vehicle's MAVLink endpoint, flight modes and position loop."""

    def __init__(
        self,
        cfg: VehicleConfig,
        send: Callable[[bytes], None],
        gains: ControllerGains,
        signing_key: bytes | None = None,
    ) -> None:
        self.cfg = cfg
        self.sysid = cfg.sysid
        self.gains = gains
        self.mav = mavlink2.MAVLink(_Sink(send), srcSystem=cfg.sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.rejected_unsigned = 0
        if signing_key is not None:
            self.mav.signing.secret_key = signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.link_id = 0
            # pymavlink's signing timestamp: 10 µs units since 2015-01-01 (mavutil.setup_signing)
            self.mav.signing.timestamp = int((time.time() - 1420070400) * 100_000)
            self.mav.signing.allow_unsigned_callback = self._allow_unsigned
        self.ground_z = float(cfg.start_enu[2])
        self.armed = False
        self.main, self.sub = MAIN_AUTO, SUB_AUTO_LOITER
        self.pos = np.array(cfg.start_enu, dtype=float)
        self.vel = np.zeros(3)
        self.target = self.pos.copy()  # hold / takeoff / land / waypoint point
        self.setpoint: _Setpoint | None = None
        self._sp_last_s = -math.inf
        self._sp_stream_start_s = -math.inf
        self.mission_server = MissionServer(self.mav, cfg.sysid, self._for_me)
        self.fence = FenceMonitor(self.mav, cfg.sysid, cfg.home, cfg.origin_enu)
        self.params = ParamServer(self.mav, cfg.sysid, self._for_me, cfg.firmware)
        self.mission_run: MissionRun | None = None
        self._next_due: dict[int, float] = {}
        self._pending: list[int] = []
        self.counters = {
            "setpoints_received": 0,
            "setpoints_ignored": 0,
            "commands": 0,
            "messages_in": 0,
            "messages_out": 0,
        }

    # ------------------------------------------------------------------ input
    def _allow_unsigned(self, _mav: object, msg_id: int) -> bool:
        if msg_id in PROTECTED_MSG_IDS:
            self.rejected_unsigned += 1
            return False
        return True

    def handle_datagram(self, data: bytes, now_s: float) -> None:
        msgs = self.mav.parse_buffer(data) or []
        for m in msgs:
            if m.get_type() == "BAD_DATA":
                continue
            self.counters["messages_in"] += 1
            handler = getattr(self, "_on_" + m.get_type().lower(), None)
            if handler is not None:
                handler(m, now_s)
            else:
                self.mission_server.handle(m, now_s) or self.params.handle(m, now_s)

    @property
    def missions(self) -> dict[int, list[MissionItem]]:
        """The stored mission (0), fence (1) and rally (2) items (:mod:`sim.mission_server`)."""
        return self.mission_server.missions

    def _for_me(self, m: object) -> bool:
        return getattr(m, "target_system", 0) in (0, self.sysid) and getattr(
            m, "target_component", 0
        ) in (0, 1)

    def _on_set_position_target_local_ned(self, m: Any, now_s: float) -> None:
        if not self._for_me(m) or m.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
            self.counters["setpoints_ignored"] += 1
            return
        tm = m.type_mask

        def used(x_bit: int) -> np.ndarray:
            # ENU axis order (east, north, up) from the NED ignore bits (x = north, y = east)
            return np.array([not tm & (x_bit << k) for k in (1, 0, 2)])

        use_pos = used(M.POSITION_TARGET_TYPEMASK_X_IGNORE)
        use_vel = used(M.POSITION_TARGET_TYPEMASK_VX_IGNORE)
        use_acc = used(M.POSITION_TARGET_TYPEMASK_AX_IGNORE)
        if tm & M.POSITION_TARGET_TYPEMASK_FORCE_SET:
            use_acc[:] = False
        o = self.cfg.origin_enu
        self.setpoint = _Setpoint(
            now_s,
            np.array([m.y, m.x, -m.z]) + o,
            np.array([m.vy, m.vx, -m.vz]),
            np.array([m.afy, m.afx, -m.afz]),
            use_pos,
            use_vel,
            use_acc,
        )
        self.setpoint.pos = np.where(
            use_pos & np.isfinite(self.setpoint.pos), self.setpoint.pos, 0.0
        )
        self.setpoint.vel = np.where(
            use_vel & np.isfinite(self.setpoint.vel), self.setpoint.vel, 0.0
        )
        self.setpoint.acc = np.where(
            use_acc & np.isfinite(self.setpoint.acc), self.setpoint.acc, 0.0
        )
        if now_s - self._sp_last_s > OFFBOARD_MAX_GAP_S:
            self._sp_stream_start_s = now_s
        self._sp_last_s = now_s
        self.counters["setpoints_received"] += 1

    def offboard_stream_ok(self, now_s: float) -> bool:
        return (
            now_s - self._sp_last_s <= OFFBOARD_MAX_GAP_S
            and now_s - self._sp_stream_start_s > OFFBOARD_PREFLIGHT_S
        )

    def _on_command_int(self, m: Any, now_s: float) -> None:
        if self._for_me(m):
            self.mav.command_ack_send(
                m.command, M.MAV_RESULT_UNSUPPORTED, 0, 0, m.get_srcSystem(), m.get_srcComponent()
            )

    def _on_command_long(self, m: Any, now_s: float) -> None:
        if not self._for_me(m):
            return
        self.counters["commands"] += 1
        handlers = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            M.MAV_CMD_NAV_LAND: lambda m, t: self._set_mode(MAIN_AUTO, SUB_AUTO_LAND, t),
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda m, t: self._set_mode(MAIN_AUTO, SUB_AUTO_RTL, t),
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_message_interval,
        }
        handler = handlers.get(m.command)
        result = handler(m, now_s) if handler else M.MAV_RESULT_UNSUPPORTED
        self.mav.command_ack_send(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        for msg_id in self._pending:
            self._send_message(msg_id, now_s)
        self._pending.clear()

    def _cmd_arm(self, m: Any, now_s: float) -> int:
        if m.param1 == 1.0:
            if not self.armed:
                if self.main == MAIN_OFFBOARD and not self.offboard_stream_ok(now_s):
                    return M.MAV_RESULT_DENIED
                self.armed = True
                self.target = self.pos.copy()
                log.info("vehicle %d armed", self.sysid)
            return M.MAV_RESULT_ACCEPTED
        if m.param1 == 0.0:
            if self.armed and not self.landed() and int(m.param2) != FORCE_DISARM_MAGIC:
                return M.MAV_RESULT_DENIED
            self._disarm()
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_DENIED

    def _disarm(self) -> None:
        if self.armed:
            log.info("vehicle %d disarmed", self.sysid)
        self.armed = False
        self.vel = np.zeros(3)

    def _cmd_set_mode(self, m: Any, now_s: float) -> int:
        if not int(m.param1) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_UNSUPPORTED
        return self._set_mode(int(m.param2), int(m.param3), now_s)

    def _set_mode(self, main: int, sub: int, now_s: float) -> int:
        if main == MAIN_OFFBOARD:
            if not self.offboard_stream_ok(now_s):
                return M.MAV_RESULT_TEMPORARILY_REJECTED
        elif main != MAIN_AUTO:
            return M.MAV_RESULT_DENIED  # no manual control input in the simulator
        elif sub in (SUB_AUTO_LOITER, SUB_AUTO_READY):
            sub = SUB_AUTO_LOITER
            self.target = self.pos.copy()
        elif sub == SUB_AUTO_TAKEOFF:
            if not self.armed:
                return M.MAV_RESULT_TEMPORARILY_REJECTED
            self.target = self._takeoff_target(math.nan)
        elif sub == SUB_AUTO_LAND:
            self.target = np.array([self.pos[0], self.pos[1], self.ground_z])
        elif sub == SUB_AUTO_RTL:
            o = self.cfg.origin_enu
            self.target = np.array([o[0], o[1], max(self.pos[2], o[2] + MIS_TAKEOFF_ALT_M)])
        elif sub == SUB_AUTO_MISSION:
            run = self._new_mission_run()
            if not run.flyable:
                return M.MAV_RESULT_DENIED
            self.mission_run = run
            run.load(now_s, self.pos)
        else:
            return M.MAV_RESULT_UNSUPPORTED
        if (main, sub) != (self.main, self.sub):
            log.info(
                "vehicle %d mode %s -> %s",
                self.sysid,
                mode_name(self.main, self.sub),
                mode_name(main, sub),
            )
        self.main, self.sub = main, (0 if main == MAIN_OFFBOARD else sub)
        return M.MAV_RESULT_ACCEPTED

    def _takeoff_target(self, alt_amsl: float) -> np.ndarray:
        rel = alt_amsl - self.cfg.home[2] if math.isfinite(alt_amsl) else MIS_TAKEOFF_ALT_M
        return np.array([self.pos[0], self.pos[1], self.cfg.origin_enu[2] + rel])

    def _cmd_takeoff(self, m: Any, now_s: float) -> int:
        if not self.armed:
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        self._set_mode(MAIN_AUTO, SUB_AUTO_TAKEOFF, now_s)
        self.target = self._takeoff_target(float(m.param7))
        return M.MAV_RESULT_ACCEPTED

    def _cmd_request_message(self, m: Any, now_s: float) -> int:
        msg_id = int(m.param1)
        if msg_id not in DEFAULT_RATES_HZ and msg_id != M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return M.MAV_RESULT_UNSUPPORTED
        self._pending.append(msg_id)
        return M.MAV_RESULT_ACCEPTED

    def _cmd_message_interval(self, m: Any, now_s: float) -> int:
        msg_id, interval_us = int(m.param1), float(m.param2)
        if msg_id not in DEFAULT_RATES_HZ:
            return M.MAV_RESULT_UNSUPPORTED
        if interval_us == 0:
            self.cfg.rates_hz[msg_id] = DEFAULT_RATES_HZ[msg_id]
        elif interval_us < 0:
            self.cfg.rates_hz[msg_id] = 0.0
        else:
            self.cfg.rates_hz[msg_id] = 1e6 / interval_us
        self._next_due.pop(msg_id, None)
        return M.MAV_RESULT_ACCEPTED

    # -------------------------------------------------------------- missions
    def _item_target(self, item: MissionItem) -> np.ndarray | None:
        return item_position(item, self.cfg.home, self.cfg.origin_enu, self.pos)

    def _new_mission_run(self) -> MissionRun:
        cfg = self.cfg
        limits = FlightLimits(cfg.mass_kg, cfg.max_force_n, cfg.max_speed_m_s, cfg.step_s)
        return MissionRun(
            self.missions[0],
            self.params.firmware,
            self._item_target,
            lambda: from_firmware(MissionModel(self.params.firmware), self.params.values()),
            limits,
            self.pos,
            self.ground_z,
        )

    def _mission_phase(self) -> Phase | None:
        return None if self.mission_run is None else self.mission_run.phase

    def _service_mission(self, now_s: float) -> None:
        run = self.mission_run
        if run is None:
            return
        for seq in run.update(now_s, self.pos):
            self.mav.mission_item_reached_send(seq)
        if run.phase == Phase.LAND:
            self.target = run.target
            if self.landed():
                self._disarm()
                self._set_mode(MAIN_AUTO, SUB_AUTO_LOITER, now_s)
        elif run.phase == Phase.DONE:
            self._set_mode(MAIN_AUTO, SUB_AUTO_LOITER, now_s)
            self.target = run.target.copy()
        else:
            self.target = run.target

    # ------------------------------------------------------------ state/tick
    def landed(self) -> bool:
        return bool(
            self.pos[2] - self.ground_z < LANDED_HEIGHT_M and np.linalg.norm(self.vel) < 0.3
        )

    def tick(self, now_s: float, pos: np.ndarray, vel: np.ndarray) -> None:
        """Advance timers and modes to ``now_s`` and send the telemetry that is due."""
        self.pos, self.vel = pos, vel
        self.mission_server.service(now_s)
        self.fence.update(self.missions[1], now_s, pos)
        if self.main == MAIN_OFFBOARD and now_s - self._sp_last_s > COM_OF_LOSS_T_S:
            log.warning("vehicle %d: offboard setpoints lost, holding", self.sysid)
            self._set_mode(MAIN_AUTO, SUB_AUTO_LOITER, now_s)
        if self.armed and self.main == MAIN_AUTO:
            if self.sub == SUB_AUTO_TAKEOFF and np.linalg.norm(self.target - pos) < 0.1:
                self._set_mode(MAIN_AUTO, SUB_AUTO_LOITER, now_s)
            elif self.sub == SUB_AUTO_LAND and self.landed():
                self._disarm()
            elif self.sub == SUB_AUTO_RTL and np.linalg.norm(self.target - pos) < 0.2:
                self._set_mode(MAIN_AUTO, SUB_AUTO_LAND, now_s)
            elif self.sub == SUB_AUTO_MISSION:
                self._service_mission(now_s)
        for msg_id, hz in self.cfg.rates_hz.items():
            if hz <= 0.0:
                continue
            due = self._next_due.get(msg_id, now_s)
            if now_s >= due:
                self._send_message(msg_id, now_s)
                period = 1.0 / hz
                self._next_due[msg_id] = due + period if now_s - due < period else now_s + period

    def _send_message(self, msg_id: int, now_s: float) -> None:
        self.counters["messages_out"] += 1
        send_telemetry(self, msg_id, now_s)

    # ------------------------------------------------------------- control
    def force(self, now_s: float) -> np.ndarray:
        """Thrust [N] (ENU, no gravity) for the current mode; zero when disarmed."""
        if not self.armed:
            return np.zeros(3)
        if self.main == MAIN_AUTO and self.sub == SUB_AUTO_MISSION and self.mission_run:
            want = self.mission_run.command(now_s, self.pos, self.vel)
            if want is not None:
                return saturate(want, np.array(self.cfg.max_force_n))
        g, limit = self.gains, self.cfg.max_speed_m_s
        if self.main == MAIN_OFFBOARD and self.setpoint is not None:
            sp = self.setpoint
            tau = min(max(now_s - sp.t_s, 0.0), g.max_extrapolation_s) if g.extrapolate else 0.0
            moving = now_s - sp.t_s <= g.max_extrapolation_s or not g.extrapolate
            p_ref = sp.pos + tau * sp.vel + 0.5 * tau**2 * sp.acc
            v_ref = np.where(moving, sp.vel + tau * sp.acc, 0.0)
            a_ref = np.where(moving, sp.acc, 0.0)
            e_p = np.where(sp.use_pos, p_ref - self.pos, 0.0)
            damp = sp.use_pos | sp.use_vel
        else:
            if self.main == MAIN_AUTO and self.sub == SUB_AUTO_TAKEOFF:
                limit = min(limit, MPC_TKO_SPEED_M_S)
            elif self.main == MAIN_AUTO and (
                self.sub == SUB_AUTO_LAND
                or (self.sub == SUB_AUTO_MISSION and self._mission_phase() == Phase.LAND)
            ):
                limit = min(limit, MPC_LAND_SPEED_M_S)
            v_ref, a_ref = np.zeros(3), np.zeros(3)
            e_p = self.target - self.pos
            damp = np.ones(3, dtype=bool)
        # PD in cascaded form so the speed can be limited: v_cmd = v_ref + (kp/kd) e_p,
        # a = a_ref + kd (v_cmd - v)  ==  a_ref + kp e_p + kd (v_ref - v) when not limited.
        v_cmd = v_ref + (g.kp / g.kd) * e_p
        speed = float(np.linalg.norm(v_cmd))
        if speed > limit:
            v_cmd *= limit / speed
        acc = a_ref + np.where(damp, g.kd * (v_cmd - self.vel), 0.0)
        return saturate(self.cfg.mass_kg * acc, np.array(self.cfg.max_force_n))

    def stats(self) -> dict:
        return {
            "sysid": self.sysid,
            "mode": mode_name(self.main, self.sub),
            "armed": self.armed,
            "rejected_unsigned": self.rejected_unsigned,
            "mission_items": len(self.missions[0]),
            **self.counters,
        }
