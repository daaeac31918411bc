"""Headless pybullet replay of a plan's setpoint streams: one point-mass sphere per UAV.

World
    pybullet in DIRECT mode, one rigid sphere of radius d/2 and the scenario's mass per vehicle,
    a fixed physics step ``h = 1/physics_hz`` with one sub-step, no damping, no sleeping, and no
    gravity unless ``gravity=True`` (then the vehicles must produce ``m g`` of thrust on +z out
    of the same force limit). Sphere-sphere collision response is off (collision group and mask
    0), so overlapping spheres pass through each other and never disturb the check, while
    ``getClosestPoints`` still measures them (it ignores the filters). The scenario's obstacles
    are static bodies of the same world, also without collision response
    (:mod:`sim.obstacle_bodies`); once the flight is over every sample is measured against them
    (:mod:`sim.obstacle_check`).

Exact zero-order-hold physics on bullet's integrator
    Bullet integrates semi-implicitly, ``v ← v + h F/m; p ← p + h v``, which under a constant
    force overshoots the exact ``p + h v + h² F/(2m)`` by ``h² F/(2m)`` every step. Keeping the
    body's velocity offset by half a step, ``v_bullet = v − h F_prev/(2m)`` (``F_prev`` the force
    of the step just finished), turns semi-implicit Euler into the leapfrog scheme, which is exact
    for a force held over each physics step. Keeping the offset right when the force changes
    from ``F_prev`` to ``F`` needs the impulse ``−h (F − F_prev)/2`` on top of ``F``, i.e. bullet
    is given ``(F + F_prev)/2`` for that step (``F_prev = 0`` at t = 0, where the body starts
    with the true velocity). In ``forces`` mode the force only changes at plan points, so a zoh
    plan is reproduced to rounding error; the true velocity is read back as
    ``v_bullet + h F_prev/(2m)``. The physics itself is untouched: an euler plan, whose positions
    assume ``p_{k+1} = p_k + ΔT v_k``, drifts from the same forces by about ``ΔT² f/(2m)`` per step.

Disturbances (:mod:`sim.disturbances`): wind, gusts and noise add to the produced force, saturated
at the true (dispersed) limit (``forces``: only under thrust dispersion); m above is the body's
true (dispersed) mass; the ``track`` controller uses the nominal mass and the noisy position.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from enum import Enum

import numpy as np

from planner.dynamics import pair_indices
from planner.plan import PlanResult
from planner.scenario import Scenario
from planner.trajectory import SetpointStream, SwarmTrajectory
from sim.controller import (
    GRAVITY_M_S2,
    ControllerGains,
    demanded_force,
    held_samples,
    references,
    saturate,
)
from sim.disturbances import DisturbanceDraws, Disturbances, draw
from sim.errors import ReplayInputError
from sim.obstacle_check import ObstacleMeasure, measure_obstacles
from sim.world import World

log = logging.getLogger(__name__)

DEFAULT_PHYSICS_HZ = 240.0
MIN_PHYSICS_HZ = 10.0
MAX_PHYSICS_HZ = 10_000.0
#: Pairs closer than ``d·(1 + NEAR_FACTOR)`` are measured by pybullet on that physics step.
NEAR_FACTOR = 0.05
#: Allowed disagreement between numpy's and pybullet's centre distance [m].
CROSSCHECK_TOL_M = 1e-6


class ReplayMode(str, Enum):
    """How the vehicles are driven through the plan."""

    #: Open loop: the plan's force f_k is held over step k (exact zoh physics); no feedback, no
    #: setpoints. Shows how the plan's own model differs from physics (``max_model_drift_m``).
    FORCES = "forces"
    #: Closed loop (default): each vehicle's PD position controller tracks its received setpoint
    #: stream under the force limit, like an autopilot flying the mission.
    TRACK = "track"
    #: Waypoint missions: each vehicle flies its mission items (waypoints, speeds, acceptance
    #: radii, holds) like a multicopter's mission mode; see :mod:`sim.mission_replay`
    #: (``validate_missions``), which needs the routes — :func:`replay` does not fly this mode.
    MISSION = "mission"


@dataclass
class ClosestPointQuery:
    """One pybullet ``getClosestPoints`` measurement next to numpy's."""

    step: int
    i: int
    j: int
    numpy_m: float
    """Centre distance from the positions read back [m]."""
    pybullet_m: float | None
    """Centre distance ``d + contactDistance`` reported by pybullet [m]; None if none returned."""

    def agrees(self, separation_m: float) -> bool:
        """Same distance within 1e-6 m and the same contact verdict (distance < d)."""
        if self.pybullet_m is None:
            return False
        if abs(self.pybullet_m - self.numpy_m) > CROSSCHECK_TOL_M:
            return False
        if abs(self.numpy_m - separation_m) <= CROSSCHECK_TOL_M:
            return True
        return (self.pybullet_m < separation_m) == (self.numpy_m < separation_m)


