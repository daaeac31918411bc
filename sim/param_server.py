"""The vehicle side of the MAVLink parameter protocol, for one simulated vehicle.

A :class:`ParamServer` holds the vehicle's parameters, starting from the firmware's defaults
(:func:`mavlink_bridge.autopilot_params.default_params`, plus the few the simulated PX4 models
itself: MIS_TAKEOFF_ALT, MPC_TKO_SPEED, MPC_LAND_SPEED), and answers, as the protocol and the
two firmwares do:

* PARAM_REQUEST_LIST → every parameter as PARAM_VALUE (``param_index``, ``param_count``);
* PARAM_REQUEST_READ → one PARAM_VALUE, by ``param_id`` (``param_index`` −1) or by index;
* PARAM_SET → the value stored, then broadcast back as PARAM_VALUE with what the store holds
  (a clamped value reports the clamp).

An unknown name is answered with nothing (PX4 and ArduPilot stay silent), and so is a PARAM_SET
whose type is not the parameter's (PX4 refuses it; this store does for both firmwares). Values
travel PX4's way, *bytewise* (an integer's bits in the float field), or ArduPilot's, by *C cast*
(the integer as a float), per the vehicle's firmware — what MAVSDK expects from each.

For tests, :meth:`ParamServer.remove` makes a parameter unknown and :meth:`ParamServer.limit`
clamps what a PARAM_SET may store.
"""

from __future__ import annotations

import logging
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from mavlink_bridge.autopilot_params import MAV_AUTOPILOT, NavParams, ParamType, default_params

log = logging.getLogger(__name__)

M = mavlink2
#: Parameters the simulated PX4 vehicle models besides the navigator's (name, default, unit).
SIM_PX4_EXTRAS = (("MIS_TAKEOFF_ALT", 2.5), ("MPC_TKO_SPEED", 1.5), ("MPC_LAND_SPEED", 0.7))


@dataclass
class _Entry:
    value: float
    type: ParamType
    low: float = -math.inf
    high: float = math.inf


def _decode(raw: float, ptype: ParamType, bytewise: bool) -> float:
    """The value a PARAM_SET's float field carries."""
    if ptype.is_integer and bytewise:
        return float(struct.unpack("<i", struct.pack("<f", raw))[0])
    return float(raw)


def _encode(value: float, ptype: ParamType, bytewise: bool) -> float:
    """The float field of a PARAM_VALUE for ``value``."""
    if ptype.is_integer and bytewise:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


class ParamServer:
    """One vehicle's parameter store and its side of the parameter protocol.

    Args:
        mav: the vehicle's pymavlink ``MAVLink`` object (replies are sent through it).
        sysid: the vehicle's system id (for log lines).
        for_me: whether a message is addressed to this vehicle.
        firmware: "px4" or "ardupilot": the defaults and the value encoding.
    """

    def __init__(
        self,
        mav: mavlink2.MAVLink,
        sysid: int,
        for_me: Callable[[object], bool],
        firmware: str = "px4",
    ) -> None:
        self.mav, self.sysid, self._for_me = mav, sysid, for_me
        self.firmware = getattr(firmware, "value", firmware)
        self.defaults: NavParams = default_params(self.firmware)
        self.store: dict[str, _Entry] = {
            p.name: _Entry(p.value, p.type) for p in self.defaults.params()
        }
        if self.firmware == "px4":
            self.store.update({n: _Entry(v, ParamType.REAL32) for n, v in SIM_PX4_EXTRAS})
        self.sets = 0
        """PARAM_SET messages stored."""

    @property
    def mav_autopilot(self) -> int:
        """MAV_AUTOPILOT of the firmware (for the heartbeat)."""
        return MAV_AUTOPILOT[self.firmware]

    @property
    def bytewise(self) -> bool:
        """Whether integers travel bytewise (PX4) rather than by C cast (ArduPilot)."""
        return self.firmware == "px4"

    def value(self, name: str) -> float:
        """The stored value of ``name`` (KeyError if unknown)."""
        return self.store[name].value

    def values(self) -> dict[str, float]:
        """Every stored parameter: name → value (firmware units)."""
        return {name: e.value for name, e in self.store.items()}

    def remove(self, name: str) -> None:
        """Make ``name`` unknown: requests and sets of it go unanswered."""
        self.store.pop(name, None)

    def limit(self, name: str, low: float = -math.inf, high: float = math.inf) -> None:
        """Clamp what a PARAM_SET of ``name`` stores to [low, high]."""
        self.store[name].low, self.store[name].high = low, high

    def acceptance_radius_m(self, param2_m: float) -> float:
        """A NAV_WAYPOINT's acceptance radius with the *stored* parameters (PX4: param2, else
        NAV_ACC_RAD; ArduPilot: WPNAV_RADIUS)."""
        if self.firmware == "px4":
            return float(param2_m) if param2_m > 0 else self.value("NAV_ACC_RAD")
        return self.value("WPNAV_RADIUS") / 100.0

    def handle(self, m: Any, now_s: float) -> bool:
        """Answer ``m`` if it is a parameter-protocol message; whether it was one."""
        handler = getattr(self, "_on_" + m.get_type().lower(), None)
        if handler is None:
            return False
        if self._for_me(m):
            handler(m)
        return True

    def _send(self, name: str) -> None:
        names = list(self.store)
        e = self.store[name]
        self.mav.param_value_send(
            name.encode("ascii"),
            _encode(e.value, e.type, self.bytewise),
            e.type.mav_type,
            len(names),
            names.index(name),
        )

    def _on_param_request_list(self, m: Any) -> None:
        for name in list(self.store):
            self._send(name)

    def _on_param_request_read(self, m: Any) -> None:
        names = list(self.store)
        if m.param_index >= 0:
            if m.param_index < len(names):
                self._send(names[m.param_index])
            return
        name = _param_id(m.param_id)
        if name in self.store:
            self._send(name)
        else:
            log.info("vehicle %d: no parameter %s (request unanswered)", self.sysid, name)

    def _on_param_set(self, m: Any) -> None:
        name = _param_id(m.param_id)
        entry = self.store.get(name)
        if entry is None:
            log.info("vehicle %d: PARAM_SET of unknown %s ignored", self.sysid, name)
            return
        if m.param_type != entry.type.mav_type:
            log.info(
                "vehicle %d: PARAM_SET %s with type %d ignored", self.sysid, name, m.param_type
            )
            return
        value = _decode(m.param_value, entry.type, self.bytewise)
        if not math.isfinite(value):
            return
        entry.value = min(max(value, entry.low), entry.high)
        if entry.type.is_integer:
            entry.value = float(int(entry.value))
        self.sets += 1
        self._send(name)


def _param_id(raw: Any) -> str:
    """A PARAM_* ``param_id`` as text (pymavlink gives str or bytes, NUL-padded)."""
    text = raw.decode("ascii", "replace") if isinstance(raw, bytes | bytearray) else str(raw)
    return text.split("\x00", 1)[0]
