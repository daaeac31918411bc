"""QGC WPL 110 ``.waypoints`` files, written and read by pymavlink's ``mavwp.MAVWPLoader``.

Facts this relies on (checked in pymavlink 2.4.50 ``mavwp.py``):

* ``MAVWPLoader.save`` writes ``w.x``/``w.y`` verbatim with ``%f``: it expects MISSION_ITEM
  messages (float latitude/longitude in degrees). A MISSION_ITEM_INT (lat·1e7 integers) would be
  written as e.g. ``473977420.000000`` — wrong for the format — so each item is converted to a
  ``MAVLink_mission_item_message`` in degrees here.
* ``%f`` keeps 6 decimals: latitude/longitude are rounded to 1e-6 deg (≤ 5.6 cm of latitude),
  params and altitude to 1e-6. ``nan`` is written as ``nan`` and read back as NaN.
* ``MAVWPLoader.load`` (``_read_waypoints_v110``) returns MISSION_ITEM messages.

Row 0 of a WPL 110 file is the home position (QGC ``MissionController::_loadTextMissionFile``:
"ArduPilot file, planned home position is already in position 0"; mavlink.io file_formats).
So for ArduPilot the mission's own seq-0 home item is row 0, and for PX4 a home row (frame
GLOBAL, NAV_WAYPOINT, AMSL altitude) is put in front and the PX4 items follow from row 1.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from pymavlink import mavutil, mavwp

from mavlink_bridge.missions import Autopilot, Mission, MissionItem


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


def _message(item: MissionItem) -> object:
    is_do = item.frame == int(mavutil.mavlink.MAV_FRAME_MISSION)
    # WPL stores the non-_INT frame of a float MISSION_ITEM.
    frame = {6: 3, 5: 0}.get(item.frame, item.frame)
    args = [
        0,
        0,
        item.seq,
        frame,
        item.command,
        item.current,
        item.autocontinue,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        0.0 if is_do else item.lat_deg,
        0.0 if is_do else item.lon_deg,
        float(item.z),
    ]
    if mavutil.mavlink20():
        args.append(int(mavutil.mavlink.MAV_MISSION_TYPE_MISSION))
    return mavutil.mavlink.MAVLink_mission_item_message(*args)


def write_waypoints(path: str | Path, mission: Mission) -> Path:
    """Write the mission as QGC WPL 110 with ``MAVWPLoader.save``, atomically."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    loader = mavwp.MAVWPLoader()
    for item in file_items(mission):
        loader.add(_message(item))
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        loader.save(tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_waypoints(path: str | Path) -> list[object]:
    """The MISSION_ITEM messages of a ``.waypoints`` file (``MAVWPLoader.load``)."""
    loader = mavwp.MAVWPLoader()
    loader.load(str(path))
    return [loader.item(i) for i in range(loader.count())]
