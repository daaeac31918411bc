"""Exported mission files against the readers users load them with.

Every shipped mission (``missions/*.yaml``, planned once per session by ``mission_plans``) is
exported for PX4 (hold at the goal) and ArduPilot (hold, and land), then:

* every ``.plan`` meets QGroundControl's load rules (fileType, versions, 7 params, the
  altitude keys, fence version 2 with version-1 polygons/circles, rally version 2) and has
  integer ``cruiseSpeed``/``hoverSpeed`` (Mission Planner's reader declares them ``int``);
* every ``.plan`` is imported by MAVSDK's ``MissionRaw.import_qgroundcontrol_mission`` into
  exactly the mission items (and geofence items) that ``upload`` sends, item by item; a
  pymavlink heartbeat (PX4 or ArduPilot autopilot) stands in for the vehicle MAVSDK needs;
* every ``.waypoints`` has lat/lon with 7 decimals that read back exactly, no ``nan`` token
  (Mission Planner accepts only ``NaN``), and ArduPilot files no NaN at all;
* ArduPilot hold times are whole seconds (AP_Mission keeps param1 of NAV_WAYPOINT as 16-bit
  seconds), rounded up, and the mission-mode replay is handed the same holds;
* ``upload`` never goes through MAVSDK's WPL importer, which turns row 0 (home) into an item.

The export's validation gate is stubbed here (it has its own tests): these tests are about the
files. Real UDP on 127.0.0.1 only (ports from ``test_upload.free_ports``).
"""

from __future__ import annotations

import ast
import json
import math
import re
import threading
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as m2
from test_upload import free_ports

from dcaswarm.delivery import route_from_mission
from mavlink_bridge import ardupilot_items, export
from mavlink_bridge.errors import MissionBuildError
from mavlink_bridge.export import export_missions
from mavlink_bridge.fence import fence_items
from mavlink_bridge.frames import GeoPoint
from mavlink_bridge.mission_compare import first_mismatch
from mavlink_bridge.missions import Autopilot, EndAction, Mission, MissionItem, build_mission
from mavlink_bridge.qgc_plan import plan_document
from mavlink_bridge.waypoints import file_items, read_waypoints, waypoints_text
from planner.trajectory import DEFAULT_RATE_HZ, SetpointStream, SwarmTrajectory

ROOT = Path(__file__).resolve().parents[1]
HOME = GeoPoint(47.397742, 8.545594, 488.0)
#: (autopilot, end) of each export of every shipped mission.
CASES = [
    (Autopilot.PX4, EndAction.HOLD),
    (Autopilot.ARDUPILOT, EndAction.HOLD),
    (Autopilot.ARDUPILOT, EndAction.LAND),
]
#: MISSION_ITEM_INT frame → the frame written in .plan and .waypoints files.
FILE_FRAME = {6: 3, 5: 0}
_LATLON = re.compile(r"^-?\d+\.\d{7}$")


# -- the exports ----------------------------------------------------------------------------------
def _stub_gate(out: Any, streams: Any, plan: Any = None) -> Any:
    """Stands in for ``require_validated``: the hashes the manifest records (all zero here)."""
    return SimpleNamespace(file_sha256="0" * 64, stream_sha256="0" * 64, plan_sha256="0" * 64)


@pytest.fixture(scope="module")
def exports(mission_plans, tmp_path_factory) -> dict[tuple[str, Autopilot, EndAction], Any]:
    """``{(mission, autopilot, end): (OUT, ExportResult)}`` for every shipped mission."""
    out: dict[tuple[str, Autopilot, EndAction], Any] = {}
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(export, "require_validated", _stub_gate)
        for stem, (plan, _) in sorted(mission_plans.items()):
            streams = SwarmTrajectory.from_plan(plan).sample(DEFAULT_RATE_HZ)
            for autopilot, end in CASES:
                folder = tmp_path_factory.mktemp(f"{stem}_{autopilot.value}_{end.value}")
                res = export_missions(
                    folder, plan, streams, formats={"plan", "waypoints"}, autopilot=autopilot,
                    end=end,
                )  # fmt: skip
                out[(stem, autopilot, end)] = (folder, res)
    return out


