"""The ``obstacle_clearance`` and ``obstacle_crosscheck`` checks of a replay.

``obstacle_clearance``
    numpy (:meth:`~planner.obstacle_geometry.ConvexObstacle.distance`) measures every vehicle's
    simulated position at every physics sample against every obstacle; each distance must be
    ≥ that obstacle's clearance r (within 1e-6 m, the planner's tolerance). The check's value is
    the smallest margin ``distance − r`` over vehicles, obstacles and samples [m], its limit 0;
    its details name the vehicle, the obstacle and the time of that worst sample and count the
    samples inside a clearance (``violations``, one per vehicle, obstacle and sample).
``obstacle_crosscheck``
    pybullet's ``getClosestPoints`` re-measures, in the same world once the flight is over (the
    spheres put back at the recorded positions), each vehicle–obstacle pair at its closest
    sample (the :data:`MAX_OBSTACLE_QUERIES` pairs of least margin, always including the worst
    one). A query agrees when pybullet's signed centre distance is within
    :data:`OBSTACLE_CROSSCHECK_TOL_M` plus the body's hull error
    (:attr:`sim.obstacle_bodies.ObstacleBody.hull_error_m`) of numpy's, or, for a centre numpy
    finds inside the obstacle, when pybullet finds it inside too. The value is the number of
    disagreements (limit 0): any is a bug in one of the two.

Both checks exist only when the scenario has obstacles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.obstacle_geometry import ConvexObstacle
from planner.plan import SEPARATION_TOL_M
from sim.checks import Check, CheckUnit, json_number
from sim.world import World

#: A sample counts as inside an obstacle's clearance below ``r − OBSTACLE_TOL_M`` [m].
OBSTACLE_TOL_M = SEPARATION_TOL_M
#: Allowed disagreement between numpy's and pybullet's distance to an exact shape [m] (GJK on
#: a cylinder converges to a few 1e-7 m).
OBSTACLE_CROSSCHECK_TOL_M = 1e-5
#: Most pybullet queries of one replay.
MAX_OBSTACLE_QUERIES = 2000
#: Points measured at once per obstacle (bounds the scan's memory).
_CHUNK_POINTS = 1 << 18


@dataclass(frozen=True)
class ObstacleQuery:
    """One pybullet measurement of a vehicle–obstacle distance next to numpy's."""

    step: int
    """Physics sample."""
    vehicle: int
    """Vehicle index."""
    obstacle: int
    """Obstacle index (scenario order)."""
    numpy_m: float
    """numpy's distance of the centre to the obstacle (0 inside) [m]."""
    pybullet_m: float | None
    """pybullet's signed centre distance (negative inside) [m]; None if it returned nothing."""
    tolerance_m: float
    """Allowed difference for this body [m]."""

    def agrees(self) -> bool:
        """Same distance within the tolerance, or both find the centre inside."""
        if self.pybullet_m is None:
            return False
        if self.numpy_m <= self.tolerance_m:
            return self.pybullet_m <= self.tolerance_m
        return abs(self.pybullet_m - self.numpy_m) <= self.tolerance_m


@dataclass(frozen=True)
class ObstacleMeasure:
    """Every vehicle's closest approach to every obstacle over a replay's physics samples."""

    obstacles: tuple[ConvexObstacle, ...]
    """The obstacles, scenario order (O ≥ 1)."""
    distance_m: np.ndarray
    """(N, O) smallest distance over the samples [m]."""
    step: np.ndarray
    """(N, O) sample of that distance (the first on ties)."""
    violations: np.ndarray
    """(N, O) samples closer than the obstacle's clearance − :data:`OBSTACLE_TOL_M`."""
    queries: tuple[ObstacleQuery, ...]
    """pybullet's re-measurements."""
    hull_error_m: np.ndarray
    """(O,) how far pybullet's shape of each obstacle is from it [m]."""

    @property
    def clearance_m(self) -> np.ndarray:
        """(O,) each obstacle's clearance r [m]."""
        return np.array([o.clearance_m for o in self.obstacles])

    @property
    def margin_m(self) -> np.ndarray:
        """(N, O) smallest ``distance − r`` [m]."""
        return self.distance_m - self.clearance_m[None, :]


