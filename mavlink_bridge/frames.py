"""Coordinate frames: plan ENU ↔ MAVLink local NED, ENU ↔ WGS-84, per-vehicle EKF origins.

* Plan frame: ENU (x east, y north, z up) [m], origin at the scenario's ``home``.
* MAVLink local frame (``LOCAL_POSITION_NED``, ``SET_POSITION_TARGET_LOCAL_NED``): NED
  (x north, y east, z down), origin at *each vehicle's own* EKF origin.
* Geodetic: WGS-84 latitude/longitude [deg] and altitude above mean sea level [m], converted
  with :mod:`pymap3d` (no ellipsoid maths here).

Per-vehicle origins are modelled as a *translation* of the plan frame (:class:`VehicleOrigin`):
the local NED axes of a vehicle are taken parallel to the plan's. For an EKF origin a distance
``d`` from the plan origin, the true tangent planes differ by an angle of about ``d / 6.4e6`` rad
(100 m → 1.6e-5 rad, i.e. 1.6 mm over a 100 m flight); the offset itself is exact (pymap3d).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
import pymap3d

from mavlink_bridge.errors import OriginConfigError
from planner import limits
from planner.scenario import Scenario

#: WGS-84, named explicitly so no pymap3d default can change it.
WGS84 = pymap3d.Ellipsoid.from_name("wgs84")


# -- ENU <-> NED ------------------------------------------------------------------------------
def enu_to_ned(vec_enu: np.ndarray) -> np.ndarray:
    """ENU vectors (…, 3) → NED: north = y, east = x, down = −z. Exact (a signed permutation).

    Works for positions, velocities and accelerations alike; no origin is applied here.
    """
    v = np.asarray(vec_enu, dtype=float)
    if v.shape[-1] != 3:
        raise ValueError(f"expected (..., 3) vectors, got shape {v.shape}")
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_to_enu(vec_ned: np.ndarray) -> np.ndarray:
    """NED vectors (…, 3) → ENU: east = y, north = x, up = −z. Inverse of :func:`enu_to_ned`."""
    v = np.asarray(vec_ned, dtype=float)
    if v.shape[-1] != 3:
        raise ValueError(f"expected (..., 3) vectors, got shape {v.shape}")
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


# -- geodetic -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class GeoPoint:
    """A WGS-84 position."""

    lat_deg: float
    """Latitude [deg]."""
    lon_deg: float
    """Longitude [deg]."""
    alt_m: float
    """Altitude above mean sea level [m]."""

    @classmethod
    def from_home(cls, home: Any) -> GeoPoint:
        """From a :class:`planner.scenario.Home` (or anything with lat_deg/lon_deg/alt_m)."""
        return cls(float(home.lat_deg), float(home.lon_deg), float(home.alt_m))

    def as_list(self) -> list[float]:
        """``[lat_deg, lon_deg, alt_m]``."""
        return [self.lat_deg, self.lon_deg, self.alt_m]


def enu_to_geodetic(
    position_enu: np.ndarray, home: GeoPoint
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Plan ENU positions (…, 3) → ``(lat_deg, lon_deg, alt_m AMSL)`` arrays (pymap3d, WGS-84)."""
    p = np.asarray(position_enu, dtype=float)
    lat, lon, alt = pymap3d.enu2geodetic(
        p[..., 0], p[..., 1], p[..., 2], home.lat_deg, home.lon_deg, home.alt_m, ell=WGS84
    )
    return np.asarray(lat, float), np.asarray(lon, float), np.asarray(alt, float)


def geodetic_to_enu(lat_deg: Any, lon_deg: Any, alt_m: Any, home: GeoPoint) -> np.ndarray:
    """WGS-84 positions → plan ENU (…, 3) [m] (pymap3d, WGS-84)."""
    e, n, u = pymap3d.geodetic2enu(
        np.asarray(lat_deg, float),
        np.asarray(lon_deg, float),
        np.asarray(alt_m, float),
        home.lat_deg,
        home.lon_deg,
        home.alt_m,
        ell=WGS84,
    )
    return np.stack([np.asarray(e, float), np.asarray(n, float), np.asarray(u, float)], axis=-1)


