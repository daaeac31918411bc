"""Obstacle rows of the DCA subproblems: each vehicle-step kept off each obstacle by a plane.

The distance to a convex set is convex, so ``dist(q, O) ≥ r`` is a DC constraint like the pair
constraint. Here it is kept for the whole arc of a step at once: the arc lies in the triangle of
its control points ``p_k``, ``p_k + ΔT/2·v_k``, ``p_{k+1}``
(:mod:`planner.obstacle_geometry`), and at the linearisation point x̂ the triangle and the
obstacle are separated by the plane ``n̂·x = b`` through their closest pair (the obstacle in
``n̂·x ≤ b``). The subproblem asks each control point to stand ``r`` beyond it::

    n̂ · (p_k + c v_k) ≥ b + r + margin − s,    c ∈ {0, ΔT/2} on step k, and c = 0 on k + 1,

three linear rows of one vehicle sharing one slack each. Met with zero slack, the plane
separates the whole triangle from the obstacle inflated by r, so the arc keeps r at every
instant — an inner approximation, tight at x̂ where x̂ keeps r (then the nearest control point
stands exactly ``dist(triangle, O)`` beyond the plane), so the iterates descend as the pair
cuts' do. Rows are lazy like the pairs' (:mod:`planner.lazy`): a subproblem starts with the
vehicle-steps whose triangle comes within ``r + margin`` of the obstacle at x̂; after the
solve every other vehicle-step is bounded (the triangle's centroid distance minus its radius)
and, where that bound is not enough, its row is linearised at x̂ and checked at x; failed ones
are added and the subproblem solved again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.cuts import CutSet, Linearisation, RowCuts
from planner.lazy import VIOLATION_TOL_M
from planner.obstacle_geometry import (
    ConvexObstacle,
    box_far_mask,
    hull_lower_bound,
    separating_planes,
)
from planner.scenario import Scenario

#: Extra clearance [m] the obstacle rows ask beyond ``r + margin_m``: room for the solver's
#: feasibility tolerance (slack ≤ 1e-6 m counts as zero), so accepted plans keep r exactly.
OBSTACLE_MARGIN_M = 1e-4
#: A vehicle-step starts in the subproblem when its triangle is within ``r + margin`` plus this
#: of the obstacle at x̂ (as a multiple of the largest step length of the swarm).
SCREEN_STEPS = 1.0


@dataclass(frozen=True)
class ObstacleRows:
    """Single-vehicle rows ``a_p·p_k + a_v·v_k ≥ target − s`` (one slack per row)."""

    vehicle: np.ndarray
    """(Q,) vehicle of each row."""
    k: np.ndarray
    """(Q,) plan point of the row's state."""
    key: np.ndarray
    """(Q,) vehicle-step-obstacle key of the row (three rows share one key)."""
    lin: Linearisation
    """(Q,) coefficients: ``a_p = n̂``, ``a_v = c·n̂``, ``a_f = 0``; ``sigma_s`` is ``c``."""

    def __len__(self) -> int:
        return len(self.vehicle)


def empty_rows() -> ObstacleRows:
    """No obstacle rows."""
    z = np.zeros(0, dtype=np.int64)
    zf = np.zeros(0)
    return ObstacleRows(
        z, z, z, Linearisation(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)), zf, zf)
    )


def join_rows(a: ObstacleRows, b: ObstacleRows) -> ObstacleRows:
    """The rows of ``a`` then ``b``."""
    return ObstacleRows(
        np.concatenate([a.vehicle, b.vehicle]),
        np.concatenate([a.k, b.k]),
        np.concatenate([a.key, b.key]),
        join_linearisations(a.lin, b.lin),
    )


def join_linearisations(a: Linearisation, b: Linearisation) -> Linearisation:
    """Rows of ``a`` then ``b``."""
    return Linearisation(
        np.concatenate([a.a_p, b.a_p]),
        np.concatenate([a.a_v, b.a_v]),
        np.concatenate([a.a_f, b.a_f]),
        np.concatenate([a.sigma_s, b.sigma_s]),
        np.concatenate([a.target_m, b.target_m]),
    )


def control_triangles(p: np.ndarray, v: np.ndarray, dt_s: float) -> np.ndarray:
    """(N, K−1, 3, 3) each step's control points ``p_k``, ``p_k + ΔT/2·v_k``, ``p_{k+1}``."""
    return np.stack([p[:, :-1], p[:, :-1] + 0.5 * dt_s * v[:, :-1], p[:, 1:]], axis=2)


