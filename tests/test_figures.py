"""Figures of a hand-built plan: files exist, are PNGs, and bad shapes are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner.figures import plot_convergence, plot_pairwise_distance, plot_plan
from planner.plan import IterationRecord, Method, PlanResult, PlanStatus, VehicleTrajectory
from planner.scenario import scenario_from_dict

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
K = 6
DT = 1.0


def _scenario():
    return scenario_from_dict(
        {
            "name": "fig-test",
            "separation_m": 5.0,
            "horizon": {"steps": K, "dt_s": DT},
            "bounds_m": {"min": [-20.0, -20.0, 0.0], "max": [20.0, 20.0, 20.0]},
            "vehicles": [
                {"id": "a", "start_m": [-10.0, 0.0, 5.0], "goal_m": [10.0, 0.0, 5.0]},
                {"id": "b", "start_m": [10.0, 8.0, 5.0], "goal_m": [-10.0, 8.0, 5.0]},
                {"id": "c", "start_m": [0.0, -10.0, 10.0], "goal_m": [0.0, 10.0, 10.0]},
            ],
        }
    )


def _straight_line_plan(history: tuple[IterationRecord, ...]) -> PlanResult:
    sc = _scenario()
    s = np.linspace(0.0, 1.0, K)[:, None]
    trajectories = []
    for vid, start, goal in zip(sc.ids, sc.starts_m, sc.goals_m, strict=True):
        p = start + s * (goal - start)
        v = np.gradient(p, DT, axis=0)
        trajectories.append(
            VehicleTrajectory(id=vid, position_m=p, velocity_m_s=v, force_n=np.zeros((K, 3)))
        )
    return PlanResult(
        scenario=sc,
        method=Method.DCA,
        status=PlanStatus.CONVERGED,
        trajectories=tuple(trajectories),
        iterations=len(history),
        wall_time_s=0.1,
        history=history,
    )


HISTORY = (
    IterationRecord(1, 1.0, 10.0, 2.0, 0.5, None, 45, 0.01),
    IterationRecord(2, 1.5, 11.0, 0.1, 1e-3, -0.9, 45, 0.01),
    IterationRecord(3, 2.25, 11.05, 0.0, 0.0, 0.0, 45, 0.01),
)


def _assert_png(path: Path) -> None:
    data = path.read_bytes()
    assert len(data) > len(PNG_SIGNATURE), path
    assert data[:8] == PNG_SIGNATURE, path


def test_plot_plan_writes_four_pngs(tmp_path: Path) -> None:
    written = plot_plan(_straight_line_plan(HISTORY), tmp_path / "figs")
    names = {p.name for p in written}
    assert names == {
        "distance.png",
        "convergence.png",
        "trajectories_3d.png",
        "trajectories_top.png",
    }
    for path in written:
        assert path.parent == tmp_path / "figs"
        _assert_png(path)
    # Atomic writes leave no temp files behind.
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == sorted(names)


def test_plot_plan_without_history_skips_convergence(tmp_path: Path) -> None:
    written = plot_plan(_straight_line_plan(()), tmp_path)
    assert "convergence.png" not in {p.name for p in written}
    assert len(written) == 3


def test_plot_plan_without_trajectories_raises(tmp_path: Path) -> None:
    empty = PlanResult(
        scenario=_scenario(),
        method=Method.MICP,
        status=PlanStatus.TIME_LIMIT,
        trajectories=(),
        iterations=0,
        wall_time_s=1.0,
    )
    with pytest.raises(ValueError, match="no trajectories"):
        plot_plan(empty, tmp_path)


def test_pairwise_distance_refuses_mismatched_shapes(tmp_path: Path) -> None:
    p = np.zeros((3, K, 3))
    t = np.arange(K, dtype=float)
    out = tmp_path / "d.png"
    with pytest.raises(ValueError):
        plot_pairwise_distance(np.arange(K + 1.0), p, 5.0, out)
    with pytest.raises(ValueError):
        plot_pairwise_distance(t, np.zeros((3, K, 2)), 5.0, out)
    with pytest.raises(ValueError):
        plot_pairwise_distance(t[:, None], p, 5.0, out)
    with pytest.raises(ValueError):
        plot_pairwise_distance(t, np.zeros((1, K, 3)), 5.0, out)
    assert not out.exists()


def test_pairwise_distance_many_pairs(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    p = rng.uniform(-50.0, 50.0, size=(12, 20, 3))
    out = plot_pairwise_distance(np.arange(20.0), p, 5.0, tmp_path / "many.png")
    _assert_png(out)


def test_convergence_refuses_empty_history(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        plot_convergence([], tmp_path / "c.png")
