"""``mission`` replay: every vehicle flies its waypoint mission as a multicopter's mission mode.

Input
    One :class:`WaypointRoute` per vehicle (plain arrays, planner-agnostic; the caller turns
    mission items into routes): waypoint targets in order, the first being the start point where
    the vehicle begins at rest (takeoff is taken as done), the cruise speed of the leg ending at
    each waypoint, acceptance radii and hold times. All missions start together at t = 0.

World
    The pybullet DIRECT world of the other modes (:class:`sim.world.World`, d/2 spheres, no
    collision response, no gravity: thrust is taken to cancel it) at a fixed physics rate, with
    the exact zero-order-hold force scheme of :mod:`sim.replay`.

Flight model, per vehicle and physics step (state machine over the waypoints)
    * One force law throughout, a velocity loop ``f = sat(m kv (v_des − v), max_force)``
      (saturation scales the vector down), which cannot overshoot: the speed never exceeds the
      largest commanded speed and the force never the limit. Only ``v_des`` depends on the phase.
    * *Fly* to waypoint w: with ``e`` the vector to it and ``D = ‖e‖``,
      ``v_des = min(S_w, sqrt(V_w² + 2 a_b D)) · e/D`` — the leg's commanded speed ``S_w``,
      capped by a braking profile of deceleration ``a_b = brake_fraction · max_force/m`` down to
      the waypoint's *pass speed* ``V_w``.
    * Pass speeds (computed once per route, backwards from the end): ``V = 0`` at the last
      waypoint and at every waypoint with a hold; elsewhere ``V_w = min(S_w, S_{w+1}, V_turn,
      sqrt(V_{w+1}² + 2 a_b L_{w+1}))`` with ``L`` the next leg's length, so the vehicle can slow
      for what comes after in time. ``V_turn = sqrt(a_b R_w / tan(θ/2))`` for a turn by θ
      between the legs (∞ when straight): the speed at which a turn inscribed in the acceptance
      circle of radius ``R_w`` needs at most ``a_b`` of centripetal acceleration.
    * Waypoint w is reached when the vehicle is within its acceptance radius ``R_w`` (several in
      one step if they are that close). With ``hold_s[w] > 0`` the vehicle then *holds* there
      for ``hold_s[w]``, then flies on. The start point is reached at t = 0, so ``hold_s[0]``
      delays the departure. Position hold is the cascade ``v_des = min(S_max, kx D,
      sqrt(2 a_b D)) · e/D`` (``S_max`` the route's largest commanded speed): in its linear
      range a PD loop with ``kp = kv kx``, ``kd = kv``, critically damped for ``kx = kv/4``
      (the defaults 4 and 1 /s: ω = 2 rad/s), and never faster than commanded even when the
      acceptance radius is large.
    * At the last waypoint the vehicle is *done*: position hold there (``final_hold``), or,
      without ``final_hold``, ``v_des = 0`` (it brakes to rest wherever it stops).
    The run ends ``settle_s`` (2 s) after every vehicle is done, or at the time cap
    ``2·duration + 30 s``; a vehicle that never reached its last waypoint fails ``goal_error``.

Checks (names as in :mod:`sim.validate`, computed by :func:`sim.validate.evaluate`)
    ``separation`` and ``pybullet_crosscheck`` on every physics step, ``max_speed``,
    ``geofence``, and with obstacles ``obstacle_clearance`` and ``obstacle_crosscheck``
    (:mod:`sim.obstacle_check`); ``max_force`` on the produced (saturated) force, the
    unsaturated demand as ``max_demand_ratio``; ``goal_error``: the final distance to the
    plan's goal ≤ max(0.05 d, 0.25 m) *and* every last waypoint reached. ``tracking_error`` is
    the schedule lag — the distance to the plan's position at the same time — and is
    informational (missions give up exact timing); ``per_vehicle`` adds each waypoint's reach
    time and the final arrival delay against the plan's duration. The report's
    ``stream_sha256`` is the hash of the streams the missions were built from and
    ``routes_sha256`` (:func:`routes_sha256`) that of the routes.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from planner.digest import HashedRecord, arrays_sha256
from planner.dynamics import pair_indices
from planner.plan import PlanResult
from planner.trajectory import SetpointStream, SwarmTrajectory
from sim.controller import ControllerGains, saturate
from sim.disturbances import draw
from sim.errors import ReplayInputError
from sim.obstacle_check import ObstacleMeasure, measure_obstacles
from sim.replay import (
    ClosestPointQuery,
    ReplayMode,
    ReplayOptions,
    SimRun,
    check_streams,
    measure_separation,
)
from sim.validate import Check, ValidationReport, _num, evaluate
from sim.world import World

log = logging.getLogger(__name__)

#: Time simulated after every vehicle is done [s].
DEFAULT_SETTLE_S = 2.0
#: The run is cut at ``CAP_FACTOR · duration + CAP_EXTRA_S``.
CAP_FACTOR = 2.0
CAP_EXTRA_S = 30.0
#: Legs shorter than this have no direction (no turn is measured across them) [m].
DEGENERATE_LEG_M = 1e-9

_FLY, _HOLD, _DONE = 0, 1, 2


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


@dataclass(frozen=True)
class WaypointRoute:
    """What one vehicle's mission flies, as plain data in the plan's ENU frame."""

    vehicle_id: str
    positions_m: np.ndarray
    """(W, 3) waypoint targets in order, ENU [m]; the first is the start (at rest)."""
    speeds_m_s: np.ndarray
    """(W,) commanded cruise speed of the leg ending at waypoint w (index 0 unused) [m/s]."""
    acceptance_radius_m: np.ndarray
    """(W,) acceptance radius of each waypoint [m]."""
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
                positive = name == "acceptance_radius_m"
                ok = arr.shape == (len(self.positions_m),)
                reason = f"one number {'>' if positive else '≥'} 0 per waypoint"
                if ok and name == "speeds_m_s":
                    arr[0] = 0.0  # unused
                ok = ok and bool(np.all((arr > 0.0) if positive else (arr >= 0.0)))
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


@dataclass
class MissionValidationReport(ValidationReport):
    """A :class:`ValidationReport` of ``mission`` mode, tied to its routes."""

    routes_sha256: str = ""

    def to_dict(self) -> dict[str, Any]:
        """The ``validation.json`` document plus ``routes_sha256``."""
        return {**super().to_dict(), "routes_sha256": self.routes_sha256}


def pass_speeds(route: WaypointRoute, brake_m_s2: float) -> np.ndarray:
    """(W,) speed at which each waypoint may be passed (see the module docstring) [m/s]."""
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


class _Autopilot:
    """One vehicle's mission state machine (see the module docstring)."""

    def __init__(self, route: WaypointRoute, gains: MissionGains, brake_m_s2: float) -> None:
        self.route, self.brake, self.kx = route, brake_m_s2, gains.position_gain_1_s
        self.pass_speed = pass_speeds(route, brake_m_s2)
        top = float(route.speeds_m_s[1:].max()) if route.n_waypoints > 1 else 0.0
        self.hold_speed = top if top > 0.0 else math.inf
        self.target, self.phase, self.hold_until = 0, _FLY, 0.0
        self.reached_s: list[float | None] = [None] * route.n_waypoints

    def desired_velocity(self, t: float, p: np.ndarray) -> np.ndarray:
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
            return np.zeros(3)
        return e * (speed / gap) if gap > 0.0 else np.zeros(3)


