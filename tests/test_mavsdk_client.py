"""MAVSDK 4.x as a real third-party ground station against the simulated PX4-like swarm.

One MAVSDK ground-station instance with one ``udpin://127.0.0.1:P`` connection per vehicle
(vehicle ``i`` sends to ``base_port + i``, like PX4 SITL's offboard link) talks to a
:class:`sim.mavlink_swarm.SimSwarm` of two vehicles: discovery (system ids 1 and 2), telemetry
(position, armed, flight mode), ``mission_raw`` upload + download, and a short leg flown with
MAVSDK's own ``offboard`` plugin (arm with ``action``, offboard start, hold on stop).

The installed ``mavsdk`` package (4.x) links MAVSDK C++ directly and exposes blocking and
callback (``*_async``) calls; the callback forms are used here with a bounded wait so that no
step can hang the test run. Ports 19540–19541 (clients) and 19580–19581 (vehicles).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pymap3d
import pytest

from sim.mavlink_swarm import DEFAULT_HOME, SimSwarm

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.action import Action, ActionResult  # noqa: E402
from mavsdk.plugins.mission_raw import MissionItem as RawItem  # noqa: E402
from mavsdk.plugins.mission_raw import MissionRaw, MissionRawResult  # noqa: E402
from mavsdk.plugins.offboard import Offboard, OffboardResult, PositionNedYaw  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode, Telemetry  # noqa: E402

BASE_PORT = 19540
# Starts differ from the local (EKF) origins so that LOCAL_POSITION_NED is not trivially zero.
STARTS_ENU = [[0.0, 0.0, 0.0], [6.0, 1.0, 0.0]]
ORIGINS_ENU = [[-2.0, -3.0, 0.0], [5.0, 3.0, 0.0]]
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
CMD_NAV_WAYPOINT, CMD_NAV_TAKEOFF, CMD_NAV_LAND = 16, 22, 21


def call(start: Callable[..., Any], *args: Any, timeout_s: float = 10.0) -> tuple:
    """Run a MAVSDK ``*_async`` call and wait (bounded) for its callback's arguments.

    MAVSDK calls back with ``(*results, user_data)``; the results are returned as a tuple.
    A late callback after a timeout only sets an event nobody waits for.
    """
    done = threading.Event()
    box: list[tuple] = []

    def callback(*cb_args: Any) -> None:
        box.append(cb_args[:-1])
        done.set()

    start(*args, callback)
    assert done.wait(timeout_s), (
        f"{getattr(start, '__name__', start)}: no callback within {timeout_s} s"
    )
    return box[0]


def wait_until(pred: Callable[[], bool], timeout_s: float, every_s: float = 0.05) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(every_s)
    return pred()


class Latest:
    """The latest value of a MAVSDK telemetry subscription (thread-safe)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.value: Any = None
        self.count = 0

    def __call__(self, value: Any, _user_data: Any = None) -> None:
        with self._lock:
            self.value, self.count = value, self.count + 1

    def get(self) -> Any:
        with self._lock:
            return self.value


class Link:
    """One vehicle as MAVSDK sees it: its System and the plugins used here."""

    def __init__(self, system: Any) -> None:
        self.system = system
        self.sysid = system.get_system_id()
        self.telemetry = Telemetry(system)
        self.action = Action(system)
        self.offboard = Offboard(system)
        self.mission = MissionRaw(system)
        self.position, self.pos_ned = Latest(), Latest()
        self.armed, self.flight_mode = Latest(), Latest()
        self.telemetry.subscribe_position(self.position)
        self.telemetry.subscribe_position_velocity_ned(self.pos_ned)
        self.telemetry.subscribe_armed(self.armed)
        self.telemetry.subscribe_flight_mode(self.flight_mode)