@dataclass
class SimRun:
    """Time series of one replay at every physics step (sample n at ``t_s[n] = n·h``)."""

    mode: ReplayMode
    physics_hz: float
    rate_hz: float
    gravity: bool
    ids: list[str]
    disturbances: Disturbances
    gains: ControllerGains
    t_s: np.ndarray
    """(S+1,) times [s]."""
    positions_m: np.ndarray
    """(N, S+1, 3) simulated positions, ENU [m]."""
    velocities_m_s: np.ndarray
    """(N, S+1, 3) simulated (true) velocities [m/s]."""
    reference_m: np.ndarray
    """(N, S+1, 3) the plan's continuous position at the same times [m]."""
    command_n: np.ndarray
    """(N, S, 3) force the vehicle produced on each step (thrust, saturated at its true limit),
    without wind, gusts and noise [N]."""
    demand_ratio: np.ndarray
    """(N, S) unsaturated controller demand / limit (forces mode: the applied force / limit)."""
    feedforward_ratio: np.ndarray
    """(N, S) force the reference needs, ``‖m a_ref + m g ẑ‖`` / limit."""
    max_force_n: np.ndarray
    max_speed_m_s: np.ndarray
    separation_m: float
    """d [m]."""
    bounds_m: tuple[np.ndarray, np.ndarray]
    """Geofence ``(min (3,), max (3,))`` [m]."""
    queries: list[ClosestPointQuery] = field(default_factory=list)
    plan_point_steps: np.ndarray | None = None
    """(K,) physics sample index of each plan point (forces mode), else None."""
    obstacle_measure: ObstacleMeasure | None = None
    """Every vehicle's closest approach to every obstacle, and pybullet's re-measurements
    (:mod:`sim.obstacle_check`); None without obstacles."""
    true_mass_kg: np.ndarray | None = None
    """(N,) the bodies' true masses (mass dispersion) [kg]; None: not recorded."""
    true_max_force_n: np.ndarray | None = None
    """(N,) the true force limits the produced force is saturated at [N]; None: not recorded."""

    @property
    def speeds_m_s(self) -> np.ndarray:
        """(N, S+1) speeds [m/s]."""
        return np.linalg.norm(self.velocities_m_s, axis=-1)

    @property
    def speed_ratio(self) -> np.ndarray:
        """(N, S+1) speed / limit."""
        return self.speeds_m_s / self.max_speed_m_s[:, None]

    @property
    def force_ratio(self) -> np.ndarray:
        """(N, S) produced force / limit."""
        return np.linalg.norm(self.command_n, axis=-1) / self.max_force_n[:, None]

    @property
    def tracking_error_m(self) -> np.ndarray:
        """(N, S+1) distance to the plan's continuous position [m]."""
        return np.linalg.norm(self.positions_m - self.reference_m, axis=-1)


def check_streams(plan: PlanResult, streams: Sequence[SetpointStream]) -> None:
    """Raise :class:`ReplayInputError` unless ``streams`` are one per vehicle on a common clock
    that spans the plan."""
    if not plan.has_trajectories:
        raise ReplayInputError("plan", f"has no trajectories (status {plan.status.value})")
    sc = plan.scenario
    if len(streams) != sc.n_vehicles:
        raise ReplayInputError("streams", f"{len(streams)} streams for {sc.n_vehicles} vehicles")
    t0 = np.asarray(streams[0].t_s, dtype=float)
    for i, (s, vid) in enumerate(zip(streams, sc.ids, strict=True)):
        if s.vehicle_id != vid:
            raise ReplayInputError(
                f"streams[{i}].vehicle_id", f"{s.vehicle_id!r}, expected {vid!r}"
            )
        if s.rate_hz != streams[0].rate_hz:
            raise ReplayInputError(f"streams[{i}].rate_hz", "differs from streams[0]")
        t = np.asarray(s.t_s, dtype=float)
        if t.shape != t0.shape or not np.array_equal(t, t0):
            raise ReplayInputError(f"streams[{i}].t_s", "differs from streams[0].t_s")
        for name in ("position_m", "velocity_m_s", "acceleration_m_s2"):
            arr = np.asarray(getattr(s, name), dtype=float)
            if arr.shape != (len(t), 3) or not np.all(np.isfinite(arr)):
                raise ReplayInputError(
                    f"streams[{i}].{name}", f"expected {len(t)}×3 finite numbers"
                )
    if t0.ndim != 1 or len(t0) < 2 or t0[0] != 0.0 or np.any(np.diff(t0) <= 0.0):
        raise ReplayInputError("streams[0].t_s", "must increase from 0")
    if abs(t0[-1] - sc.horizon.duration_s) > 1e-9 * max(1.0, sc.horizon.duration_s):
        raise ReplayInputError(
            "streams[0].t_s", f"ends at {t0[-1]:g} s, the plan at {sc.horizon.duration_s:g} s"
        )