def _check_routes(plan: PlanResult, routes: Sequence[WaypointRoute]) -> None:
    ids = plan.scenario.ids
    if len(routes) != len(ids):
        raise ReplayInputError("routes", f"{len(routes)} routes for {len(ids)} vehicles")
    for i, (r, vid) in enumerate(zip(routes, ids, strict=True)):
        if not isinstance(r, WaypointRoute) or r.vehicle_id != vid:
            found = getattr(r, "vehicle_id", r)
            raise ReplayInputError(f"routes[{i}].vehicle_id", f"{found!r}, expected {vid!r}")


#: The options ``validate_missions`` flies with when given none.
MISSION_OPTIONS = ReplayOptions(mode=ReplayMode.MISSION, settle_s=DEFAULT_SETTLE_S)


def validate_missions(
    plan: PlanResult,
    streams: Sequence[SetpointStream],
    routes: Sequence[WaypointRoute],
    options: ReplayOptions = MISSION_OPTIONS,
    gains: MissionGains | None = None,
) -> MissionValidationReport:
    """Fly ``routes`` in pybullet as missions and check the result (``mode`` ``mission``).

    Args:
        streams: the setpoint streams the routes were built from (hashed, and checked against
            the plan like in the other modes).
        options: ``mode`` must be ``mission``; its physics rate, settle time and disturbances
            apply (wind and force noise; latency and drops have no setpoints to act on).
        gains: the mission autopilot's gains.

    Raises:
        ReplayInputError: inconsistent plan, streams or routes, or options of another mode.
        PhysicsBackendError: pybullet failed.
    """
    start = time.perf_counter()
    if options.mode is not ReplayMode.MISSION:
        raise ReplayInputError(
            "mode", f"validate_missions flies mission mode, not {options.mode.value}"
        )
    check_streams(plan, streams)
    _check_routes(plan, routes)
    gains = gains or MissionGains()
    if options.disturbances.latency_s > 0.0 or options.disturbances.drop_probability > 0.0:
        log.warning("mission mode flies no setpoints: latency and drops are ignored")
    flight = _fly_missions(plan, routes, options, gains)
    run = _sim_run(plan, streams, options, gains, flight)
    duration = plan.scenario.horizon.duration_s
    report = _mission_report(evaluate(plan, streams, run), routes, flight.reached_s, duration)
    log.info(
        "validated mission mode, %d vehicles, %d physics steps in %.2f s: %s",
        plan.scenario.n_vehicles,
        flight.steps,
        time.perf_counter() - start,
        "FAILED " * (not report.passed) + (",".join(report.failed_checks) or "passed"),
    )
    return report


