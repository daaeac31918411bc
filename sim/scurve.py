"""Jerk-limited motion primitives the firmware mission models are built from.

* :class:`SCurve`: a rest-to-rest straight-line profile of length L under a speed, an
  acceleration and a jerk limit — seven constant-jerk phases (+J, 0, −J, cruise, −J, 0, +J).
  ArduPilot's ``SCurve::add_segments`` / ``calculate_path`` (libraries/AP_Math/SCurve.cpp)
  builds the same phases with the jerk ramped as a raised cosine (snap-limited); this one
  ramps the jerk instantly (infinite snap): same speed, acceleration and jerk bounds, each jerk
  phase shorter by the snap ramp.
* :func:`max_speed_from_distance`, :func:`max_speed_in_turn`: PX4's
  ``math::trajectory::computeMaxSpeedFromDistance`` and ``computeMaxSpeedInWaypoint``
  (src/lib/mathlib/math/TrajMath.hpp).
* :func:`jerk_limited_step`: one step of a jerk-limited velocity follower (the role of PX4's
  ``VelocitySmoothing`` inside ``PositionSmoothing``), acceleration and jerk norm-limited.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass, field

import numpy as np

#: Bisection steps when the leg is too short to reach the speed limit.
_BISECT_STEPS = 60


def _phases(speed: float, accel: float, jerk: float) -> tuple[float, float, float]:
    """(t_jerk, t_const_accel, distance) of a jerk-limited acceleration from rest to ``speed``."""
    if speed <= 0.0:
        return 0.0, 0.0, 0.0
    if speed * jerk <= accel * accel:  # the acceleration limit is never reached
        tj = math.sqrt(speed / jerk)
        return tj, 0.0, speed * tj
    tj = accel / jerk
    ta = speed / accel - tj
    return tj, ta, speed * (tj + 0.5 * ta)


@dataclass(frozen=True)
class SCurve:
    """Rest-to-rest jerk-limited motion along a straight line of ``length_m``."""

    length_m: float
    """Length of the line [m] (≥ 0)."""
    speed_m_s: float
    """Speed limit along the line [m/s] (> 0)."""
    accel_m_s2: float
    """Acceleration limit along the line [m/s²] (> 0)."""
    jerk_m_s3: float
    """Jerk limit along the line [m/s³] (> 0)."""
    _times: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _jerks: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _states: tuple[tuple[float, float, float], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        length, v_max = max(0.0, float(self.length_m)), float(self.speed_m_s)
        a_max, j_max = float(self.accel_m_s2), float(self.jerk_m_s3)
        v = v_max
        tj, ta, d = _phases(v, a_max, j_max)
        if 2.0 * d > length:  # too short to cruise: the fastest peak speed that still fits
            lo, hi = 0.0, v_max
            for _ in range(_BISECT_STEPS):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if 2.0 * _phases(mid, a_max, j_max)[2] <= length else (lo, mid)
            v = lo
            tj, ta, d = _phases(v, a_max, j_max)
        tv = (length - 2.0 * d) / v if v > 0.0 else 0.0
        durations = [tj, ta, tj, max(0.0, tv), tj, ta, tj]
        jerks = [j_max, 0.0, -j_max, 0.0, -j_max, 0.0, j_max]
        states = [(0.0, 0.0, 0.0)]  # (s, v, a) at each phase start
        for dt, j in zip(durations, jerks, strict=True):
            s0, v0, a0 = states[-1]
            states.append(
                (
                    s0 + v0 * dt + a0 * dt * dt / 2.0 + j * dt**3 / 6.0,
                    v0 + a0 * dt + j * dt * dt / 2.0,
                    a0 + j * dt,
                )
            )
        object.__setattr__(self, "_times", tuple(float(x) for x in np.cumsum([0.0, *durations])))
        object.__setattr__(self, "_jerks", tuple(jerks))
        object.__setattr__(self, "_states", tuple(states))

    @property
    def duration_s(self) -> float:
        """Time from rest at the origin to rest at the end [s]."""
        return self._times[-1]

    @property
    def accel_end_s(self) -> float:
        """End of the acceleration phases (``SCurve::time_accel_end``) [s]."""
        return self._times[3]

    @property
    def decel_start_s(self) -> float:
        """Start of the deceleration phases (``SCurve::time_decel_start``) [s]."""
        return self._times[4]

    @property
    def peak_speed_m_s(self) -> float:
        """The cruise speed reached (below ``speed_m_s`` on a short line) [m/s]."""
        return self._states[3][1]

    def state(self, t_s: float) -> tuple[float, float, float]:
        """(distance [m], speed [m/s], acceleration [m/s²]) along the line at ``t_s``."""
        if t_s <= 0.0:
            return 0.0, 0.0, 0.0
        if t_s >= self._times[-1]:
            return float(self.length_m), 0.0, 0.0
        k = bisect.bisect_right(self._times, t_s) - 1
        dt, j = t_s - self._times[k], self._jerks[k]
        s0, v0, a0 = self._states[k]
        s = s0 + v0 * dt + a0 * dt * dt / 2.0 + j * dt**3 / 6.0
        return min(s, float(self.length_m)), v0 + a0 * dt + j * dt * dt / 2.0, a0 + j * dt


def max_speed_from_distance(
    jerk: float, accel: float, distance: float, final_speed: float
) -> float:
    """Largest speed from which ``final_speed`` is still reached within ``distance``, braking at
    ``accel`` after a ramp delay of ``2·accel/jerk`` (PX4 ``computeMaxSpeedFromDistance``)."""
    b = 4.0 * accel * accel / jerk
    c = -2.0 * accel * max(0.0, distance) - final_speed * final_speed
    return max(0.5 * (-b + math.sqrt(b * b - 4.0 * c)), final_speed)


def max_speed_in_turn(alpha_rad: float, accel: float, radius: float) -> float:
    """Speed on the circle tangent to two legs meeting at the angle ``alpha`` (π: straight) at
    ``radius`` from the corner, at centripetal ``accel`` (PX4 ``computeMaxSpeedInWaypoint``)."""
    return math.sqrt(accel * radius * math.tan(alpha_rad / 2.0))


def jerk_limited_step(
    vel: np.ndarray, acc: np.ndarray, vel_target: np.ndarray, accel: float, jerk: float, dt: float
) -> tuple[np.ndarray, np.ndarray]:
    """One step of ``dt`` of a jerk-limited follower of ``vel_target``: the acceleration wanted
    is the one that arrives at the target velocity with zero acceleration (``√(2 j |Δv|)``,
    capped at ``accel``); the acceleration moves toward it by at most ``jerk·dt``.
    Returns the new (velocity, acceleration); ``|a| ≤ accel`` and ``|Δa| ≤ jerk·dt`` always."""
    dv = vel_target - vel - acc * (np.linalg.norm(acc) / (2.0 * jerk))  # less what a ramps in
    gap = float(np.linalg.norm(dv))
    want = dv * (min(accel, math.sqrt(2.0 * jerk * gap)) / gap) if gap > 1e-12 else 0.0 * dv
    step = want - acc
    size = float(np.linalg.norm(step))
    if size > jerk * dt:
        step = step * (jerk * dt / size)
    new_acc = acc + step
    norm = float(np.linalg.norm(new_acc))
    if norm > accel:
        new_acc = new_acc * (accel / norm)
    return vel + 0.5 * (acc + new_acc) * dt, new_acc