# -- per-vehicle origins ------------------------------------------------------------------------
class OriginSource(str, Enum):
    """Where a vehicle's EKF-origin offset came from."""

    #: Not configured: the vehicle's EKF origin is the plan origin (offset 0).
    PLAN_ORIGIN = "plan_origin"
    #: Given as an ENU offset from the plan origin [m].
    ENU_OFFSET = "enu_offset"
    #: Given as a WGS-84 position, converted to an ENU offset with pymap3d.
    GEODETIC = "geodetic"


@dataclass(frozen=True)
class VehicleOrigin:
    """A vehicle's local-frame (EKF) origin, as a translation of the plan's ENU frame.

    The mission exporters also take this point as the vehicle's *home* (where it is armed, the
    usual PX4/ArduPilot case), so relative altitudes in missions are above this point.
    """

    enu_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Position of the EKF origin in the plan frame, ENU [m]."""
    source: OriginSource = OriginSource.PLAN_ORIGIN
    """How it was specified."""
    geodetic: GeoPoint | None = None
    """The WGS-84 position it was given as (``GEODETIC`` only)."""

    @property
    def offset(self) -> np.ndarray:
        """(3,) ENU offset [m]."""
        return np.asarray(self.enu_offset_m, dtype=float)

    @classmethod
    def plan_origin(cls) -> VehicleOrigin:
        """The default: EKF origin at the plan origin."""
        return cls()

    @classmethod
    def from_enu_offset(cls, offset_m: Any) -> VehicleOrigin:
        """EKF origin ``offset_m`` (3 numbers, ENU [m]) from the plan origin."""
        x, y, z = (float(v) for v in offset_m)
        return cls((x, y, z), OriginSource.ENU_OFFSET)

    @classmethod
    def from_geodetic(cls, point: GeoPoint, home: GeoPoint) -> VehicleOrigin:
        """EKF origin at the WGS-84 ``point``; ``home`` is the plan origin."""
        off = geodetic_to_enu(point.lat_deg, point.lon_deg, point.alt_m, home)
        return cls((float(off[0]), float(off[1]), float(off[2])), OriginSource.GEODETIC, point)

    def to_dict(self) -> dict[str, Any]:
        """JSON form for manifests."""
        doc: dict[str, Any] = {"source": self.source.value, "enu_offset_m": list(self.enu_offset_m)}
        if self.geodetic is not None:
            doc["geodetic"] = {
                "lat_deg": self.geodetic.lat_deg,
                "lon_deg": self.geodetic.lon_deg,
                "alt_m": self.geodetic.alt_m,
            }
        return doc


def to_local_ned(position_enu: np.ndarray, origin: VehicleOrigin | None = None) -> np.ndarray:
    """Plan ENU positions (…, 3) → the vehicle's local NED: subtract the origin, then rotate."""
    origin = origin or VehicleOrigin.plan_origin()
    return enu_to_ned(np.asarray(position_enu, dtype=float) - origin.offset)


def from_local_ned(position_ned: np.ndarray, origin: VehicleOrigin | None = None) -> np.ndarray:
    """Inverse of :func:`to_local_ned`."""
    origin = origin or VehicleOrigin.plan_origin()
    return ned_to_enu(position_ned) + origin.offset


def vehicle_home(origin: VehicleOrigin, home: GeoPoint) -> GeoPoint:
    """WGS-84 position of a vehicle's origin (its assumed home)."""
    if origin.geodetic is not None:
        return origin.geodetic
    if not np.any(origin.offset):
        return home
    lat, lon, alt = enu_to_geodetic(origin.offset, home)
    return GeoPoint(float(lat), float(lon), float(alt))


# -- delivery config ----------------------------------------------------------------------------
_GEO_KEYS = ("lat_deg", "lon_deg", "alt_m")
#: Largest |component| of an ``enu_offset_m`` origin [m], as for every scenario coordinate; a
#: larger one is a typo (and 1e300 overflows the geodetic conversion).
MAX_ORIGIN_OFFSET_M = limits.MAX_COORDINATE_M
_GEO_RANGE = {
    "lat_deg": (-90.0, 90.0),
    "lon_deg": (-180.0, 180.0),
    "alt_m": (limits.MIN_HOME_ALT_M, limits.MAX_HOME_ALT_M),
}


