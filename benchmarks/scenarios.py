"""Seeded generators of congested swarm scenarios for the scaling benchmark.

All return scenario dicts in dcaswarm's schema (:func:`planner.scenario_from_dict`), with the
paper's parameters: d = 5 m, K = 30 (K = 40 from 64 UAVs on), m = 1 kg, v_max = 5 m/s,
F_max = 2 N, ρ^f = 1, a = 0.01. ``model`` picks the planner model:

* ``paper``: forward-Euler dynamics, separation at plan points only, no margin (the paper's
  problem, comparable with the naive DCA and dccp);
* ``default``: dcaswarm's defaults (zero-order hold, intersample cuts: continuous-time safe).

Families:

* :func:`circle_swap`: antipodal swap through a shared centre (every straight line meets every
  other at the centre at the same time);
* :func:`random_box`: random starts and goals in a box, each goal 15–40 m from its start and
  aimed roughly through the box centre, so many straight lines collide;
* the harder families (:data:`HARD_FAMILIES`): :func:`sphere_swap` (antipodal swap on a
  sphere: head-on encounters from every 3-D direction), :func:`formation_shuffle` (a dense
  grid block whose members swap places at random) and :func:`random_assignment` (random
  starts and goals paired at random).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

SEPARATION_M = 5.0
MAX_SPEED_M_S = 5.0
MAX_FORCE_N = 2.0
#: Clearance beyond d kept between any two starts (and any two goals) [m].
START_GAP_M = 1.0
#: Reachability margin: v_max·ΔT·(K − 1) ≥ this × the longest start–goal distance.
REACH_FACTOR = 1.3
MODELS = ("paper", "default")
FAMILIES = ("circle_swap", "random_box")
#: Harder families (fully 3-D, dense, arbitrary assignments), benchmarked with the default
#: model and the split and joint couplings.
HARD_FAMILIES = ("sphere_swap", "formation_shuffle", "random_assignment")


def steps_for(n: int) -> int:
    """K for an ``n``-UAV scenario: 30, or 40 from 64 UAVs on."""
    return 40 if n >= 64 else 30


def _dt_for(distance_m: float, steps: int) -> float:
    """Smallest ΔT ≥ 0.5 s (multiple of 0.05 s) with v_max·ΔT·(K−1) ≥ 1.3·distance."""
    need = REACH_FACTOR * distance_m / (MAX_SPEED_M_S * (steps - 1))
    return max(0.5, math.ceil(need / 0.05 - 1e-9) * 0.05)


def _planner_block(model: str) -> tuple[str, dict[str, Any]]:
    if model == "paper":
        return "euler", {"intersample": "off", "margin_m": 0.0}
    if model == "default":
        return "zoh", {}
    raise ValueError(f"unknown model {model!r} (choose {', '.join(MODELS)})")


def _document(
    name: str,
    starts: np.ndarray,
    goals: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    steps: int,
    dt_s: float,
    model: str,
) -> dict[str, Any]:
    discretization, planner = _planner_block(model)
    return {
        "name": name,
        "separation_m": SEPARATION_M,
        "horizon": {"steps": steps, "dt_s": round(dt_s, 6)},
        "discretization": discretization,
        "bounds_m": {"min": [float(x) for x in lo], "max": [float(x) for x in hi]},
        "weights": {"force": 1.0, "goal_per_step": 0.01},
        "vehicle_defaults": {
            "mass_kg": 1.0,
            "max_speed_m_s": MAX_SPEED_M_S,
            "max_force_n": MAX_FORCE_N,
        },
        "vehicles": [
            {
                "id": f"uav{i + 1}",
                "start_m": [float(x) for x in starts[i]],
                "goal_m": [float(x) for x in goals[i]],
            }
            for i in range(len(starts))
        ],
        "planner": planner,
    }


def _min_pairwise(points: np.ndarray) -> float:
    if len(points) < 2:
        return math.inf
    diff = np.linalg.norm(points[:, None] - points[None, :], axis=-1)
    diff[np.tril_indices(len(points))] = np.inf
    return float(diff.min())


def circle_swap(n: int, *, seed: int = 0, model: str = "paper") -> dict[str, Any]:
    """``n`` UAVs on a horizontal circle, each flying to its antipode through the centre.

    The radius is the smallest (at least 20 m) that keeps neighbouring starts ≥ d + 1 m apart
    after the perturbation (angles ±2 % of the spacing, altitudes 15 ± 0.05 m, from ``seed``);
    goals are the mirror images through (0, 0, 15). The box leaves 10 m around the circle,
    z ∈ [0, 30]; ΔT makes the swap reachable with 30 % margin.
    """
    if n < 2:
        raise ValueError("circle_swap needs at least 2 UAVs")
    rng = np.random.default_rng(seed)
    spacing = 2.0 * math.pi / n
    jitter = 0.02 * spacing
    # chord between neighbours at the worst-case angle jitter must be ≥ d + gap
    radius = max(20.0, (SEPARATION_M + START_GAP_M) / (2.0 * math.sin((spacing - 2 * jitter) / 2)))
    radius = math.ceil(radius * 10.0) / 10.0
    theta = spacing * np.arange(n) + rng.uniform(-jitter, jitter, n)
    z = 15.0 + rng.uniform(-0.05, 0.05, n)
    starts = np.column_stack([radius * np.cos(theta), radius * np.sin(theta), z])
    goals = np.column_stack([-starts[:, 0], -starts[:, 1], 30.0 - z])
    assert _min_pairwise(starts) >= SEPARATION_M + START_GAP_M - 1e-9
    steps = steps_for(n)
    half = radius + 10.0
    lo, hi = np.array([-half, -half, 0.0]), np.array([half, half, 30.0])
    dt = _dt_for(2.0 * radius, steps)
    return _document(f"circle_swap_N{n}", starts, goals, lo, hi, steps, dt, model)


def random_box(n: int, seed: int = 0, *, model: str = "paper") -> dict[str, Any]:
    """``n`` UAVs with random starts and goals in a box, straight lines colliding.

    Starts are drawn uniformly (rejection sampling) in a square of side ``max(50, 8√n)`` m,
    z ∈ [5, 25] m, pairwise ≥ d + 1 m apart. Each goal lies 15–40 m from its start in the
    direction of the box centre (±0.6 rad in heading, ±0.3 rad in pitch), inside the box and
    ≥ d + 1 m from the other goals. Draws repeat (same generator) until the straight-line
    plan has at least ``max(2, n // 3)`` colliding pairs.
    """
    if n < 2:
        raise ValueError("random_box needs at least 2 UAVs")
    rng = np.random.default_rng(seed)
    side = max(50.0, 8.0 * math.sqrt(n))
    half = side / 2.0
    lo, hi = np.array([-half, -half, 0.0]), np.array([half, half, 30.0])
    inner_lo, inner_hi = np.array([-half, -half, 5.0]), np.array([half, half, 25.0])
    need = SEPARATION_M + START_GAP_M
    steps = steps_for(n)
    for _attempt in range(100):
        starts: list[np.ndarray] = []
        goals: list[np.ndarray] = []
        tries = 0
        while len(starts) < n:
            tries += 1
            if tries > 200_000:
                raise RuntimeError(f"random_box: cannot place {n} UAVs in a {side:.0f} m box")
            s = rng.uniform(inner_lo, inner_hi)
            if starts and np.min(np.linalg.norm(np.array(starts) - s, axis=1)) < need:
                continue
            heading = math.atan2(-s[1], -s[0]) + rng.uniform(-0.6, 0.6)
            pitch = rng.uniform(-0.3, 0.3)
            dist = rng.uniform(15.0, 40.0)
            g = s + dist * np.array(
                [
                    math.cos(pitch) * math.cos(heading),
                    math.cos(pitch) * math.sin(heading),
                    math.sin(pitch),
                ]
            )
            if np.any(g < inner_lo) or np.any(g > inner_hi):
                continue
            if goals and np.min(np.linalg.norm(np.array(goals) - g, axis=1)) < need:
                continue
            starts.append(s)
            goals.append(g)
        st, go = np.array(starts), np.array(goals)
        if straight_line_conflicts(st, go, steps) >= max(2, n // 3):
            break
    else:
        raise RuntimeError("random_box: no draw with enough straight-line conflicts")
    dt = _dt_for(float(np.linalg.norm(go - st, axis=1).max()), steps)
    return _document(f"random_box_N{n}_s{seed}", st, go, lo, hi, steps, dt, model)


def sphere_swap(n: int, *, seed: int = 0, model: str = "paper") -> dict[str, Any]:
    """``n`` UAVs on a sphere, each flying to its antipode: fully 3-D head-on encounters.

    Starts are a Fibonacci lattice on a sphere (rotated by a random rotation from ``seed``)
    whose radius keeps every two starts ≥ d + 1 m apart; every straight line passes through
    the centre at mid-time, from every direction. The box leaves 8 m around the sphere.
    """
    if n < 2:
        raise ValueError("sphere_swap needs at least 2 UAVs")
    rng = np.random.default_rng(seed)
    k = np.arange(n) + 0.5
    polar = np.arccos(1.0 - 2.0 * k / n)
    azimuth = math.pi * (1.0 + math.sqrt(5.0)) * k
    unit = np.column_stack(
        [np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)]
    )
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    unit = unit @ q.T
    radius = 10.0
    while _min_pairwise(radius * unit) < SEPARATION_M + START_GAP_M:
        radius += 0.5
    centre = np.array([0.0, 0.0, radius + 8.0])
    starts = centre + radius * unit
    goals = centre - radius * unit
    half = radius + 8.0
    lo, hi = np.array([-half, -half, 0.0]), np.array([half, half, 2.0 * half])
    steps = steps_for(n)
    dt = _dt_for(2.0 * radius, steps)
    return _document(f"sphere_swap_N{n}", starts, goals, lo, hi, steps, dt, model)


def formation_shuffle(n: int, *, seed: int = 0, model: str = "paper") -> dict[str, Any]:
    """A dense 3-D grid formation (d + 1 m spacing) whose members swap places at random.

    Starts fill a near-cubic grid; each vehicle's goal is another grid point (a random
    permutation from ``seed``) moved by 2 m sideways, so the whole block crosses itself:
    every vehicle has neighbours at d + 1 m all the way, in every direction.
    """
    if n < 2:
        raise ValueError("formation_shuffle needs at least 2 UAVs")
    rng = np.random.default_rng(seed)
    side = math.ceil(n ** (1.0 / 3.0))
    spacing = SEPARATION_M + START_GAP_M
    grid = np.array(
        [(x, y, z) for z in range(side) for y in range(side) for x in range(side)], float
    )[:n]
    centre = np.array([0.0, 0.0, 12.0 + spacing * (side - 1) / 2.0])
    starts = (grid - grid.mean(axis=0)) * spacing + centre
    goals = starts[rng.permutation(n)] + np.array([2.0, 0.0, 0.0])
    half = spacing * side / 2.0 + 15.0
    lo = np.array([-half, -half, 0.0])
    hi = np.array([half, half, centre[2] + half])
    steps = steps_for(n)
    dt = _dt_for(float(np.linalg.norm(goals - starts, axis=1).max()), steps)
    return _document(f"formation_shuffle_N{n}_s{seed}", starts, goals, lo, hi, steps, dt, model)


def random_assignment(n: int, seed: int = 0, *, model: str = "paper") -> dict[str, Any]:
    """Random starts and random goals in a 3-D box, paired at random (no aiming).

    Starts and goals are drawn independently (rejection sampling, pairwise ≥ d + 1 m) in a
    box of side ``max(40, 9·n^(1/3))`` m and height 30 m and assigned by a random permutation:
    lines of every length and direction, crossing anywhere.
    """
    if n < 2:
        raise ValueError("random_assignment needs at least 2 UAVs")
    rng = np.random.default_rng(seed)
    side = max(40.0, 9.0 * n ** (1.0 / 3.0))
    half = side / 2.0
    inner_lo, inner_hi = np.array([-half, -half, 5.0]), np.array([half, half, 35.0])
    need = SEPARATION_M + START_GAP_M

    def draw() -> np.ndarray:
        pts: list[np.ndarray] = []
        tries = 0
        while len(pts) < n:
            tries += 1
            if tries > 200_000:
                raise RuntimeError(f"random_assignment: cannot place {n} UAVs")
            p = rng.uniform(inner_lo, inner_hi)
            if not pts or np.min(np.linalg.norm(np.array(pts) - p, axis=1)) >= need:
                pts.append(p)
        return np.array(pts)

    starts = draw()
    goals = draw()[rng.permutation(n)]
    lo, hi = np.array([-half - 5.0, -half - 5.0, 0.0]), np.array([half + 5.0, half + 5.0, 40.0])
    steps = steps_for(n)
    dt = _dt_for(float(np.linalg.norm(goals - starts, axis=1).max()), steps)
    return _document(f"random_assignment_N{n}_s{seed}", starts, goals, lo, hi, steps, dt, model)


def straight_line_conflicts(starts: np.ndarray, goals: np.ndarray, steps: int) -> int:
    """Number of pairs closer than d at some plan point of the straight-line, same-time plan."""
    s = np.linspace(0.0, 1.0, steps)
    p = starts[:, None, :] + s[None, :, None] * (goals - starts)[:, None, :]
    n = len(starts)
    i, j = np.triu_indices(n, k=1)
    dist = np.linalg.norm(p[i] - p[j], axis=2).min(axis=1)
    return int((dist < SEPARATION_M).sum())


def make(family: str, n: int, *, model: str = "paper", seed: int = 0) -> dict[str, Any]:
    """The ``family`` scenario with ``n`` UAVs for ``model`` (``paper`` or ``default``)."""
    if family == "circle_swap":
        return circle_swap(n, seed=seed, model=model)
    if family == "random_box":
        return random_box(n, seed, model=model)
    if family == "sphere_swap":
        return sphere_swap(n, seed=seed, model=model)
    if family == "formation_shuffle":
        return formation_shuffle(n, seed=seed, model=model)
    if family == "random_assignment":
        return random_assignment(n, seed, model=model)
    raise ValueError(f"unknown family {family!r} (choose {', '.join(FAMILIES)})")


def conflicts_of(doc: dict[str, Any]) -> int:
    """Straight-line conflicts of a scenario dict from this module."""
    st = np.array([v["start_m"] for v in doc["vehicles"]])
    go = np.array([v["goal_m"] for v in doc["vehicles"]])
    return straight_line_conflicts(st, go, doc["horizon"]["steps"])


#: Fraction of a scenario's horizontal area the obstacles of :func:`add_obstacles` cover.
OBSTACLE_COVER = 0.12
#: Obstacles keep this much more than their clearance from every start and goal [m].
OBSTACLE_START_GAP_M = 1.0


def add_obstacles(doc: dict[str, Any], count: int, seed: int = 0) -> dict[str, Any]:
    """``doc`` with ``count`` random obstacles (boxes, some turned, cylinders and prisms, in
    turn) among its vehicles, covering :data:`OBSTACLE_COVER` of the box's floor together.

    Each obstacle stands on the floor and is 8 m to the box's top tall (so some can be flown
    over, others only around); none comes within its clearance plus
    :data:`OBSTACLE_START_GAP_M` of a start or goal (rejection sampling, same generator).
    """
    rng = np.random.default_rng(1000 + seed)
    lo, hi = np.array(doc["bounds_m"]["min"]), np.array(doc["bounds_m"]["max"])
    area = float(np.prod(hi[:2] - lo[:2]))
    size = math.sqrt(OBSTACLE_COVER * area / max(count, 1))  # side of one obstacle's footprint
    clearance = 0.5 * float(doc["separation_m"])
    ends = np.array([v[k] for v in doc["vehicles"] for k in ("start_m", "goal_m")], dtype=float)
    out: list[dict[str, Any]] = []
    while len(out) < count:
        c = rng.uniform(lo[:2] + size, hi[:2] - size)
        height = float(rng.uniform(8.0, hi[2]))
        kind = len(out) % 3
        reach = 0.75 * size + clearance + OBSTACLE_START_GAP_M  # covers every shape below
        flat = np.linalg.norm(ends[:, :2] - c, axis=1)
        if np.any((flat < reach) & (ends[:, 2] < height + reach)):
            continue
        oid = f"obs{len(out) + 1}"
        if kind == 0:
            half = 0.5 * size * rng.uniform(0.7, 1.3, size=2)
            out.append(
                {
                    "id": oid,
                    "box": {
                        "min_m": [float(c[0] - half[0]), float(c[1] - half[1]), 0.0],
                        "max_m": [float(c[0] + half[0]), float(c[1] + half[1]), height],
                        "yaw_deg": float(rng.uniform(0.0, 90.0)),
                    },
                }
            )
        elif kind == 1:
            radius = 0.5 * size
            out.append(
                {
                    "id": oid,
                    "cylinder": {
                        "center_m": [float(c[0]), float(c[1])],
                        "radius_m": radius,
                        "z_min_m": 0.0,
                        "z_max_m": height,
                    },
                }
            )
        else:
            angles = np.sort(rng.uniform(0.0, 2.0 * math.pi, size=5))
            poly = [
                [float(c[0] + 0.55 * size * math.cos(a)), float(c[1] + 0.55 * size * math.sin(a))]
                for a in angles
            ]
            out.append({"id": oid, "prism": {"polygon_m": poly, "z_min_m": 0.0, "z_max_m": height}})
    return {**doc, "name": f"{doc['name']}_O{count}", "obstacles": out}
