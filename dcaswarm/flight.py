"""Fly a validated plan: stream it to MAVLink endpoints, optionally on embedded simulated vehicles.

The embedded simulator (``sim.mavlink_swarm.SimSwarm``) is laid out like PX4 SITL: vehicle i
has system id i + 1 and sends to UDP ``base_port + i``. Each simulated vehicle stands on the
ground below its plan start, with its EKF (local NED) origin there, so the stream exercises the
per-vehicle origins exactly as a real swarm does, and the streamer's identity check (system id,
position at the plan start) passes. On the default base port 14540 the PX4 SITL layout gives
the system ids; on any other the endpoints carry them (``udpin://127.0.0.1:P@SYSID``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mavlink_bridge.endpoints import VehicleEndpoint
from mavlink_bridge.flight_log import FlightReport
from mavlink_bridge.frames import GeoPoint, VehicleOrigin, load_origins, scenario_origins
from mavlink_bridge.missions import Autopilot, EndAction
from mavlink_bridge.stream import StreamOptions, stream_swarm
from planner import PlanResult, Scenario
from planner.trajectory import SetpointStream

log = logging.getLogger(__name__)

#: First UDP port of the simulated vehicles (PX4 SITL's offboard port for instance 0).
SIM_BASE_PORT = 14540
#: Home used when a scenario has none (PX4 SITL's default, Zurich).
DEFAULT_HOME = (47.397742, 8.545594, 488.0)


@dataclass(frozen=True)
class SimLayout:
    """Where the embedded simulated vehicles stand and how to reach them."""

    endpoints: dict[str, str]
    """Vehicle id → connection URL; ``@SYSID`` appended off PX4 SITL's base port 14540."""
    origins: dict[str, dict[str, list[float]]]
    """Delivery-config origins: each vehicle's EKF origin as an ENU offset [m]."""
    starts_enu: np.ndarray
    """(N, 3) ground positions below the plan starts [m, ENU]."""
    home: tuple[float, float, float]
    """Geodetic plan origin (lat°, lon°, alt m AMSL)."""
    limits: dict[str, np.ndarray]
    """Per-vehicle ``mass_kg``, ``max_force_n``, ``max_speed_m_s``."""
    base_port: int

    def swarm_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of :class:`sim.mavlink_swarm.SimSwarm` for this layout."""
        return {
            "starts_enu": self.starts_enu,
            "origins_enu": self.starts_enu,
            "home": self.home,
            **{k: v.tolist() for k, v in self.limits.items()},
        }


def sim_layout(scenario: Scenario, base_port: int = SIM_BASE_PORT) -> SimLayout:
    """One simulated vehicle per scenario vehicle, booted (EKF origin) at its ``origin_enu_m``,
    or else on the ground below its start."""
    starts = scenario.starts_m.copy()
    starts[:, 2] = scenario.bounds_m.min[2]
    for i, v in enumerate(scenario.vehicles):
        if v.origin_enu_m is not None:
            starts[i] = v.origin_enu_m
    home = scenario.home
    geo = DEFAULT_HOME if home is None else (home.lat_deg, home.lon_deg, home.alt_m)
    # On PX4 SITL's ports the layout names each system id; elsewhere the URL carries it.
    suffix = "" if base_port == SIM_BASE_PORT else "@{}"
    endpoints = {
        vid: f"udpin://127.0.0.1:{base_port + i}{suffix.format(i + 1)}"
        for i, vid in enumerate(scenario.ids)
    }
    origins = {vid: {"enu_offset_m": starts[i].tolist()} for i, vid in enumerate(scenario.ids)}
    limits = {
        "mass_kg": scenario.mass_kg,
        "max_force_n": scenario.max_force_n,
        "max_speed_m_s": scenario.max_speed_m_s,
    }
    return SimLayout(endpoints, origins, starts, geo, limits, base_port)


def resolve_origins(plan: PlanResult, config: Mapping[str, Any] | None) -> dict[str, VehicleOrigin]:
    """Per-vehicle origins: the delivery config, else the scenario's, else the plan origin."""
    sc = plan.scenario
    if sc.home is None:
        home = GeoPoint(*DEFAULT_HOME)
    else:
        home = GeoPoint.from_home(sc.home)
    return load_origins(config, sc.ids, home, defaults=scenario_origins(sc))


def fly_plan(
    plan: PlanResult,
    streams: tuple[SetpointStream, ...],
    endpoints: Mapping[str, str | VehicleEndpoint],
    out_dir: Path,
    *,
    autopilot: Autopilot = Autopilot.PX4,
    end: EndAction = EndAction.HOLD,
    origins: Mapping[str, Any] | None = None,
    signing_key: bytes | None = None,
    rate_hz: float | None = None,
    simulate: bool = False,
    base_port: int = SIM_BASE_PORT,
    sim_options: Mapping[str, Any] | None = None,
    monitor_factory: Callable[[float], Any] | None = None,
    identity_tolerance_m: float | None = None,
) -> FlightReport:
    """Stream ``streams`` (validated; the gate re-checks) and write ``OUT/flight.json``.

    Args:
        endpoints: per vehicle ``URL``, ``URL@SYSID`` or a :class:`VehicleEndpoint` (see
            :func:`mavlink_bridge.endpoints.vehicle_endpoint`).
        simulate: start the embedded simulated swarm (laid out by :func:`sim_layout`) first and
            stop it afterwards; ``endpoints`` and ``origins`` should then come from the layout.
        base_port: first UDP port of the simulated vehicles.
        sim_options: extra :class:`sim.mavlink_swarm.SimSwarm` arguments (faults, speed_factor).
        monitor_factory: called with d, returns a context manager that is also the monitor
            callback (the CLI's live table).
        identity_tolerance_m: how far from its plan start (or the ground below) a vehicle may
            stand before arming (default 0.4·d; see :mod:`mavlink_bridge.preflight`).
    """
    sc = plan.scenario
    opts = StreamOptions(
        separation_m=sc.separation_m, end=end, identity_tolerance_m=identity_tolerance_m
    )
    vorigins = resolve_origins(plan, origins)
    # Where the plan origin is on Earth, when known: GLOBAL_POSITION_INT is then checked too.
    home = None if sc.home is None else GeoPoint.from_home(sc.home)
    swarm = None
    if simulate:
        from sim.mavlink_swarm import SimSwarm

        layout = sim_layout(sc, base_port)
        home = GeoPoint(*layout.home)
        swarm = SimSwarm(
            sc.n_vehicles,
            base_port=base_port,
            signing_key=signing_key,
            **{**layout.swarm_kwargs(), **(sim_options or {})},
        )
        swarm.start()
    try:
        display = nullcontext() if monitor_factory is None else monitor_factory(sc.separation_m)
        with display as monitor:
            return stream_swarm(
                streams,
                endpoints,
                autopilot,
                rate_hz=rate_hz,
                origins=vorigins,
                options=opts,
                monitor=monitor,
                signing_key=signing_key,
                out_dir=out_dir,
                home=home,
            )
    finally:
        if swarm is not None:
            swarm.stop()
