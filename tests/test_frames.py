"""Frames: ENU ↔ NED, ENU ↔ WGS-84 (pymap3d), per-vehicle origins and their config loader."""

from __future__ import annotations

import numpy as np
import pytest

from mavlink_bridge.errors import BridgeError, OriginConfigError
from mavlink_bridge.frames import (
    GeoPoint,
    OriginSource,
    VehicleOrigin,
    enu_to_geodetic,
    enu_to_ned,
    from_local_ned,
    geodetic_to_enu,
    load_origins,
    ned_to_enu,
    to_local_ned,
    vehicle_home,
)

HOME = GeoPoint(47.397742, 8.545594, 488.0)


def test_ned_sign_conventions_on_known_vector():
    # 1 m east, 2 m north, 3 m up  →  north 2, east 1, down −3
    np.testing.assert_array_equal(enu_to_ned(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(ned_to_enu(np.array([2.0, 1.0, -3.0])), [1.0, 2.0, 3.0])


def test_enu_ned_round_trip_exact_vectorised():
    rng = np.random.default_rng(0)
    v = rng.normal(scale=1e3, size=(500, 3))
    ned = enu_to_ned(v)
    assert ned.shape == (500, 3)
    np.testing.assert_array_equal(ned_to_enu(ned), v)
    np.testing.assert_array_equal(ned[:, 0], v[:, 1])
    np.testing.assert_array_equal(ned[:, 2], -v[:, 2])
    with pytest.raises(ValueError):
        enu_to_ned(np.zeros((4, 2)))


@pytest.mark.parametrize("home", [HOME, GeoPoint(-33.9, 151.2, 5.0), GeoPoint(69.0, -20.0, 1200.0)])
def test_geodetic_round_trip_10km_within_1mm(home):
    az = np.deg2rad(np.arange(0, 360, 30))
    pts = []
    for up in (0.0, 120.0, -50.0, 2000.0):
        pts.append(np.column_stack([1e4 * np.sin(az), 1e4 * np.cos(az), np.full_like(az, up)]))
    p = np.concatenate(pts)
    lat, lon, alt = enu_to_geodetic(p, home)
    back = geodetic_to_enu(lat, lon, alt, home)
    assert np.max(np.abs(back - p)) < 1e-3
    # sanity: 10 km north is ~0.09 deg of latitude
    north = enu_to_geodetic(np.array([0.0, 1e4, 0.0]), home)
    assert 0.08 < float(north[0]) - home.lat_deg < 0.1


def test_origin_offset_applied_to_local_ned():
    origin = VehicleOrigin.from_enu_offset([5.0, -3.0, 1.5])
    p = np.array([[6.0, 1.0, 11.5], [5.0, -3.0, 1.5]])
    ned = to_local_ned(p, origin)
    np.testing.assert_array_equal(ned, [[4.0, 1.0, -10.0], [0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(from_local_ned(ned, origin), p)
    np.testing.assert_array_equal(to_local_ned(p), enu_to_ned(p))  # default: plan origin


def test_geodetic_origin_becomes_enu_offset():
    target = np.array([12.0, -7.0, 2.0])
    lat, lon, alt = enu_to_geodetic(target, HOME)
    origin = VehicleOrigin.from_geodetic(GeoPoint(float(lat), float(lon), float(alt)), HOME)
    assert origin.source is OriginSource.GEODETIC
    np.testing.assert_allclose(origin.offset, target, atol=1e-6)
    np.testing.assert_allclose(to_local_ned(target, origin), 0.0, atol=1e-6)
    assert vehicle_home(origin, HOME).alt_m == pytest.approx(float(alt))
    assert vehicle_home(VehicleOrigin.plan_origin(), HOME) == HOME


def test_load_origins_mapping():
    cfg = {
        "uav1": {"enu_offset_m": [1, 2, 0]},
        "uav2": {"lat_deg": 47.3978, "lon_deg": 8.5457, "alt_m": 489.0},
    }
    got = load_origins(cfg, ["uav1", "uav2", "uav3"], HOME)
    assert got["uav1"].enu_offset_m == (1.0, 2.0, 0.0)
    assert got["uav2"].source is OriginSource.GEODETIC
    assert got["uav2"].offset[2] == pytest.approx(1.0, abs=1e-3)
    assert got["uav3"] == VehicleOrigin.plan_origin()
    assert load_origins(None, ["a"], HOME) == {"a": VehicleOrigin()}


@pytest.mark.parametrize(
    ("cfg", "field"),
    [
        ([1, 2], "origins"),
        ({"nope": {"enu_offset_m": [0, 0, 0]}}, "origins.nope"),
        ({"uav1": 3}, "origins.uav1"),
        ({"uav1": {"enu_offset_m": [0, 0]}}, "origins.uav1.enu_offset_m"),
        ({"uav1": {"enu_offset_m": [0, "x", 0]}}, "origins.uav1.enu_offset_m[1]"),
        ({"uav1": {"enu_offset_m": [0, float("nan"), 0]}}, "origins.uav1.enu_offset_m[1]"),
        ({"uav1": {"lat_deg": 47.0, "lon_deg": 8.0}}, "origins.uav1.alt_m"),
        ({"uav1": {"lat_deg": 95.0, "lon_deg": 8.0, "alt_m": 1.0}}, "origins.uav1.lat_deg"),
        ({"uav1": {"lat_deg": True, "lon_deg": 8.0, "alt_m": 1.0}}, "origins.uav1.lat_deg"),
        ({"uav1": {"enu_offset_m": [0, 0, 0], "alt_m": 1.0}}, "origins.uav1"),
        ({"uav1": {"offset": [0, 0, 0]}}, "origins.uav1.offset"),
        ({"uav1": {}}, "origins.uav1"),
    ],
)
def test_load_origins_errors_name_the_field(cfg, field):
    with pytest.raises(OriginConfigError) as info:
        load_origins(cfg, ["uav1"], HOME)
    assert info.value.field == field
    assert isinstance(info.value, BridgeError)
    assert "\n" not in str(info.value) and str(info.value).startswith(field)


def test_geodetic_origin_needs_home():
    with pytest.raises(OriginConfigError, match="home"):
        load_origins({"uav1": {"lat_deg": 1.0, "lon_deg": 2.0, "alt_m": 3.0}}, ["uav1"], None)
