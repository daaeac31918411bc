"""Signed MAVLink 2 mission upload (pymavlink) against the simulated swarm over loopback UDP.

The simulated vehicle (``sim.mavlink_vehicle``) with a signing key signs everything it sends
and rejects unsigned or wrongly signed commands, setpoints and mission writes.
"""

from __future__ import annotations

import json
import time

import pytest
from typer.testing import CliRunner

from mavlink_bridge.errors import BridgeError, DiscoveryTimeoutError
from mavlink_bridge.fence import FenceObstacles, FenceZone, GeoFence
from mavlink_bridge.mission_upload_signed import upload_missions_signed
from mavlink_bridge.missions import MissionItem
from mavlink_bridge.signing import load_signing_key_file
from sim.mavlink_swarm import SimSwarm

KEY = bytes(range(1, 33))
BASE = 20540


def three_items(lat: int, lon: int) -> list[MissionItem]:
    """NAV_TAKEOFF, NAV_WAYPOINT, NAV_LOITER_UNLIM (frame GLOBAL_RELATIVE_ALT_INT)."""
    nan = float("nan")
    return [
        MissionItem(0, 6, 22, 1, 1, 0.0, 0.0, 0.0, nan, lat, lon, 5.0),
        MissionItem(1, 6, 16, 0, 1, 0.0, 0.5, 0.0, nan, lat + 900, lon + 1200, 7.5),
        MissionItem(2, 6, 17, 0, 1, 0.0, 0.0, 2.0, nan, lat + 1800, lon, 7.5),
    ]


def test_signed_upload_to_two_vehicles_downloads_back_equal():
    missions = {"uav1": three_items(473977418, 85455939), "uav2": three_items(473978000, 85456000)}
    endpoints = {"uav1": f"udpin://127.0.0.1:{BASE}", "uav2": f"udpin://127.0.0.1:{BASE + 1}"}
    with SimSwarm(2, base_port=BASE, signing_key=KEY) as swarm:
        res = upload_missions_signed(missions, endpoints, KEY, timeout_s=20)
        stored = [list(v.missions[0]) for v in swarm.vehicles]
        sigs = [(v.mav.signing.goodsig_count, v.mav.signing.badsig_count) for v in swarm.vehicles]
    assert list(res) == ["uav1", "uav2"]
    for i, r in enumerate(res.values()):
        assert r.ok, r.error
        assert r.items_sent == r.items_verified == 3
        assert r.system_id == i + 1
        assert r.error is None and r.elapsed_s > 0
    assert all(good >= 8 and bad == 0 for good, bad in sigs), sigs  # what we sent was signed
    assert [len(s) for s in stored] == [3, 3]  # what the vehicles hold, too
    assert stored[0][1].x == 473977418 + 900 and stored[1][1].x == 473978000 + 900


def test_wrong_key_fails_cleanly_naming_the_vehicle():
    with SimSwarm(1, base_port=BASE + 4, signing_key=KEY):
        res = upload_missions_signed(
            {"uav1": three_items(473977418, 85455939)},
            {"uav1": f"udpin://127.0.0.1:{BASE + 4}"},
            bytes(32),
            timeout_s=10,
            discovery_timeout_s=2,
        )
    r = res["uav1"]
    assert not r.ok and r.items_sent == 0
    assert r.error.startswith("uav1: ") and "heartbeat" in r.error
    assert isinstance(r.exception, DiscoveryTimeoutError)  # after exactly its timeout:
    # test_upload_clock.py


def test_vehicle_ignores_an_unsigned_mission_upload():
    """An unsigned MISSION_COUNT gets no MISSION_REQUEST, and the vehicle counts the rejection."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mavlink

    with SimSwarm(1, base_port=BASE + 8, signing_key=KEY) as swarm:
        conn = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{BASE + 8}", source_system=255, dialect="common"
        )
        conn.mav = mavlink.MAVLink(conn, srcSystem=255, srcComponent=190)
        try:
            assert conn.wait_heartbeat(timeout=5) is not None
            deadline = time.monotonic() + 2.0
            replies = []
            while time.monotonic() < deadline:
                conn.mav.mission_count_send(1, 1, 3)
                msg = conn.recv_match(
                    type=["MISSION_REQUEST_INT", "MISSION_REQUEST"], blocking=True, timeout=0.5
                )
                if msg is not None:
                    replies.append(msg)
        finally:
            conn.close()
        stats = swarm.stats()[0]
    assert replies == []
    assert stats["rejected_unsigned"] >= 1


def test_key_file_forms(tmp_path):
    hexf, rawf, bad = tmp_path / "k.hex", tmp_path / "k.bin", tmp_path / "bad"
    hexf.write_text(KEY.hex() + "\n")
    rawf.write_bytes(KEY)
    bad.write_text("abc")
    assert load_signing_key_file(hexf) == KEY == load_signing_key_file(rawf)
    with pytest.raises(BridgeError, match="64 hex"):
        load_signing_key_file(bad)
    with pytest.raises(BridgeError, match="cannot read"):
        load_signing_key_file(tmp_path / "missing")
    with pytest.raises(ValueError, match="32 bytes"):
        upload_missions_signed({}, {}, b"short")


def test_cli_upload_with_signing_key_file(tmp_path, monkeypatch):
    """``dcaswarm upload --signing-key-file`` in-process, the export replaced by hand-made items."""
    import dcaswarm.delivery
    from dcaswarm.cli import app

    items = three_items(473977418, 85455939)
    monkeypatch.setattr(dcaswarm.delivery, "missions_for_upload", lambda out, ap: {"uav1": items})
    corners = ((47.3981, 8.5450), (47.3981, 8.5461), (47.3973, 8.5461), (47.3973, 8.5450))
    box = GeoFence(FenceObstacles.AUTO, (FenceZone(None, True, polygon_deg=corners),), (), ())
    monkeypatch.setattr(dcaswarm.delivery, "fence_for_upload", lambda out, choice: box)
    key_file = tmp_path / "key.hex"
    key_file.write_text(KEY.hex())
    with SimSwarm(1, base_port=BASE + 8, signing_key=KEY):
        result = CliRunner().invoke(
            app,
            [
                "upload",
                str(tmp_path),
                f"--vehicle=uav1=udpin://127.0.0.1:{BASE + 8}",
                "--autopilot",
                "px4",
                "--timeout",
                "20",
                "--signing-key-file",
                str(key_file),
            ],
        )
    assert result.exit_code == 0, result.output
    doc = json.loads((tmp_path / "upload.json").read_text())
    assert doc["vehicles"]["uav1"]["ok"] is True
    assert doc["vehicles"]["uav1"]["items_verified"] == 3
    assert doc["vehicles"]["uav1"]["fence_items_verified"] == 4  # the bounds box
