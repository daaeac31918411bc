"""QGC WPL 110 ``.waypoints`` files: written here, read back with pymavlink's ``mavwp``.

A file is the line ``QGC WPL 110`` and one tab-separated row per item: ``seq current frame
command param1 param2 param3 param4 lat lon alt autocontinue``, ``\\n`` line ends. It is written
here rather than with ``mavwp.MAVWPLoader.save`` (pymavlink 2.4.50), which writes every number
with ``%f``: 6 decimals of a degree (up to 5.6 cm of latitude, more than half the smallest
acceptance radius) and NaN as ``nan``. Here:

* latitude/longitude are the items' 1e-7 deg integers with 7 decimals, exactly: a reader's
  ``round(lat * 1e7)`` gives the item's ``x`` back;
* params and altitude are the float32 values MISSION_ITEM_INT carries, in the shortest
  positional (never exponent) form that reads back to the same float32;
* NaN is spelled ``NaN``: Mission Planner parses rows with .NET ``double.Parse`` (invariant
  culture, whose NaN symbol is ``NaN``) and rejects a row with ``nan`` ("Line invalid");
  pymavlink (``float``) and MAVSDK (``strtod``) accept ``NaN`` too. ArduPilot missions have no
  NaN at all (:mod:`mavlink_bridge.ardupilot_items`).
* frames are the non-``_INT`` ones of a float MISSION_ITEM (6 → 3, 5 → 0), as QGC and Mission
  Planner write them.

Row 0 of a WPL 110 file is the home position (QGC ``MissionController::_loadTextMissionFile``:
"ArduPilot file, planned home position is already in position 0"; mavlink.io file_formats). So
for ArduPilot the mission's own seq-0 home item is row 0, and for PX4 a home row (frame GLOBAL,
NAV_WAYPOINT, AMSL altitude) is put in front and the PX4 items follow from row 1.

Not for MAVSDK's ``MissionRaw.import_mission_planner_mission``: it makes every row a mission item,
row 0 (home) included, and for ArduPilot adds a second home copied from that row. ``dcaswarm
upload`` never reads these files: it rebuilds the items from the validated plan.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from pymavlink import mavutil, mavwp

from mavlink_bridge.missions import Autopilot, Mission, MissionItem
from planner.plan import write_text_atomic

HEADER = "QGC WPL 110"
#: How NaN is written (Mission Planner's invariant-culture ``double.Parse`` needs this case).
NAN_TOKEN = "NaN"
#: Decimals of latitude/longitude: the items' 1e-7 deg resolution, exactly.
LATLON_DECIMALS = 7
#: MISSION_ITEM_INT frame → the frame of a float MISSION_ITEM written in the file.
_FILE_FRAME = {
    int(mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT): int(
        mavutil.mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT
    ),
    int(mavutil.mavlink.MAV_FRAME_GLOBAL_INT): int(mavutil.mavlink.MAV_FRAME_GLOBAL),
}


def _home_item(mission: Mission) -> MissionItem:
    vh = mission.vehicle_home
    return MissionItem(
        seq=0,
        frame=int(mavutil.mavlink.MAV_FRAME_GLOBAL),
        command=int(mavutil.mavlink.MAV_CMD_NAV_WAYPOINT),
        current=1,
        autocontinue=1,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=0.0,
        x=round(vh.lat_deg * 1e7),
        y=round(vh.lon_deg * 1e7),
        z=vh.alt_m,
    )


def file_items(mission: Mission) -> list[MissionItem]:
    """The rows of the ``.waypoints`` file: home first, then the mission (seq renumbered)."""
    items = list(mission.items)
    if mission.autopilot is not Autopilot.ARDUPILOT:
        items = [_home_item(mission), *items]
    return [
        MissionItem(
            i, it.frame, it.command, int(i == 0), it.autocontinue, *it.params, it.x, it.y, it.z
        )
        for i, it in enumerate(items)
    ]


def format_number(value: float) -> str:
    """A param or altitude as written: the float32 MAVLink carries, shortest positional form
    that reads back to it (``0.25``, ``9``, ``488.25``); NaN as :data:`NAN_TOKEN`.

    Raises:
        ValueError: an infinity (no reader accepts one, and no autopilot would).
    """
    v = float(value)
    if math.isnan(v):
        return NAN_TOKEN
    if math.isinf(v):
        raise ValueError(f"{v!r} cannot be written to a .waypoints file")
    return np.format_float_positional(np.float32(v), trim="-", unique=True)


def format_degrees(e7: int) -> str:
    """A latitude/longitude given in 1e-7 deg, with :data:`LATLON_DECIMALS` decimals, exact."""
    sign = "-" if e7 < 0 else ""
    whole, frac = divmod(abs(int(e7)), 10**LATLON_DECIMALS)
    return f"{sign}{whole}.{frac:0{LATLON_DECIMALS}d}"


def row_text(item: MissionItem) -> str:
    """One file row (no line end)."""
    fields = [
        str(item.seq),
        str(item.current),
        str(_FILE_FRAME.get(item.frame, item.frame)),
        str(item.command),
        *(format_number(p) for p in item.params),
        format_degrees(item.x),
        format_degrees(item.y),
        format_number(item.z),
        str(item.autocontinue),
    ]
    return "\t".join(fields)


def waypoints_text(mission: Mission) -> str:
    """The whole ``.waypoints`` file of ``mission``."""
    return "\n".join([HEADER, *(row_text(it) for it in file_items(mission))]) + "\n"


def write_waypoints(path: str | Path, mission: Mission) -> Path:
    """Write the mission as QGC WPL 110 (see the module docstring), atomically."""
    path = Path(path)
    write_text_atomic(path, waypoints_text(mission))
    return path


def read_waypoints(path: str | Path) -> list[object]:
    """The MISSION_ITEM messages of a ``.waypoints`` file (``MAVWPLoader.load``; latitude and
    longitude as Python floats, so all 7 decimals are kept)."""
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    return [loader.item(i) for i in range(loader.count())]
