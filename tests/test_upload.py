"""Mission upload with MAVSDK mission_raw against real MAVSDK autopilot peers over loopback UDP.

Each peer is MAVSDK's own vehicle side: a MAVSDK instance configured as an AUTOPILOT component
(its own system id, heartbeats on) with the ``mission_raw_server`` plugin, which accepts mission
uploads and serves downloads. Peers talk ``udpout://127.0.0.1:P`` to the uploader listening on
``udpin://127.0.0.1:P`` (or to a :class:`udp_relay.UdpRelay` in between).
Ports are taken from 15500 upward, a block per test worker (never 14540–14600).
"""

from __future__ import annotations

import dataclasses
import math
import os
import socket
import threading
import time

import numpy as np
import pytest
from udp_relay import UdpRelay

from mavlink_bridge.errors import (
    AutopilotMismatchError,
    DiscoveryTimeoutError,
    EndpointError,
    MissionProtocolError,
    UploadTimeoutError,
)
from mavlink_bridge.frames import GeoPoint
from mavlink_bridge.missions import Autopilot, EndAction, MissionItem, build_mission
from mavlink_bridge.upload import (
    COMPARED_FIELDS,
    _Vehicle,
    first_mismatch,
    normalize_connection_url,
    parse_endpoint_arg,
    parse_endpoints,
    summarize,
    upload_missions_sync,
)
from planner.trajectory import SetpointStream

mavsdk = pytest.importorskip("mavsdk")
from mavsdk import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.plugins.mission_raw_server import (  # noqa: E402
    MissionRawServer,
    MissionRawServerResult,
)

HOME = GeoPoint(47.397742, 8.545594, 488.0)
ALL_FIELDS = ("current", *COMPARED_FIELDS)

#: Each pytest-xdist worker (``gw0``, ``gw1``; none when run serially) takes its own block of
#: PORT_BLOCK ports from 15500, so concurrent test files never pick the same port.
PORT_BLOCK = 200
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw") or 0)
_FIRST_PORT = 15500 + PORT_BLOCK * _WORKER
_port_lock = threading.Lock()
_next_port = [_FIRST_PORT]


def free_ports(n: int) -> list[int]:
    """``n`` UDP ports on 127.0.0.1 from this worker's block, each checked bindable, never
    reused."""
    out: list[int] = []
    with _port_lock:
        while len(out) < n:
            port = _next_port[0]
            _next_port[0] += 1
            if port >= _FIRST_PORT + PORT_BLOCK:
                raise RuntimeError(f"no free test port in {_FIRST_PORT}–{port - 1}")
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
                try:
                    s.bind(("127.0.0.1", port))
                except OSError:
                    continue
            out.append(port)
    return out


class AutopilotPeer:
    """A MAVSDK autopilot (AUTOPILOT component, ``system_id``) with mission_raw_server."""

    def __init__(self, system_id: int, url: str) -> None:
        cfg = Configuration.create_with_component_type(ComponentType.AUTOPILOT)
        cfg.system_id = system_id
        self.system_id = system_id
        self.mavsdk = Mavsdk(cfg)
        self.server = MissionRawServer(self.mavsdk.server_component())
        self._lock = threading.Lock()
        self._got = threading.Event()
        self.incoming: list[tuple[MissionRawServerResult, list]] = []
        self.server.subscribe_incoming_mission(self._on_mission)
        self.mavsdk.add_any_connection_with_handle(url)

    def _on_mission(self, result, plan, _user_data) -> None:
        with self._lock:
            self.incoming.append((result, list(plan.mission_items)))
        self._got.set()

    def last_mission(self, timeout_s: float = 5.0) -> list:
        assert self._got.wait(timeout_s), f"peer {self.system_id}: no incoming mission"
        with self._lock:
            ok = [
                items for result, items in self.incoming if result == MissionRawServerResult.SUCCESS
            ]
        assert ok, f"peer {self.system_id}: incoming results {self.incoming}"
        return ok[-1]

    def close(self) -> None:
        self.mavsdk.destroy()


@pytest.fixture
def peers():
    made: list[AutopilotPeer] = []

    def make(system_id: int, url: str) -> AutopilotPeer:
        peer = AutopilotPeer(system_id, url)
        made.append(peer)
        return peer

    yield make
    for peer in made:
        peer.close()