def _finite_number(value: Any, field: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise OriginConfigError(field, f"must be a number, got {type(value).__name__}")
    if not math.isfinite(value):
        raise OriginConfigError(field, "must be finite")
    return float(value)


def _one_origin(spec: Any, field: str, home: GeoPoint | None) -> VehicleOrigin:
    if not isinstance(spec, Mapping):
        raise OriginConfigError(
            field, "must be a mapping with enu_offset_m or lat_deg/lon_deg/alt_m"
        )
    unknown = sorted(set(spec) - {"enu_offset_m", *_GEO_KEYS})
    if unknown:
        raise OriginConfigError(f"{field}.{unknown[0]}", "unknown field")
    has_enu = "enu_offset_m" in spec
    geo_given = [k for k in _GEO_KEYS if k in spec]
    if has_enu and geo_given:
        raise OriginConfigError(
            field, "give either enu_offset_m or lat_deg/lon_deg/alt_m, not both"
        )
    if has_enu:
        off = spec["enu_offset_m"]
        if not isinstance(off, (list, tuple)) or len(off) != 3:
            raise OriginConfigError(f"{field}.enu_offset_m", "must be a list of 3 numbers")
        vals = [_finite_number(v, f"{field}.enu_offset_m[{i}]") for i, v in enumerate(off)]
        for i, v in enumerate(vals):
            if abs(v) > MAX_ORIGIN_OFFSET_M:
                raise OriginConfigError(
                    f"{field}.enu_offset_m[{i}]", f"{v:g} m: farther than {MAX_ORIGIN_OFFSET_M:g} m"
                )
        return VehicleOrigin.from_enu_offset(vals)
    if not geo_given:
        raise OriginConfigError(field, "needs enu_offset_m or lat_deg/lon_deg/alt_m")
    for key in _GEO_KEYS:
        if key not in spec:
            raise OriginConfigError(
                f"{field}.{key}", "missing (lat_deg, lon_deg, alt_m go together)"
            )
    geo = {k: _finite_number(spec[k], f"{field}.{k}") for k in _GEO_KEYS}
    for key, (lo, hi) in _GEO_RANGE.items():
        if not lo <= geo[key] <= hi:
            raise OriginConfigError(f"{field}.{key}", f"must be within [{lo:g}, {hi:g}]")
    if home is None:
        raise OriginConfigError(field, "a geodetic origin needs the scenario's home")
    return VehicleOrigin.from_geodetic(GeoPoint(**geo), home)


def scenario_origins(scenario: Scenario) -> dict[str, VehicleOrigin]:
    """``{id: origin}`` from the scenario's ``vehicles[].origin_enu_m`` (plan origin if unset)."""
    return {
        v.id: VehicleOrigin.plan_origin()
        if v.origin_enu_m is None
        else VehicleOrigin.from_enu_offset(v.origin_enu_m)
        for v in scenario.vehicles
    }


def load_origins(
    config: Any,
    ids: list[str],
    home: GeoPoint | None,
    prefix: str = "origins",
    defaults: Mapping[str, VehicleOrigin] | None = None,
) -> dict[str, VehicleOrigin]:
    """Per-vehicle origins from a delivery-config mapping ``{id: spec}``.

    Each spec is ``{"enu_offset_m": [x, y, z]}`` or ``{"lat_deg", "lon_deg", "alt_m"}``;
    vehicles not listed get their entry of ``defaults`` (e.g. :func:`scenario_origins`), else
    :meth:`VehicleOrigin.plan_origin`. ``None`` means no config.

    Raises:
        OriginConfigError: naming the offending field, e.g. ``origins.uav2.lat_deg``.
    """
    defaults = defaults or {}
    result = {vid: defaults.get(vid, VehicleOrigin.plan_origin()) for vid in ids}
    if config is None:
        return result
    if not isinstance(config, Mapping):
        raise OriginConfigError(prefix, "must be a mapping of vehicle id to origin")
    for vid, spec in config.items():
        field = f"{prefix}.{vid}"
        if vid not in result:
            raise OriginConfigError(field, f"no vehicle {vid!r} in the scenario")
        result[vid] = _one_origin(spec, field, home)
    return result
