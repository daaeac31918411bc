"""A simulated vehicle's geofence: breach detection and reporting, as an autopilot does it.

The fence is the vehicle's stored fence list (mission type 1, uploaded with the mission
protocol by :mod:`sim.mission_server`), read as zones by
:func:`mavlink_bridge.fence.zones_from_items` and placed in the world ENU frame around the
vehicle's home (its local origin). Like PX4's and ArduPilot's polygon and circle fences it is
horizontal only: the vehicle is in breach when it is inside an exclusion polygon or circle, or
outside every inclusion zone (when there is one). It is checked every tick, armed or not (an
autopilot reports a fence violation before arming too).

On entering a breach: ``breach_count`` + 1, ``FENCE_STATUS`` (breach_status 1, breach_type
``FENCE_BREACH_BOUNDARY``, breach_time in ms of simulated time, breach_mitigation
``FENCE_MITIGATE_NONE``: the simulator only reports) and a ``STATUSTEXT`` (CRITICAL) naming the
zone; while in breach FENCE_STATUS is repeated every :data:`STATUS_PERIOD_S`; on leaving it one
FENCE_STATUS with breach_status 0. The latest state is :attr:`FenceMonitor.status`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pymap3d
from pymavlink.dialects.v20 import common as mavlink2

from mavlink_bridge.fence import FenceZone, zones_from_items
from mavlink_bridge.missions import MissionItem

log = logging.getLogger(__name__)

M = mavlink2
#: FENCE_STATUS repeat period while in breach [s].
STATUS_PERIOD_S = 1.0


@dataclass(frozen=True)
class FenceBreach:
    """A vehicle's fence state, as its last FENCE_STATUS reported it."""

    breached: bool
    """Whether the vehicle is in breach now."""
    breach_type: int
    """FENCE_BREACH of the current or last breach (``FENCE_BREACH_NONE`` if never)."""
    breach_count: int
    """Breaches since boot (each entry into breach counts once)."""
    zone: str
    """The zone of the current or last breach, e.g. ``exclusion circle 2`` ("" if never)."""
    t_s: float | None
    """When the current or last breach began [s, simulated time] (None if never)."""


NO_BREACH = FenceBreach(False, int(M.FENCE_BREACH_NONE), 0, "", None)


@dataclass(frozen=True)
class _Zone:
    """One fence zone in the world ENU frame (horizontal)."""

    inclusion: bool
    polygon_m: np.ndarray | None
    center_m: np.ndarray | None
    radius_m: float
    name: str

    def contains(self, xy: np.ndarray) -> bool:
        if self.center_m is not None:
            return bool(np.linalg.norm(xy - self.center_m) < self.radius_m)
        assert self.polygon_m is not None
        return _in_polygon(xy, self.polygon_m)


def _in_polygon(xy: np.ndarray, poly: np.ndarray) -> bool:
    """Even-odd rule (any simple polygon, either winding)."""
    x, y = float(xy[0]), float(xy[1])
    inside = False
    for (x0, y0), (x1, y1) in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        if (y0 > y) != (y1 > y) and x < x0 + (y - y0) * (x1 - x0) / (y1 - y0):
            inside = not inside
    return inside


class FenceMonitor:
    """One vehicle's fence check and its FENCE_STATUS / STATUSTEXT reports.

    Args:
        mav: the vehicle's pymavlink ``MAVLink`` object (reports are sent through it).
        sysid: the vehicle's system id (log lines).
        home: the geodetic position (lat°, lon°, alt m) of the vehicle's local origin.
        origin_enu: that origin in the world ENU frame [m].
    """

    def __init__(
        self,
        mav: mavlink2.MAVLink,
        sysid: int,
        home: tuple[float, float, float],
        origin_enu: np.ndarray,
    ) -> None:
        self.mav, self.sysid, self.home = mav, sysid, home
        self.origin = np.asarray(origin_enu, dtype=float)[:2]
        self.status = NO_BREACH
        self._items: Sequence[MissionItem] | None = None
        self._zones: list[_Zone] = []
        self._next_status_s = 0.0

    def _world(self, lat_lon: tuple[float, float]) -> np.ndarray:
        lat0, lon0, alt0 = self.home
        e, n, _ = pymap3d.geodetic2enu(lat_lon[0], lat_lon[1], alt0, lat0, lon0, alt0)
        return self.origin + np.array([float(e), float(n)])

    def _load(self, items: Sequence[MissionItem]) -> None:
        self._items = items
        try:
            zones: list[FenceZone] = zones_from_items(items)
        except ValueError as err:
            log.warning("vehicle %d: fence ignored: %s", self.sysid, err)
            zones = []
        self._zones = []
        for i, z in enumerate(zones):
            kind = "circle" if z.is_circle else "polygon"
            name = f"{'inclusion' if z.inclusion else 'exclusion'} {kind} {i}"
            if z.center_deg is not None:
                zone = _Zone(z.inclusion, None, self._world(z.center_deg), z.radius_m, name)
            else:
                poly = np.array([self._world(v) for v in z.polygon_deg])
                zone = _Zone(z.inclusion, poly, None, 0.0, name)
            self._zones.append(zone)
        log.info("vehicle %d: fence of %d zones loaded", self.sysid, len(self._zones))

    def _violated(self, xy: np.ndarray) -> str | None:
        """The zone ``xy`` violates, or None."""
        for z in self._zones:
            if not z.inclusion and z.contains(xy):
                return z.name
        inclusions = [z for z in self._zones if z.inclusion]
        if inclusions and not any(z.contains(xy) for z in inclusions):
            return f"outside {inclusions[0].name}"
        return None

    def update(self, items: Sequence[MissionItem], now_s: float, pos_enu: np.ndarray) -> None:
        """Check the position against the stored fence ``items`` and report changes."""
        if items is not self._items:  # the mission server stores a new list per upload
            self._load(items)
        zone = self._violated(np.asarray(pos_enu, dtype=float)[:2]) if self._zones else None
        old = self.status
        if zone is not None and not old.breached:
            self.status = FenceBreach(
                True, int(M.FENCE_BREACH_BOUNDARY), old.breach_count + 1, zone, now_s
            )
            log.warning("vehicle %d: geofence breach (%s)", self.sysid, zone)
            text = f"Geofence breach: {zone}"[:50].encode("ascii", "replace")
            self.mav.statustext_send(M.MAV_SEVERITY_CRITICAL, text)
        elif zone is None and old.breached:
            self.status = FenceBreach(False, old.breach_type, old.breach_count, old.zone, old.t_s)
        else:
            if not (old.breached and now_s >= self._next_status_s):
                return
        self._send_status(now_s)

    def _send_status(self, now_s: float) -> None:
        s = self.status
        t_ms = 0 if s.t_s is None else int(s.t_s * 1000) & 0xFFFFFFFF
        self.mav.fence_status_send(
            int(s.breached), s.breach_count, s.breach_type, t_ms, int(M.FENCE_MITIGATE_NONE)
        )
        self._next_status_s = now_s + STATUS_PERIOD_S
