"""The vehicle side of the MAVLink mission protocol, for one simulated vehicle.

A :class:`MissionServer` holds the vehicle's stored lists (mission, fence, rally: mission types
0, 1, 2) and answers the ground station's mission messages: upload (MISSION_COUNT →
MISSION_REQUEST_INT … → MISSION_ACK, an item re-requested after 250 ms at most 5 times, as the
protocol recommends), download (MISSION_REQUEST_LIST → MISSION_COUNT, MISSION_REQUEST_INT →
MISSION_ITEM_INT) and MISSION_CLEAR_ALL. The deprecated float MISSION_ITEM is accepted (global
coordinates scaled to 1e-7 degrees) and MISSION_REQUEST is answered with MISSION_ITEM_INT.

Items are stored as :class:`mavlink_bridge.missions.MissionItem` (MISSION_ITEM_INT's fields and
semantics: what the uploader sends is what is stored).
Flying the stored mission (AUTO.MISSION) is the vehicle's business (:mod:`sim.mavlink_vehicle`);
this module only transfers the lists.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from mavlink_bridge.missions import MissionItem

log = logging.getLogger(__name__)

M = mavlink2
#: Mission protocol: re-request an item after this long [s], at most this many times.
MISSION_ITEM_TIMEOUT_S = 0.25
MISSION_MAX_RETRIES = 5
#: Frames whose x, y are latitude, longitude (the ``_INT`` ones in 1e-7 degrees).
GLOBAL_FRAMES = frozenset(
    {
        M.MAV_FRAME_GLOBAL,
        M.MAV_FRAME_GLOBAL_INT,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
        M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    }
)
#: Frames whose z is relative to home.
RELATIVE_FRAMES = frozenset({M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT})


@dataclass
class _Upload:
    mission_type: int
    count: int
    items: list[MissionItem] = field(default_factory=list)
    peer: tuple[int, int] = (0, 0)
    last_request_s: float = 0.0
    retries: int = 0


class MissionServer:
    """One vehicle's stored mission lists and its side of the mission protocol.

    Args:
        mav: the vehicle's pymavlink ``MAVLink`` object (replies are sent through it).
        sysid: the vehicle's system id (for log lines).
        for_me: whether a message is addressed to this vehicle (target system/component).
    """

    def __init__(self, mav: mavlink2.MAVLink, sysid: int, for_me: Callable[[object], bool]) -> None:
        self.mav = mav
        self.sysid = sysid
        self._for_me = for_me
        self.missions: dict[int, list[MissionItem]] = {0: [], 1: [], 2: []}
        self._upload: _Upload | None = None

    def handle(self, m: Any, now_s: float) -> bool:
        """Answer ``m`` if it is a mission-protocol message; whether it was one."""
        handler = getattr(self, "_on_" + m.get_type().lower(), None)
        if handler is None:
            return False
        handler(m, now_s)
        return True

    def _on_mission_count(self, m: Any, now_s: float) -> None:
        if not self._for_me(m):
            return
        mt = getattr(m, "mission_type", 0)
        peer = (m.get_srcSystem(), m.get_srcComponent())
        if mt not in self.missions:
            self.mav.mission_ack_send(*peer, M.MAV_MISSION_UNSUPPORTED, mt)
            return
        if m.count == 0:
            self.missions[mt] = []
            self.mav.mission_ack_send(*peer, M.MAV_MISSION_ACCEPTED, mt)
            return
        self._upload = _Upload(mt, m.count, [], peer, now_s, 0)
        self.mav.mission_request_int_send(*peer, 0, mt)

    def _on_mission_item_int(self, m: Any, now_s: float, scale: float = 1.0) -> None:
        up = self._upload
        if up is None or not self._for_me(m) or getattr(m, "mission_type", 0) != up.mission_type:
            return
        if m.seq != len(up.items):  # out of sequence: drop it, re-request the expected one
            self.mav.mission_request_int_send(*up.peer, len(up.items), up.mission_type)
            up.last_request_s = now_s
            return
        x, y = m.x, m.y
        if scale != 1.0 and m.frame in GLOBAL_FRAMES:
            x, y = int(round(x * scale)), int(round(y * scale))
        up.items.append(
            MissionItem(
                m.seq,
                m.frame,
                m.command,
                m.current,
                m.autocontinue,
                m.param1,
                m.param2,
                m.param3,
                m.param4,
                int(x),
                int(y),
                float(m.z),
            )
        )
        if len(up.items) == up.count:
            self.missions[up.mission_type] = up.items
            self._upload = None
            self.mav.mission_ack_send(*up.peer, M.MAV_MISSION_ACCEPTED, up.mission_type)
            log.info(
                "vehicle %d: mission type %d with %d items uploaded",
                self.sysid,
                up.mission_type,
                up.count,
            )
        else:
            up.retries = 0
            up.last_request_s = now_s
            self.mav.mission_request_int_send(*up.peer, len(up.items), up.mission_type)

    def _on_mission_item(self, m: Any, now_s: float) -> None:  # deprecated float variant
        self._on_mission_item_int(m, now_s, scale=1e7)

    def _on_mission_request_list(self, m: Any, now_s: float) -> None:
        if self._for_me(m):
            mt = getattr(m, "mission_type", 0)
            count = len(self.missions.get(mt, []))
            self.mav.mission_count_send(m.get_srcSystem(), m.get_srcComponent(), count, mt)

    def _on_mission_request_int(self, m: Any, now_s: float) -> None:
        if not self._for_me(m):
            return
        mt = getattr(m, "mission_type", 0)
        items = self.missions.get(mt, [])
        peer = (m.get_srcSystem(), m.get_srcComponent())
        if not 0 <= m.seq < len(items):
            self.mav.mission_ack_send(*peer, M.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        it = items[m.seq]
        self.mav.mission_item_int_send(
            *peer,
            it.seq,
            it.frame,
            it.command,
            it.current,
            it.autocontinue,
            *it.params,
            it.x,
            it.y,
            it.z,
            mt,
        )

    _on_mission_request = _on_mission_request_int  # deprecated: answer with MISSION_ITEM_INT

    def _on_mission_clear_all(self, m: Any, now_s: float) -> None:
        if self._for_me(m):
            mt = getattr(m, "mission_type", 0)
            for k in self.missions if mt == M.MAV_MISSION_TYPE_ALL else [mt]:
                if k in self.missions:
                    self.missions[k] = []
            self.mav.mission_ack_send(
                m.get_srcSystem(), m.get_srcComponent(), M.MAV_MISSION_ACCEPTED, mt
            )

    def service(self, now_s: float) -> None:
        """Re-request an unanswered upload item, or cancel the upload after the last retry."""
        up = self._upload
        if up is None or now_s - up.last_request_s < MISSION_ITEM_TIMEOUT_S:
            return
        if up.retries >= MISSION_MAX_RETRIES:
            log.warning(
                "vehicle %d: mission upload timed out at item %d", self.sysid, len(up.items)
            )
            self.mav.mission_ack_send(*up.peer, M.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            self._upload = None
            return
        up.retries += 1
        up.last_request_s = now_s
        self.mav.mission_request_int_send(*up.peer, len(up.items), up.mission_type)