@dataclass(frozen=True)
class _MissionFlight:
    """What the mission flight recorded, trimmed to the steps flown."""

    steps: int
    """Physics steps flown."""
    positions_m: np.ndarray
    """(N, steps + 1, 3) positions, ENU [m]."""
    velocities_m_s: np.ndarray
    """(N, steps + 1, 3) velocities, ENU [m/s]."""
    command_n: np.ndarray
    """(N, steps, 3) commanded (saturated) forces [N]."""
    demand_ratio: np.ndarray
    """(N, steps) demanded force / max force."""
    queries: list[ClosestPointQuery]
    """The physics engine's closest-point queries (separation evidence)."""
    obstacle_measure: ObstacleMeasure | None
    """Closest approaches to the obstacles and pybullet's re-measurements (None without)."""
    reached_s: list[list[float | None]]
    """Per vehicle, the time each waypoint was reached [s] (None: never)."""


def _fly_missions(
    plan: PlanResult, routes: Sequence[WaypointRoute], options: ReplayOptions, gains: MissionGains
) -> _MissionFlight:
    """Fly every route with its autopilot until all are done (+ settle) or the time cap."""
    sc = plan.scenario
    n, d, physics_hz, dist = (
        sc.n_vehicles,
        sc.separation_m,
        options.physics_hz,
        options.disturbances,
    )
    m, fmax = np.asarray(sc.mass_kg, dtype=float), np.asarray(sc.max_force_n, dtype=float)
    h = 1.0 / physics_hz
    cap_steps = int(
        math.ceil((CAP_FACTOR * sc.horizon.duration_s + CAP_EXTRA_S) * physics_hz - 1e-9)
    )
    settle_steps = int(math.ceil(options.settle_s * physics_hz - 1e-9))
    brake = gains.brake_fraction * fmax / m
    pilots = [_Autopilot(r, gains, float(brake[i])) for i, r in enumerate(routes)]
    draws, wind = draw(dist, n, 1, cap_steps), np.asarray(dist.wind_n, dtype=float)[None, :]
    positions, velocities = np.zeros((n, cap_steps + 1, 3)), np.zeros((n, cap_steps + 1, 3))
    command, demand = np.zeros((n, cap_steps, 3)), np.zeros((n, cap_steps))
    pairs, queries = pair_indices(n), list[ClosestPointQuery]()
    best, end_step, f_prev, half = math.inf, None, np.zeros((n, 3)), (h / (2.0 * m))[:, None]
    p0 = np.stack([r.positions_m[0] for r in routes])
    world = World(m, d / 2.0, p0, np.zeros((n, 3)), physics_hz, False, sc.convex_obstacles())
    try:
        for s in range(cap_steps + 1):  # noqa: B007 (s is the last sample after the loop)
            pos, vel_b = world.state()
            vel = vel_b + half * f_prev
            positions[:, s], velocities[:, s] = pos, vel
            best = measure_separation(world, pos, pairs, d, s, best, queries)
            v_des = np.stack([a.desired_velocity(s * h, pos[i]) for i, a in enumerate(pilots)])
            want = m[:, None] * gains.velocity_gain_1_s * (v_des - vel)
            if end_step is None and all(a.phase == _DONE for a in pilots):
                end_step = min(cap_steps, s + settle_steps)
            if s == (cap_steps if end_step is None else end_step):
                break
            demand[:, s] = np.linalg.norm(want, axis=1) / fmax
            command[:, s] = saturate(want, fmax)
            f_now = command[:, s] + wind
            if draws.noise_n is not None:
                f_now = f_now + draws.noise_n[:, s]
            world.step(0.5 * (f_now + f_prev), pos)
            f_prev = f_now
        measure = measure_obstacles(world, positions[:, : s + 1])
    finally:
        world.close()
    return _MissionFlight(
        steps=s,
        positions_m=positions[:, : s + 1],
        velocities_m_s=velocities[:, : s + 1],
        command_n=command[:, :s],
        demand_ratio=demand[:, :s],
        queries=queries,
        obstacle_measure=measure,
        reached_s=[a.reached_s for a in pilots],
    )


