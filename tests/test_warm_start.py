"""The repulsion warm start: separated, smooth, inside the geofence, giving way to the right."""

from __future__ import annotations

import numpy as np

from planner import scenario_from_dict
from planner.dca import initial_guess, initial_point
from planner.dynamics import closest_approach
from planner.scenario import InitialPoint
from planner.warm_start import repulsion_start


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
