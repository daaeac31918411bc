"""Static obstacles as convex sets: projection, distance and separating planes, in numpy.

Every obstacle shape of a scenario is a vertical *prism*: a convex footprint in the x–y plane
(a polygon, or a disk for a cylinder) times an altitude interval ``[z_min, z_max]``, ENU
metres. Because the set is a Cartesian product, the Euclidean projection of a point is the
footprint projection of its x–y part and the clamp of its z, and the distance follows.

The planner keeps each vehicle-step away from an obstacle with one plane
(:func:`separating_planes`): a step's arc ``p_k + σ v_k + σ²a_k/2`` (σ ∈ [0, ΔT]) is a
quadratic Bézier curve inside the triangle of its control points ``p_k``, ``p_k + ΔT/2·v_k``,
``p_{k+1}`` (:func:`planner.dynamics.hull_velocity_coefficient_s`; with euler the middle point
is the segment's midpoint). A plane ``n̂·x = b`` with the obstacle in ``n̂·x ≤ b`` and all three
control points in ``n̂·x ≥ b + r`` keeps every point of the arc at distance ≥ r from the
obstacle, at every instant.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

#: Alternating-projection rounds between a step's control-point triangle and an obstacle when
#: looking for their closest pair (each round is one triangle and one obstacle projection);
#: pairs still moving more than :data:`CLOSEST_PAIR_MOVE_M` per round go on, up to
#: :data:`CLOSEST_PAIR_MAX_ROUNDS`. On 9,000 random triangle–obstacle pairs (box, cylinder,
#: prism) the plane then leaves the nearest control point within 1e-6 m of the true distance
#: in 99 % of the disjoint pairs.
CLOSEST_PAIR_ROUNDS = 24
CLOSEST_PAIR_MAX_ROUNDS = 400
CLOSEST_PAIR_MOVE_M = 1e-7
#: Faces whose normal is within acos(this) of the heading are entry/exit faces
#: (:func:`separating_planes`).
_ENTRY_COSINE = 0.5
#: Below this distance [m] a point counts as inside the obstacle (no outward normal).
_INSIDE_M = 1e-9


class ObstacleShape(str, Enum):
    """How an obstacle is written in the scenario (all are vertical convex prisms)."""

    #: Axis-aligned box, optionally turned by ``yaw_deg`` about its vertical centre line.
    BOX = "box"
    #: Vertical cylinder: a disk footprint.
    CYLINDER = "cylinder"
    #: Convex polygon footprint between two altitudes.
    PRISM = "prism"


@dataclass(frozen=True)
class ConvexObstacle:
    """One obstacle in the planner's form: footprint × ``[z_min_m, z_max_m]``, ENU metres."""

    id: str
    """The scenario's obstacle id."""
    shape: ObstacleShape
    """The shape it was written as."""
    z_min_m: float
    """Bottom altitude [m] (ENU z)."""
    z_max_m: float
    """Top altitude [m]."""
    clearance_m: float
    """r, the distance every vehicle keeps from it at every instant [m]."""
    polygon_m: np.ndarray | None = None
    """(V, 2) footprint vertices [m], counter-clockwise (box and prism); None for a cylinder."""
    center_m: np.ndarray | None = None
    """(2,) disk centre [m] (cylinder)."""
    radius_m: float = 0.0
    """Disk radius [m] (cylinder)."""

    # -- footprint ---------------------------------------------------------------------------
    def _edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Polygon edges: start vertices (V, 2), edge vectors (V, 2), outward unit normals
        (V, 2) and offsets (V,) (``n·x ≤ b`` inside)."""
        poly = self._polygon()
        nxt = np.roll(poly, -1, axis=0)
        edge = nxt - poly
        normal = np.stack([edge[:, 1], -edge[:, 0]], axis=1)  # CCW: outward is to the right
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        return poly, edge, normal, np.sum(normal * poly, axis=1)

    def _polygon(self) -> np.ndarray:
        if self.polygon_m is None:
            raise ValueError(f"obstacle {self.id!r} has no polygon footprint")
        return self.polygon_m

    def _footprint_projection(self, q2: np.ndarray) -> np.ndarray:
        """(P, 2) projections of x–y points ``q2`` (P, 2) onto the footprint."""
        if self.center_m is not None:
            rel = q2 - self.center_m
            dist = np.linalg.norm(rel, axis=1, keepdims=True)
            scale = np.minimum(1.0, self.radius_m / np.maximum(dist, 1e-300))
            return self.center_m + rel * scale
        poly, edge, normal, offset = self._edges()
        inside = np.all(q2 @ normal.T <= offset[None, :], axis=1)
        rel = q2[:, None, :] - poly[None, :, :]  # (P, V, 2)
        length2 = np.sum(edge * edge, axis=1)
        t = np.clip(np.sum(rel * edge[None], axis=2) / length2[None, :], 0.0, 1.0)
        cand = poly[None, :, :] + t[:, :, None] * edge[None, :, :]
        best = np.argmin(np.sum((q2[:, None, :] - cand) ** 2, axis=2), axis=1)
        proj = cand[np.arange(len(q2)), best]
        return np.where(inside[:, None], q2, proj)

    # -- the 3-D set -------------------------------------------------------------------------
    def project(self, q: np.ndarray) -> np.ndarray:
        """Closest points of the obstacle to points ``q`` (..., 3) [m]."""
        flat = np.asarray(q, dtype=float).reshape(-1, 3)
        out = np.empty_like(flat)
        out[:, :2] = self._footprint_projection(flat[:, :2])
        out[:, 2] = np.clip(flat[:, 2], self.z_min_m, self.z_max_m)
        return out.reshape(np.shape(q))

    def distance(self, q: np.ndarray) -> np.ndarray:
        """Euclidean distances (...) [m] of points ``q`` (..., 3) to the obstacle (0 inside)."""
        q = np.asarray(q, dtype=float)
        return np.linalg.norm(q - self.project(q), axis=-1)

    def face_planes(self) -> tuple[np.ndarray, np.ndarray]:
        """Supporting planes of the flat faces: normals (F, 3) and offsets (F,), the obstacle
        in ``n·x ≤ b``. Polygon sides, then top and bottom (a cylinder has only the last two)."""
        normals = [np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])]
        offsets = [np.array([self.z_max_m, -self.z_min_m])]
        if self.polygon_m is not None:
            _, _, normal, offset = self._edges()
            normals.insert(0, np.column_stack([normal, np.zeros(len(normal))]))
            offsets.insert(0, offset)
        return np.concatenate(normals), np.concatenate(offsets)

    def bounding_box(self) -> tuple[np.ndarray, np.ndarray]:
        """``(low, high)`` corners (3,) of the axis-aligned box around the obstacle [m]."""
        if self.center_m is not None:
            lo2, hi2 = self.center_m - self.radius_m, self.center_m + self.radius_m
        else:
            lo2, hi2 = self._polygon().min(axis=0), self._polygon().max(axis=0)
        return np.append(lo2, self.z_min_m), np.append(hi2, self.z_max_m)

    def contains(self, q: np.ndarray, tol_m: float = _INSIDE_M) -> np.ndarray:
        """(...) bool: points ``q`` (..., 3) within ``tol_m`` of the obstacle."""
        return self.distance(q) <= tol_m


@dataclass(frozen=True)
class Planes:
    """One plane per triangle: the obstacle in ``normal·x ≤ offset``."""

    normal: np.ndarray
    """(T, 3) unit normals."""
    offset_m: np.ndarray
    """(T,) offsets [m]."""
    separation_m: np.ndarray
    """(T,) how far the triangle's nearest control point stands beyond the plane [m]
    (negative: on the obstacle's side)."""


def triangle_projection(q: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """(T, 3) closest points of triangles ``tri`` (T, 3, 3) to points ``q`` (T, 3).

    Degenerate triangles (repeated or collinear points) are handled as segments or points.
    """
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    best = _segment_projection(q, a, b)
    for s, e in ((b, c), (c, a)):
        cand = _segment_projection(q, s, e)
        closer = np.sum((cand - q) ** 2, axis=1) < np.sum((best - q) ** 2, axis=1)
        best = np.where(closer[:, None], cand, best)
    # Interior: the projection onto the triangle's plane when its barycentrics are all ≥ 0.
    e0, e1, w = b - a, c - a, q - a
    d00, d01, d11 = np.sum(e0 * e0, 1), np.sum(e0 * e1, 1), np.sum(e1 * e1, 1)
    d20, d21 = np.sum(w * e0, 1), np.sum(w * e1, 1)
    det = d00 * d11 - d01 * d01
    ok = det > 1e-12 * np.maximum(d00 * d11, 1e-300)
    safe = np.where(ok, det, 1.0)
    beta, gamma = (d11 * d20 - d01 * d21) / safe, (d00 * d21 - d01 * d20) / safe
    inside = ok & (beta >= 0.0) & (gamma >= 0.0) & (beta + gamma <= 1.0)
    plane = a + beta[:, None] * e0 + gamma[:, None] * e1
    return np.where(inside[:, None], plane, best)


def _segment_projection(q: np.ndarray, s: np.ndarray, e: np.ndarray) -> np.ndarray:
    d = e - s
    length2 = np.sum(d * d, axis=1)
    t = np.sum((q - s) * d, axis=1) / np.where(length2 > 0.0, length2, 1.0)
    return s + np.clip(np.where(length2 > 0.0, t, 0.0), 0.0, 1.0)[:, None] * d


def separating_planes(
    obstacle: ConvexObstacle,
    tri: np.ndarray,
    heading: np.ndarray | None = None,
    faces: np.ndarray | None = None,
) -> Planes:
    """The best plane found between each triangle ``tri`` (T, 3, 3) and ``obstacle``.

    Candidates: the plane through the closest pair found by alternating projections (when the
    triangle and the obstacle are disjoint) and the flat faces' supporting planes, plus for a
    cylinder the radial plane towards the triangle's centroid. Each is a valid supporting plane
    of the obstacle; the one that leaves the triangle's nearest control point farthest out is
    returned (for a disjoint pair, up to the projections' accuracy, their distance).

    Args:
        heading: (T, 3) unit directions of travel: a face whose normal is within 60° of
            ±heading is not a candidate. Those are the faces a path through the obstacle
            enters and leaves by; choosing them for consecutive steps inside would ask the
            path to be on both sides at once. The lateral faces and the top send it around or
            over instead.
        faces: (F,) bool, which of :meth:`ConvexObstacle.face_planes` may be candidates
            (e.g. not the bottom of an obstacle standing on the ground).
    """
    t = len(tri)
    cand_n, cand_b = [], []
    h, o = _closest_pair(obstacle, tri)
    gap = h - o
    dist = np.linalg.norm(gap, axis=1)
    outside = dist > _INSIDE_M
    n_cp = np.where(outside[:, None], gap / np.maximum(dist, 1e-300)[:, None], [0.0, 0.0, 1.0])
    cand_n.append(n_cp)
    cand_b.append(np.where(outside, np.sum(n_cp * o, axis=1), obstacle.z_max_m))
    normals, offsets = obstacle.face_planes()
    usable = np.ones(len(normals), dtype=bool) if faces is None else faces
    for f in np.flatnonzero(usable):
        cand_n.append(np.broadcast_to(normals[f], (t, 3)))
        b_f = np.full(t, offsets[f])
        if heading is not None:  # an entry/exit face: never better than −inf
            b_f = np.where(np.abs(heading @ normals[f]) > _ENTRY_COSINE, np.inf, b_f)
        cand_b.append(b_f)
    if obstacle.center_m is not None:
        for radial in _radial_directions(obstacle, tri, heading):
            cand_n.append(np.column_stack([radial, np.zeros(t)]))
            cand_b.append(radial @ obstacle.center_m + obstacle.radius_m)
    n_all = np.stack(cand_n, axis=1)  # (T, C, 3)
    b_all = np.stack(cand_b, axis=1)  # (T, C)
    sep = np.min(np.einsum("tcx,tmx->tcm", n_all, tri), axis=2) - b_all
    best = np.argmax(sep, axis=1)
    rows = np.arange(t)
    return Planes(n_all[rows, best], b_all[rows, best], sep[rows, best])


def _radial_directions(
    obstacle: ConvexObstacle, tri: np.ndarray, heading: np.ndarray | None
) -> list[np.ndarray]:
    """Unit x–y directions of a cylinder's side planes to try: towards each triangle's centroid
    and, with a heading, both sideways of it."""
    t = len(tri)
    radial = tri.mean(axis=1)[:, :2] - np.asarray(obstacle.center_m)
    norm = np.linalg.norm(radial, axis=1)
    out = [np.where(norm[:, None] > 1e-12, radial / np.maximum(norm, 1e-300)[:, None], [1.0, 0.0])]
    if heading is None:
        return out
    side = np.column_stack([heading[:, 1], -heading[:, 0]])
    length = np.linalg.norm(side, axis=1)
    moving = length > 1e-9
    side = np.where(moving[:, None], side / np.maximum(length, 1e-300)[:, None], [1.0, 0.0])
    entry = np.abs(np.sum(out[0] * heading[:, :2], axis=1)) > _ENTRY_COSINE
    out[0] = np.where(entry[:, None], side, out[0])  # an entry/exit side: try sideways
    return [*out, side, -side] if t else out


def _closest_pair(obstacle: ConvexObstacle, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Alternating projections between each triangle (T, 3, 3) and the obstacle: points
    ``(h, o)`` (T, 3) on each, ``o`` the obstacle's closest point to ``h``."""
    o = obstacle.project(tri.mean(axis=1))
    h = triangle_projection(o, tri)
    moving = np.arange(len(tri))
    for rounds in range(1, CLOSEST_PAIR_MAX_ROUNDS + 1):
        sub = tri[moving]
        o[moving] = obstacle.project(h[moving])
        h_new = triangle_projection(o[moving], sub)
        step = np.linalg.norm(h_new - h[moving], axis=1)
        h[moving] = h_new
        if rounds >= CLOSEST_PAIR_ROUNDS:
            moving = moving[step > CLOSEST_PAIR_MOVE_M]
            if not len(moving):
                break
    return h, obstacle.project(h)


def hull_lower_bound(obstacle: ConvexObstacle, tri: np.ndarray) -> np.ndarray:
    """(T,) lower bounds [m] on the distance from each triangle (T, 3, 3) to ``obstacle``.

    ``dist(centroid) − radius``: every point of a triangle lies within its circumradius about
    the centroid bound (the farthest control point), and distance is 1-Lipschitz.
    """
    centre = tri.mean(axis=1)
    radius = np.max(np.linalg.norm(tri - centre[:, None, :], axis=2), axis=1)
    return obstacle.distance(centre) - radius


def box_far_mask(
    obstacle: ConvexObstacle, lo: np.ndarray, hi: np.ndarray, reach_m: float
) -> np.ndarray:
    """(T,) True where the boxes ``[lo, hi]`` (T, 3) are farther than ``reach_m`` from the
    obstacle's bounding box along some axis (a cheap prefilter before exact distances)."""
    o_lo, o_hi = obstacle.bounding_box()
    return np.any((lo > o_hi + reach_m) | (hi < o_lo - reach_m), axis=1)