def _files(exports, suffix: str):
    """(key, mission, path) of every exported file with ``suffix``."""
    for key, (folder, res) in sorted(exports.items(), key=lambda kv: str(kv[0])):
        for vid, mission in res.missions.items():
            yield key, mission, folder / "missions" / f"{vid}{suffix}"


def test_every_shipped_mission_is_exported(exports, mission_plans):
    assert {k[0] for k in exports} == {p.stem for p in (ROOT / "missions").glob("*.yaml")}
    for _, _mission, path in _files(exports, ".plan"):
        assert path.exists() and path.with_suffix(".waypoints").exists(), path


# -- QGC's load rules -----------------------------------------------------------------------------
def assert_qgc_loadable(doc: dict[str, Any]) -> None:
    """QGC's rules for loading a .plan (PlanMasterController / MissionController::
    _loadJsonMissionFileV2 / MissionItem::load / SimpleMissionItem::load / GeoFenceController /
    RallyPointController), plus integer speeds for Mission Planner."""
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    assert isinstance(doc["groundStation"], str)
    m = doc["mission"]
    assert m["version"] == 2 and m["firmwareType"] in (3, 12) and m["vehicleType"] == 2
    assert m["globalPlanAltitudeMode"] == 1
    for key in ("cruiseSpeed", "hoverSpeed"):
        assert type(m[key]) is int and m[key] >= 1, (key, m[key])
    home = m["plannedHomePosition"]
    assert len(home) == 3 and all(isinstance(v, float) for v in home)
    assert m["items"], "a plan needs at least one mission item"
    for i, it in enumerate(m["items"]):
        assert it["type"] == "SimpleItem" and it["doJumpId"] == i + 1
        assert isinstance(it["autoContinue"], bool)
        assert type(it["command"]) is int and type(it["frame"]) is int
        assert len(it["params"]) == 7, "QGC reads exactly 7 params"
        assert all(p is None or isinstance(p, float) for p in it["params"][:4])
        assert all(isinstance(p, float) for p in it["params"][4:])
        if it["frame"] in (0, 3):  # an altitude: the three keys SimpleMissionItem::load wants
            assert it["AMSLAltAboveTerrain"] is None
            assert it["Altitude"] == it["params"][6]
            assert it["AltitudeMode"] == (1 if it["frame"] == 3 else 2)
        else:
            assert it["frame"] == 2 and "Altitude" not in it and "AltitudeMode" not in it
    fence = doc["geoFence"]
    assert fence["version"] == 2 and fence["polygons"][0]["inclusion"] is True
    for poly in fence["polygons"]:
        assert poly["version"] == 1 and isinstance(poly["inclusion"], bool)
        assert len(poly["polygon"]) >= 3
        assert all(len(v) == 2 and all(isinstance(c, float) for c in v) for v in poly["polygon"])
    for circle in fence["circles"]:
        assert circle["version"] == 1 and isinstance(circle["inclusion"], bool)
        assert len(circle["circle"]["center"]) == 2 and circle["circle"]["radius"] > 0
    assert doc["rallyPoints"] == {"points": [], "version": 2}


def test_every_plan_meets_qgc_load_rules(exports, mission_plans):
    n = 0
    for (stem, autopilot, _), mission, path in _files(exports, ".plan"):
        doc = json.loads(path.read_text(encoding="utf-8"))
        assert_qgc_loadable(doc)
        assert doc["mission"]["firmwareType"] == autopilot.mav_autopilot
        top = max((it.param2 for it in mission.speed_changes), default=0.0)
        expected = max(1, math.ceil(top - 1e-3))  # the plan's top speed, rounded up
        assert doc["mission"]["cruiseSpeed"] == doc["mission"]["hoverSpeed"] == expected
        limit = float(np.max(mission_plans[stem][0].scenario.max_speed_m_s))
        assert expected <= max(1, math.ceil(limit))  # not QGC's 15 m/s fixed-wing default
        if autopilot is Autopilot.ARDUPILOT:  # no null: Mission Planner's params are double
            assert all(p is not None for it in doc["mission"]["items"] for p in it["params"])
        n += 1
    assert n > 0


