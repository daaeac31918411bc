"""Static obstacles in the MICP baseline: the classic big-M face binaries, in continuous time.

An obstacle is a convex polytope ``{x : n_f·x ≤ b_f, f = 1..F}``
(:meth:`~planner.obstacle_geometry.ConvexObstacle.face_planes`: the footprint's sides, then top
and bottom; a yawed box and a prism are polytopes like an axis-aligned box). A cylinder is
replaced by the prism on the regular :data:`CYLINDER_SIDES`-gon circumscribed about its disk,
which contains the cylinder (conservative). For vehicle ``i``, step ``k`` and obstacle ``o``
there is one binary ``β_ikof`` per face with ``Σ_f β_ikof = 1`` and, for the chosen face,::

    n_f · P − b_f ≥ r_o + m − M_of (1 − β_ikof)      for each control point P of step k,

the control points ``p_k``, ``p_k + ΔT/2·v_k``, ``p_{k+1}``
(:func:`planner.obstacle_cuts.control_triangles`). The step's arc lies in their triangle, so
one face plane with all three points ``r_o`` beyond it keeps the arc ``r_o`` from the obstacle
at every instant: the MICP plan keeps the clearance in continuous time, as the DCA's does
(the DCA's plane may be any separating plane, the MICP's is a face plane: near an edge or a
corner the MICP is the more conservative). ``m`` is
:data:`~planner.obstacle_cuts.OBSTACLE_MARGIN_M`, room for SCIP's feasibility tolerance.

``M_of = max over the geofence box of (b_f + r_o + m − n_f·x)``: every control point lies in the
box (the plan points by their bounds, the middle one by the zoh hull rows, or as the segment's
midpoint with euler), so an inactive face's row never binds and no tighter M is valid for all
of them. Faces no point of the box stands ``r_o + m`` beyond can never be chosen and get no
binary; an obstacle with a face whose ``M ≤ 0`` (the whole box beyond it) gets no rows at all.

Reach bound: the speed is at most ``v̄_i`` along the whole arc (linear in time between plan
points under zoh, constant under euler), so every control point of step ``k`` lies within
``R_s = (k+1)·ΔT·v̄_i`` of the start and ``R_g = (K−1−k)·ΔT·v̄_i`` of the goal. Distance is
1-Lipschitz, so when ``dist(start, O) > R_s + r_o + m`` or ``dist(goal, O) > R_g + r_o + m``
no point of the step's triangle comes within ``r_o`` of the obstacle and the vehicle-step gets
no binaries (``m`` also covers SCIP's tolerance on ``‖v‖ ≤ v̄``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner import limits
from planner.errors import WorkLimitError
from planner.obstacle_cuts import OBSTACLE_MARGIN_M, control_triangles
from planner.obstacle_geometry import ConvexObstacle
from planner.scenario import Scenario

#: Sides of the regular polygon circumscribed about a cylinder's disk (its first side's normal
#: points east). It contains the disk and stands at most ``(R + r)(1/cos(π/12) − 1) ≈ 3.5 %``
#: of ``R + r`` farther out, at its corners; each cylinder vehicle-step costs 12 + 2 binaries.
CYLINDER_SIDES = 12


@dataclass(frozen=True)
class ObstacleFaces:
    """The MICP's obstacle rows as numbers and arrays (pickled to the SCIP child process)."""

    normals: tuple[np.ndarray, ...]
    """Per obstacle, (F_o, 3) outward unit normals of the faces that can be chosen."""
    offsets_m: tuple[np.ndarray, ...]
    """Per obstacle, (F_o,) offsets b_f [m]: the obstacle in ``n_f·x ≤ b_f``."""
    big_m: tuple[np.ndarray, ...]
    """Per obstacle, (F_o,) big-M of each face's rows [m]."""
    target_m: np.ndarray
    """(O,) what the chosen face asks of each control point, ``r_o + margin`` [m]."""
    triples: np.ndarray
    """(T, 3) ``(vehicle, step k, obstacle)`` kept by the reach bound; step k's control
    points are ``p_k``, ``p_k + ΔT/2·v_k``, ``p_{k+1}``."""
    dt_s: float
    """ΔT [s], for the middle control point."""

    @property
    def binaries(self) -> int:
        """Binary variables of the obstacle model (one per face of each kept triple)."""
        return int(sum(len(self.normals[o]) for o in self.triples[:, 2]))


def polytope_planes(obstacle: ConvexObstacle) -> tuple[np.ndarray, np.ndarray]:
    """Normals (F, 3) and offsets (F,) of the polytope the MICP keeps off: the obstacle's own
    faces, and for a cylinder also the sides of the circumscribed :data:`CYLINDER_SIDES`-gon."""
    normals, offsets = obstacle.face_planes()
    if obstacle.center_m is None:
        return normals, offsets
    theta = 2.0 * np.pi * np.arange(CYLINDER_SIDES) / CYLINDER_SIDES
    sides = np.column_stack([np.cos(theta), np.sin(theta), np.zeros(CYLINDER_SIDES)])
    side_offsets = sides[:, :2] @ obstacle.center_m + obstacle.radius_m
    return np.concatenate([sides, normals]), np.concatenate([side_offsets, offsets])