def steps_per_plan_step(dt_s: float, physics_hz: float) -> int:
    """Physics steps in one plan step; :class:`ReplayInputError` unless a whole number."""
    ratio = dt_s * physics_hz
    whole = round(ratio)
    if whole < 1 or abs(ratio - whole) > 1e-9 * max(1.0, ratio):
        raise ReplayInputError(
            "physics_hz",
            f"plan step {dt_s:g} s is not a whole number of physics steps of 1/{physics_hz:g} s"
            f" ({ratio:g}); choose physics_hz so that dt_s·physics_hz is an integer",
        )
    return int(whole)


def measure_separation(
    world: World,
    pos: np.ndarray,
    pairs: tuple[np.ndarray, np.ndarray],
    d: float,
    step: int,
    best: float,
    queries: list[ClosestPointQuery],
) -> float:
    """numpy separation of every pair; pybullet on near pairs and a new running minimum."""
    ii, jj = pairs
    if not len(ii):
        return best
    sep = np.linalg.norm(pos[ii] - pos[jj], axis=1)
    q_min = int(np.argmin(sep))
    near = set(np.flatnonzero(sep < d * (1.0 + NEAR_FACTOR)).tolist())
    if sep[q_min] < best:
        best = float(sep[q_min])
        near.add(q_min)
    for q in sorted(near):
        a, b = int(ii[q]), int(jj[q])
        queries.append(
            ClosestPointQuery(
                step, a, b, float(sep[q]), world.centre_distance(a, b, sep[q], d / 2.0)
            )
        )
    return best


def _checked_mode(
    mode: ReplayMode | str, physics_hz: float, settle_s: float, gravity: bool
) -> ReplayMode:
    """The replay mode, after checking it and the physics rate and settle time."""
    try:
        mode = ReplayMode(mode)
    except ValueError:
        raise ReplayInputError(
            "mode", f"{mode!r} is not one of {', '.join(m.value for m in ReplayMode)}"
        ) from None
    if mode is ReplayMode.MISSION and gravity:
        raise ReplayInputError("gravity", "mission mode flies without gravity")
    if not (math.isfinite(physics_hz) and MIN_PHYSICS_HZ <= physics_hz <= MAX_PHYSICS_HZ):
        raise ReplayInputError(
            "physics_hz", f"{physics_hz:g} outside {MIN_PHYSICS_HZ:g}–{MAX_PHYSICS_HZ:g} Hz"
        )
    if not (math.isfinite(settle_s) and settle_s >= 0.0):
        raise ReplayInputError("settle_s", f"{settle_s!r} must be finite and ≥ 0")
    return mode


@dataclass(frozen=True)
class ReplayOptions:
    """How a plan is replayed in pybullet; checked once, when made.

    :func:`replay` flies ``track`` and ``forces``;
    :func:`sim.mission_replay.validate_missions` flies ``mission`` (physics rate,
    disturbances and settle time apply there; the tracking gains and gravity do not).

    Raises:
        ReplayInputError: an unknown mode, a physics rate outside
            :data:`MIN_PHYSICS_HZ`–:data:`MAX_PHYSICS_HZ`, a negative or non-finite settle
            time, gravity in ``mission`` mode.
    """

    mode: ReplayMode = ReplayMode.TRACK
    """``track``: fly the setpoint streams; ``forces``: apply the plan's forces; ``mission``:
    fly waypoint routes as an autopilot's mission mode would."""
    physics_hz: float = DEFAULT_PHYSICS_HZ
    """pybullet step rate [Hz]."""
    disturbances: Disturbances = field(default_factory=Disturbances)
    """Seeded wind, gusts, noise, latency, drops and dispersions (:mod:`sim.disturbances`)."""
    gravity: bool = False
    """Simulate gravity (the controller then adds the hover force)."""
    gains: ControllerGains = field(default_factory=ControllerGains)
    """The tracking controller's gains (``track``)."""
    settle_s: float = 0.0
    """Extra time after the stream ends, holding the last setpoint (``track``) [s]."""

    def __post_init__(self) -> None:
        physics_hz = float(self.physics_hz)
        mode = _checked_mode(self.mode, physics_hz, self.settle_s, self.gravity)
        object.__setattr__(self, "mode", mode)
        object.__setattr__(self, "physics_hz", physics_hz)

    def with_disturbances(self, disturbances: Disturbances) -> ReplayOptions:
        """The same options with other disturbances (e.g. another Monte Carlo seed)."""
        return replace(self, disturbances=disturbances)