def test_plan_speeds_are_integers_every_reader_accepts():
    m = _hold_mission(Autopilot.PX4, 2.3)  # top commanded speed 1 m/s
    doc = plan_document(m, [-40, -40, 0], [40, 40, 30])
    assert (doc["mission"]["cruiseSpeed"], doc["mission"]["hoverSpeed"]) == (1, 1)
    doc = plan_document(m, [-40, -40, 0], [40, 40, 30], cruise_speed_m_s=3.2, hover_speed_m_s=0.2)
    assert (doc["mission"]["cruiseSpeed"], doc["mission"]["hoverSpeed"]) == (4, 1)
    text = json.dumps(doc)
    assert '"cruiseSpeed": 4,' in text and '"hoverSpeed": 1,' in text  # JSON integers


# -- MAVSDK's QGC importer ------------------------------------------------------------------------
class Heartbeat:
    """A pymavlink autopilot that only sends HEARTBEATs: enough for MAVSDK to find a system."""

    def __init__(self, port: int, system_id: int, autopilot: Autopilot) -> None:
        self.conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{port}", source_system=system_id, source_component=1
        )
        self.conn.mav = m2.MAVLink(self.conn, srcSystem=system_id, srcComponent=1)
        self.autopilot = autopilot.mav_autopilot
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            self.conn.mav.heartbeat_send(
                m2.MAV_TYPE_QUADROTOR, self.autopilot, 0, 0, m2.MAV_STATE_STANDBY
            )
            self.stop.wait(0.2)

    def close(self) -> None:
        self.stop.set()
        self.thread.join(2.0)
        self.conn.close()


def _with_mavsdk_system(autopilot: Autopilot, system_id: int, use: Any) -> Any:
    """``use(MissionRaw)`` of the system MAVSDK finds behind a :class:`Heartbeat` of
    ``autopilot`` (MAVSDK's importers branch on its autopilot type)."""
    from mavsdk import Autopilot as MavsdkAutopilot
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionRaw

    (port,) = free_ports(1)
    peer = Heartbeat(port, system_id, autopilot)
    gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        gcs.add_any_connection_with_handle(f"udpin://127.0.0.1:{port}")
        found: list = []
        done = threading.Event()
        gcs.first_autopilot_async(10.0, lambda s, *_: (found.append(s), done.set()))
        assert done.wait(12.0) and found[0] is not None, "MAVSDK found no system"
        kind = {Autopilot.PX4: MavsdkAutopilot.PX4, Autopilot.ARDUPILOT: MavsdkAutopilot.ARDUPILOT}
        assert MavsdkAutopilot(found[0].autopilot_type()) == kind[autopilot]
        return use(MissionRaw(found[0]))
    finally:
        gcs.destroy()
        peer.close()


def _mavsdk_import(autopilot: Autopilot, texts: list[str]) -> list[Any]:
    """MAVSDK's ``import_qgroundcontrol_mission_from_string`` of each text (MAVSDK adds the
    home item for ArduPilot only)."""
    system_id = 61 if autopilot is Autopilot.PX4 else 62
    return _with_mavsdk_system(
        autopilot,
        system_id,
        lambda raw: [raw.import_qgroundcontrol_mission_from_string(t) for t in texts],
    )


def _as_in_file(items: tuple[MissionItem, ...]) -> list[MissionItem]:
    """The mission items with the frames the files carry (6 → 3, 5 → 0)."""
    return [
        MissionItem(
            it.seq,
            FILE_FRAME.get(it.frame, it.frame),
            it.command,
            it.current,
            it.autocontinue,
            *it.params,
            it.x,
            it.y,
            it.z,
        )  # fmt: skip
        for it in items
    ]


