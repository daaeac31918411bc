"""What a mission-mode replay flies: one vehicle's waypoint route and the tracking gains.

Plain data in the plan's ENU frame, independent of any firmware (see :mod:`sim.mission_models`
for how each firmware model flies a route).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner.digest import HashedRecord, arrays_sha256
from sim.errors import ReplayInputError


@dataclass(frozen=True)
class MissionGains:
    """The mission-mode autopilot model."""

    velocity_gain_1_s: float = 4.0
    """kv of the velocity loop [1/s]: the braking profile is followed with a lag of a_b/kv."""
    brake_fraction: float = 0.5
    """a_b as a fraction of the force authority max_force/m (headroom for the velocity loop)."""
    position_gain_1_s: float = 1.0
    """kx of position hold [1/s] (kv/4: critically damped)."""

    def __post_init__(self) -> None:
        for name, top in (
            ("velocity_gain_1_s", math.inf),
            ("brake_fraction", 1.0),
            ("position_gain_1_s", math.inf),
        ):
            value = float(getattr(self, name))
            if not (math.isfinite(value) and 0.0 < value <= top):
                raise ReplayInputError(f"gains.{name}", f"{value!r} must be in (0, {top:g}]")

    def demand(
        self, mass_kg: np.ndarray | float, v_want: np.ndarray, a_ff: np.ndarray, vel: np.ndarray
    ) -> np.ndarray:
        """The unsaturated force [N] of the velocity loop: ``m (a_ff + kv (v_want − v))``
        (``mass_kg`` a scalar, or (N, 1) for (N, 3) vectors)."""
        return mass_kg * (a_ff + self.velocity_gain_1_s * (v_want - vel))


@dataclass(frozen=True)
class WaypointRoute:
    """What one vehicle's mission flies, as plain data in the plan's ENU frame."""

    vehicle_id: str
    positions_m: np.ndarray
    """(W, 3) waypoint targets in order, ENU [m]; the first is the start (at rest)."""
    speeds_m_s: np.ndarray
    """(W,) commanded cruise speed of the leg ending at waypoint w (the last DO_CHANGE_SPEED
    before it; 0: the firmware's default; index 0 unused) [m/s]."""
    acceptance_radius_m: np.ndarray
    """(W,) acceptance radius of each waypoint (its item's param2; 0: the firmware default) [m]."""
    hold_s: np.ndarray
    """(W,) hold time at each waypoint once reached [s]."""
    final_hold: bool = True
    """Hold position at the last waypoint (else brake to rest wherever the vehicle stops)."""

    def __post_init__(self) -> None:
        where = f"routes[{self.vehicle_id!r}]"
        for name in ("positions_m", "speeds_m_s", "acceptance_radius_m", "hold_s"):
            try:
                arr = np.atleast_1d(np.array(getattr(self, name), dtype=float))
            except (TypeError, ValueError):
                arr = np.full(1, np.nan)
            if name == "positions_m":
                ok, reason = arr.shape == (len(arr), 3) and len(arr) >= 1, "W ≥ 1 rows of 3"
            else:
                ok = arr.shape == (len(self.positions_m),)
                reason = "one number ≥ 0 per waypoint"
                if ok and name == "speeds_m_s":
                    arr[0] = 0.0  # unused
                ok = ok and bool(np.all(arr >= 0.0))
            if not (ok and np.all(np.isfinite(arr))):
                raise ReplayInputError(f"{where}.{name}", f"need {reason}, all finite")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        if not isinstance(self.final_hold, (bool, np.bool_)):
            raise ReplayInputError(f"{where}.final_hold", f"{self.final_hold!r} is not a bool")
        object.__setattr__(self, "final_hold", bool(self.final_hold))

    @property
    def n_waypoints(self) -> int:
        """W."""
        return len(self.positions_m)


def routes_sha256(routes: Sequence[WaypointRoute]) -> str:
    """SHA-256 of the exact routes (ids, order, final_hold and every array as float64)."""
    return arrays_sha256(
        b"dcaswarm-routes/1\n",
        (
            HashedRecord(
                f"{r.vehicle_id}\n{r.n_waypoints}\n{int(r.final_hold)}\n",
                (r.positions_m, r.speeds_m_s, r.acceptance_radius_m, r.hold_s),
            )
            for r in routes
        ),
    )
