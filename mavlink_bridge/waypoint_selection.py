"""Which stream samples become a mission's waypoints, and how far the legs between them stray.

Split from :mod:`mavlink_bridge.missions` (which builds the items): the time-synchronised
Douglas–Peucker selection within a deviation bound, fixed-interval selection, and the per-sample
path and schedule deviations of a chosen set of waypoints, and the acceptance radius of each
waypoint from the turn the path makes there.
"""

from __future__ import annotations

import math

import numpy as np

#: Smallest acceptance radius written [m].
MIN_ACCEPTANCE_RADIUS_M = 0.1
#: Legs shorter than this are flown as a hold (param1 of NAV_WAYPOINT) instead of a speed [m].
MIN_LEG_M = 0.01


def segment_distances(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distances of ``points`` (n, 3) from the segment a–b (a point when a == b) [m]."""
    ab = b - a
    den = float(ab @ ab)
    if den <= 0.0:
        return np.linalg.norm(points - a, axis=-1)
    s = np.clip((points - a) @ ab / den, 0.0, 1.0)
    return np.linalg.norm(points - (a + s[:, None] * ab), axis=-1)


def synchronized_distances(
    points: np.ndarray, t_s: np.ndarray, a: np.ndarray, b: np.ndarray, ta: float, tb: float
) -> np.ndarray:
    """Distances of ``points`` at times ``t_s`` from where a leg a→b flown at constant speed
    from ``ta`` to ``tb`` puts the vehicle at the same times [m]. Never less than the distance
    from the segment, so a bound on it bounds both path and schedule deviation."""
    s = np.clip((t_s - ta) / (tb - ta), 0.0, 1.0)
    return np.linalg.norm(points - (a + s[:, None] * (b - a)), axis=-1)


def select_max_deviation(
    position_m: np.ndarray, t_s: np.ndarray, max_deviation_m: float
) -> np.ndarray:
    """Sample indices (sorted, first and last included) whose legs stay within the bound.

    Douglas–Peucker on the 3-D positions with the *time-synchronised* distance (the vehicle
    flies each leg at its constant average speed): a leg is split at its worst sample while
    that sample is more than ``max_deviation_m`` from where the leg puts the vehicle at that
    time. On return every sample is within the bound of its leg — in space (distance from the
    segment) and in schedule. A larger bound never keeps more waypoints.
    """
    p = np.asarray(position_m, dtype=float)
    t = np.asarray(t_s, dtype=float)
    n = len(p)
    keep = {0, n - 1}
    stack = [(0, n - 1)]
    while stack:
        i, j = stack.pop()
        if j - i < 2:
            continue
        d = synchronized_distances(p[i + 1 : j], t[i + 1 : j], p[i], p[j], t[i], t[j])
        k = int(np.argmax(d))
        if d[k] > max_deviation_m:
            mid = i + 1 + k
            keep.add(mid)
            stack.extend(((i, mid), (mid, j)))
    return np.array(sorted(keep), dtype=int)


def select_every(t_s: np.ndarray, every_s: float) -> np.ndarray:
    """Indices of the first sample at or after each multiple of ``every_s``, plus the ends."""
    t = np.asarray(t_s, dtype=float)
    targets = np.arange(1, int(math.floor((t[-1] - t[0]) / every_s + 1e-9)) + 1) * every_s + t[0]
    idx = np.searchsorted(t, targets - 1e-9)
    return np.unique(np.concatenate([[0], idx[idx < len(t)], [len(t) - 1]])).astype(int)


def path_deviation(position_m: np.ndarray, waypoint_sample: np.ndarray) -> np.ndarray:
    """(M,) distance of every stream sample from the leg it belongs to [m]."""
    p = np.asarray(position_m, dtype=float)
    dev = np.zeros(len(p))
    for i, j in zip(waypoint_sample[:-1], waypoint_sample[1:], strict=True):
        dev[i : j + 1] = np.maximum(dev[i : j + 1], segment_distances(p[i : j + 1], p[i], p[j]))
    return dev


def schedule_deviation(
    position_m: np.ndarray, t_s: np.ndarray, waypoint_sample: np.ndarray
) -> np.ndarray:
    """(M,) distance of every sample from where constant-speed legs put the vehicle then [m]."""
    p, t = np.asarray(position_m, dtype=float), np.asarray(t_s, dtype=float)
    dev = np.zeros(len(p))
    for i, j in zip(waypoint_sample[:-1], waypoint_sample[1:], strict=True):
        d = synchronized_distances(p[i : j + 1], t[i : j + 1], p[i], p[j], t[i], t[j])
        dev[i : j + 1] = np.maximum(dev[i : j + 1], d)
    return dev


# -- acceptance radii -----------------------------------------------------------------------------
def turn_angles(waypoints_m: np.ndarray) -> np.ndarray:
    """(W,) angle by which the path turns at each waypoint [rad]; 0 at both ends and where a
    neighbouring leg is shorter than :data:`MIN_LEG_M` (no direction)."""
    wp = np.asarray(waypoints_m, dtype=float)
    out = np.zeros(len(wp))
    for w in range(1, len(wp) - 1):
        a, b = wp[w] - wp[w - 1], wp[w + 1] - wp[w]
        la, lb = float(np.linalg.norm(a)), float(np.linalg.norm(b))
        if la >= MIN_LEG_M and lb >= MIN_LEG_M:
            out[w] = math.acos(min(1.0, max(-1.0, float(a @ b) / (la * lb))))
    return out


def acceptance_radii(
    waypoints_m: np.ndarray,
    pass_speed_m_s: np.ndarray,
    cut_budget_m: float,
    corner_accel_m_s2: float | None,
) -> np.ndarray:
    """(W,) acceptance radius of each waypoint from the geometry [m].

    The base radius is ``clip(cut_budget/2, MIN_ACCEPTANCE_RADIUS_M, leg/4)`` of the leg
    ending there. With ``corner_accel_m_s2`` (the lateral acceleration the autopilot turns
    with), a turn by θ flown at the planned pass speed ``v`` on an arc inscribed in the
    acceptance circle needs ``R = v² tan(θ/2) / a``; the radius grows to that, but not past
    where the arc cuts the corner by more than ``cut_budget`` (the cut is ``R tan(θ/4)``) nor
    past 0.9 of either adjoining leg. So the vehicle slows for a corner only as far as the
    plan does, and stays within about ``2·cut_budget`` of the planned path.
    """
    wp = np.asarray(waypoints_m, dtype=float)
    legs = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    radii = np.full(len(wp), MIN_ACCEPTANCE_RADIUS_M)
    radii[1:] = np.maximum(MIN_ACCEPTANCE_RADIUS_M, np.minimum(0.5 * cut_budget_m, 0.25 * legs))
    if corner_accel_m_s2 is None:
        return radii
    theta = turn_angles(wp)
    for w in np.flatnonzero(theta > 1e-6):
        need = float(pass_speed_m_s[w]) ** 2 * math.tan(theta[w] / 2.0) / corner_accel_m_s2
        cap = min(cut_budget_m / math.tan(theta[w] / 4.0), 0.9 * legs[w - 1], 0.9 * legs[w])
        radii[w] = max(radii[w], min(need, cap))
    return radii
