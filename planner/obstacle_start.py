"""Initial paths out of the obstacles: each one passed over or around, whichever is shorter.

The DCA's obstacle rows are planes through the closest pair of a step's control points and
an obstacle (:mod:`planner.obstacle_cuts`). A straight line through a building gives steps
*inside* it, whose planes can only be faces chosen by least penetration, and the first
iterates then push through walls in arbitrary directions. This module bends the initial
paths out first, obstacle by obstacle, for every vehicle whose path comes within the
clearance ``R = r + margin`` (plus :data:`BUFFER_FRACTION` of it) of one:

* **over**: every point of the run that comes near is raised to ``z_max + R`` (only if the
  geofence leaves room);
* **around**: every such point is moved sideways, perpendicular to the vehicle's heading, to
  the first offset that leaves the footprint ``R`` away, all to the same side (both sides
  are tried);

and the candidate with the shorter path is kept (ties: around). Before and after the run the
offset ramps in and out (:data:`RAMP_SPEED_FRACTION`), so the bend is one a vehicle can fly
rather than a jump. Like the repulsion warm start
(:mod:`planner.warm_start`) the result is only a linearisation point; it need not be
dynamically feasible.
"""

from __future__ import annotations

import numpy as np

from planner.obstacle_geometry import ConvexObstacle
from planner.scenario import Scenario

#: Extra room beyond the clearance the initial paths keep, as a fraction of it.
BUFFER_FRACTION = 0.2
#: The bend ramps in and out so that each point's offset differs from its neighbour's by at
#: most this fraction of a step at the vehicle's top speed.
RAMP_SPEED_FRACTION = 0.5
#: Bisection rounds for the sideways offset (relative accuracy 2^-rounds of the search range).
OFFSET_ROUNDS = 30


def _path_length(path: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())


def _run(mask: np.ndarray) -> tuple[int, int] | None:
    """First and last inner index where ``mask`` holds (None if nowhere)."""
    idx = np.flatnonzero(mask)
    return None if not len(idx) else (int(idx[0]), int(idx[-1]))


def _spread(path: np.ndarray, moved: np.ndarray, lo: int, hi: int, step_m: float) -> np.ndarray:
    """``moved`` on ``[lo, hi]``; before and after, the offset ramps linearly to zero over
    enough points that no point moves more than ``step_m`` relative to its neighbour's
    offset (start and goal never move)."""
    out = path.copy()
    out[lo : hi + 1] = moved[lo : hi + 1]
    last = len(path) - 1
    for edge, direction in ((lo, -1), (hi, 1)):
        offset = moved[edge] - path[edge]
        ramp = int(np.ceil(float(np.linalg.norm(offset)) / max(step_m, 1e-9)))
        for j in range(1, ramp + 1):
            k = edge + direction * j
            if k <= 0 or k >= last:
                break
            out[k] = path[k] + (1.0 - j / (ramp + 1)) * offset
    return out


def _over(
    path: np.ndarray, obstacle: ConvexObstacle, reach: float, top_m: float, step_m: float
) -> np.ndarray | None:
    near = obstacle.distance(path) < reach
    near[0] = near[-1] = False
    run = _run(near)
    z = obstacle.z_max_m + reach
    if run is None or z > top_m:
        return None
    moved = path.copy()
    moved[:, 2] = np.maximum(moved[:, 2], z)
    return _spread(path, moved, *run, step_m)


def _around(
    path: np.ndarray, obstacle: ConvexObstacle, reach: float, side: np.ndarray, step_m: float
) -> np.ndarray | None:
    """Points near the obstacle moved along ``side`` (unit, horizontal) until ``reach`` away."""
    near = obstacle.distance(path) < reach
    near[0] = near[-1] = False
    run = _run(near)
    if run is None:
        return None
    lo, hi = obstacle.bounding_box()
    span = float(np.linalg.norm(hi[:2] - lo[:2])) + 2.0 * reach
    pts = path[run[0] : run[1] + 1]
    low, high = np.zeros(len(pts)), np.full(len(pts), span)
    for _ in range(OFFSET_ROUNDS):  # smallest offset that clears (distance grows along side)
        mid = 0.5 * (low + high)
        clear = obstacle.distance(pts + mid[:, None] * side) >= reach
        high = np.where(clear, mid, high)
        low = np.where(clear, low, mid)
    moved = path.copy()
    moved[run[0] : run[1] + 1] = pts + high[:, None] * side
    return _spread(path, moved, *run, step_m)


def _side(path: np.ndarray) -> np.ndarray:
    heading = path[-1] - path[0]
    right = np.array([heading[1], -heading[0], 0.0])
    norm = float(np.linalg.norm(right))
    return right / norm if norm > 1e-9 else np.array([0.0, -1.0, 0.0])


def _reroute(
    path: np.ndarray,
    obstacle: ConvexObstacle,
    reach: float,
    box: tuple[np.ndarray, np.ndarray],
    step_m: float,
) -> np.ndarray:
    """The shorter of over and around (inside the geofence) for one path and one obstacle."""
    lo, hi = box
    right = _side(path)
    options = [
        _around(path, obstacle, reach, right, step_m),
        _around(path, obstacle, reach, -right, step_m),
        _over(path, obstacle, reach, float(hi[2]), step_m),
    ]
    best, best_len = path, np.inf
    for cand in options:
        if cand is None:
            continue
        cand = np.clip(cand, lo, hi)
        inside = obstacle.distance(cand[1:-1]) < 0.5 * reach
        length = _path_length(cand) + (np.inf if np.any(inside) else 0.0)
        if length < best_len:
            best, best_len = cand, length
    return best


def clear_of_obstacles(scenario: Scenario, p: np.ndarray) -> np.ndarray:
    """``p`` (N, K, 3) [m] with every path bent over or around the obstacles it comes near.

    First and last points never move; the result stays inside the geofence. An obstacle
    that neither way clears (e.g. hemmed in by the geofence) leaves the path as it was there:
    the DCA then starts from the face planes of the steps inside it.
    """
    obstacles = scenario.convex_obstacles()
    out = np.array(p, dtype=float, copy=True)
    if not obstacles:
        return out
    box = (np.array(scenario.bounds_m.min, float), np.array(scenario.bounds_m.max, float))
    margin = scenario.planner.margin_m
    # A ramp point may move by half a step at top speed more than its neighbour.
    step = RAMP_SPEED_FRACTION * scenario.max_speed_m_s * scenario.horizon.dt_s
    for obstacle in obstacles:
        reach = (1.0 + BUFFER_FRACTION) * (obstacle.clearance_m + margin)
        reach = max(reach, 1e-3)
        for i in range(len(out)):
            if np.any(obstacle.distance(out[i, 1:-1]) < reach):
                out[i] = _reroute(out[i], obstacle, reach, box, float(step[i]))
    return out
