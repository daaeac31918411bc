"""Static obstacles of a scenario: the ``obstacles:`` schema and its semantic checks.

Each obstacle has a unique ``id`` and exactly one shape, ENU metres::

    obstacle_clearance_m: 2.0          # default separation_m / 2
    obstacles:
      - {id: hall, box: {min_m: [10, -15, 0], max_m: [25, 5, 18]}, clearance_m: 3.0}
      - {id: mast, cylinder: {center_m: [-8, 12], radius_m: 0.8, z_min_m: 0, z_max_m: 45}}
      - {id: depot, prism: {polygon_m: [[-30, -10], [-18, -12], [-16, 0]], z_min_m: 0,
                            z_max_m: 12}}

:func:`convex_obstacles` turns them into :class:`~planner.obstacle_geometry.ConvexObstacle`
(footprint × altitude interval), the form the planner, the validation and the exporters use.
"""

from __future__ import annotations

import math
from typing import Annotated, Any

import numpy as np
from pydantic import BeforeValidator, Field, model_validator

from planner import limits
from planner.errors import ScenarioError
from planner.fields import Clearance, Coordinate, Name, Position3, PositiveReal, StrictModel
from planner.obstacle_geometry import ConvexObstacle, ObstacleShape

#: Relative tolerance of the footprint checks (convexity, area), against the footprint's size.
_SHAPE_RTOL = 1e-9
#: Most vertices of one prism footprint.
MAX_POLYGON_VERTICES = 64
#: Most obstacles in one scenario.
MAX_OBSTACLES = 500


def _two_numbers(value: Any) -> Any:
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise ValueError("must be a list of 2 numbers")
    return value


Point2 = Annotated[tuple[Coordinate, Coordinate], BeforeValidator(_two_numbers)]


class BoxObstacle(StrictModel):
    """A box: axis-aligned corners, then turned by ``yaw_deg`` about its vertical centre line."""

    min_m: Position3
    """Lower corner before the turn (x east, y north, z up) [m]."""
    max_m: Position3
    """Upper corner before the turn [m]."""
    yaw_deg: Annotated[float, Field(strict=True, allow_inf_nan=False, ge=-360.0, le=360.0)] = 0.0
    """Turn about the vertical line through the centre, counter-clockwise seen from above
    (from east towards north) [deg]."""


class CylinderObstacle(StrictModel):
    """A vertical cylinder."""

    center_m: Point2
    """Axis position (x east, y north) [m]."""
    radius_m: PositiveReal
    """Radius [m] (> 0)."""
    z_min_m: Coordinate
    """Bottom altitude (ENU z) [m]."""
    z_max_m: Coordinate
    """Top altitude [m]."""


class PrismObstacle(StrictModel):
    """A convex polygon footprint between two altitudes (a non-convex one: several prisms)."""

    polygon_m: Annotated[list[Point2], Field(min_length=3, max_length=MAX_POLYGON_VERTICES)]
    """Footprint vertices (x east, y north) [m], in order around it (either direction)."""
    z_min_m: Coordinate
    """Bottom altitude (ENU z) [m]."""
    z_max_m: Coordinate
    """Top altitude [m]."""


_SHAPES = tuple(s.value for s in ObstacleShape)


class ObstacleSpec(StrictModel):
    """One static obstacle: an id, exactly one shape and an optional clearance."""

    id: Name
    """Unique obstacle name (letters, digits, ``_ . -``)."""
    box: BoxObstacle | None = None
    """The obstacle as a (turned) box."""
    cylinder: CylinderObstacle | None = None
    """The obstacle as a vertical cylinder."""
    prism: PrismObstacle | None = None
    """The obstacle as a convex prism."""
    clearance_m: Clearance | None = None
    """Distance every vehicle keeps from this obstacle at every instant [m]; None: the
    scenario's ``obstacle_clearance_m``."""

    @model_validator(mode="before")
    @classmethod
    def _one_shape(cls, value: Any) -> Any:
        if not isinstance(value, dict):
            return value
        known = {"id", "clearance_m", *_SHAPES}
        unknown = [k for k in value if k not in known]
        if unknown:
            raise ValueError(
                f"unknown shape or key {unknown[0]!r} (an obstacle has an id, one shape of "
                f"{', '.join(_SHAPES)} and optionally clearance_m)"
            )
        given = [k for k in _SHAPES if value.get(k) is not None]
        if len(given) != 1:
            found = ", ".join(given) if given else "none"
            raise ValueError(f"needs exactly one shape of {', '.join(_SHAPES)} (found {found})")
        return value

    @property
    def shape(self) -> ObstacleShape:
        """Which shape the obstacle is written as."""
        return next(s for s in ObstacleShape if getattr(self, s.value) is not None)


def _box_polygon(box: BoxObstacle) -> np.ndarray:
    lo, hi = np.asarray(box.min_m, float), np.asarray(box.max_m, float)
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    centre = 0.5 * (lo[:2] + hi[:2])
    yaw = math.radians(box.yaw_deg)
    rot = np.array([[math.cos(yaw), -math.sin(yaw)], [math.sin(yaw), math.cos(yaw)]])
    return centre + (corners - centre) @ rot.T


def _counter_clockwise(poly: np.ndarray) -> np.ndarray:
    x, y = poly[:, 0], poly[:, 1]
    area2 = float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    return poly if area2 > 0 else poly[::-1].copy()


