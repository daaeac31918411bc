"""The repulsion warm start: separated, smooth, inside the geofence, giving way to the right."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from planner import scenario_from_dict
from planner.dca import initial_guess, initial_point
from planner.dynamics import closest_approach
from planner.scenario import InitialPoint
from planner.warm_start import (
    CLEARANCE_FRACTION,
    DETOUR_MIN_CONFLICT_FRACTION,
    DETOUR_MIN_GAIN,
    _right_of_heading,
    detour_start,
    repulsion_start,
)


def _swap(n: int, radius: float = 15.0) -> dict:
    """``n`` UAVs on a circle, each flying to its antipode through the centre."""
    theta = 2 * np.pi * np.arange(n) / n
    starts = np.column_stack([radius * np.cos(theta), radius * np.sin(theta), np.full(n, 10.0)])
    goals = starts * np.array([-1.0, -1.0, 1.0])
    return {
        "name": "swap",
        "separation_m": 5.0,
        "horizon": {"steps": 20, "dt_s": 1.0},
        "bounds_m": {"min": [-30, -30, 0], "max": [30, 30, 20]},
        "vehicles": [
            {"id": f"u{i}", "start_m": starts[i].tolist(), "goal_m": goals[i].tolist()}
            for i in range(n)
        ],
    }


def test_head_on_pair_passes_right_of_each_other_and_clear() -> None:
    sc = scenario_from_dict(_swap(2))
    straight = initial_guess(sc)
    warm = repulsion_start(sc, straight)
    np.testing.assert_array_equal(warm[:, [0, -1]], straight[:, [0, -1]])
    assert closest_approach(straight).distance_m < sc.separation_m / 2
    assert closest_approach(warm).distance_m >= sc.separation_m
    # uav0 flies −x (right of its heading is +y), uav1 flies +x (right is −y).
    mid = sc.horizon.steps // 2
    assert warm[0, mid, 1] > 1.0 and warm[1, mid, 1] < -1.0
    # Height is left alone in a level swap: the dodge is sideways.
    assert np.abs(warm[:, :, 2] - 10.0).max() < 0.1


def test_crowded_swap_is_separated_smooth_and_inside_the_box() -> None:
    sc = scenario_from_dict(_swap(8))
    warm = initial_point(sc)
    assert sc.planner.initial is InitialPoint.REPULSION
    # Nearly separated (smoothing and pushes balance a little short of the clearance in a
    # crowd); the straight lines all meet in the centre.
    assert closest_approach(initial_guess(sc)).distance_m < 0.2 * sc.separation_m
    assert closest_approach(warm).distance_m >= 0.8 * sc.separation_m
    lo, hi = np.array(sc.bounds_m.min), np.array(sc.bounds_m.max)
    assert np.all(warm >= lo) and np.all(warm <= hi)
    # Smooth: no step is much longer than the straight-line step of the longest path.
    step = np.linalg.norm(np.diff(warm, axis=1), axis=2)
    assert step.max() <= 2.0 * 30.0 / (sc.horizon.steps - 1)


def test_straight_option_is_the_paper_start() -> None:
    doc = _swap(3)
    doc["planner"] = {"initial": "straight"}
    sc = scenario_from_dict(doc)
    np.testing.assert_array_equal(initial_point(sc), initial_guess(sc))


def test_single_vehicle_is_left_straight() -> None:
    doc = _swap(2)
    doc["vehicles"] = doc["vehicles"][:1]
    sc = scenario_from_dict(doc)
    np.testing.assert_array_equal(initial_point(sc), initial_guess(sc))


def _dense_swap() -> dict:
    """40 UAVs on a 60 m circle, antipodal goals, room (and speed) for a roundabout."""
    doc = _swap(40, radius=60.0)
    doc["bounds_m"] = {"min": [-80, -80, 0], "max": [80, 80, 20]}
    doc["horizon"] = {"steps": 40, "dt_s": 1.0}
    doc["vehicle_defaults"] = {"max_speed_m_s": 8.0, "max_force_n": 5.0}
    return doc


def _close(p: np.ndarray, clearance: float) -> int:
    """Pair-steps (inner steps) closer than ``clearance``, counted independently."""
    n = p.shape[0]
    i, j = np.triu_indices(n, k=1)
    return int(np.count_nonzero(np.linalg.norm(p[i, 1:-1] - p[j, 1:-1], axis=2) < clearance))


def test_a_dense_swap_gets_a_roundabout_detour_that_the_pushes_alone_miss() -> None:
    """40 UAVs through one centre: the right-hand detour is (about) the roundabout of radius
    N·d/2π, and from it the relaxation separates the swarm where it could not from the lines."""
    sc = scenario_from_dict(_dense_swap())
    straight = initial_guess(sc)
    clearance = (1.0 + CLEARANCE_FRACTION) * sc.separation_m
    bent = detour_start(sc, straight, _right_of_heading(sc), clearance)
    np.testing.assert_array_equal(bent[:, [0, -1]], straight[:, [0, -1]])
    assert _close(bent, clearance) <= DETOUR_MIN_GAIN * _close(straight, clearance)
    mid = sc.horizon.steps // 2
    ring = np.linalg.norm(bent[:, mid, :2], axis=1)
    assert ring.min() >= 40 * sc.separation_m / (2 * np.pi)  # around the centre, not through
    lo, hi = np.array(sc.bounds_m.min), np.array(sc.bounds_m.max)
    assert np.all(bent >= lo - 1e-9) and np.all(bent <= hi + 1e-9)
    plain = repulsion_start(sc, straight)
    detoured = repulsion_start(sc, straight, detour=True)
    assert closest_approach(detoured).distance_m >= sc.separation_m
    assert closest_approach(plain).distance_m < closest_approach(detoured).distance_m


def test_no_detour_where_it_does_not_help() -> None:
    """One UAV overtaking another on the same line: bending both to their (common) right
    moves them alike, so no amplitude halves the conflicts; the lines stay, and the detour
    option then gives exactly the plain warm start."""
    doc = _swap(2)
    doc["vehicles"] = [
        {"id": "a", "start_m": [-20.0, 0.0, 10.0], "goal_m": [20.0, 0.0, 10.0]},
        {"id": "b", "start_m": [-14.0, 0.0, 10.0], "goal_m": [0.0, 0.0, 10.0]},
    ]
    sc = scenario_from_dict(doc)
    straight = initial_guess(sc)
    clearance = (1.0 + CLEARANCE_FRACTION) * sc.separation_m
    assert _close(straight, clearance) > 0
    np.testing.assert_array_equal(
        detour_start(sc, straight, _right_of_heading(sc), clearance), straight
    )
    np.testing.assert_array_equal(
        repulsion_start(sc, straight, detour=True), repulsion_start(sc, straight)
    )


def test_no_detour_unless_most_pairs_meet() -> None:
    """A head-on pair (which a detour would resolve) among four UAVs flying well clear of it:
    1 of 15 pairs conflicts, below DETOUR_MIN_CONFLICT_FRACTION, so the lines stay."""
    doc = _swap(2)
    doc["vehicles"] += [
        {
            "id": f"far{i}",
            "start_m": [-25.0, 8.0 * i - 28.0, 18.0],
            "goal_m": [25.0, 8.0 * i - 28.0, 18.0],
        }
        for i in range(4)
    ]
    sc = scenario_from_dict(doc)
    straight = initial_guess(sc)
    clearance = (1.0 + CLEARANCE_FRACTION) * sc.separation_m
    pair = scenario_from_dict(_swap(2))
    helped = detour_start(pair, initial_guess(pair), _right_of_heading(pair), clearance)
    assert _close(helped, clearance) < _close(initial_guess(pair), clearance)  # alone: bent
    assert DETOUR_MIN_CONFLICT_FRACTION * 15 > 1
    np.testing.assert_array_equal(
        detour_start(sc, straight, _right_of_heading(sc), clearance), straight
    )


def test_no_detour_for_a_crowd_crossing_in_3d() -> None:
    """An antipodal swap over a sphere: every pair conflicts, but the headings point all over
    the sphere, and a horizontal detour is no roundabout there: the lines stay."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
    from scenarios import make

    sc = scenario_from_dict(make("sphere_swap", 25, model="default"))
    straight = initial_guess(sc)
    clearance = (1.0 + CLEARANCE_FRACTION) * sc.separation_m
    assert _close(straight, clearance) > 0
    np.testing.assert_array_equal(
        detour_start(sc, straight, _right_of_heading(sc), clearance), straight
    )


def test_only_the_split_coupling_takes_the_detour() -> None:
    doc = _dense_swap()
    joint = scenario_from_dict({**doc, "planner": {"coupling": "joint"}})
    split = scenario_from_dict({**doc, "planner": {"coupling": "split"}})
    straight = initial_guess(joint)
    np.testing.assert_array_equal(initial_point(joint), repulsion_start(joint, straight))
    np.testing.assert_array_equal(
        initial_point(split), repulsion_start(split, straight, detour=True)
    )