def _sim_run(
    plan: PlanResult,
    streams: Sequence[SetpointStream],
    options: ReplayOptions,
    gains: MissionGains,
    flight: _MissionFlight,
) -> SimRun:
    """The flight as a :class:`SimRun`, for the checks shared with the other modes."""
    sc = plan.scenario
    t_s = np.arange(flight.steps + 1) / options.physics_hz
    omega = math.sqrt(gains.velocity_gain_1_s * gains.position_gain_1_s)  # hold's PD equivalent
    hold_pd = ControllerGains(omega, gains.velocity_gain_1_s / (2.0 * omega))
    reference, _, _ = SwarmTrajectory.from_plan(plan).state_at(t_s)
    fmax = np.asarray(sc.max_force_n, dtype=float)
    return SimRun(
        mode=ReplayMode.MISSION,
        physics_hz=options.physics_hz,
        rate_hz=float(streams[0].rate_hz),
        gravity=False,
        ids=list(sc.ids),
        disturbances=options.disturbances,
        gains=hold_pd,
        t_s=t_s,
        positions_m=flight.positions_m,
        velocities_m_s=flight.velocities_m_s,
        reference_m=reference,
        command_n=flight.command_n,
        demand_ratio=flight.demand_ratio,
        feedforward_ratio=np.linalg.norm(flight.command_n, axis=-1) / fmax[:, None],
        max_force_n=fmax,
        max_speed_m_s=sc.max_speed_m_s,
        separation_m=sc.separation_m,
        bounds_m=(
            np.asarray(sc.bounds_m.min, dtype=float),
            np.asarray(sc.bounds_m.max, dtype=float),
        ),
        queries=flight.queries,
        plan_point_steps=None,
        obstacle_measure=flight.obstacle_measure,
    )


def _mission_report(
    base: ValidationReport,
    routes: Sequence[WaypointRoute],
    reached_s: list[list[float | None]],
    duration_s: float,
) -> MissionValidationReport:
    """Adapt evaluate()'s checks to mission mode and add the route facts."""
    unreached = [
        r.vehicle_id for r, times in zip(routes, reached_s, strict=True) if times[-1] is None
    ]
    delays = [None if x[-1] is None else x[-1] - duration_s for x in reached_s]
    known = [x for x in delays if x is not None]
    checks: list[Check] = []
    for c in base.checks:
        if c.name == "max_force":
            c = c.with_changes(details={"basis": "produced force"})
        elif c.name == "goal_error":
            c = c.with_changes(passed=c.passed and not unreached, details={"unreached": unreached})
        elif c.name == "tracking_error":
            delay = _num(max(known)) if known else None
            details = {"basis": "schedule lag", "max_arrival_delay_s": delay}
            c = c.with_changes(passed=True, informational=True, details=details)
        checks.append(c)
    per_vehicle = [
        {
            **pv,
            "waypoints": len(times),
            "waypoints_reached": sum(x is not None for x in times),
            "reached_final_waypoint": times[-1] is not None,
            "waypoint_reached_s": [_num(x) for x in times],
            "arrival_delay_s": _num(delay),
        }
        for pv, times, delay in zip(base.per_vehicle, reached_s, delays, strict=True)
    ]
    doc = {f.name: getattr(base, f.name) for f in fields(ValidationReport)}
    doc.update(checks=checks, per_vehicle=per_vehicle, passed=all(c.passed for c in checks))
    return MissionValidationReport(**doc, routes_sha256=routes_sha256(routes))