def to_convex(spec: ObstacleSpec, default_clearance_m: float) -> ConvexObstacle:
    """The planner's form of one (already checked) obstacle."""
    clearance = default_clearance_m if spec.clearance_m is None else spec.clearance_m
    if spec.box is not None:
        return ConvexObstacle(
            spec.id,
            ObstacleShape.BOX,
            float(spec.box.min_m[2]),
            float(spec.box.max_m[2]),
            clearance,
            polygon_m=_counter_clockwise(_box_polygon(spec.box)),
        )
    if spec.cylinder is not None:
        cyl = spec.cylinder
        return ConvexObstacle(
            spec.id,
            ObstacleShape.CYLINDER,
            float(cyl.z_min_m),
            float(cyl.z_max_m),
            clearance,
            center_m=np.asarray(cyl.center_m, dtype=float),
            radius_m=float(cyl.radius_m),
        )
    prism = spec.prism
    if prism is None:  # pragma: no cover - the validator guarantees one shape
        raise ValueError(f"obstacle {spec.id!r} has no shape")
    return ConvexObstacle(
        spec.id,
        ObstacleShape.PRISM,
        float(prism.z_min_m),
        float(prism.z_max_m),
        clearance,
        polygon_m=_counter_clockwise(np.asarray(prism.polygon_m, dtype=float)),
    )


def _check_polygon(field: str, poly: np.ndarray) -> None:
    """Refuse a footprint that is not a convex polygon with an area."""
    size = max(1.0, float(np.ptp(poly, axis=0).max()))
    edge = np.roll(poly, -1, axis=0) - poly
    lengths = np.linalg.norm(edge, axis=1)
    if np.any(lengths <= _SHAPE_RTOL * size):
        i = int(np.argmax(lengths <= _SHAPE_RTOL * size))
        raise ScenarioError(
            field, f"degenerate polygon: vertices {i} and {(i + 1) % len(poly)} coincide"
        )
    cross = (
        edge[:, 0] * np.roll(edge, -1, axis=0)[:, 1] - edge[:, 1] * np.roll(edge, -1, axis=0)[:, 0]
    )
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))
    if area <= _SHAPE_RTOL * size * size:
        raise ScenarioError(field, "degenerate polygon: it has no area")
    turn = np.sign(np.where(np.abs(cross) <= _SHAPE_RTOL * size * size, 0.0, cross))
    angles = np.arctan2(cross, np.sum(edge * np.roll(edge, -1, axis=0), axis=1))
    if (np.any(turn > 0) and np.any(turn < 0)) or abs(abs(angles.sum()) - 2 * math.pi) > 1e-6:
        raise ScenarioError(
            field, "polygon is not convex (give a non-convex footprint as several prisms)"
        )


def _check_shape(path: str, spec: ObstacleSpec) -> None:
    if spec.box is not None:
        for axis in range(3):
            if not spec.box.min_m[axis] < spec.box.max_m[axis]:
                raise ScenarioError(f"{path}.box.max_m[{axis}]", "must be greater than min_m")
        return
    part = spec.cylinder if spec.cylinder is not None else spec.prism
    if part is None:  # pragma: no cover - the validator guarantees one shape
        return
    name = spec.shape.value
    if not part.z_min_m < part.z_max_m:
        raise ScenarioError(f"{path}.{name}.z_max_m", "must be greater than z_min_m")
    if spec.prism is not None:
        _check_polygon(f"{path}.prism.polygon_m", np.asarray(spec.prism.polygon_m, dtype=float))


def check_obstacles(
    specs: list[ObstacleSpec],
    default_clearance_m: float,
    vehicles: list[tuple[str, np.ndarray, np.ndarray]],
) -> None:
    """Semantic checks of ``obstacles``; raises :class:`ScenarioError` on the first failure.

    Args:
        specs: the scenario's obstacles.
        default_clearance_m: ``obstacle_clearance_m`` in force.
        vehicles: ``(id, start (3,), goal (3,))`` of each vehicle, in scenario order [m].
    """
    if len(specs) > MAX_OBSTACLES:
        raise ScenarioError("obstacles", f"{len(specs)} obstacles, at most {MAX_OBSTACLES}")
    seen: dict[str, int] = {}
    for q, spec in enumerate(specs):
        path = f"obstacles[{q}]"
        if spec.id in seen:
            raise ScenarioError(
                f"{path}.id", f"duplicate id {spec.id!r} (also obstacles[{seen[spec.id]}])"
            )
        seen[spec.id] = q
        _check_shape(path, spec)
    for q, spec in enumerate(specs):
        obstacle = to_convex(spec, default_clearance_m)
        for i, (vid, start, goal) in enumerate(vehicles):
            for name, point in (("start_m", start), ("goal_m", goal)):
                dist = float(obstacle.distance(point))
                if dist < obstacle.clearance_m * (1 - _SHAPE_RTOL):
                    where = "inside" if dist <= 0.0 else f"{dist:.3f} m from"
                    raise ScenarioError(
                        f"vehicles[{i}].{name}",
                        f"vehicle {vid!r} is {where} obstacle {spec.id!r} "
                        f"(obstacles[{q}]), closer than its clearance {obstacle.clearance_m:g} m",
                    )


#: Type of the scenario's ``obstacles`` field.
ObstacleList = Annotated[list[ObstacleSpec], Field(max_length=MAX_OBSTACLES)]
#: Type of ``obstacle_clearance_m``.
ObstacleClearance = Annotated[
    float, Field(strict=True, allow_inf_nan=False, ge=0.0, le=limits.MAX_SEPARATION_M)
]
__all__ = [
    "BoxObstacle",
    "CylinderObstacle",
    "ObstacleClearance",
    "ObstacleList",
    "ObstacleSpec",
    "PrismObstacle",
    "check_obstacles",
    "to_convex",
]
