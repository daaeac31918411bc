"""A shortest horizontal route past the obstacles, for the warm start of one vehicle.

Bending a straight line around one obstacle at a time (:mod:`planner.obstacle_start`) fails
where obstacles stand close together: the way round one leads into the next, and a path left
in a gap narrower than twice the clearance traps the DCA (the planes of the two sides cannot
both be met, so the slack never goes). This module finds a route through the gaps that are
wide enough, on a grid of the geofence's floor:

1. the obstacles that reach into the vehicle's altitude band (between its start and goal
   altitudes, widened by the reach) block every cell whose centre is within the reach of
   their footprint; the start and goal cells are always free;
2. Dijkstra's algorithm (8-connected, edge length as cost; ``scipy.sparse.csgraph``) gives the
   shortest cell path, and string pulling drops every corner the straight segment can skip
   without crossing a blocked cell;
3. the polyline is resampled at equal arc length to the plan's K points, the altitude
   varying linearly from start to goal.

Only a linearisation point: the DCA then makes it dynamically feasible and optimal.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from planner.obstacle_geometry import ConvexObstacle

#: Most grid cells of one route (the cell size grows above it).
MAX_CELLS = 40_000
#: Cell size as a fraction of the smallest reach of the blocking obstacles.
CELL_FRACTION = 0.4
#: Samples per cell length when checking that a shortcut segment stays in free cells.
SHORTCUT_SAMPLES_PER_CELL = 2.0


class _Grid:
    """The free cells of the geofence floor for one altitude band."""

    def __init__(
        self,
        lo: np.ndarray,
        hi: np.ndarray,
        blocking: list[tuple[ConvexObstacle, float]],
        band_z: float,
    ) -> None:
        smallest = min(r for _, r in blocking)
        area = float(np.prod(hi[:2] - lo[:2]))
        self.h = max(CELL_FRACTION * smallest, float(np.sqrt(area / MAX_CELLS)))
        self.lo = lo[:2]
        self.shape = tuple(int(np.ceil(s / self.h)) for s in (hi[:2] - lo[:2]))
        ix, iy = np.meshgrid(np.arange(self.shape[0]), np.arange(self.shape[1]), indexing="ij")
        centres = self.lo + (np.stack([ix, iy], axis=-1).reshape(-1, 2) + 0.5) * self.h
        self.free = np.ones(len(centres), dtype=bool)
        for obstacle, reach in blocking:
            z = np.clip(band_z, obstacle.z_min_m, obstacle.z_max_m)  # horizontal distance
            pts = np.column_stack([centres, np.full(len(centres), z)])
            self.free &= obstacle.distance(pts) >= reach

    def cell(self, xy: np.ndarray) -> int:
        i, j = np.clip(((xy - self.lo) / self.h).astype(int), 0, np.array(self.shape) - 1)
        return int(i) * self.shape[1] + int(j)

    def centre(self, cell: int) -> np.ndarray:
        return self.lo + (np.array(divmod(cell, self.shape[1])) + 0.5) * self.h

    def graph(self) -> sp.csr_matrix:
        """8-connected edges between free cells, weighted by length."""
        nx, ny = self.shape
        ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
        rows, cols, w = [], [], []
        for di, dj in ((1, 0), (0, 1), (1, 1), (1, -1)):
            i2, j2 = ii + di, jj + dj
            ok = (i2 < nx) & (j2 >= 0) & (j2 < ny)
            a, b = ii[ok] * ny + jj[ok], i2[ok] * ny + j2[ok]
            keep = self.free[a] & self.free[b]
            rows.append(a[keep])
            cols.append(b[keep])
            w.append(np.full(int(keep.sum()), self.h * float(np.hypot(di, dj))))
        r, c, v = np.concatenate(rows), np.concatenate(cols), np.concatenate(w)
        n = nx * ny
        both = (np.concatenate([r, c]), np.concatenate([c, r]))
        return sp.csr_matrix((np.concatenate([v, v]), both), shape=(n, n))

    def segment_free(self, a: np.ndarray, b: np.ndarray) -> bool:
        samples = max(2, int(np.ceil(np.linalg.norm(b - a) / self.h * SHORTCUT_SAMPLES_PER_CELL)))
        t = np.linspace(0.0, 1.0, samples)[:, None]
        pts = a + t * (b - a)
        cells = [self.cell(q) for q in pts]
        return bool(np.all(self.free[cells]))


def _pull(grid: _Grid, points: list[np.ndarray]) -> list[np.ndarray]:
    """String pulling: from each kept point, jump to the farthest point in free line of sight."""
    out = [points[0]]
    i = 0
    while i < len(points) - 1:
        j = len(points) - 1
        while j > i + 1 and not grid.segment_free(points[i], points[j]):
            j -= 1
        out.append(points[j])
        i = j
    return out


def _resample(poly: np.ndarray, z0: float, z1: float, steps: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    t = np.linspace(0.0, s[-1], steps)
    xy = np.column_stack([np.interp(t, s, poly[:, 0]), np.interp(t, s, poly[:, 1])])
    z = z0 + (z1 - z0) * (t / max(s[-1], 1e-12))
    return np.column_stack([xy, z])


def horizontal_route(
    start: np.ndarray,
    goal: np.ndarray,
    steps: int,
    obstacles: tuple[ConvexObstacle, ...],
    reach: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
) -> np.ndarray | None:
    """(K, 3) points from ``start`` to ``goal`` [m] along the shortest horizontal route that
    keeps ``reach[o]`` from every obstacle reaching into the altitude band; None when no
    obstacle does or no route exists on the grid."""
    z_lo, z_hi = min(start[2], goal[2]), max(start[2], goal[2])
    blocking = [
        (o, float(r))
        for o, r in zip(obstacles, reach, strict=True)
        if o.z_min_m - r < z_hi and o.z_max_m + r > z_lo
    ]
    if not blocking:
        return None
    grid = _Grid(box[0], box[1], blocking, 0.5 * (z_lo + z_hi))
    a, b = grid.cell(start[:2]), grid.cell(goal[:2])
    grid.free[[a, b]] = True
    dist, pred = dijkstra(grid.graph(), indices=a, return_predecessors=True)
    if not np.isfinite(dist[b]):
        return None
    cells = [b]
    while cells[-1] != a:
        cells.append(int(pred[cells[-1]]))
    points = [start[:2]] + [grid.centre(c) for c in reversed(cells[1:-1])] + [goal[:2]]
    poly = np.array(_pull(grid, points))
    return _resample(poly, float(start[2]), float(goal[2]), steps)