def stream(vid: str, phase: float) -> SetpointStream:
    """A hand-made 12 s stream: climb-out, an arc, a straight leg at another speed."""
    t = np.arange(0.0, 12.01, 0.25)
    ang = phase + 0.25 * np.minimum(t, 8.0)
    r = 6.0 + 0.5 * np.maximum(t - 8.0, 0.0)
    p = np.column_stack([r * np.cos(ang), r * np.sin(ang), 5.0 + 0.4 * t])
    z = np.zeros_like(p)
    return SetpointStream(vid, 4.0, t, p, z, z)


def missions_for(ids: list[str], autopilot: Autopilot) -> dict[str, tuple[MissionItem, ...]]:
    ends = [EndAction.HOLD, EndAction.LAND]
    return {
        vid: build_mission(
            stream(vid, 0.7 * i),
            HOME,
            autopilot=autopilot,
            end=ends[i % 2],
            max_deviation_m=0.3,
        ).items
        for i, vid in enumerate(ids)
    }


def assert_same_items(sent, received) -> None:
    """Field by field, floats at float32 (MISSION_ITEM_INT) precision, NaN == NaN."""
    assert len(received) == len(sent)
    for a, b in zip(sent, received, strict=True):
        for name in ALL_FIELDS:
            va, vb = getattr(a, name), getattr(b, name)
            if isinstance(va, float):
                fa, fb = np.float32(va), np.float32(vb)
                assert (math.isnan(fa) and math.isnan(fb)) or fa == fb, (a.seq, name, va, vb)
            else:
                assert int(va) == int(vb), (a.seq, name, va, vb)


# -- against real MAVSDK autopilot peers ---------------------------------------------------------
@pytest.mark.parametrize("autopilot", [Autopilot.PX4, Autopilot.ARDUPILOT])
def test_three_vehicles_concurrently(peers, autopilot):
    ids = ["uav1", "uav2", "uav3"]
    missions = missions_for(ids, autopilot)
    if autopilot is Autopilot.ARDUPILOT:
        assert all(m[0].frame == 0 and m[0].seq == 0 for m in missions.values())  # home item
    ports = free_ports(3)
    endpoints = {vid: f"udpin://127.0.0.1:{p}" for vid, p in zip(ids, ports, strict=True)}
    srv = {
        vid: peers(11 + i, f"udpout://127.0.0.1:{p}")
        for i, (vid, p) in enumerate(zip(ids, ports, strict=True))
    }
    res = upload_missions_sync(
        missions, endpoints, autopilot, timeout_s=30, discovery_timeout_s=10, strict_home=True
    )
    assert list(res) == ids
    for i, vid in enumerate(ids):
        r = res[vid]
        assert r.ok, r.error
        assert r.error is None and r.exception is None
        assert r.system_id == 11 + i
        assert r.items_sent == r.items_verified == len(missions[vid])
        assert_same_items(missions[vid], srv[vid].last_mission())
    assert all(line.startswith(f"uav{i + 1}: ok") for i, line in enumerate(summarize(res)))


def test_lossy_link_20_percent_both_ways(peers):
    ids = ["uav1", "uav2"]
    missions = missions_for(ids, Autopilot.PX4)
    up1, relay_port, up2 = free_ports(3)
    with UdpRelay(
        relay_port, ("127.0.0.1", up1), drop_to_server=0.2, drop_to_client=0.2, seed=1234
    ) as relay:
        p1 = peers(21, f"udpout://127.0.0.1:{relay_port}")
        p2 = peers(22, f"udpout://127.0.0.1:{up2}")  # a clean link alongside
        res = upload_missions_sync(
            missions,
            {"uav1": f"udpin://127.0.0.1:{up1}", "uav2": f"udpin://127.0.0.1:{up2}"},
            Autopilot.PX4,
            timeout_s=45,
            discovery_timeout_s=15,
        )
        stats = relay.stats
    for vid, peer in (("uav1", p1), ("uav2", p2)):
        assert res[vid].ok, res[vid].error
        assert res[vid].items_verified == len(missions[vid])
        assert_same_items(missions[vid], peer.last_mission())
    assert stats.to_server.dropped > 0 and stats.to_client.dropped > 0
    assert stats.to_server.forwarded > 0 and stats.to_client.forwarded > 0