@pytest.mark.parametrize("autopilot", [Autopilot.PX4, Autopilot.ARDUPILOT])
def test_mavsdk_imports_every_plan_item_by_item(exports, autopilot):
    cases = [
        (key, mission, path)
        for key, mission, path in _files(exports, ".plan")
        if key[1] is autopilot
    ]
    imported = _mavsdk_import(autopilot, [p.read_text(encoding="utf-8") for _, _, p in cases])
    for (key, mission, path), got in zip(cases, imported, strict=True):
        doc = json.loads(path.read_text(encoding="utf-8"))
        items = got.mission_items
        file_items_ = doc["mission"]["items"]
        if autopilot is Autopilot.ARDUPILOT:
            # MAVSDK inserts plannedHomePosition as seq 0 (frame GLOBAL_INT), as ArduPilot wants
            home, ours = items[0], mission.items[0]
            assert (home.seq, home.command, home.frame) == (0, 16, 5)
            assert (home.x, home.y) == (ours.x, ours.y)
            assert np.float32(home.z) == np.float32(ours.z)
            items, expected = items[1:], _as_in_file(mission.items[1:])
            expected = [_reseq(it, it.seq - 1) for it in expected]
        else:
            expected = _as_in_file(mission.items)
        assert len(items) == len(file_items_) == len(expected), path
        mismatch = first_mismatch(expected, [_reseq(it, k) for k, it in enumerate(items)])
        assert mismatch is None, f"{path}: {mismatch}"
        for it, js in zip(items, file_items_, strict=True):  # and against the file itself
            assert (it.command, it.frame) == (js["command"], js["frame"])
            assert (it.x, it.y) == (round(js["params"][4] * 1e7), round(js["params"][5] * 1e7))
        fence = exports[key][1].fence
        assert first_mismatch(fence_items(fence), got.geofence_items) is None, path
        assert list(got.rally_items) == []


def _reseq(it: Any, seq: int) -> MissionItem:
    return MissionItem(
        seq, it.frame, it.command, it.current, it.autocontinue, it.param1, it.param2, it.param3,
        it.param4, it.x, it.y, it.z,
    )  # fmt: skip


# -- .waypoints -----------------------------------------------------------------------------------
def test_every_waypoints_file_keeps_7_decimals_and_spells_nan_for_mission_planner(exports):
    n = 0
    for (_, autopilot, _), mission, path in _files(exports, ".waypoints"):
        text = path.read_text(encoding="utf-8")
        assert text == waypoints_text(mission)
        lines = text.split("\n")
        assert lines[0] == "QGC WPL 110" and lines[-1] == "" and "\r" not in text
        rows = file_items(mission)
        assert len(lines) - 2 == len(rows)
        for line in lines[1:-1]:
            fields = line.split("\t")
            assert len(fields) == 12, line  # MAVSDK's parser wants exactly 12
            assert _LATLON.match(fields[8]) and _LATLON.match(fields[9]), line
            assert not any(
                f.lower() in ("nan", "-nan", "inf", "-inf") and f != "NaN" for f in fields
            )
            if autopilot is Autopilot.ARDUPILOT:
                assert "NaN" not in fields, line  # ArduPilot stores no param4: 0 is written
        loaded = read_waypoints(path)
        assert len(loaded) == len(rows)
        for it, w in zip(rows, loaded, strict=True):
            assert (round(w.x * 1e7), round(w.y * 1e7)) == (it.x, it.y)  # every decimal back
            assert (w.seq, w.frame, w.command) == (
                it.seq,
                FILE_FRAME.get(it.frame, it.frame),
                it.command,
            )
            for a, b in zip(
                (w.param1, w.param2, w.param3, w.param4, w.z), (*it.params, it.z), strict=True
            ):
                assert (math.isnan(a) and math.isnan(b)) or np.float32(a) == np.float32(b)
        n += 1
    assert n > 0