@pytest.fixture(scope="module")
def rig():
    """``(swarm, {sysid: Link})``: two simulated vehicles, one MAVSDK ground station."""
    with SimSwarm(2, base_port=BASE_PORT, starts_enu=STARTS_ENU, origins_enu=ORIGINS_ENU) as swarm:
        sdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            for i in range(2):
                sdk.add_any_connection_with_handle(f"udpin://127.0.0.1:{BASE_PORT + i}")

            def autopilots() -> dict[int, Any]:
                return {
                    s.get_system_id(): s
                    for s in sdk.get_systems()
                    if s.is_connected() and s.has_autopilot()
                }

            assert wait_until(lambda: len(autopilots()) == 2, 10.0, 0.2), (
                f"MAVSDK discovered {sorted(autopilots())}, expected systems 1 and 2"
            )
            links = {sid: Link(s) for sid, s in autopilots().items()}
            yield swarm, links
        finally:
            sdk.destroy()


def test_discovers_both_systems(rig):
    _, links = rig
    assert sorted(links) == [1, 2]
    for sid, link in links.items():
        assert link.system.is_connected()
        assert link.system.get_system_id() == sid
        assert link.system.autopilot_type() == mavsdk.Autopilot.PX4


def _expected_ned(swarm: SimSwarm, i: int) -> np.ndarray:
    e, n, u = swarm.positions_enu()[i] - np.asarray(ORIGINS_ENU[i])
    return np.array([n, e, -u])


def test_telemetry_position_armed_and_flight_mode(rig):
    swarm, links = rig
    for i, sid in enumerate((1, 2)):
        link = links[sid]
        assert wait_until(
            lambda link=link: (
                link.position.count > 0
                and link.pos_ned.count > 0
                and link.flight_mode.count > 0
                and link.armed.count > 0
            ),
            5.0,
        ), f"system {sid}: no telemetry"
        # Wait for a fresh sample (the first ones may predate the subscription's settling).
        n0, m0 = link.position.count, link.pos_ned.count
        assert wait_until(
            lambda link=link, n0=n0, m0=m0: link.position.count > n0 and link.pos_ned.count > m0,
            3.0,
        )
        ned = link.pos_ned.get().position
        got = np.array([ned.north_m, ned.east_m, ned.down_m])
        np.testing.assert_allclose(got, _expected_ned(swarm, i), atol=0.5)
        assert np.linalg.norm(got) > 2.0  # not trivially the origin

        pos = link.position.get()
        assert math.isfinite(pos.latitude_deg) and math.isfinite(pos.longitude_deg)
        enu = pymap3d.geodetic2enu(
            pos.latitude_deg, pos.longitude_deg, pos.absolute_altitude_m, *DEFAULT_HOME
        )
        np.testing.assert_allclose(np.array(enu), swarm.positions_enu()[i], atol=0.5)
        assert (
            abs(pos.relative_altitude_m - (swarm.positions_enu()[i][2] - ORIGINS_ENU[i][2])) < 0.5
        )

        assert link.armed.get() is False
        assert link.flight_mode.get() == FlightMode.HOLD  # boots in AUTO.LOITER
        assert link.telemetry.armed() is False  # the blocking getter agrees


def _mission_items(sid: int) -> list:
    lat0, lon0, alt0 = DEFAULT_HOME

    def xy(e: float, n: float) -> tuple[int, int]:
        lat, lon, _ = pymap3d.enu2geodetic(e, n, 0.0, lat0, lon0, alt0)
        return int(round(lat * 1e7)), int(round(lon * 1e7))

    pts = [xy(0.0, 0.0), xy(3.0 * sid, 10.0), xy(3.0 * sid, 10.0)]
    cmds = [CMD_NAV_TAKEOFF, CMD_NAV_WAYPOINT, CMD_NAV_LAND]
    params = [(0.0, 0.0, 0.0, math.nan), (1.5, 0.4, 0.0, 90.0), (0.0, 0.0, 0.0, math.nan)]
    zs = [5.0, 7.5 + sid, 0.0]
    return [
        RawItem(
            seq=k,
            frame=FRAME_GLOBAL_RELATIVE_ALT_INT,
            command=cmds[k],
            current=int(k == 0),
            autocontinue=1,
            param1=params[k][0],
            param2=params[k][1],
            param3=params[k][2],
            param4=params[k][3],
            x=pts[k][0],
            y=pts[k][1],
            z=zs[k],
            mission_type=0,
        )
        for k in range(3)
    ]


def _same_float(a: float, b: float) -> bool:
    fa, fb = np.float32(a), np.float32(b)
    return bool((np.isnan(fa) and np.isnan(fb)) or fa == fb)