def test_total_loss_fails_cleanly_and_bounded(peers):
    missions = missions_for(["uav7"], Autopilot.PX4)
    up, relay_port = free_ports(2)
    with UdpRelay(relay_port, ("127.0.0.1", up), drop_to_server=1.0, drop_to_client=1.0):
        peers(31, f"udpout://127.0.0.1:{relay_port}")
        res = upload_missions_sync(
            missions, {"uav7": f"udpin://127.0.0.1:{up}"}, timeout_s=20, discovery_timeout_s=2
        )
    r = res["uav7"]
    assert not r.ok and r.items_sent == 0 and r.items_verified == 0
    assert isinstance(r.exception, DiscoveryTimeoutError)
    assert r.error.startswith("uav7:") and "heartbeat" in r.error
    assert r.elapsed_s >= 2.0  # it waited its whole discovery timeout (the exact timing of
    # timeouts and resends is tested on a virtual clock: test_upload_clock.py)


def test_uplink_loss_after_discovery_is_an_upload_timeout(peers):
    """Heartbeats get through, nothing the uploader sends does: MAVSDK times out, retried,
    then a clean UploadTimeoutError at the vehicle's deadline."""
    missions = missions_for(["uav8"], Autopilot.PX4)
    up, relay_port = free_ports(2)
    with UdpRelay(relay_port, ("127.0.0.1", up), drop_to_server=0.0, drop_to_client=1.0):
        # to_client = uploader → vehicle here (the vehicle is the relay's client)
        peer = peers(32, f"udpout://127.0.0.1:{relay_port}")
        # MAVSDK gives up on a transfer after ~3 s: one attempt, then the deadline
        res = upload_missions_sync(
            missions,
            {"uav8": f"udpin://127.0.0.1:{up}"},
            timeout_s=5,
            discovery_timeout_s=3,
            transfer_timeout_s=3.5,
        )
    r = res["uav8"]
    assert not r.ok, r
    assert isinstance(r.exception, UploadTimeoutError), r.error
    assert r.exception.stage == "upload" and r.attempts >= 1
    assert r.error.startswith("uav8:") and "timed out" in r.error
    assert r.system_id == 32
    assert not peer.incoming


def test_vehicle_without_peer_fails_others_succeed(peers):
    ids = ["uav1", "uav2", "uav3"]
    missions = missions_for(ids, Autopilot.PX4)
    ports = free_ports(3)
    endpoints = {vid: f"udpin://127.0.0.1:{p}" for vid, p in zip(ids, ports, strict=True)}
    peers(41, f"udpout://127.0.0.1:{ports[0]}")
    peers(43, f"udpout://127.0.0.1:{ports[2]}")  # nobody on uav2's port
    res = upload_missions_sync(missions, endpoints, timeout_s=20, discovery_timeout_s=3)
    assert res["uav1"].ok and res["uav3"].ok, (res["uav1"].error, res["uav3"].error)
    bad = res["uav2"]
    assert not bad.ok and isinstance(bad.exception, DiscoveryTimeoutError)
    assert bad.error.startswith("uav2:") and str(ports[1]) in bad.error
    assert bad.exception.vehicle_id == "uav2"
    assert bad.elapsed_s >= 3.0  # its whole discovery timeout, while the others succeeded
    assert any(line.startswith("FAILED uav2:") for line in summarize(res))


def test_mavsdk_result_code_is_reported(peers):
    """MAVSDK refuses a list with two current items (CURRENT_INVALID): a protocol error, no
    retry, the vehicle named."""
    items = list(missions_for(["uav5"], Autopilot.PX4)["uav5"])
    items[1] = dataclasses.replace(items[1], current=1)
    (port,) = free_ports(1)
    peers(51, f"udpout://127.0.0.1:{port}")
    res = upload_missions_sync(
        {"uav5": items}, {"uav5": f"udpin://127.0.0.1:{port}"}, timeout_s=15, discovery_timeout_s=5
    )
    r = res["uav5"]
    assert not r.ok and isinstance(r.exception, MissionProtocolError)
    assert r.exception.result == "CURRENT_INVALID" and r.attempts == 1
    assert r.error == "uav5: mission upload failed: CURRENT_INVALID"


