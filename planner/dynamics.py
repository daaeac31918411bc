"""Point-mass dynamics, the paper's objective and the collision geometry, as numpy functions.

Shapes: ``p``, ``v``, ``f`` are ``(N, K, 3)`` positions [m], velocities [m/s] and forces [N] in
ENU; index ``k = 0..K-1`` here is the paper's ``k = 1..K``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.scenario import Discretization, Scenario


def force_gains(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Per-vehicle gains of one step's force on the next state.

    Returns:
        ``(pos_gain, vel_gain)``, each ``(N,)``: ``p[k+1] = p[k] + ΔT v[k] + pos_gain f[k]`` and
        ``v[k+1] = v[k] + vel_gain f[k]``; ``pos_gain = ΔT²/(2m)`` for zoh, ``0`` for euler,
        ``vel_gain = ΔT/m``.
    """
    dt = scenario.horizon.dt_s
    m = scenario.mass_kg
    vel_gain = dt / m
    if scenario.discretization is Discretization.ZOH:
        pos_gain = dt * dt / (2.0 * m)
    else:
        pos_gain = np.zeros_like(m)
    return pos_gain, vel_gain


def hull_velocity_coefficient_s(scenario: Scenario) -> float | None:
    """ΔT/2 with zoh, ``None`` with euler: the geofence between plan points.

    With zoh a step's arc ``p(t) = p_k + v_k t + ½ a_k t²`` (t ∈ [0, ΔT]) is a quadratic
    Bézier curve with control points ``p_k``, ``p_k + ΔT/2 · v_k`` and ``p_{k+1}``, and lies in
    their convex hull. Keeping the middle point in the box as well as the plan points therefore
    keeps the whole arc inside it, at every instant: an inner approximation of the continuous
    geofence, linear in the states (it binds only where a vehicle runs along a wall). With euler
    the plan points are joined by straight segments, which the box at the points already holds.
    """
    if scenario.discretization is Discretization.ZOH:
        return 0.5 * scenario.horizon.dt_s
    return None


def goal_weights(scenario: Scenario) -> np.ndarray:
    """(K,) weights ρ^k = a·k for k = 1..K."""
    k = np.arange(1, scenario.horizon.steps + 1, dtype=float)
    return scenario.weights.goal_per_step * k


@dataclass(frozen=True)
class ObjectiveTerms:
    """The paper's objective f0 split into its parts (dimensionless cost units)."""

    force: float
    """Σ_i Σ_k ρ^f ‖f_ik‖₂."""
    goal: float
    """Σ_i Σ_k a·k ‖p_ik − goal_i‖₂."""

    @property
    def total(self) -> float:
        """force + goal."""
        return self.force + self.goal


def objective_terms(scenario: Scenario, p: np.ndarray, f: np.ndarray) -> ObjectiveTerms:
    """Evaluate eq. (6) on trajectories ``p`` (N, K, 3) [m] and forces ``f`` (N, K, 3) [N]."""
    force = scenario.weights.force * float(np.linalg.norm(f, axis=2).sum())
    dist = np.linalg.norm(p - scenario.goals_m[:, None, :], axis=2)
    goal = float((dist * goal_weights(scenario)[None, :]).sum())
    return ObjectiveTerms(force=force, goal=goal)


def dynamics_residual(scenario: Scenario, p: np.ndarray, v: np.ndarray, f: np.ndarray) -> float:
    """Largest absolute violation of the discrete dynamics [m or m/s]."""
    pos_gain, vel_gain = force_gains(scenario)
    dt = scenario.horizon.dt_s
    rp = p[:, 1:] - p[:, :-1] - dt * v[:, :-1] - pos_gain[:, None, None] * f[:, :-1]
    rv = v[:, 1:] - v[:, :-1] - vel_gain[:, None, None] * f[:, :-1]
    return float(max(np.abs(rp).max(initial=0.0), np.abs(rv).max(initial=0.0)))


def boundary_residual(scenario: Scenario, p: np.ndarray, v: np.ndarray, f: np.ndarray) -> float:
    """Largest absolute violation of the boundary conditions (start/goal states, f[K] = 0)."""
    parts = [
        p[:, 0] - scenario.starts_m,
        v[:, 0] - scenario.start_velocities_m_s,
        p[:, -1] - scenario.goals_m,
        v[:, -1] - scenario.goal_velocities_m_s,
        f[:, -1],
    ]
    return float(max(np.abs(x).max() for x in parts))


def pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """All unordered pairs ``i < j`` of ``n`` vehicles, as two (P,) index arrays."""
    i, j = np.triu_indices(n, k=1)
    return i.astype(np.intp), j.astype(np.intp)


@dataclass(frozen=True)
class ClosestApproach:
    """Minimum pairwise distance over a set of sampled positions."""

    distance_m: float
    """The minimum distance [m]; ``inf`` for a single vehicle."""
    pair: tuple[int, int] | None
    """Vehicle indices ``(i, j)`` with ``i < j`` where it occurs, or None."""
    sample: int | None
    """Sample index (time step) where it occurs, or None."""


def closest_approach(p: np.ndarray) -> ClosestApproach:
    """Minimum distance between any two vehicles over all samples.

    Args:
        p: (N, M, 3) positions [m] at M common sample times.
    """
    n = p.shape[0]
    if n < 2:
        return ClosestApproach(float("inf"), None, None)
    i, j = pair_indices(n)
    # Process pairs in chunks so memory stays bounded for large swarms and dense sampling.
    best = (float("inf"), 0, 0)
    chunk = max(1, int(4_000_000 // max(1, p.shape[1] * 3)))
    for start in range(0, len(i), chunk):
        ii, jj = i[start : start + chunk], j[start : start + chunk]
        dist = np.linalg.norm(p[ii] - p[jj], axis=2)
        flat = int(np.argmin(dist))
        row, col = divmod(flat, dist.shape[1])
        if dist[row, col] < best[0]:
            best = (float(dist[row, col]), start + row, col)
    q = best[1]
    return ClosestApproach(best[0], (int(i[q]), int(j[q])), int(best[2]))