def _box_range(normals: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, ...]:
    """(F,) least and greatest ``n_f·x`` over the box ``[lo, hi]``."""
    low = np.minimum(normals * lo, normals * hi).sum(axis=1)
    high = np.maximum(normals * lo, normals * hi).sum(axis=1)
    return low, high


def _reachable(scenario: Scenario, obstacle: ConvexObstacle, target_m: float) -> np.ndarray:
    """(N, K−1) False where the reach bound proves step k of vehicle i clear of ``obstacle``."""
    steps, dt = scenario.horizon.steps, scenario.horizon.dt_s
    k = np.arange(steps - 1, dtype=float)
    reach = dt * scenario.max_speed_m_s[:, None]
    from_start = obstacle.distance(scenario.starts_m)[:, None] - (k + 1.0) * reach
    from_goal = obstacle.distance(scenario.goals_m)[:, None] - (steps - 1.0 - k) * reach
    return (from_start <= target_m) & (from_goal <= target_m)


def obstacle_faces(scenario: Scenario) -> ObstacleFaces:
    """The faces, big-Ms and kept vehicle-step-obstacle triples of ``scenario``'s obstacles."""
    lo = np.array(scenario.bounds_m.min, dtype=float)
    hi = np.array(scenario.bounds_m.max, dtype=float)
    normals, offsets, big_m, targets, triples = [], [], [], [], []
    for o, obstacle in enumerate(scenario.convex_obstacles()):
        target = obstacle.clearance_m + OBSTACLE_MARGIN_M
        n_f, b_f = polytope_planes(obstacle)
        low, high = _box_range(n_f, lo, hi)
        m_f = b_f + target - low
        possible = high - b_f >= target
        keep = possible if possible.any() else np.ones_like(possible)
        normals.append(n_f[keep])
        offsets.append(b_f[keep])
        big_m.append(m_f[keep])
        targets.append(target)
        if np.any(m_f <= 0.0):  # the whole geofence stands beyond one face
            continue
        veh, k = np.nonzero(_reachable(scenario, obstacle, target))
        triples.append(np.column_stack([veh, k, np.full(len(veh), o)]))
    kept = np.concatenate(triples) if triples else np.zeros((0, 3), dtype=np.int64)
    return ObstacleFaces(
        tuple(normals),
        tuple(offsets),
        tuple(big_m),
        np.array(targets),
        kept.astype(np.int64),
        scenario.horizon.dt_s,
    )


def check_size(pair_binaries: int, faces: ObstacleFaces) -> None:
    """Refuse a MICP whose pair and obstacle binaries together exceed
    :data:`planner.limits.MAX_MICP_BINARIES`.

    Raises:
        WorkLimitError: naming ``method`` with both counts and the limit.
    """
    total = pair_binaries + faces.binaries
    if faces.binaries and total > limits.MAX_MICP_BINARIES:
        raise WorkLimitError(
            "method",
            f"micp: {pair_binaries:,} pair + {faces.binaries:,} obstacle binaries = "
            f"{total:,} binaries, above the limit {limits.MAX_MICP_BINARIES:,}",
        )


def add_obstacle_rows(
    scip: Any,
    model: Any,
    faces: ObstacleFaces,
    pv: tuple[np.ndarray, np.ndarray],
    check_time: Callable[[], None],
) -> int:
    """Add the face binaries and big-M rows to the SCIP ``model``; returns the binaries.

    Args:
        scip: the ``pyscipopt`` module.
        model: the SCIP model holding the position and velocity variables ``pv``.
        faces: :func:`obstacle_faces` of the scenario.
        pv: ``(p, v)``, each (N, K, 3) object arrays of SCIP variables.
        check_time: called once per obstacle; raises when the build is out of time.
    """
    tri = control_triangles(pv[0], pv[1], faces.dt_s)  # (N, K−1, 3, 3) SCIP expressions
    binaries = 0
    for o in range(len(faces.normals)):
        check_time()
        n_f, b_f, m_f = faces.normals[o], faces.offsets_m[o], faces.big_m[o]
        rhs = b_f + faces.target_m[o] - m_f
        for i, k, _ in faces.triples[faces.triples[:, 2] == o]:
            beta = [model.addVar(f"o{o}_{i}_{k}_{f}", vtype="B") for f in range(len(n_f))]
            binaries += len(beta)
            model.addCons(scip.quicksum(beta) == 1)
            for f, normal in enumerate(n_f):
                for point in tri[i, k]:
                    side = scip.quicksum(float(normal[a]) * point[a] for a in range(3) if normal[a])
                    model.addCons(side - float(m_f[f]) * beta[f] >= float(rhs[f]))
    return binaries