def test_mavsdk_wpl_importer_takes_home_as_an_item_so_upload_never_uses_it():
    """MAVSDK's ``import_mission_planner_mission`` returns row 0 (home) as mission item 0: fed
    our PX4 file, it would send the vehicle to its home first. ``upload`` must not use it."""
    m = _hold_mission(Autopilot.PX4, 2.3)
    text = waypoints_text(m)
    got = _with_mavsdk_system(
        Autopilot.PX4, 63, lambda raw: raw.import_mission_planner_mission_from_string(text)
    )
    items = got.mission_items
    assert len(items) == len(m.items) + 1  # the home row became an item
    assert (items[0].command, items[0].frame) == (16, 0) and items[1].command == 22
    # The guard: no code of the project calls the WPL importer (upload rebuilds the items).
    calls = []
    for folder in ("mavlink_bridge", "dcaswarm", "sim"):
        for src in sorted((ROOT / folder).rglob("*.py")):
            for node in ast.walk(ast.parse(src.read_text(encoding="utf-8"))):
                if isinstance(node, ast.Attribute) and node.attr.startswith(
                    "import_mission_planner_mission"
                ):
                    calls.append(f"{src.relative_to(ROOT)}:{node.lineno}")
    assert calls == [], f"MAVSDK's WPL importer used at {calls}"


# -- ArduPilot hold times -------------------------------------------------------------------------
def _hold_mission(autopilot: Autopilot, hold_s: float, end: EndAction = EndAction.HOLD) -> Mission:
    """Stand still ``hold_s`` at the start, then fly 4 m east at 1 m/s."""
    t = np.round(np.arange(0.0, hold_s + 4.0 + 1e-9, 0.05), 10)
    x = np.clip(t - hold_s, 0.0, None)
    p = np.column_stack([x, np.zeros_like(t), np.full_like(t, 5.0)])
    s = SetpointStream("h", 20.0, t, p, np.zeros_like(p), np.zeros_like(p))
    return build_mission(s, HOME, autopilot=autopilot, end=end)


def test_hold_seconds_rule():
    assert ardupilot_items.hold_s("a", 9.05) == 10.0  # at least as long as planned
    assert ardupilot_items.hold_s("a", 9.0 + 1e-9) == 9.0  # float noise is not a second
    assert ardupilot_items.hold_s("a", 0.3) == 1.0 and ardupilot_items.hold_s("a", 0.0) == 0.0
    assert ardupilot_items.hold_s("a", 65535.0) == 65535.0
    with pytest.raises(MissionBuildError, match="16-bit"):
        ardupilot_items.hold_s("a", 65535.5)


def test_fractional_hold_is_rounded_up_for_ardupilot_and_replayed_as_written(tmp_path):
    px4 = _hold_mission(Autopilot.PX4, 2.3)
    ap = _hold_mission(Autopilot.ARDUPILOT, 2.3)
    (hold_px4,) = [it for it in px4.items if it.command == 16 and it.param1 > 0]
    (hold_ap,) = [it for it in ap.items if it.command == 16 and it.param1 > 0]
    assert hold_px4.param1 == pytest.approx(2.3, abs=1e-9)  # PX4 keeps a float
    assert hold_ap.param1 == 3.0 and hold_ap.param4 == 0.0
    # the files say 3 ...
    doc = plan_document(ap, [-40, -40, 0], [40, 40, 30])
    assert [it["params"][0] for it in doc["mission"]["items"] if it["command"] == 16][0] == 3.0
    rows = [r.split("\t") for r in waypoints_text(ap).split("\n")[1:-1]]
    assert [r[4] for r in rows if r[3] == "16"][1] == "3"
    # ... and the mission-mode replay is handed the same 3 s the vehicle will wait
    assert route_from_mission(ap).hold_s.tolist().count(3.0) == 1
    assert route_from_mission(px4).hold_s.max() == pytest.approx(2.3)


def test_ardupilot_files_hold_whole_seconds(exports):
    n = 0
    for (_, autopilot, _), _mission, path in _files(exports, ".plan"):
        if autopilot is not Autopilot.ARDUPILOT:
            continue
        doc = json.loads(path.read_text(encoding="utf-8"))
        holds = [it["params"][0] for it in doc["mission"]["items"] if it["command"] == 16]
        assert all(float(h).is_integer() for h in holds), (path, holds)
        for line in path.with_suffix(".waypoints").read_text(encoding="utf-8").split("\n")[1:-1]:
            f = line.split("\t")
            if f[3] == "16":
                assert float(f[4]).is_integer(), line
        n += 1
    assert n > 0