class ObstacleScreen:
    """Chooses the obstacle rows at x̂ and finds those of the full problem violated at x.

    Args:
        scenario: the problem (its ``obstacles``, clearances and ``planner.margin_m``).
        all_rows: every vehicle-step of every obstacle (``pairs: all`` and ``accumulate``)
            instead of the close ones.
    """

    def __init__(self, scenario: Scenario, all_rows: bool = False) -> None:
        self.scenario = scenario
        self.obstacles: tuple[ConvexObstacle, ...] = scenario.convex_obstacles()
        self.all_rows = all_rows
        self.dt_s = scenario.horizon.dt_s
        n, steps = scenario.n_vehicles, scenario.horizon.steps
        self.shape = (n, steps - 1, len(self.obstacles))
        self.screen_m = SCREEN_STEPS * float(np.max(scenario.max_speed_m_s)) * self.dt_s
        heading = scenario.goals_m - scenario.starts_m
        heading[:, 2] = 0.0
        length = np.linalg.norm(heading, axis=1, keepdims=True)
        self.heading = np.where(length > 1e-9, heading / np.maximum(length, 1e-300), 0.0)
        """(N, 3) each vehicle's horizontal start→goal direction (zero for a vertical trip)."""
        self.faces = [self._usable_faces(o) for o in self.obstacles]
        """Per obstacle, which faces leave room for a vehicle inside the geofence."""

    def _usable_faces(self, obstacle: ConvexObstacle) -> np.ndarray:
        """(F,) faces whose outside, ``r`` beyond the face, meets the geofence box (a building's
        bottom on the ground does not: no path passes under it)."""
        normals, offsets = obstacle.face_planes()
        lo, hi = (
            np.asarray(b, dtype=float)
            for b in (self.scenario.bounds_m.min, self.scenario.bounds_m.max)
        )
        corners = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        reach = (corners @ normals.T).max(axis=0) - offsets
        return reach >= self.target_m(obstacle)

    def __bool__(self) -> bool:
        return bool(self.obstacles)

    def target_m(self, obstacle: ConvexObstacle) -> float:
        """What the rows of ``obstacle`` ask of each control point beyond its plane [m]."""
        return obstacle.clearance_m + self.scenario.planner.margin_m + OBSTACLE_MARGIN_M

    def _near(self, o: int, tri: np.ndarray, reach_m: float) -> np.ndarray:
        """(N·(K−1),) flat vehicle-step indices whose triangle may be within ``reach_m``."""
        obstacle = self.obstacles[o]
        flat = tri.reshape(-1, 3, 3)
        cand = np.flatnonzero(~box_far_mask(obstacle, flat.min(axis=1), flat.max(axis=1), reach_m))
        if self.all_rows or not len(cand):
            return np.arange(len(flat)) if self.all_rows else cand
        return cand[hull_lower_bound(obstacle, flat[cand]) < reach_m]

    def _rows(self, o: int, steps: np.ndarray, tri_hat: np.ndarray) -> ObstacleRows:
        """The three rows of each flat vehicle-step ``steps`` for obstacle ``o`` at x̂."""
        obstacle = self.obstacles[o]
        n_steps = self.shape[1]
        veh, k = steps // n_steps, steps % n_steps
        tri = tri_hat.reshape(-1, 3, 3)[steps]
        planes = separating_planes(obstacle, tri, self.heading[veh], self.faces[o])
        key = steps * len(self.obstacles) + o
        c = np.array([0.0, 0.5 * self.dt_s, 0.0])
        normal = np.repeat(planes.normal, 3, axis=0)
        coef = np.tile(c, len(steps))
        target = np.repeat(planes.offset_m + self.target_m(obstacle), 3)
        lin = Linearisation(
            a_p=normal,
            a_v=coef[:, None] * normal,
            a_f=np.zeros_like(normal),
            sigma_s=coef,
            target_m=target,
        )
        row_k = np.repeat(k, 3) + np.tile([0, 0, 1], len(steps))
        return ObstacleRows(np.repeat(veh, 3), row_k, np.repeat(key, 3), lin)

    def select(self, p: np.ndarray, v: np.ndarray) -> ObstacleRows:
        """The rows to start a subproblem linearised at x̂ = (p, v) with."""
        out = empty_rows()
        tri = control_triangles(p, v, self.dt_s)
        for o, obstacle in enumerate(self.obstacles):
            reach = self.target_m(obstacle) + self.screen_m
            near = self._near(o, tri, reach)
            if len(near):
                out = join_rows(out, self._rows(o, near, tri))
        return out

    def violated(
        self,
        active: ObstacleRows,
        hat: tuple[np.ndarray, np.ndarray],
        new: tuple[np.ndarray, np.ndarray],
    ) -> ObstacleRows:
        """Rows of the full problem, not in ``active``, whose plane at x̂ fails at x.

        Args:
            active: rows already in the subproblem.
            hat: (p, v) of the linearisation point, each (N, K, 3).
            new: (p, v) of the subproblem's solution.
        """
        out = empty_rows()
        if self.all_rows:
            return out
        tri_hat = control_triangles(*hat, self.dt_s)
        tri_new = control_triangles(*new, self.dt_s).reshape(-1, 3, 3)
        held = np.unique(active.key)
        for o, obstacle in enumerate(self.obstacles):
            target = self.target_m(obstacle)
            suspect = self._near(o, tri_new.reshape(tri_hat.shape), target + VIOLATION_TOL_M)
            keys = suspect * len(self.obstacles) + o
            suspect = suspect[~np.isin(keys, held)]
            if not len(suspect):
                continue
            rows = self._rows(o, suspect, tri_hat)
            state = (
                new[0][rows.vehicle, rows.k]
                + rows.lin.sigma_s[:, None] * new[1][rows.vehicle, rows.k]
            )
            value = np.sum(rows.lin.a_p * state, axis=1)
            failed_key = np.unique(rows.key[value < rows.lin.target_m - VIOLATION_TOL_M])
            if len(failed_key):
                keep = np.isin(rows.key, failed_key)
                out = join_rows(out, _subset(rows, keep))
        return out


def _subset(rows: ObstacleRows, mask: np.ndarray) -> ObstacleRows:
    return ObstacleRows(rows.vehicle[mask], rows.k[mask], rows.key[mask], rows.lin.take(mask))


def with_obstacle_rows(cuts: CutSet, rows: ObstacleRows) -> CutSet:
    """The pair rows of ``cuts`` followed by the obstacle ``rows``, as one row set for the
    conic layouts (``cuts`` itself when there are none)."""
    if not len(rows):
        return cuts
    return RowCuts(
        cuts.scenario,
        True,
        np.concatenate([cuts.i, rows.vehicle]),
        np.concatenate([cuts.j, np.full(len(rows), -1, dtype=np.int64)]),
        np.concatenate([cuts.k, rows.k]),
    )
