"""How close continuous trajectories come to the obstacles: the exact per-step minimum.

On step k a vehicle is at ``q(σ) = p_k + σ v_k + σ² a_k/2`` (σ ∈ [0, ΔT]); its distance to a
convex obstacle is 1-Lipschitz in q, so along the arc it changes at most as fast as the speed.
Each step that can come near (its control-point triangle's lower bound,
:func:`planner.obstacle_geometry.hull_lower_bound`) is sampled at :data:`SAMPLES` times, the
best sample refined by golden-section search within one sample spacing; ``lower_bound_m``
(the sampled minimum minus speed × half the spacing) certifies that no instant between samples
comes closer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.obstacle_geometry import ConvexObstacle, hull_lower_bound
from planner.trajectory import SwarmTrajectory

#: Samples per step (both ends included).
SAMPLES = 33
#: Golden-section rounds of the refinement (shrinks the bracket by 0.618 each).
REFINE_ROUNDS = 40


@dataclass(frozen=True)
class ObstacleApproach:
    """The closest approach of any vehicle to any obstacle, over continuous time."""

    distance_m: float
    """Distance [m] of the tightest vehicle–obstacle pair (the one with the least margin over
    its clearance r) at its closest approach (``inf`` without obstacles)."""
    shortfall_m: float
    """Largest ``r − distance`` over vehicles and obstacles [m] (≤ 0: every clearance kept)."""
    vehicle: int | None
    """Vehicle index of the tightest pair (None without obstacles)."""
    obstacle: str | None
    """Obstacle id of the tightest pair."""
    t_s: float | None
    """When its closest approach happens, since the plan's start [s]."""
    lower_bound_m: float
    """Certified lower bound [m] on every vehicle's distance to every obstacle over the whole
    trajectories (≤ ``distance_m``, within speed × half a sample spacing of it)."""


@dataclass(frozen=True)
class _StepMinimum:
    distance_m: np.ndarray
    t_s: np.ndarray
    lower_m: np.ndarray


def _arc(traj: SwarmTrajectory, veh: np.ndarray, k: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """(S..., 3) positions of vehicles ``veh`` on steps ``k`` at ``sigma`` (broadcast)."""
    s = sigma[..., None]
    return traj.p[veh, k] + s * traj.v[veh, k] + 0.5 * s**2 * traj.a[veh, k]


def _per_vehicle(traj: SwarmTrajectory, obstacle: ConvexObstacle) -> _StepMinimum:
    """Each vehicle's closest approach to ``obstacle``: distance, time and certified bound."""
    n, steps, dt = traj.p.shape[0], traj.steps, traj.dt_s
    points = obstacle.distance(traj.p)  # (N, K) at the plan points
    best = points.min(axis=1)
    best_t = points.argmin(axis=1) * dt
    lower = best.copy()
    tri = np.stack([traj.p[:, :-1], traj.p[:, :-1] + 0.5 * dt * traj.v[:, :-1], traj.p[:, 1:]], 2)
    lb = hull_lower_bound(obstacle, tri.reshape(-1, 3, 3)).reshape(n, steps - 1)
    veh, k = np.nonzero(lb < best[:, None])
    if not len(veh):
        return _StepMinimum(best, best_t, lower)
    sigma = np.linspace(0.0, dt, SAMPLES)
    dist = obstacle.distance(_arc(traj, veh[:, None], k[:, None], sigma[None, :]))
    j = dist.argmin(axis=1)
    h = dt / (SAMPLES - 1)
    speed = np.maximum(
        np.linalg.norm(traj.v[veh, k], axis=1),
        np.linalg.norm(traj.v[veh, k] + dt * traj.a[veh, k], axis=1),
    )
    step_lower = dist.min(axis=1) - 0.5 * h * speed
    lo, hi = np.clip(sigma[j] - h, 0.0, dt), np.clip(sigma[j] + h, 0.0, dt)
    value, at = _golden(traj, obstacle, veh, k, lo, hi)
    better = value < dist[np.arange(len(j)), j]
    value = np.where(better, value, dist[np.arange(len(j)), j])
    at = np.where(better, at, sigma[j])
    for q in range(len(veh)):
        i = int(veh[q])
        lower[i] = min(lower[i], float(step_lower[q]))
        if value[q] < best[i]:
            best[i], best_t[i] = float(value[q]), float(k[q] * dt + at[q])
    return _StepMinimum(best, best_t, np.minimum(lower, best))


def _golden(
    traj: SwarmTrajectory,
    obstacle: ConvexObstacle,
    veh: np.ndarray,
    k: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Golden-section minimum of the distance on ``[lo, hi]`` per (vehicle, step)."""
    ratio = (math.sqrt(5.0) - 1.0) / 2.0
    a, b = lo.copy(), hi.copy()
    for _ in range(REFINE_ROUNDS):
        c, d = b - ratio * (b - a), a + ratio * (b - a)
        fc = obstacle.distance(_arc(traj, veh, k, c))
        fd = obstacle.distance(_arc(traj, veh, k, d))
        left = fc <= fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
    mid = 0.5 * (a + b)
    return obstacle.distance(_arc(traj, veh, k, mid)), mid


def obstacle_distances(
    traj: SwarmTrajectory, obstacles: tuple[ConvexObstacle, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(distance, time, lower)``, each (N, O): each vehicle's closest approach to each
    obstacle over continuous time [m], when it happens [s since the start] and the certified
    lower bound on the distance over the whole trajectory [m]."""
    n = traj.p.shape[0]
    dist = np.full((n, len(obstacles)), np.inf)
    when = np.zeros((n, len(obstacles)))
    lower = np.full((n, len(obstacles)), np.inf)
    for o, obstacle in enumerate(obstacles):
        found = _per_vehicle(traj, obstacle)
        dist[:, o], when[:, o], lower[:, o] = found.distance_m, found.t_s, found.lower_m
    return dist, when, lower


def closest_obstacle_approach(
    traj: SwarmTrajectory, obstacles: tuple[ConvexObstacle, ...]
) -> ObstacleApproach:
    """The closest approach over continuous time, and the largest clearance shortfall."""
    if not obstacles or traj.p.shape[0] == 0:
        return ObstacleApproach(math.inf, -math.inf, None, None, None, math.inf)
    dist, when, lower = obstacle_distances(traj, obstacles)
    radius = np.array([o.clearance_m for o in obstacles])
    short = radius[None, :] - dist
    i, o = (int(x) for x in np.unravel_index(int(np.argmax(short)), short.shape))
    return ObstacleApproach(
        float(dist[i, o]),
        float(short[i, o]),
        i,
        obstacles[o].id,
        float(when[i, o]),
        float(lower.min()),
    )