def _scan(
    positions_m: np.ndarray, obstacles: Sequence[ConvexObstacle]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(N, O) minimum distance, its sample and the violating samples, in chunks of samples."""
    n, samples = positions_m.shape[:2]
    best = np.full((n, len(obstacles)), np.inf)
    step = np.zeros((n, len(obstacles)), dtype=int)
    violations = np.zeros((n, len(obstacles)), dtype=int)
    chunk = max(1, _CHUNK_POINTS // max(n, 1))
    for o, obstacle in enumerate(obstacles):
        for a in range(0, samples, chunk):
            dist = obstacle.distance(positions_m[:, a : a + chunk])  # (N, chunk)
            j = dist.argmin(axis=1)
            low = dist[np.arange(n), j]
            closer = low < best[:, o]
            best[closer, o], step[closer, o] = low[closer], a + j[closer]
            violations[:, o] += (dist < obstacle.clearance_m - OBSTACLE_TOL_M).sum(axis=1)
    return best, step, violations


def measure_obstacles(world: World, positions_m: np.ndarray) -> ObstacleMeasure | None:
    """Scan ``positions_m`` (N, S+1, 3) against the world's obstacles and re-measure the closest
    samples with pybullet (this moves the spheres: call it once the flight is over); None
    without obstacles."""
    if not world.obstacles:
        return None
    obstacles = tuple(b.obstacle for b in world.obstacles)
    best, step, violations = _scan(positions_m, obstacles)
    hull = np.array([b.hull_error_m for b in world.obstacles])
    margin = best - np.array([o.clearance_m for o in obstacles])[None, :]
    chosen = np.argsort(margin, axis=None, kind="stable")[:MAX_OBSTACLE_QUERIES]
    pairs = sorted(
        (int(step.flat[q]), *(int(x) for x in np.unravel_index(q, margin.shape))) for q in chosen
    )
    queries, placed = [], -1
    for s, i, o in pairs:
        if s != placed:
            world.place(positions_m[:, s])
            placed = s
        numpy_m = float(best[i, o])
        queries.append(
            ObstacleQuery(
                s,
                i,
                o,
                numpy_m,
                world.obstacle_distance(i, o, numpy_m),
                OBSTACLE_CROSSCHECK_TOL_M + float(hull[o]),
            )
        )
    return ObstacleMeasure(obstacles, best, step, violations, tuple(queries), hull)


@dataclass(frozen=True)
class ObstacleWorst:
    """The vehicle–obstacle pair of least margin over a replay, at its closest sample."""

    vehicle: str
    """Vehicle id."""
    obstacle: str
    """Obstacle id."""
    t_s: float
    """Replay time of the sample [s]."""
    distance_m: float
    """Distance of the vehicle's centre to the obstacle then [m] (0 inside)."""
    clearance_m: float
    """The obstacle's clearance r [m]."""
    violations: int
    """Samples inside any clearance, over every vehicle and obstacle."""

    @property
    def margin_m(self) -> float:
        """``distance − r`` [m] (negative: the clearance was broken)."""
        return self.distance_m - self.clearance_m

    @property
    def passed(self) -> bool:
        """Every clearance kept (within :data:`OBSTACLE_TOL_M`)."""
        return self.margin_m >= -OBSTACLE_TOL_M

    def message(self) -> str:
        """One line naming the vehicle, the obstacle and the time."""
        where = "inside" if self.distance_m <= 0.0 else f"{self.distance_m:.3f} m from"
        text = (
            f"{self.vehicle} is {where} obstacle {self.obstacle} at t = {self.t_s:.2f} s "
            f"(clearance {self.clearance_m:g} m, margin {self.margin_m:.3f} m)"
        )
        if self.passed:
            return f"closest approach: {text}"
        return f"clearance broken: {text}; {self.violations} samples inside a clearance"


def worst(measure: ObstacleMeasure, ids: Sequence[str], t_s: np.ndarray) -> ObstacleWorst:
    """The pair of least margin in ``measure`` (the first in scenario order on ties)."""
    margin = measure.margin_m
    i, o = (int(x) for x in np.unravel_index(int(np.argmin(margin)), margin.shape))
    return ObstacleWorst(
        ids[i],
        measure.obstacles[o].id,
        float(t_s[measure.step[i, o]]),
        float(measure.distance_m[i, o]),
        float(measure.obstacles[o].clearance_m),
        int(measure.violations.sum()),
    )


def obstacle_checks(
    measure: ObstacleMeasure | None, ids: Sequence[str], t_s: np.ndarray
) -> list[Check]:
    """``obstacle_clearance`` and ``obstacle_crosscheck`` (none without obstacles)."""
    if measure is None:
        return []
    w = worst(measure, ids, t_s)
    bad = [q for q in measure.queries if not q.agrees()]
    diffs = [
        abs(q.pybullet_m - q.numpy_m)
        for q in measure.queries
        if q.pybullet_m is not None and q.numpy_m > q.tolerance_m
    ]
    return [
        Check.of(
            "obstacle_clearance",
            w.passed,
            w.margin_m,
            0.0,
            CheckUnit.METRES,
            upper=False,
            vehicle=w.vehicle,
            obstacle=w.obstacle,
            t_s=json_number(w.t_s),
            distance_m=json_number(w.distance_m),
            clearance_m=json_number(w.clearance_m),
            violations=w.violations,
            clearances_m={o.id: float(o.clearance_m) for o in measure.obstacles},
            message=w.message(),
        ),
        Check.of(
            "obstacle_crosscheck",
            not bad,
            len(bad),
            0,
            CheckUnit.COUNT,
            upper=True,
            queries=len(measure.queries),
            max_difference_m=json_number(max(diffs)) if diffs else None,
            tolerance_m=OBSTACLE_CROSSCHECK_TOL_M,
            hull_error_m={
                o.id: float(e) for o, e in zip(measure.obstacles, measure.hull_error_m, strict=True)
            },
        ),
    ]


def obstacle_document(
    measure: ObstacleMeasure | None, ids: Sequence[str], t_s: np.ndarray
) -> dict[str, Any] | None:
    """``validation.json``'s ``obstacle_clearance``: the worst pair (the field names of
    ``plan.json``'s) and each obstacle's closest vehicle; None without obstacles."""
    if measure is None:
        return None
    w = worst(measure, ids, t_s)
    rows = []
    for o, obstacle in enumerate(measure.obstacles):
        i = int(np.argmin(measure.margin_m[:, o]))
        rows.append(
            {
                "id": obstacle.id,
                "clearance_m": float(obstacle.clearance_m),
                "distance_m": json_number(measure.distance_m[i, o]),
                "vehicle": ids[i],
                "t_s": json_number(t_s[measure.step[i, o]]),
                "violations": int(measure.violations[:, o].sum()),
            }
        )
    return {
        "distance_m": json_number(w.distance_m),
        "min_margin_m": json_number(w.margin_m),
        "vehicle": w.vehicle,
        "obstacle": w.obstacle,
        "t_s": json_number(w.t_s),
        "clearance_m": json_number(w.clearance_m),
        "violations": w.violations,
        "message": w.message(),
        "per_obstacle": rows,
    }


def per_vehicle_rows(measure: ObstacleMeasure | None, n: int) -> list[dict[str, Any]]:
    """Each vehicle's ``obstacle_margin_m`` and ``obstacle_violations`` (empty rows without
    obstacles), for ``per_vehicle``."""
    if measure is None:
        return [{} for _ in range(n)]
    margin = measure.margin_m
    return [
        {
            "obstacle_margin_m": json_number(margin[i].min()),
            "obstacle_violations": int(measure.violations[i].sum()),
        }
        for i in range(n)
    ]