def test_mission_raw_upload_then_download_equal(rig):
    swarm, links = rig
    for i, sid in enumerate((1, 2)):
        items = _mission_items(sid)
        (result,) = call(links[sid].mission.upload_mission_async, items)
        assert result == MissionRawResult.SUCCESS, f"system {sid}: upload {result!r}"
        assert swarm.stats()[i]["mission_items"] == 3
        result, got = call(links[sid].mission.download_mission_async)
        assert result == MissionRawResult.SUCCESS, f"system {sid}: download {result!r}"
        assert len(got) == len(items)
        for a, b in zip(items, got, strict=True):
            for name in (
                "seq",
                "frame",
                "command",
                "current",
                "autocontinue",
                "x",
                "y",
                "mission_type",
            ):
                assert int(getattr(a, name)) == int(getattr(b, name)), (sid, a.seq, name)
            for name in ("param1", "param2", "param3", "param4", "z"):
                assert _same_float(getattr(a, name), getattr(b, name)), (sid, a.seq, name)


def test_offboard_leg_with_mavsdk_offboard_plugin(rig):
    swarm, links = rig
    i, link = 0, links[1]
    start_enu = swarm.positions_enu()[i].copy()
    n0, e0, d0 = _expected_ned(swarm, i)
    # PX4 (and the simulator) refuse OFFBOARD without a live setpoint stream: set one first;
    # MAVSDK then re-sends it at 20 Hz. The simulator wants > 1 s of stream before the switch.
    link.offboard.set_position_ned(PositionNedYaw(n0, e0, d0, 0.0))
    time.sleep(1.3)
    (result,) = call(link.action.arm_async, timeout_s=5.0)
    assert result == ActionResult.SUCCESS, f"arm: {result!r}"
    assert wait_until(lambda: link.armed.get() is True, 3.0), "telemetry never showed armed"

    (result,) = call(link.offboard.start_async, timeout_s=5.0)
    assert result == OffboardResult.SUCCESS, f"offboard start: {result!r}"
    assert link.offboard.is_active()
    assert wait_until(lambda: link.flight_mode.get() == FlightMode.OFFBOARD, 3.0)
    assert swarm.stats()[i]["mode"] == "OFFBOARD"

    target_enu = start_enu + np.array([0.0, 3.0, 0.0])  # 3 m north
    link.offboard.set_position_ned(PositionNedYaw(n0 + 3.0, e0, d0, 0.0))

    def arrived() -> bool:
        p = swarm.positions_enu()[i]
        return bool(
            np.linalg.norm(p - target_enu) < 0.3
            and np.linalg.norm(swarm.stats()[i]["position_enu"] - p) < 0.5
        )

    assert wait_until(arrived, 10.0), f"at {swarm.positions_enu()[i]}, want {target_enu}"
    time.sleep(0.5)  # settled, not passing through
    np.testing.assert_allclose(swarm.positions_enu()[i], target_enu, atol=0.3)
    ned = link.pos_ned.get().position
    assert abs(ned.north_m - (n0 + 3.0)) < 0.5 and abs(ned.east_m - e0) < 0.5

    (result,) = call(link.offboard.stop_async, timeout_s=5.0)
    assert result == OffboardResult.SUCCESS, f"offboard stop: {result!r}"
    assert wait_until(lambda: link.flight_mode.get() == FlightMode.HOLD, 3.0), (
        f"flight mode after stop: {link.flight_mode.get()!r}"
    )
    assert swarm.stats()[i]["mode"] == "AUTO.LOITER"
    held = swarm.positions_enu()[i].copy()
    time.sleep(1.5)  # past COM_OF_LOSS_T: still holding where it stopped, still armed
    np.testing.assert_allclose(swarm.positions_enu()[i], held, atol=0.3)
    np.testing.assert_allclose(swarm.positions_enu()[i], target_enu, atol=0.3)
    assert swarm.stats()[i]["armed"] and link.armed.get() is True
    assert not link.offboard.is_active()
    # The other vehicle was never touched.
    np.testing.assert_allclose(swarm.positions_enu()[1], STARTS_ENU[1], atol=0.05)
