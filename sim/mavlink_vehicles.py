"""Simulated PX4-like MAVLink vehicles in one pybullet world (public entry point).

The implementation is split in two modules:

* :mod:`sim.mavlink_vehicle` — one vehicle's MAVLink 2 state machine (heartbeat, commands,
  offboard, missions, telemetry, signing) and its position controller;
* :mod:`sim.mavlink_swarm` — the pybullet world, the UDP sockets laid out like PX4 SITL and the
  real-time loop (:class:`SimSwarm`, :func:`run_swarm_until_interrupted`).

Fault injection lives in :mod:`sim.faults`.
"""

from __future__ import annotations

from sim.faults import FaultConfigError, Faults, VehicleFaults
from sim.mavlink_swarm import (
    DEFAULT_HOME,
    SimSwarm,
    SwarmConfigError,
    SwarmLoopError,
    load_signing_key,
    run_swarm_until_interrupted,
)
from sim.px4_modes import decode_px4_custom_mode, mode_name, px4_custom_mode

__all__ = [
    "DEFAULT_HOME",
    "FaultConfigError",
    "Faults",
    "SimSwarm",
    "SwarmConfigError",
    "SwarmLoopError",
    "VehicleFaults",
    "decode_px4_custom_mode",
    "load_signing_key",
    "mode_name",
    "px4_custom_mode",
    "run_swarm_until_interrupted",
]
