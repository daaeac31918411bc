"""The signed mission upload's protocol timing on a virtual clock: exact and deterministic.

:func:`mavlink_bridge.mission_upload_signed.upload_missions_signed` runs with
:class:`virtual_swarm.VirtualSwarm` as its clock, against a simulated PX4 vehicle (its real
mission server) over signed MAVLink 2 on 127.0.0.1. Checked: an unanswered message is resent
after exactly ``ITEM_TIMEOUT_S``, at most ``MAX_RETRIES`` times, then the upload fails naming
its stage; a lost message costs one resend and nothing else; discovery gives up after exactly
``discovery_timeout_s``; the whole session is bounded by ``timeout_s``.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
from virtual_swarm import TICK_S, VirtualSwarm, free_udp_ports

from mavlink_bridge.errors import DiscoveryTimeoutError, UploadTimeoutError
from mavlink_bridge.mission_compare import first_mismatch
from mavlink_bridge.mission_upload_signed import (
    ITEM_TIMEOUT_S,
    MAX_RETRIES,
    upload_missions_signed,
)
from mavlink_bridge.missions import MissionItem

KEY = bytes(range(1, 33))
NAN = float("nan")
ITEMS = [
    MissionItem(0, 6, 22, 1, 1, 0.0, 0.0, 0.0, NAN, 473977418, 85455939, 5.0),
    MissionItem(1, 6, 16, 0, 1, 0.0, 0.5, 0.0, NAN, 473978318, 85457139, 7.5),
    MissionItem(2, 6, 17, 0, 1, 0.0, 0.0, 2.0, NAN, 473979218, 85455939, 7.5),
]


@pytest.fixture
def swarm() -> Iterator[VirtualSwarm]:
    sw = VirtualSwarm([[0.0, 0.0, 0.0]], free_udp_ports(1), signing_key=KEY)
    yield sw
    sw.close()


def _upload(swarm: VirtualSwarm, key: bytes = KEY, **kwargs: float):
    port = swarm.vehicles[0].peer[1]
    swarm.mark_s = swarm.t
    res = upload_missions_signed(
        {"uav1": ITEMS}, {"uav1": f"udpin://127.0.0.1:{port}"}, key, clock=swarm, **kwargs
    )
    return res["uav1"]


def _counts_received(swarm: VirtualSwarm) -> list[float]:
    return [
        t - swarm.mark_s for t, m in swarm.vehicles[0].received if m.get_type() == "MISSION_COUNT"
    ]


def test_upload_and_download_back_on_the_virtual_clock(swarm: VirtualSwarm) -> None:
    r = _upload(swarm, timeout_s=30.0)
    assert r.ok, r.error
    assert r.items_sent == r.items_verified == len(ITEMS) and r.attempts >= 1
    stored = list(swarm.vehicles[0].vehicle.missions[0])
    assert first_mismatch(ITEMS, stored) is None  # what the vehicle holds is what was sent
    assert len(_counts_received(swarm)) == 1  # nothing lost, nothing resent


def test_a_lost_mission_count_is_resent_once_after_the_item_timeout(swarm: VirtualSwarm) -> None:
    lost: list[float] = []

    def drop_first_count(m: object) -> bool:
        if m.get_type() == "MISSION_COUNT" and not lost:  # type: ignore[attr-defined]
            lost.append(swarm.t - swarm.mark_s)
            return True
        return False

    swarm.vehicles[0].drop = drop_first_count
    r = _upload(swarm, timeout_s=30.0)
    assert r.ok, r.error
    (resent,) = _counts_received(swarm)
    assert resent - lost[0] == pytest.approx(ITEM_TIMEOUT_S, abs=TICK_S + 1e-9)


def test_an_unanswered_upload_is_resent_max_retries_times_then_fails(
    swarm: VirtualSwarm,
) -> None:
    sent: list[float] = []

    def drop_counts(m: object) -> bool:
        if m.get_type() == "MISSION_COUNT":  # type: ignore[attr-defined]
            sent.append(swarm.t - swarm.mark_s)
            return True
        return False

    swarm.vehicles[0].drop = drop_counts
    r = _upload(swarm, timeout_s=60.0)
    assert not r.ok and isinstance(r.exception, UploadTimeoutError)
    assert r.exception.stage == "upload"
    assert len(sent) == 1 + MAX_RETRIES
    assert np.allclose(np.diff(sent), ITEM_TIMEOUT_S, atol=TICK_S + 1e-9)
    # it gave up one item timeout after the last resend, long before the session's bound
    assert r.elapsed_s == pytest.approx(sent[-1] + ITEM_TIMEOUT_S, abs=TICK_S + 1e-9)


def test_the_session_bound_cuts_the_resends_short(swarm: VirtualSwarm) -> None:
    swarm.vehicles[0].drop = lambda m: m.get_type() == "MISSION_COUNT"  # type: ignore[attr-defined]
    r = _upload(swarm, timeout_s=2.0)
    assert not r.ok and isinstance(r.exception, UploadTimeoutError)
    assert 2.0 - TICK_S <= r.elapsed_s <= 2.0 + TICK_S + 1e-9


def test_discovery_gives_up_after_exactly_its_timeout(swarm: VirtualSwarm) -> None:
    """A wrong key: the vehicle's (correctly signed) heartbeats are rejected here."""
    r = _upload(swarm, key=bytes(32), timeout_s=30.0, discovery_timeout_s=2.0)
    assert not r.ok and isinstance(r.exception, DiscoveryTimeoutError)
    assert r.items_sent == 0
    assert 2.0 <= r.elapsed_s <= 2.0 + TICK_S + 1e-9
