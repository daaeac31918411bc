"""The scenario's obstacles as static pybullet bodies, and pybullet's distance to them.

Each :class:`~planner.obstacle_geometry.ConvexObstacle` becomes one static body (mass 0) of the
replay world: a box (``GEOM_BOX``, turned by its yaw about the vertical), a cylinder
(``GEOM_CYLINDER``) or a prism (``GEOM_MESH`` built from the footprint's vertices at both
altitudes, which pybullet turns into a convex hull). Their collision margin is set to 0 so that
pybullet's closest points are those of the exact shape (with the default 1 mm margin edges and
corners are rounded and the distances differ by up to ~0.7 mm). Collision group and mask are 0,
as for the vehicle spheres: a vehicle that enters an obstacle passes through it undisturbed and
the ``obstacle_clearance`` check reports it (``getClosestPoints`` ignores the filters).

pybullet builds a mesh's convex hull with its own hull computer, which moves the vertices by up
to a few millimetres; :attr:`ObstacleBody.hull_error_m` is that displacement, read back with
``getMeshData``. Distances to convex sets whose vertices lie within ε of each other's differ by
at most ε, so it widens the cross-check's tolerance for that body (0 for boxes and cylinders).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from planner.obstacle_geometry import ConvexObstacle, ObstacleShape


@dataclass(frozen=True)
class ObstacleBody:
    """One obstacle in the pybullet world."""

    obstacle: ConvexObstacle
    """The obstacle it stands for."""
    body: int
    """pybullet body id."""
    hull_error_m: float
    """Largest distance between a vertex of pybullet's shape and the nearest true vertex, both
    ways (prisms; 0 for boxes and cylinders, which pybullet represents exactly) [m]."""


def _box_pose(obstacle: ConvexObstacle) -> tuple[list[float], list[float], float]:
    """Half extents (3,), centre (3,) and yaw [rad] of a box obstacle's rectangle footprint."""
    poly = obstacle.polygon_m
    if poly is None or len(poly) != 4:
        raise ValueError(f"box obstacle {obstacle.id!r} needs a 4-vertex footprint")
    edge_a, edge_b = poly[1] - poly[0], poly[2] - poly[1]
    half_z = 0.5 * (obstacle.z_max_m - obstacle.z_min_m)
    half = [0.5 * float(np.linalg.norm(edge_a)), 0.5 * float(np.linalg.norm(edge_b)), half_z]
    centre = [*poly.mean(axis=0).tolist(), obstacle.z_min_m + half_z]
    return half, centre, math.atan2(float(edge_a[1]), float(edge_a[0]))


def _hull_error_m(pb: Any, cid: int, body: int, vertices: np.ndarray) -> float:
    """Largest vertex displacement between pybullet's hull of ``body`` and ``vertices``."""
    _, found = pb.getMeshData(body, -1, physicsClientId=cid)
    got = np.asarray(found, dtype=float).reshape(-1, 3)
    gap = np.linalg.norm(got[:, None, :] - vertices[None, :, :], axis=2)
    return float(max(gap.min(axis=1).max(), gap.min(axis=0).max()))


def _add_one(pb: Any, cid: int, obstacle: ConvexObstacle) -> ObstacleBody:
    kw = {"physicsClientId": cid}
    height = obstacle.z_max_m - obstacle.z_min_m
    orientation = [0.0, 0.0, 0.0, 1.0]
    vertices = None
    if obstacle.shape is ObstacleShape.BOX:
        half, centre, yaw = _box_pose(obstacle)
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, **kw)
        orientation = list(pb.getQuaternionFromEuler([0.0, 0.0, yaw]))
    elif obstacle.center_m is not None:
        centre = [*obstacle.center_m.tolist(), obstacle.z_min_m + 0.5 * height]
        shape = pb.createCollisionShape(
            pb.GEOM_CYLINDER, radius=obstacle.radius_m, height=height, **kw
        )
    else:
        poly = obstacle.polygon_m
        assert poly is not None  # a prism always has a footprint polygon
        centre = [*poly.mean(axis=0).tolist(), obstacle.z_min_m + 0.5 * height]
        vertices = np.array(
            [[x, y, z] for z in (obstacle.z_min_m, obstacle.z_max_m) for x, y in poly.tolist()]
        ) - np.asarray(centre)
        shape = pb.createCollisionShape(pb.GEOM_MESH, vertices=vertices.tolist(), **kw)
    body = pb.createMultiBody(
        baseMass=0.0,
        baseCollisionShapeIndex=shape,
        basePosition=centre,
        baseOrientation=orientation,
        **kw,
    )
    pb.changeDynamics(body, -1, collisionMargin=0.0, **kw)
    pb.setCollisionFilterGroupMask(body, -1, 0, 0, **kw)
    error = 0.0 if vertices is None else _hull_error_m(pb, cid, body, vertices)
    return ObstacleBody(obstacle, int(body), error)


def add_obstacles(pb: Any, cid: int, obstacles: Sequence[ConvexObstacle]) -> list[ObstacleBody]:
    """One static body per obstacle in client ``cid`` (see the module docstring)."""
    return [_add_one(pb, cid, o) for o in obstacles]


def centre_distance(
    pb: Any, cid: int, sphere: int, radius_m: float, obstacle: ObstacleBody, around_m: float
) -> float | None:
    """pybullet's signed distance of the centre of ``sphere`` (radius ``radius_m``) to
    ``obstacle``: ``radius_m`` plus the closest points' contact distance (negative inside, where
    the penetration depth exceeds the radius) [m]; None if pybullet returned no points.

    ``around_m``: numpy's distance, to size the query's cut-off distance.
    """
    cutoff = max(around_m - radius_m, 0.0) + 1.0
    pts = pb.getClosestPoints(sphere, obstacle.body, cutoff, physicsClientId=cid)
    if not pts:
        return None
    return float(min(pt[8] for pt in pts)) + radius_m
