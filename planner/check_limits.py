"""The limits a validation of a plan checks against, as its scenario implies them.

One home for these numbers: the pybullet validation (:mod:`sim.validate`) checks against them
and records them in ``validation.json``; the send gate (:mod:`mavlink_bridge.gate`) derives them
again from the plan it is about to send and refuses a record whose limits differ.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from planner.scenario import Scenario

#: Final distance to the goal accepted: this fraction of d, but at least GOAL_ERROR_MIN_M.
GOAL_ERROR_FRACTION = 0.05
GOAL_ERROR_MIN_M = 0.25
#: Tracking error accepted in ``track`` mode, as a fraction of d.
TRACKING_ERROR_FRACTION = 0.25


@dataclass(frozen=True)
class CheckLimits:
    """Every limit the validation checks compare against."""

    separation_m: float
    """d: the smallest centre distance of any pair at any physics step [m]."""
    goal_error_m: float
    """max(0.05·d, 0.25 m): the largest final distance to the goal [m]."""
    tracking_error_m: float
    """d/4: the largest distance from the plan's continuous position (``track`` mode) [m]."""
    max_force_ratio: float
    """Largest force / force limit (1)."""
    max_speed_ratio: float
    """Largest speed / speed limit (1)."""
    geofence_violations: int
    """Physics samples outside ``bounds_m`` accepted (0)."""
    mass_kg: tuple[float, ...]
    """Per-vehicle mass [kg], scenario order."""
    max_speed_m_s: tuple[float, ...]
    """Per-vehicle speed limit [m/s]."""
    max_force_n: tuple[float, ...]
    """Per-vehicle force limit [N]."""
    bounds_min_m: tuple[float, ...]
    """Geofence lower corner, ENU [m]."""
    bounds_max_m: tuple[float, ...]
    """Geofence upper corner, ENU [m]."""

    @classmethod
    def of(cls, scenario: Scenario) -> CheckLimits:
        """The limits ``scenario`` implies."""
        d = float(scenario.separation_m)
        return cls(
            separation_m=d,
            goal_error_m=max(GOAL_ERROR_FRACTION * d, GOAL_ERROR_MIN_M),
            tracking_error_m=TRACKING_ERROR_FRACTION * d,
            max_force_ratio=1.0,
            max_speed_ratio=1.0,
            geofence_violations=0,
            mass_kg=tuple(float(x) for x in scenario.mass_kg),
            max_speed_m_s=tuple(float(x) for x in scenario.max_speed_m_s),
            max_force_n=tuple(float(x) for x in scenario.max_force_n),
            bounds_min_m=tuple(float(x) for x in scenario.bounds_m.min),
            bounds_max_m=tuple(float(x) for x in scenario.bounds_m.max),
        )

    def to_dict(self) -> dict[str, Any]:
        """The ``limits`` object of ``validation.json``."""
        return {
            "separation_m": self.separation_m,
            "goal_error_m": self.goal_error_m,
            "tracking_error_m": self.tracking_error_m,
            "max_force_ratio": self.max_force_ratio,
            "max_speed_ratio": self.max_speed_ratio,
            "geofence_violations": self.geofence_violations,
            "mass_kg": list(self.mass_kg),
            "max_speed_m_s": list(self.max_speed_m_s),
            "max_force_n": list(self.max_force_n),
            "bounds_m": {"min": list(self.bounds_min_m), "max": list(self.bounds_max_m)},
        }
