"""The telemetry a simulated PX4-like vehicle sends, one MAVLink message at a time.

:func:`send_telemetry` packs one message from the vehicle's state (ENU world frame, converted
to the vehicle's local NED and, around its ``home``, to WGS-84); the vehicle decides when
(:data:`DEFAULT_RATES_HZ`, MAV_CMD_SET_MESSAGE_INTERVAL, MAV_CMD_REQUEST_MESSAGE).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import pymap3d
from pymavlink.dialects.v20 import common as mavlink2

from sim.px4_modes import MAIN_AUTO, SUB_AUTO_LAND, px4_custom_mode

if TYPE_CHECKING:
    from sim.mavlink_vehicle import Vehicle

M = mavlink2
#: Default telemetry rates [Hz] by message id (0 = only on request).
DEFAULT_RATES_HZ = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 20.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 5.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
}


def send_telemetry(v: Vehicle, msg_id: int, now_s: float) -> None:
    """Send message ``msg_id`` (one of :data:`DEFAULT_RATES_HZ` or AUTOPILOT_VERSION) for ``v``."""
    mav, t_ms = v.mav, int(now_s * 1000) & 0xFFFFFFFF
    o, (lat0, lon0, alt0) = v.cfg.origin_enu, v.cfg.home
    e, n, u = (v.pos - o).tolist()
    ve, vn, vu = v.vel.tolist()
    if msg_id == M.MAVLINK_MSG_ID_HEARTBEAT:
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            M.MAV_MODE_FLAG_SAFETY_ARMED if v.armed else 0
        )
        mav.heartbeat_send(
            M.MAV_TYPE_QUADROTOR,
            v.params.mav_autopilot,
            base,
            px4_custom_mode(v.main, v.sub),
            M.MAV_STATE_ACTIVE if v.armed else M.MAV_STATE_STANDBY,
        )
    elif msg_id == M.MAVLINK_MSG_ID_LOCAL_POSITION_NED:
        mav.local_position_ned_send(t_ms, n, e, -u, vn, ve, -vu)
    elif msg_id == M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT:
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, lat0, lon0, alt0)

        def cm_s(speed: float) -> int:
            return int(max(-32767, min(32767, round(speed * 100))))

        mav.global_position_int_send(
            t_ms,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            int(round(u * 1000)),
            cm_s(vn),
            cm_s(ve),
            cm_s(-vu),
            0,
        )
    elif msg_id == M.MAVLINK_MSG_ID_ATTITUDE:
        mav.attitude_send(t_ms, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    elif msg_id == M.MAVLINK_MSG_ID_HOME_POSITION:
        mav.home_position_send(
            int(round(lat0 * 1e7)),
            int(round(lon0 * 1e7)),
            int(round(alt0 * 1000)),
            0.0,
            0.0,
            0.0,
            [1.0, 0.0, 0.0, 0.0],
            0.0,
            0.0,
            0.0,
            int(now_s * 1e6),
        )
    elif msg_id == M.MAVLINK_MSG_ID_SYS_STATUS:
        mav.sys_status_send(0, 0, 0, 0, 16000, -1, 100, 0, 0, 0, 0, 0, 0)
    elif msg_id == M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE:
        if not v.armed or v.landed():
            landed = M.MAV_LANDED_STATE_ON_GROUND
        elif v.main == MAIN_AUTO and v.sub == SUB_AUTO_LAND:
            landed = M.MAV_LANDED_STATE_LANDING
        else:
            landed = M.MAV_LANDED_STATE_IN_AIR
        mav.extended_sys_state_send(M.MAV_VTOL_STATE_UNDEFINED, landed)
    elif msg_id == M.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
        caps = (
            M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
            | M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
            | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        )
        # flight_sw_version: major<<24 | minor<<16 | patch<<8 | type (255 = release)
        mav.autopilot_version_send(
            caps, (1 << 24) | (14 << 16) | 255, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, v.sysid
        )