@dataclass
class _Schedule:
    """What a replay flies at each physics step, before any step is taken."""

    n_steps: int
    """Physics steps."""
    plan_steps: np.ndarray | None
    """(K,) physics step of each plan point (``forces`` only)."""
    p0_m: np.ndarray
    """(N, 3) initial positions [m]."""
    v0_m_s: np.ndarray
    """(N, 3) initial velocities [m/s]."""
    command_n: np.ndarray
    """(N, S, 3) commanded forces (``track``: filled in by the loop) [N]."""
    demand_ratio: np.ndarray
    """(N, S) demanded force / max force (``track``: filled in by the loop)."""
    feedforward_ratio: np.ndarray
    """(N, S) feed-forward (or plan) force / max force."""
    references: tuple[np.ndarray, np.ndarray, np.ndarray] | None
    """``track``: (N, S, 3) reference position, velocity and acceleration of the controller."""


def _schedule(
    plan: PlanResult,
    streams: Sequence[SetpointStream],
    mode: ReplayMode,
    physics_hz: float,
    settle_s: float,
    dist: Disturbances,
    gains: ControllerGains,
    hover: np.ndarray,
) -> tuple[_Schedule, DisturbanceDraws]:
    """The replay's schedule and its disturbance draws."""
    sc = plan.scenario
    n, m, fmax = sc.n_vehicles, sc.mass_kg, sc.max_force_n
    t_samples = np.asarray(streams[0].t_s, dtype=float)
    sp_p = np.stack([np.asarray(s.position_m, dtype=float) for s in streams])
    sp_v = np.stack([np.asarray(s.velocity_m_s, dtype=float) for s in streams])
    sp_a = np.stack([np.asarray(s.acceleration_m_s2, dtype=float) for s in streams])
    if mode is ReplayMode.FORCES:
        per = steps_per_plan_step(sc.horizon.dt_s, physics_hz)
        n_steps = (sc.horizon.steps - 1) * per
        if dist.latency_s or dist.drop_probability or dist.position_noise_std_m:
            log.warning("forces mode is open loop: latency, drops, position noise are ignored")
        draws = draw(dist, n, len(t_samples), n_steps, 1.0 / physics_hz)
        command = plan.forces_n[:, np.arange(n_steps) // per] + hover[:, None, :]  # (N, S, 3)
        demand = np.linalg.norm(command, axis=-1) / fmax[:, None]
        if draws.thrust_factor is not None:  # clipped at the true limit
            command = saturate(command, draws.true_max_force_n(fmax)[:, None])
        sched = _Schedule(
            n_steps,
            np.arange(sc.horizon.steps) * per,
            plan.positions_m[:, 0],
            plan.velocities_m_s[:, 0],
            command,
            demand,
            demand.copy(),
            None,
        )
        return sched, draws
    n_steps = int(math.ceil((sc.horizon.duration_s + settle_s) * physics_hz - 1e-9))
    draws = draw(dist, n, len(t_samples), n_steps, 1.0 / physics_hz)
    t = np.arange(n_steps) * (1.0 / physics_hz)
    index, age = held_samples(t, t_samples, draws.received, dist.latency_s)
    p_ref, v_ref, a_ref = references(sp_p, sp_v, sp_a, index, age, gains)
    ff = m[:, None, None] * a_ref + hover[:, None, :]
    sched = _Schedule(
        n_steps,
        None,
        sp_p[:, 0],
        sp_v[:, 0],
        np.zeros((n, n_steps, 3)),
        np.zeros((n, n_steps)),
        np.linalg.norm(ff, axis=-1) / fmax[:, None],
        (p_ref, v_ref, a_ref),
    )
    return sched, draws


def replay(
    plan: PlanResult,
    streams: Sequence[SetpointStream],
    options: ReplayOptions | None = None,
) -> SimRun:
    """Fly ``streams`` (``track``) or the plan's forces (``forces``) in pybullet.

    Raises:
        ReplayInputError: inconsistent streams, ``mission`` mode, or (``forces``) a plan step
            that is not a whole number of physics steps (the options are checked when made).
        PhysicsBackendError: pybullet failed.
    """
    opts = options or ReplayOptions()
    if opts.mode is ReplayMode.MISSION:
        raise ReplayInputError(
            "mode",
            "mission mode flies waypoint routes, not streams: use "
            "sim.mission_replay.validate_missions",
        )
    mode, physics_hz, gravity, gains = opts.mode, opts.physics_hz, opts.gravity, opts.gains
    dist, settle_s = opts.disturbances, opts.settle_s
    check_streams(plan, streams)
    sc = plan.scenario
    hover = np.zeros((sc.n_vehicles, 3))
    if gravity:
        hover[:, 2] = sc.mass_kg * GRAVITY_M_S2
    sched, draws = _schedule(plan, streams, mode, physics_hz, settle_s, dist, gains, hover)
    t = np.arange(sched.n_steps + 1) * (1.0 / physics_hz)
    positions, velocities, queries, measure = _fly(
        sc, sched, draws, physics_hz, gravity, gains, hover, np.asarray(dist.wind_n, dtype=float)
    )
    reference, _, _ = SwarmTrajectory.from_plan(plan).state_at(t)
    return SimRun(
        mode=mode,
        physics_hz=physics_hz,
        rate_hz=float(streams[0].rate_hz),
        gravity=gravity,
        ids=list(sc.ids),
        disturbances=dist,
        gains=gains,
        t_s=t,
        positions_m=positions,
        velocities_m_s=velocities,
        reference_m=reference,
        command_n=sched.command_n,
        demand_ratio=sched.demand_ratio,
        feedforward_ratio=sched.feedforward_ratio,
        max_force_n=sc.max_force_n,
        max_speed_m_s=sc.max_speed_m_s,
        separation_m=sc.separation_m,
        bounds_m=(
            np.asarray(sc.bounds_m.min, dtype=float),
            np.asarray(sc.bounds_m.max, dtype=float),
        ),
        queries=queries,
        plan_point_steps=sched.plan_steps,
        obstacle_measure=measure,
        true_mass_kg=draws.true_mass_kg(sc.mass_kg),
        true_max_force_n=draws.true_max_force_n(sc.max_force_n),
    )


def _fly(
    sc: Scenario,
    sched: _Schedule,
    draws: DisturbanceDraws,
    physics_hz: float,
    gravity: bool,
    gains: ControllerGains,
    hover: np.ndarray,
    wind_n: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, list[ClosestPointQuery], ObstacleMeasure | None]:
    """Step the pybullet world through ``sched``; positions, velocities, contact queries and
    the obstacle measurements (:func:`sim.obstacle_check.measure_obstacles`).

    ``track`` fills in ``sched.command_n`` and ``sched.demand_ratio`` as it goes.
    """
    n, n_steps = sc.n_vehicles, sched.n_steps
    m, fmax = sc.mass_kg, sc.max_force_n
    m_true, f_true = draws.true_mass_kg(m), draws.true_max_force_n(fmax)
    h = 1.0 / physics_hz
    g_force = -hover * (m_true / m)[:, None]  # gravity on each true body [N] (bullet applies it)
    ii, jj = pair_indices(n)
    d = sc.separation_m
    positions = np.zeros((n, n_steps + 1, 3))
    velocities = np.zeros((n, n_steps + 1, 3))
    queries: list[ClosestPointQuery] = []
    best = math.inf
    f_prev = np.zeros((n, 3))  # physical force of the previous step (0 before t = 0)
    half = (h / (2.0 * m_true))[:, None]
    wind = wind_n[None, :]
    obstacles = sc.convex_obstacles()
    world = World(m_true, d / 2.0, sched.p0_m, sched.v0_m_s, physics_hz, gravity, obstacles)
    try:
        for s in range(n_steps + 1):
            pos, vel_b = world.state()
            vel = vel_b + half * f_prev
            positions[:, s], velocities[:, s] = pos, vel
            best = measure_separation(world, pos, (ii, jj), d, s, best, queries)
            if s == n_steps:
                break
            if sched.references is not None:
                p_ref, v_ref, a_ref = sched.references
                p_seen = draws.sensed(pos, s)
                want = demanded_force(
                    m, p_seen, vel, p_ref[:, s], v_ref[:, s], a_ref[:, s], gains, hover
                )
                sched.demand_ratio[:, s] = np.linalg.norm(want, axis=1) / fmax
                sched.command_n[:, s] = saturate(want, f_true)
            f_now = draws.add_forces(sched.command_n[:, s] + wind + g_force, s)
            world.step(0.5 * (f_now + f_prev) - g_force, pos)
            f_prev = f_now
        measure = measure_obstacles(world, positions)
    finally:
        world.close()
    return positions, velocities, queries, measure