def test_bind_error_is_per_vehicle(peers):
    missions = missions_for(["uav1"], Autopilot.PX4)
    (port,) = free_ports(1)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", port))
        res = upload_missions_sync(
            missions, {"uav1": f"udpin://127.0.0.1:{port}"}, timeout_s=5, discovery_timeout_s=2
        )
    r = res["uav1"]
    assert not r.ok and isinstance(r.exception, EndpointError) and r.error.startswith("uav1:")


# -- comparison ---------------------------------------------------------------------------------
def _item(seq: int = 0, **kw) -> MissionItem:
    base = dict(
        seq=seq,
        frame=6,
        command=16,
        current=int(seq == 0),
        autocontinue=1,
        param1=0.0,
        param2=0.3,
        param3=0.0,
        param4=math.nan,
        x=473977420,
        y=85455940,
        z=12.3456789,
    )
    base.update(kw)
    return MissionItem(**base)


def test_first_mismatch_float32_and_nan():
    sent = [_item(0), _item(1)]
    same = [_item(0, z=float(np.float32(12.3456789)), current=0), _item(1, param2=0.30000001)]
    assert first_mismatch(sent, same) is None
    m = first_mismatch(sent, [_item(0), _item(1, x=473977421)])
    assert (m.seq, m.field, m.sent, m.received) == (1, "x", 473977420, 473977421)
    m = first_mismatch(sent, [_item(0, param4=0.0), _item(1)])
    assert (m.seq, m.field) == (0, "param4")
    m = first_mismatch(sent, [_item(0, z=12.35), _item(1, command=17)])
    assert (m.seq, m.field) == (0, "z")
    m = first_mismatch(sent, sent[:1])
    assert (m.seq, m.field, m.sent, m.received) == (1, "count", 2, 1)


def test_first_mismatch_ardupilot_home_is_lenient_unless_strict():
    sent = [_item(0, frame=0, z=488.0), _item(1)]
    moved = [_item(0, frame=0, z=490.5, x=473977000), _item(1)]
    assert first_mismatch(sent, moved, skip_home=True) is None
    assert first_mismatch(sent, moved).field == "x"
    assert first_mismatch(sent, [_item(0, command=22), _item(1)], skip_home=True).field == (
        "command"
    )


def test_autopilot_mismatch_refused():
    """A heartbeat reporting the other flight stack stops the upload (MAVSDK peers report
    MAV_AUTOPILOT_GENERIC and cannot be configured otherwise, so a stand-in system here)."""

    class FakeSystem:
        def __init__(self, kind: int) -> None:
            self.kind = kind

        def autopilot_type(self) -> int:
            return self.kind

    v = _Vehicle(
        "uav4", "udpin://127.0.0.1:15999", [], Autopilot.ARDUPILOT, 0.0, 1.0, 1.0, True, False
    )
    with pytest.raises(AutopilotMismatchError, match="uav4: mission built for ardupilot"):
        v._check_autopilot(FakeSystem(int(mavsdk.Autopilot.PX4)))
    v._check_autopilot(FakeSystem(int(mavsdk.Autopilot.ARDUPILOT)))
    v._check_autopilot(FakeSystem(int(mavsdk.Autopilot.GENERIC)))  # warning only


# -- endpoints ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("given", "expected"),
    [
        ("udpin://0.0.0.0:14540", "udpin://0.0.0.0:14540"),
        ("udpin://:14540", "udpin://0.0.0.0:14540"),
        ("udp://:14540", "udpin://0.0.0.0:14540"),
        ("udp://0.0.0.0:14541", "udpin://0.0.0.0:14541"),
        ("udp://192.168.1.12:14550", "udpout://192.168.1.12:14550"),
        ("udpout://10.0.0.2:14555", "udpout://10.0.0.2:14555"),
        ("tcp://127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
        ("tcpin://0.0.0.0:5760", "tcpin://0.0.0.0:5760"),
        ("serial:///dev/ttyACM0:57600", "serial:///dev/ttyACM0:57600"),
    ],
)
def test_normalize_connection_url(given, expected):
    assert normalize_connection_url(given) == expected


