"""``mission`` replay: every vehicle flies its waypoint mission as a multicopter's mission mode.

Input
    One :class:`WaypointRoute` per vehicle (plain arrays, planner-agnostic; the caller turns
    the mission items into routes): waypoint targets in order, the first being the start point
    where the vehicle begins at rest (takeoff is taken as done), the cruise speed of the leg
    ending at each waypoint (its DO_CHANGE_SPEED), acceptance radii (param2) and hold times
    (param1, as stored in the items). All missions start together at t = 0. A *model*
    (:class:`sim.mission_params.MissionModel`) says which firmware flies them, with per-vehicle
    parameters (:mod:`sim.mission_params`); the report records it as ``mission_model`` and each
    vehicle's parameters as ``per_vehicle[i].nav_params``.

World
    The pybullet DIRECT world of the other modes (:class:`sim.world.World`, d/2 spheres, no
    collision response, no gravity: thrust is taken to cancel it) at a fixed physics rate, with
    the exact zero-order-hold force scheme of :mod:`sim.replay`. One force law for every model,
    a velocity loop ``f = sat(m kv (v_want − v), max_force)`` (saturation scales the vector
    down), which cannot overshoot: the speed never exceeds the largest ``v_want``. The firmware
    models generate a target (p*, v*, a*) and track it like a position controller with
    feed-forward: ``v_want = v* + kx (p* − p) + a*/kv`` (so ``f = m (a* + kv (v* + kx (p* −
    p) − v))`` while unsaturated), capped at the vehicle's ``max_speed_m_s``; kv = 4, kx = 1 /s
    by default (critically damped, ω = 2 rad/s) — the same point mass for both firmwares, not
    their tuned MPC_XY_P / PSC_POSXY_P cascades. Simplified: both firmwares read DO_CHANGE_SPEED
    as a *horizontal* speed, so on a climbing leg their 3-D speed may exceed it by 1/cos(slope)
    (and PX4's position loop may exceed it up to MPC_XY_VEL_MAX); the cap hides that — the
    missions should command horizontal speeds. Models live in :mod:`sim.mission_models`.
    Disturbances (:mod:`sim.disturbances`): wind, gusts and force noise add to the produced
    force; the bodies carry the true (dispersed) masses and the produced force saturates at
    the true (dispersed) limit, while the velocity loop keeps the nominal mass, the pilots
    brake with the nominal ``max_force/m``, and they get the noisy position estimate,
    ``command(t, p + e)`` (the velocity is exact); latency and drops have no setpoints.

``px4`` — PX4 multicopter mission (navigator + FlightTaskAuto's ``PositionSmoothing``)
    * Acceptance: waypoint w is reached when the vehicle is within its param2 horizontally
      (``NAV_ACC_RAD`` if param2 is 0) and within ``NAV_MC_ALT_RAD`` vertically
      (``MissionBlock::is_mission_item_reached``). A hold (param1) then waits there.
    * Speed: the leg's DO_CHANGE_SPEED is the cruise (``MPC_XY_CRUISE`` before any). The
      velocity setpoint points from the trajectory's position to the target with the speed of
      ``PositionSmoothing::_getMaxXYSpeed`` = ``computeXYSpeedFromWaypoints<3>``: the speed
      from which the jerk-limited braking of ``computeMaxSpeedFromDistance``
      (``MPC_ACC_HOR``, ``MPC_JERK_AUTO``, TrajMath.hpp) still reaches the corner speed
      ``sqrt(MPC_XY_TRAJ_P·MPC_ACC_HOR·min(R, L)·tan(α/2))`` of ``computeMaxSpeedInWaypoint``
      (α the angle at the waypoint between the legs, R its acceptance radius, L the next
      leg's horizontal length: ``computeXYSpeedAtWaypoint``), zero at the last waypoint and at
      holds. Vertical (``_getMaxZSpeed``): braking within ``MPC_ACC_UP/DOWN_MAX`` and
      ``MPC_JERK_AUTO`` to the target's altitude, arriving at the speed of a turn of radius
      ``NAV_MC_ALT_RAD`` in the path's vertical plane when the altitude keeps changing after it
      (0 when it does not), within ``MPC_Z_V_AUTO_UP/DN``; then ``clampToXYNorm`` /
      ``clampToZNorm`` (one 3-D direction, the slower axis limiting the other). This is the
      newer PositionSmoothing as read; PX4 v1.14 stops at every waypoint where the altitude
      changes by ``NAV_MC_ALT_RAD`` or more (``has_reached_altitude``), which the model does
      not do. The vertical turn uses the unrolled path (horizontal distance along the legs)
      where PX4 uses the norms of the positions' horizontal parts.
    * Trajectory: the setpoint velocity follows that target jerk-limited
      (:func:`sim.scurve.jerk_limited_step`): acceleration ≤ ``MPC_ACC_HOR`` and jerk ≤
      ``MPC_JERK_AUTO`` as *horizontal vector norms*, vertical ≤ ``MPC_ACC_UP/DOWN_MAX``.
    * Simplified: PX4's ``VelocitySmoothing`` runs per axis with time-synchronised x/y (its
      diagonal acceleration may reach √2·MPC_ACC_HOR) and computes exact T1-T3 jerk phases;
      the model limits the vector norm with a greedy jerk-limited follower. Not modelled: the
      line-following cross-track correction and crossing point (``_getCrossingPoint``), the
      trajectory slow-down when the vehicle lags (``MPC_XY_ERR_MAX``), yaw (``MPC_YAW_MODE``).
      Source read: src/lib/motion_planning/PositionSmoothing.cpp (``_getMaxXYSpeed``,
      ``_getMaxZSpeed``), TrajectoryConstraints.hpp (``computeStartXYSpeedFromWaypoints``,
      ``computeXYSpeedFromWaypoints``), src/lib/mathlib/math/TrajMath.hpp.

``ardupilot`` — ArduPilot Copter AUTO (AP_Mission + AC_WPNav S-curves)
    * param2 is ignored: AP_Mission keeps only param1 (hold, whole seconds as stored) of a
      Copter NAV_WAYPOINT. Every leg is a rest-to-rest S-curve (:class:`sim.scurve.SCurve`)
      with the speed, acceleration and jerk ``kinematic_limit``-ed along the leg from the leg's
      DO_CHANGE_SPEED (``WPNAV_SPEED`` before any) / ``WPNAV_SPEED_UP`` / ``WPNAV_SPEED_DN``,
      ``WPNAV_ACCEL`` / ``WPNAV_ACCEL_Z`` and ``WPNAV_JERK``.
    * Corners (``SCurve::advance_target_along_track``): at a waypoint without a hold that is
      not the last, the next leg's S-curve starts — superposed on this one's deceleration —
      at the first step where this leg decelerates, its remaining time is at most the next
      leg's acceleration time, and at the turn's midpoint the target is within
      ``WPNAV_RADIUS`` of the waypoint, slower than both legs' speed limits, with horizontal
      acceleration below ``WPNAV_ACCEL_C`` (2·WPNAV_ACCEL if 0) and vertical below
      ``WPNAV_ACCEL_Z``. Such a waypoint is reached when the blend has passed its middle; a
      stop waypoint (hold, last) when its S-curve has ended *and* the vehicle is within
      ``WPNAV_RADIUS`` (``AC_WPNav::advance_wp_target_along_track``).
    * Simplified: jerk switches instantly (ArduPilot ramps it as a raised cosine limited by
      the snap from ``ATC_INPUT_TC``); DO_CHANGE_SPEED applies to the whole leg after it
      (ArduPilot re-plans the running leg in flight); not modelled: the S-curve time scaling
      when the vehicle lags (``_track_scalar_dt``), arc corners of newer releases, splines,
      yaw (``WP_YAW_BEHAVIOR``). Source read: libraries/AC_WPNav/AC_WPNav.cpp,
      libraries/AP_Math/SCurve.cpp (``advance_target_along_track``, ``add_segments``).

``generic`` — firmware-neutral (the API default; evidence for neither firmware)
    * The velocity law alone (``a_ff = 0``). *Fly* to waypoint w: ``v_want = min(S_w,
      sqrt(V_w² + 2 a_b D)) · e/D`` (``e`` the vector to it, ``D = ‖e‖``, ``a_b =
      brake_fraction · max_force/m``) down to the *pass speed* ``V_w`` (computed backwards:
      0 at the last waypoint and at holds, else ``min(S_w, S_{w+1}, V_turn, sqrt(V_{w+1}² +
      2 a_b L_{w+1}))``, ``V_turn = sqrt(a_b R_w / tan(θ/2))`` for a turn by θ inscribed in
      the acceptance circle). Reached within ``R_w``; holds wait; position hold is
      ``v_want = min(S_max, kx D, sqrt(2 a_b D)) · e/D``.

Every model: the start point is reached at t = 0 (``hold_s[0]`` delays the departure); at the
last waypoint the vehicle is *done* and holds position (``final_hold``) or, without it, brakes
to rest wherever it stops. The run ends ``settle_s`` (2 s) after every vehicle is done, or at
the time cap ``2·duration + 30 s``; a vehicle that never reached its last waypoint fails
``goal_error``.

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

from planner.dynamics import pair_indices
from planner.plan import PlanResult
from planner.trajectory import SetpointStream, SwarmTrajectory
from sim.controller import ControllerGains, saturate
from sim.disturbances import draw
from sim.errors import ReplayInputError
from sim.mission_models import Pilot, make_pilot, pass_speeds
from sim.mission_params import (
    ArduPilotNavParams,
    MissionModel,
    NavParams,
    Px4NavParams,
    params_doc,
)
from sim.mission_route import MissionGains, WaypointRoute, routes_sha256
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

__all__ = [
    "MISSION_OPTIONS",
    "MissionGains",
    "MissionModel",
    "MissionValidationReport",
    "WaypointRoute",
    "pass_speeds",
    "routes_sha256",
    "validate_missions",
]


@dataclass
class MissionValidationReport(ValidationReport):
    """A :class:`ValidationReport` of ``mission`` mode, tied to its routes and its model."""

    routes_sha256: str = ""
    mission_model: MissionModel = MissionModel.GENERIC
    """The mission-mode model the routes were flown with."""

    def to_dict(self) -> dict[str, Any]:
        """The ``validation.json`` document plus ``routes_sha256`` and ``mission_model``."""
        return {
            **super().to_dict(),
            "routes_sha256": self.routes_sha256,
            "mission_model": self.mission_model.value,
        }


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
    model: MissionModel = MissionModel.GENERIC,
    params: Sequence[NavParams | None] | None = None,
) -> MissionValidationReport:
    """Fly ``routes`` in pybullet as missions and check the result (``mode`` ``mission``).

    Args:
        streams: the setpoint streams the routes were built from (hashed, and checked against
            the plan like in the other modes).
        options: ``mode`` must be ``mission``; its physics rate, settle time and disturbances
            apply (wind, gusts, force noise, position noise, mass and thrust dispersion;
            latency and drops have no setpoints to act on).
        gains: the position/velocity loop gains (and the ``generic`` model's braking share).
        model: which firmware's mission mode to fly (recorded as ``mission_model``).
        params: per vehicle (plan order), the parameters of ``model``'s firmware, as the
            vehicle will have them set; None (or a None entry): the firmware's defaults.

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
    nav = _nav_params(plan, model, params)
    flight = _fly_missions(
        plan, routes, options, gains, _pilots(plan, routes, options, gains, model, nav)
    )
    run = _sim_run(plan, streams, options, gains, flight)
    duration = plan.scenario.horizon.duration_s
    report = _mission_report(evaluate(plan, streams, run), routes, flight.reached_s, duration)
    report.mission_model = model
    for row, p in zip(report.per_vehicle, nav, strict=True):
        row["nav_params"] = params_doc(p)
    log.info(
        "validated mission mode (%s model), %d vehicles, %d physics steps in %.2f s: %s",
        model.value,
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
    true_mass_kg: np.ndarray
    """(N,) the bodies' true masses (mass dispersion) [kg]."""
    true_max_force_n: np.ndarray
    """(N,) the true force limits the produced force is saturated at [N]."""


def _nav_params(
    plan: PlanResult, model: MissionModel, params: Sequence[NavParams | None] | None
) -> list[NavParams | None]:
    """Each vehicle's firmware parameters: as given, else the firmware's defaults."""
    n = plan.scenario.n_vehicles
    if params is None:
        params = [_default_params(model)] * n
    if len(params) != n:
        raise ReplayInputError("params", f"{len(params)} parameter sets for {n} vehicles")
    return [p if p is not None else _default_params(model) for p in params]


def _default_params(model: MissionModel) -> NavParams | None:
    if model is MissionModel.PX4:
        return Px4NavParams()
    if model is MissionModel.ARDUPILOT:
        return ArduPilotNavParams()
    return None


def _pilots(
    plan: PlanResult,
    routes: Sequence[WaypointRoute],
    options: ReplayOptions,
    gains: MissionGains,
    model: MissionModel,
    nav: Sequence[NavParams | None],
) -> list[Pilot]:
    sc = plan.scenario
    brake = (
        gains.brake_fraction
        * np.asarray(sc.max_force_n, dtype=float)
        / np.asarray(sc.mass_kg, dtype=float)
    )
    h, vmax = 1.0 / options.physics_hz, np.asarray(sc.max_speed_m_s, dtype=float)
    return [
        make_pilot(model, r, nav[i], gains, float(brake[i]), h, float(vmax[i]))
        for i, r in enumerate(routes)
    ]


def _fly_missions(
    plan: PlanResult,
    routes: Sequence[WaypointRoute],
    options: ReplayOptions,
    gains: MissionGains,
    pilots: Sequence[Pilot],
) -> _MissionFlight:
    """Fly every route with its autopilot until all are done (+ settle) or the time cap."""
    sc, physics_hz, dist = plan.scenario, options.physics_hz, options.disturbances
    n, d, h = sc.n_vehicles, sc.separation_m, 1.0 / physics_hz
    m, fmax = np.asarray(sc.mass_kg, dtype=float), np.asarray(sc.max_force_n, dtype=float)
    cap_steps = int(
        math.ceil((CAP_FACTOR * sc.horizon.duration_s + CAP_EXTRA_S) * physics_hz - 1e-9)
    )
    settle_steps = int(math.ceil(options.settle_s * physics_hz - 1e-9))
    draws, wind = draw(dist, n, 1, cap_steps, h), np.asarray(dist.wind_n, dtype=float)[None, :]
    m_true, f_true = draws.true_mass_kg(m), draws.true_max_force_n(fmax)
    positions, velocities = np.zeros((n, cap_steps + 1, 3)), np.zeros((n, cap_steps + 1, 3))
    command, demand = np.zeros((n, cap_steps, 3)), np.zeros((n, cap_steps))
    pairs, queries = pair_indices(n), list[ClosestPointQuery]()
    best, end_step, f_prev = math.inf, None, np.zeros((n, 3))
    half = (h / (2.0 * m_true))[:, None]
    p0 = np.stack([r.positions_m[0] for r in routes])
    world = World(m_true, d / 2.0, p0, np.zeros((n, 3)), physics_hz, False, sc.convex_obstacles())
    try:
        for s in range(cap_steps + 1):  # noqa: B007 (s is the last sample after the loop)
            pos, vel_b = world.state()
            vel = vel_b + half * f_prev
            positions[:, s], velocities[:, s] = pos, vel
            best = measure_separation(world, pos, pairs, d, s, best, queries)
            seen = draws.sensed(pos, s)  # the pilots' position estimate
            cmds = [a.command(s * h, seen[i]) for i, a in enumerate(pilots)]
            v_des, a_ff = np.stack([c[0] for c in cmds]), np.stack([c[1] for c in cmds])
            want = gains.demand(m[:, None], v_des, a_ff, vel)
            if end_step is None and all(a.done for a in pilots):
                end_step = min(cap_steps, s + settle_steps)
            if s == (cap_steps if end_step is None else end_step):
                break
            demand[:, s] = np.linalg.norm(want, axis=1) / fmax
            command[:, s] = saturate(want, f_true)
            f_now = draws.add_forces(command[:, s] + wind, s)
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
        true_mass_kg=m_true,
        true_max_force_n=f_true,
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
        true_mass_kg=flight.true_mass_kg,
        true_max_force_n=flight.true_max_force_n,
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
