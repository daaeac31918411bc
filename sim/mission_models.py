"""The mission-mode autopilot models: how each firmware flies a :class:`WaypointRoute`.

Every model is a *pilot*: a per-vehicle state machine that, at each physics step, takes the
time and the vehicle's position and returns the velocity it wants and a feed-forward
acceleration; the replay turns them into ``f = sat(m (a_ff + kv (v_want − v)), max_force)``
(:mod:`sim.mission_replay`). The ``px4`` and ``ardupilot`` pilots generate a jerk-limited
position/velocity/acceleration *target* the way the firmware's navigator does and track it
like a position controller with feed-forward: ``v_want = v* + kx (p* − p) + a*/kv`` capped
at the vehicle's speed limit, ``a_ff = 0``.
See :mod:`sim.mission_replay` for what each model assumes, per parameter.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from sim.errors import ReplayInputError
from sim.mission_params import ArduPilotNavParams, MissionModel, NavParams, Px4NavParams
from sim.mission_route import MissionGains, WaypointRoute
from sim.scurve import (
    SCurve,
    jerk_limited_step,
    max_speed_from_distance,
    max_speed_in_turn,
)

#: Legs shorter than this have no direction (no turn is measured across them) [m].
DEGENERATE_LEG_M = 1e-9
#: PX4's ``clampToXYNorm`` / ``clampToZNorm`` accuracy [m/s].
_CLAMP_ACCURACY_M_S = 0.5

_FLY, _HOLD, _DONE = 0, 1, 2
_ZERO = np.zeros(3)


class Pilot(Protocol):
    """One vehicle's mission-mode autopilot."""

    reached_s: list[float | None]
    """When each waypoint was reached [s] (None: not yet)."""

    @property
    def done(self) -> bool:
        """The last waypoint was reached."""
        ...

    def command(self, t: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance to time ``t`` at position ``p``: (velocity wanted, feed-forward accel)."""
        ...


def pass_speeds(route: WaypointRoute, brake_m_s2: float) -> np.ndarray:
    """(W,) speed at which each waypoint may be passed, ``generic`` model [m/s]."""
    p, s, r, w_n = route.positions_m, route.speeds_m_s, route.acceptance_radius_m, len(route.hold_s)
    out = np.zeros(w_n)
    for w in range(w_n - 2, 0, -1):
        if route.hold_s[w] > 0.0:
            continue
        leg = float(np.linalg.norm(p[w + 1] - p[w]))
        v = min(s[w], s[w + 1], math.sqrt(out[w + 1] ** 2 + 2.0 * brake_m_s2 * leg))
        back = next(
            (j for j in range(w - 1, -1, -1) if np.linalg.norm(p[w] - p[j]) > DEGENERATE_LEG_M),
            None,
        )
        ahead = next(
            (j for j in range(w + 1, w_n) if np.linalg.norm(p[j] - p[w]) > DEGENERATE_LEG_M), None
        )
        if back is not None and ahead is not None:
            u_in, u_out = p[w] - p[back], p[ahead] - p[w]
            cos = float(u_in @ u_out / (np.linalg.norm(u_in) * np.linalg.norm(u_out)))
            half = 0.5 * math.acos(min(1.0, max(-1.0, cos)))
            if half > 1e-9:
                v = min(v, math.sqrt(brake_m_s2 * r[w] / math.tan(half)))
        out[w] = v
    return out


class GenericPilot:
    """The firmware-neutral model (``generic``, see :mod:`sim.mission_replay`)."""

    def __init__(self, route: WaypointRoute, gains: MissionGains, brake_m_s2: float) -> None:
        if np.any(route.acceptance_radius_m[1:] <= 0.0):
            raise ReplayInputError(
                f"routes[{route.vehicle_id!r}].acceptance_radius_m",
                "the generic model needs every waypoint's own radius (> 0)",
            )
        self.route, self.brake, self.kx = route, brake_m_s2, gains.position_gain_1_s
        self.pass_speed = pass_speeds(route, brake_m_s2)
        top = float(route.speeds_m_s[1:].max()) if route.n_waypoints > 1 else 0.0
        self.hold_speed = top if top > 0.0 else math.inf
        self.target, self.phase, self.hold_until = 0, _FLY, 0.0
        self.reached_s: list[float | None] = [None] * route.n_waypoints

    @property
    def done(self) -> bool:
        """The last waypoint was reached."""
        return self.phase == _DONE

    def command(self, t: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance the state machine to time ``t`` at position ``p``; the velocity wanted."""
        r = self.route
        while self.phase != _DONE:
            w = self.target
            if (
                self.phase == _FLY
                and np.linalg.norm(r.positions_m[w] - p) <= r.acceptance_radius_m[w]
            ):
                self.reached_s[w] = t
                if w == r.n_waypoints - 1:
                    self.phase = _DONE
                elif r.hold_s[w] > 0.0:
                    self.phase, self.hold_until = _HOLD, t + float(r.hold_s[w])
                else:
                    self.target = w + 1
            elif self.phase == _HOLD and t >= self.hold_until - 1e-9:
                self.phase, self.target = _FLY, w + 1
            else:
                break
        w = self.target
        e = r.positions_m[w] - p
        gap = float(np.linalg.norm(e))
        if self.phase == _FLY:
            speed = min(r.speeds_m_s[w], math.sqrt(self.pass_speed[w] ** 2 + 2 * self.brake * gap))
        elif self.phase == _HOLD or r.final_hold:
            speed = min(self.hold_speed, self.kx * gap, math.sqrt(2.0 * self.brake * gap))
        else:
            return _ZERO, _ZERO
        return (e * (speed / gap) if gap > 0.0 else _ZERO), _ZERO


def _unit_xy(v: np.ndarray) -> np.ndarray:
    n = float(np.hypot(v[0], v[1]))
    return v[:2] / n if n > 1e-6 else np.zeros(2)


def px4_xy_speed(
    start: np.ndarray,
    target: np.ndarray,
    nxt: np.ndarray,
    radius_m: float,
    cruise_m_s: float,
    p: Px4NavParams,
) -> float:
    """``PositionSmoothing::_getMaxXYSpeed``: ``computeXYSpeedFromWaypoints<3>`` over
    (start, target, next) — the speed at ``start`` from which the turn at the target (a stop
    when ``nxt`` is the target) is still made within ``MPC_ACC_HOR`` / ``MPC_JERK_AUTO``; the
    turn circle is anchored at ``min(R, next leg)`` (``computeXYSpeedAtWaypoint``) [m/s]."""
    a, j = p.mpc_acc_hor_m_s2, p.mpc_jerk_auto_m_s3
    d_next = float(math.hypot(*(target - nxt)[:2]))
    # i = 1: from the target to the next point, stopping there (N = 3: next of next = next).
    exit_speed = min(cruise_m_s, max_speed_from_distance(j, a, d_next, 0.0))
    at_target = 0.0
    if d_next > 0.001:
        cos = float(np.clip(_unit_xy(target - start) @ _unit_xy(target - nxt), -1.0, 1.0))
        alpha = min(math.acos(cos), math.pi - 1.1920929e-07)
        turn = max_speed_in_turn(alpha, p.mpc_xy_traj_p * a, min(radius_m, d_next))
        at_target = min(turn, exit_speed, cruise_m_s)
    d_start = float(math.hypot(*(start - target)[:2]))
    return min(cruise_m_s, max_speed_from_distance(j, a, d_start, at_target))


def px4_z_speed(start: np.ndarray, target: np.ndarray, nxt: np.ndarray, p: Px4NavParams) -> float:
    """``PositionSmoothing::_getMaxZSpeed``: the vertical speed from which the target's altitude
    is reached at the speed of a turn, in the vertical plane of the path, within
    ``NAV_MC_ALT_RAD`` at the vertical acceleration limit (0 when the altitude stays the same
    after the target) [m/s]."""
    dz = float(target[2] - start[2])
    v_max = p.mpc_z_v_auto_up_m_s if dz > 0.0 else p.mpc_z_v_auto_dn_m_s
    acc = p.mpc_acc_up_max_m_s2 if dz > 0.0 else p.mpc_acc_down_max_m_s2
    arrival = 0.0
    if abs(float(target[2] - nxt[2])) > 0.001:
        h_in = float(math.hypot(*(target - start)[:2]))
        h_out = float(math.hypot(*(nxt - target)[:2]))
        u_in = np.array([h_in, dz])
        u_out = np.array([-h_out, float(target[2] - nxt[2])])
        n_in, n_out = float(np.linalg.norm(u_in)), float(np.linalg.norm(u_out))
        if n_in > 1e-9 and n_out > 1e-9:
            cos = float(np.clip(u_in @ u_out / (n_in * n_out), -1.0, 1.0))
            alpha = min(math.acos(cos), math.pi - 1.1920929e-07)
            arrival = min(max_speed_in_turn(alpha, acc, p.nav_mc_alt_rad_m), v_max)
    return min(v_max, max_speed_from_distance(p.mpc_jerk_auto_m_s3, acc, abs(dz), arrival))


def _clamp_norm(vec: np.ndarray, limit: float, part: slice) -> np.ndarray:
    """PX4 ``clampToXYNorm`` / ``clampToZNorm`` on the components ``part``."""
    size = float(np.linalg.norm(vec[part]))
    if size <= 1e-7 or limit / size >= 1.0:
        return vec
    out = vec.copy()
    if limit < _CLAMP_ACCURACY_M_S and size < _CLAMP_ACCURACY_M_S:
        out[part] = vec[part] * (limit / size)
        return out
    return vec * (limit / size)


class _Waypoints:
    """The acceptance state machine shared by the firmware models (fly → hold → ... → done),
    and their position loop."""

    def __init__(self, route: WaypointRoute, gains: MissionGains, max_speed_m_s: float) -> None:
        self.route, self.kx, self.kv = route, gains.position_gain_1_s, gains.velocity_gain_1_s
        self.v_cap = max_speed_m_s
        self.target, self.phase, self.hold_until = 0, _FLY, 0.0
        self.reached_s: list[float | None] = [None] * route.n_waypoints

    @property
    def done(self) -> bool:
        """The last waypoint was reached."""
        return self.phase == _DONE

    def _track(
        self, p_target: np.ndarray, v_target: np.ndarray, a_target: np.ndarray, p: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The position loop: ``v_want = v* + kx (p* − p) + a*/kv`` (the replay's velocity loop
        then produces ``m (a* + kv (v* + kx (p* − p) − v))``), capped at the vehicle's speed
        limit so that, like the generic model's, the vehicle never flies faster."""
        v = v_target + self.kx * (p_target - p) + a_target / self.kv
        speed = float(np.linalg.norm(v))
        return (v * (self.v_cap / speed) if speed > self.v_cap else v), _ZERO

    def _reach(self, w: int, t: float) -> None:
        self.reached_s[w] = t
        if w == self.route.n_waypoints - 1:
            self.phase = _DONE
        elif self.route.hold_s[w] > 0.0:
            self.phase, self.hold_until = _HOLD, t + float(self.route.hold_s[w])
        else:
            self.target = w + 1


class Px4Pilot(_Waypoints):
    """PX4 multicopter mission mode (``px4``, see :mod:`sim.mission_replay`)."""

    def __init__(
        self,
        route: WaypointRoute,
        params: Px4NavParams,
        gains: MissionGains,
        dt_s: float,
        max_speed_m_s: float,
    ) -> None:
        super().__init__(route, gains, max_speed_m_s)
        self.p, self.dt = params, dt_s
        r = route.acceptance_radius_m
        self.radius = np.where(r > 0.0, r, params.nav_acc_rad_m)
        s = route.speeds_m_s
        self.cruise = np.where(s > 0.0, s, params.mpc_xy_cruise_m_s)
        self.pos = np.array(route.positions_m[0], dtype=float)
        self.vel, self.acc = np.zeros(3), np.zeros(3)

    def _reached(self, w: int, p: np.ndarray) -> bool:
        e = self.route.positions_m[w] - p
        return bool(
            math.hypot(e[0], e[1]) <= self.radius[w] and abs(e[2]) <= self.p.nav_mc_alt_rad_m
        )

    def _advance(self, t: float, p: np.ndarray) -> None:
        while self.phase != _DONE:
            if self.phase == _FLY and self._reached(self.target, p):
                self._reach(self.target, t)
            elif self.phase == _HOLD and t >= self.hold_until - 1e-9:
                self.phase, self.target = _FLY, self.target + 1
            else:
                break

    def _velocity_target(self) -> np.ndarray:
        """PositionSmoothing's velocity setpoint toward the current target."""
        r, w, p = self.route, self.target, self.p
        if self.phase == _DONE and not r.final_hold:
            return _ZERO
        tgt = r.positions_m[w]
        flying_on = self.phase == _FLY and w < r.n_waypoints - 1 and r.hold_s[w] <= 0.0
        nxt = r.positions_m[w + 1] if flying_on else tgt
        cruise = float(self.cruise[max(w, 1)] if r.n_waypoints > 1 else p.mpc_xy_cruise_m_s)
        xy = px4_xy_speed(self.pos, tgt, nxt, float(self.radius[w]), cruise, p)
        z = px4_z_speed(self.pos, tgt, nxt, p)
        e = tgt - self.pos
        gap = float(np.linalg.norm(e))
        if gap < 1e-9:
            return _ZERO
        vel = e * (math.hypot(xy, z) / gap)
        return _clamp_norm(_clamp_norm(vel, xy, slice(0, 2)), z, slice(2, 3))

    def command(self, t: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance the navigator and the trajectory; track the trajectory's current state."""
        self._advance(t, p)
        out = self._track(self.pos, self.vel, self.acc, p)
        want, pp = self._velocity_target(), self.p
        v_xy, a_xy = jerk_limited_step(
            self.vel[:2],
            self.acc[:2],
            want[:2],
            pp.mpc_acc_hor_m_s2,
            pp.mpc_jerk_auto_m_s3,
            self.dt,
        )
        up = want[2] - self.vel[2] > 0.0
        a_z_max = pp.mpc_acc_up_max_m_s2 if up else pp.mpc_acc_down_max_m_s2
        v_z, a_z = jerk_limited_step(
            self.vel[2:], self.acc[2:], want[2:], a_z_max, pp.mpc_jerk_auto_m_s3, self.dt
        )
        vel = np.concatenate([v_xy, v_z])
        self.pos = self.pos + 0.5 * (self.vel + vel) * self.dt
        self.vel, self.acc = vel, np.concatenate([a_xy, a_z])
        return out


def kinematic_limit(u: np.ndarray, max_xy: float, max_up: float, max_down: float) -> float:
    """ArduPilot ``kinematic_limit``: the largest magnitude along the unit vector ``u`` whose
    horizontal part stays within ``max_xy`` and vertical part within ``max_up`` / ``max_down``."""
    xy, z = float(math.hypot(u[0], u[1])), float(u[2])
    if xy < 1e-9:
        return max_up if z > 0.0 else max_down
    if abs(z) < 1e-9:
        return max_xy
    vmax = max_up if z > 0.0 else max_down
    return max_xy / xy if abs(z / xy) < vmax / max_xy else abs(vmax / z)


class ArduPilotPilot(_Waypoints):
    """ArduPilot Copter AUTO (``ardupilot``, see :mod:`sim.mission_replay`)."""

    def __init__(
        self,
        route: WaypointRoute,
        params: ArduPilotNavParams,
        gains: MissionGains,
        dt_s: float,
        max_speed_m_s: float,
    ) -> None:
        super().__init__(route, gains, max_speed_m_s)
        self.p, self.dt = params, dt_s
        pts = route.positions_m
        self.units, self.legs = [np.zeros(3)], [SCurve(0.0, 1.0, 1.0, 1.0)]
        for w in range(1, route.n_waypoints):
            d = pts[w] - pts[w - 1]
            length = float(np.linalg.norm(d))
            u = d / length if length > DEGENERATE_LEG_M else np.zeros(3)
            s = float(route.speeds_m_s[w]) or params.wpnav_speed_m_s
            a, az = params.wpnav_accel_m_s2, params.wpnav_accel_z_m_s2
            up, dn = params.wpnav_speed_up_m_s, params.wpnav_speed_dn_m_s
            self.units.append(u)
            self.legs.append(
                SCurve(
                    length,
                    kinematic_limit(u, s, up, dn),
                    kinematic_limit(u, a, az, az),
                    params.wpnav_jerk_m_s3,
                )
            )
        self.leg_t0, self.next_t0, self.prev_t0 = 0.0, math.nan, math.nan
        self._reach(0, 0.0)  # the start is where the vehicle is: its hold delays the departure

    def _leg_state(self, k: int, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        s, v, a = self.legs[k].state(t)
        u = self.units[k]
        return u * s, u * v, u * a

    def _corner_ok(self, k: int, tau: float) -> bool:
        """SCurve::advance_target_along_track's test for starting the next leg now."""
        cur, nxt, rest = self.legs[k], self.legs[k + 1], self.legs[k].duration_s - tau
        if not (tau >= cur.decel_start_s and rest <= nxt.accel_end_s):
            return False
        p1, v1, a1 = self._leg_state(k, tau + 0.5 * rest)
        p2, v2, a2 = self._leg_state(k + 1, 0.5 * rest)
        pos = p1 - self.units[k] * cur.length_m + p2
        acc = a1 + a2
        return bool(
            np.linalg.norm(pos) < self.p.wpnav_radius_m
            and np.linalg.norm(v1 + v2) < min(cur.speed_m_s, nxt.speed_m_s)
            and math.hypot(acc[0], acc[1]) < self.p.corner_accel_m_s2
            and abs(acc[2]) < self.p.wpnav_accel_z_m_s2
        )

    def _advance(self, t: float, p: np.ndarray) -> None:
        r = self.route
        for _ in range(r.n_waypoints + 1):
            k = self.target
            if self.phase == _HOLD and t >= self.hold_until - 1e-9:
                self.phase, self.target, self.leg_t0, self.prev_t0 = _FLY, k + 1, t, math.nan
                continue
            if self.phase != _FLY:
                return
            tau, cur = t - self.leg_t0, self.legs[k]
            fast = k < r.n_waypoints - 1 and r.hold_s[k] <= 0.0
            if fast and math.isnan(self.next_t0) and self._corner_ok(k, tau):
                self.next_t0 = t - self.dt
            blended = not math.isnan(self.next_t0)
            if not (
                (blended and t - self.next_t0 >= cur.duration_s - tau) or tau >= cur.duration_s
            ):
                return
            if fast:  # a fast waypoint is reached when its leg is done: the next one flies on
                self.prev_t0 = self.leg_t0  # its deceleration still runs out (prev_leg)
                self.leg_t0 = self.next_t0 if blended else t
                self.next_t0 = math.nan
                self.reached_s[k], self.target = t, k + 1
                continue
            if np.linalg.norm(p - r.positions_m[k]) > self.p.wpnav_radius_m:
                return  # a stop waypoint also needs the vehicle within WPNAV_RADIUS
            self._reach(k, t)

    def command(self, t: float, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Advance the mission and the S-curves; track their summed target."""
        self._advance(t, p)
        r, k = self.route, self.target
        if self.phase == _DONE and not r.final_hold:
            return _ZERO, _ZERO
        if self.phase != _FLY:
            return self._track(r.positions_m[k], _ZERO, _ZERO, p)
        pos, vel, acc = self._leg_state(k, t - self.leg_t0)
        pos = pos + r.positions_m[k - 1]
        if not math.isnan(self.prev_t0):  # the rest of the previous leg, toward its end
            p0, v0, a0 = self._leg_state(k - 1, t - self.prev_t0)
            end = self.units[k - 1] * self.legs[k - 1].length_m
            pos, vel, acc = pos + p0 - end, vel + v0, acc + a0
        if not math.isnan(self.next_t0):
            p2, v2, a2 = self._leg_state(k + 1, t - self.next_t0)
            pos, vel, acc = pos + p2, vel + v2, acc + a2
        return self._track(pos, vel, acc, p)


def make_pilot(
    model: MissionModel,
    route: WaypointRoute,
    params: NavParams | None,
    gains: MissionGains,
    brake_m_s2: float,
    dt_s: float,
    max_speed_m_s: float = math.inf,
) -> Pilot:
    """The pilot of ``model`` for one vehicle (``params`` of the matching firmware, or None
    for the firmware defaults; ``brake_m_s2`` is used by ``generic`` only, ``max_speed_m_s``
    (the vehicle's limit, capping the position loop) by the firmware models)."""
    if model is MissionModel.PX4:
        if not isinstance(params, Px4NavParams | None):
            raise ReplayInputError("params", f"the px4 model needs Px4NavParams, not {params!r}")
        return Px4Pilot(route, params or Px4NavParams(), gains, dt_s, max_speed_m_s)
    if model is MissionModel.ARDUPILOT:
        if not isinstance(params, ArduPilotNavParams | None):
            raise ReplayInputError(
                "params", f"the ardupilot model needs ArduPilotNavParams, not {params!r}"
            )
        return ArduPilotPilot(route, params or ArduPilotNavParams(), gains, dt_s, max_speed_m_s)
    return GenericPilot(route, gains, brake_m_s2)