@pytest.mark.parametrize(
    "bad",
    ["14540", "udpin://0.0.0.0", "udpout://0.0.0.0:14540", "udpin://0.0.0.0:70000", "http://x:1"],
)
def test_bad_urls_raise(bad):
    with pytest.raises(EndpointError, match="uav9"):
        normalize_connection_url(bad, "uav9")


def test_parse_endpoints():
    assert parse_endpoint_arg("uav1=udp://:14540") == ("uav1", "udpin://0.0.0.0:14540")
    got = parse_endpoints(["uav1=udpin://0.0.0.0:14540", "uav2=udpin://0.0.0.0:14541"])
    assert got == {"uav1": "udpin://0.0.0.0:14540", "uav2": "udpin://0.0.0.0:14541"}
    with pytest.raises(EndpointError, match="more than once"):
        parse_endpoints(["uav1=udpin://0.0.0.0:14540", "uav1=udpin://0.0.0.0:14541"])
    with pytest.raises(EndpointError, match="VEHICLE_ID=URL"):
        parse_endpoint_arg("udpin://0.0.0.0:14540")


def test_missing_or_duplicate_endpoint_raises_before_anything():
    items = missions_for(["a", "b"], Autopilot.PX4)
    with pytest.raises(EndpointError, match="b: .*no endpoint"):
        upload_missions_sync(items, {"a": "udpin://127.0.0.1:15999"})
    with pytest.raises(EndpointError, match="already used by a"):
        upload_missions_sync(
            items, {"a": "udpin://127.0.0.1:15999", "b": "udpin://127.0.0.1:15999"}
        )


# -- the relay ----------------------------------------------------------------------------------
def _pump(sock: socket.socket, echo: bool, deadline: float) -> list[int]:
    """Read until 0.1 s of silence (echoing back if asked); the integers read."""
    out: list[int] = []
    sock.settimeout(0.1)
    while time.monotonic() < deadline:
        try:
            data, addr = sock.recvfrom(64)
        except TimeoutError:
            break
        out.append(int.from_bytes(data, "big"))
        if echo:
            sock.sendto(data, addr)
    return out


def _through_relay(seed: int, n: int = 400, drop: float = 0.2, **kw) -> tuple[list[int], object]:
    (server_port, relay_port) = free_ports(2)
    server = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    server.bind(("127.0.0.1", server_port))
    got: list[int] = []
    try:
        with UdpRelay(
            relay_port,
            ("127.0.0.1", server_port),
            drop_to_server=drop,
            drop_to_client=drop,
            seed=seed,
            **kw,
        ) as relay:
            deadline = time.monotonic() + 10.0
            for start in range(0, n, 50):  # in batches: socket buffers hold ~250 datagrams
                for i in range(start, min(n, start + 50)):
                    client.sendto(i.to_bytes(4, "big"), ("127.0.0.1", relay_port))
                _pump(server, echo=True, deadline=deadline)
                got += _pump(client, echo=False, deadline=deadline)
            stats = relay.stats
    finally:
        server.close()
        client.close()
    assert not relay.running
    return sorted(got), stats


def test_relay_drops_seeded_fraction_each_way():
    got, stats = _through_relay(seed=7)
    assert stats.to_server.total == 400
    assert 0.12 < stats.to_server.dropped / 400 < 0.28
    assert stats.to_client.total == stats.to_server.forwarded
    assert 0.1 < stats.to_client.dropped / stats.to_client.total < 0.3
    assert len(got) == stats.to_client.forwarded
    again, stats2 = _through_relay(seed=7)
    assert again == got and stats2 == stats  # same seed, same datagrams dropped


def test_relay_delay_and_no_loss():
    t0 = time.monotonic()
    got, stats = _through_relay(seed=1, n=50, drop=0.0, delay_s=0.05, jitter_s=0.02)
    assert got == list(range(50)) and stats.to_server.dropped == stats.to_client.dropped == 0
    assert time.monotonic() - t0 > 0.1


def test_relay_validates_and_stops_cleanly():
    (port,) = free_ports(1)
    with pytest.raises(ValueError):
        UdpRelay(port, ("127.0.0.1", 1), drop_to_server=1.5)
    relay = UdpRelay(0, ("127.0.0.1", port)).start()
    assert relay.running and relay.listen_port > 0
    relay.set_loss(to_client=0.5)
    relay.stop()
    relay.stop()  # a second stop is harmless
    assert not relay.running
