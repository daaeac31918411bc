"""Tests of the mixed-integer baseline (paper Section IV) solved by SCIP in a child process."""

from __future__ import annotations

import json
import signal
import time
from typing import Any

import numpy as np
import pytest

import planner.micp as micp
from planner.dynamics import boundary_residual, dynamics_residual
from planner.errors import OptionError
from planner.micp import SCIP_STATUS_MAP, facet_normals, solve_micp
from planner.plan import Method, PlanResult, PlanStatus
from planner.scenario import Scenario, scenario_from_dict
from planner.solver_info import MicpInfo

D = 5.0


def _scenario(vehicles: list[dict[str, Any]], steps: int = 12) -> Scenario:
    return scenario_from_dict(
        {
            "name": "micp-test",
            "separation_m": D,
            "horizon": {"steps": steps, "dt_s": 1.0},
            "bounds_m": {"min": [-20.0, -20.0, 0.0], "max": [20.0, 20.0, 20.0]},
            "vehicle_defaults": {"max_speed_m_s": 4.0, "max_force_n": 2.0},
            "vehicles": vehicles,
        }
    )


def _swap2() -> Scenario:
    """Head-on swap at one altitude, offset 1 m in y so the problem is not degenerate."""
    return _scenario(
        [
            {"id": "a", "start_m": [-10.0, 0.5, 10.0], "goal_m": [10.0, -0.5, 10.0]},
            {"id": "b", "start_m": [10.0, -0.5, 10.0], "goal_m": [-10.0, 0.5, 10.0]},
        ]
    )


def _lanes3() -> Scenario:
    """Two vehicles fly east in parallel lanes 6 m apart; a third flies west between them."""
    return _scenario(
        [
            {"id": "a", "start_m": [-10.0, 0.0, 10.0], "goal_m": [10.0, 0.0, 10.0]},
            {"id": "b", "start_m": [-10.0, 6.0, 10.0], "goal_m": [10.0, 6.0, 10.0]},
            {"id": "c", "start_m": [10.0, 3.0, 10.0], "goal_m": [-10.0, 3.0, 10.0]},
        ]
    )


def _star3() -> Scenario:
    """Three vehicles through the centre from 120° apart: symmetric, slow for branch and bound."""
    ang = 2.0 * np.pi * np.arange(3) / 3.0
    return _scenario(
        [
            {
                "id": f"u{i}",
                "start_m": [10.0 * np.cos(t), 10.0 * np.sin(t), 10.0],
                "goal_m": [-10.0 * np.cos(t) + 0.3, -10.0 * np.sin(t), 10.0],
            }
            for i, t in enumerate(ang)
        ]
    )


@pytest.fixture(scope="module")
def swap2_l2() -> PlanResult:
    return solve_micp(_swap2(), time_limit_s=60.0, levels=2)


@pytest.fixture(scope="module")
def swap2_l3() -> PlanResult:
    return solve_micp(_swap2(), time_limit_s=60.0, levels=3)


def _check_convex_part(r: PlanResult) -> None:
    sc = r.scenario
    assert r.method is Method.MICP
    assert r.has_trajectories
    assert [t.id for t in r.trajectories] == sc.ids
    p, v, f = r.positions_m, r.velocities_m_s, r.forces_n
    assert p.shape == (sc.n_vehicles, sc.horizon.steps, 3)
    assert dynamics_residual(sc, p, v, f) <= 1e-6
    assert boundary_residual(sc, p, v, f) <= 1e-6
    assert np.all(np.linalg.norm(v, axis=2) <= sc.max_speed_m_s[:, None] * (1 + 1e-6))
    assert np.all(np.linalg.norm(f, axis=2) <= sc.max_force_n[:, None] * (1 + 1e-6))
    lo, hi = np.array(sc.bounds_m.min), np.array(sc.bounds_m.max)
    assert np.all(p >= lo - 1e-6) and np.all(p <= hi + 1e-6)
    info = r.solver_info
    json.dumps(info.to_dict(), allow_nan=False)
    assert r.objective is not None
    # f0 recomputed from the solution against SCIP's own value: SCIP holds the epigraph rows
    # ‖f‖² ≤ t_f² only to its feasibility tolerance (1e-6), so ‖f‖ may exceed t_f by up to
    # ~1e-3 where t_f ≈ 0 (measured: 6.7e-5 relative on the 2-level swap)
    assert isinstance(info, MicpInfo)
    assert info.primal_bound is not None and info.dual_bound is not None
    assert r.objective.total == pytest.approx(info.primal_bound, rel=1e-4)
    assert info.dual_bound <= info.primal_bound * (1 + 1e-4) + 1e-9
    assert info.nodes == r.iterations >= 1
    assert info.first_solution_s is not None
    # every SCIP fact is written, even when SCIP has none (null), and read back equal
    assert set(info.to_dict()) >= {"scip_status", "primal_bound", "dual_bound", "mip_gap"}
    again = PlanResult.from_dict(json.loads(json.dumps(r.to_dict(), allow_nan=False)))
    assert again.solver_info == info


def _pair_gaps(r: PlanResult) -> tuple[np.ndarray, np.ndarray]:
    """(P, K) Chebyshev and Euclidean distances of every pair at every plan point [m]."""
    p = r.positions_m
    i, j = np.triu_indices(p.shape[0], k=1)
    delta = p[i] - p[j]
    return np.abs(delta).max(axis=2), np.linalg.norm(delta, axis=2)


@pytest.mark.parametrize("which", ["swap2", "lanes3"])
def test_cube_optimal_plan_is_feasible_and_consistent(which: str, swap2_l2: PlanResult) -> None:
    r = swap2_l2 if which == "swap2" else solve_micp(_lanes3(), time_limit_s=60.0, levels=2)
    assert r.status is PlanStatus.OPTIMAL, r.solver_info
    _check_convex_part(r)
    cheb, eucl = _pair_gaps(r)
    assert cheb.min() >= D - 1e-6  # outside the cube of eq. (14) at every k, every pair
    assert eucl.min() >= D - 1e-6
    assert r.feasible
    info = r.solver_info
    n = r.scenario.n_vehicles
    assert isinstance(info, MicpInfo)
    assert info.binaries == n * (n - 1) // 2 * (r.scenario.horizon.steps - 2) * 6
    assert info.levels == 2 and info.time_limit_s == 60.0
    assert info.reason is None and "reason" not in info.to_dict()


def test_levels3_is_feasible_and_no_worse(swap2_l2: PlanResult, swap2_l3: PlanResult) -> None:
    r = swap2_l3
    assert r.status is PlanStatus.OPTIMAL, r.solver_info
    _check_convex_part(r)
    _, eucl = _pair_gaps(r)
    assert eucl.min() >= D - 1e-6
    assert r.solver_info.binaries == (12 - 2) * 26
    assert r.objective.total <= swap2_l2.objective.total + 1e-6


def test_tiny_time_limit_gives_status_not_exception() -> None:
    r = solve_micp(_star3(), time_limit_s=0.01)
    assert r.status is PlanStatus.TIME_LIMIT, r.solver_info
    assert r.solver_info.scip_status == "timelimit"
    json.dumps(r.solver_info.to_dict(), allow_nan=False)
    json.dumps(r.to_dict(), allow_nan=False)
    if r.has_trajectories:
        assert r.solver_info.primal_bound is not None
    else:
        assert r.trajectories == () and r.solver_info.primal_bound is None
        assert r.solver_info.mip_gap is None


@pytest.mark.parametrize(
    ("kwargs", "option"),
    [
        ({"levels": 1}, "levels"),
        ({"levels": 2.0}, "levels"),
        ({"levels": True}, "levels"),
        ({"time_limit_s": 0.0}, "time_limit_s"),
        ({"time_limit_s": float("inf")}, "time_limit_s"),
        ({"mip_gap": -1e-3}, "mip_gap"),
        ({"mip_gap": float("nan")}, "mip_gap"),
    ],
)
def test_invalid_options_raise(kwargs: dict[str, Any], option: str) -> None:
    with pytest.raises(OptionError) as err:
        solve_micp(_swap2(), **kwargs)
    assert err.value.option == option


def test_facet_normals() -> None:
    cube = facet_normals(2)
    expected = np.vstack([np.eye(3), -np.eye(3)])
    assert sorted(map(tuple, cube)) == sorted(map(tuple, expected))
    n3 = facet_normals(3)
    assert n3.shape == (26, 3)
    np.testing.assert_allclose(np.linalg.norm(n3, axis=1), 1.0)
    assert len({tuple(np.round(a, 12)) for a in n3}) == 26
    assert sum(abs(a[2]) == 1.0 for a in n3) == 2
    # the polytope contains the ball: every direction has some facet within the L=3 angle
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(2000, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    best = (dirs @ n3.T).max(axis=1)
    assert best.min() > (dirs @ cube.T).max(axis=1).min()


def test_status_map() -> None:
    assert SCIP_STATUS_MAP["optimal"] is PlanStatus.OPTIMAL
    assert SCIP_STATUS_MAP["timelimit"] is PlanStatus.TIME_LIMIT
    assert SCIP_STATUS_MAP["nodelimit"] is PlanStatus.TIME_LIMIT
    assert SCIP_STATUS_MAP["infeasible"] is PlanStatus.INFEASIBLE
    assert "unbounded" not in SCIP_STATUS_MAP


def _patched_child(func: Any, arg: Any, deadline_s: float) -> Any:
    real = micp._run_in_child

    def fake(_func: Any, _arg: Any, _deadline: float) -> Any:
        return real(func, arg, deadline_s)

    return fake


def test_child_crash_becomes_solver_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(
        micp, "_run_in_child", _patched_child(signal.raise_signal, signal.SIGKILL, 30.0)
    )
    r = solve_micp(_swap2(), time_limit_s=5.0)
    assert r.status is PlanStatus.SOLVER_ERROR
    assert "SIGKILL" in r.solver_info.reason
    assert r.trajectories == ()
    json.dumps(r.to_dict(), allow_nan=False)


def test_child_overrun_is_killed(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(micp, "_run_in_child", _patched_child(time.sleep, 60.0, 1.0))
    r = solve_micp(_swap2(), time_limit_s=5.0)
    # a child left to run would have answered after its 60 s sleep, with no result
    assert r.status is PlanStatus.TIME_LIMIT
    assert r.solver_info.scip_status == "killed"
    assert "killed" in r.solver_info.reason
    assert r.trajectories == ()


def test_child_exception_is_reported() -> None:
    kind, text = micp._run_in_child(int, "not a number", 30.0)
    assert kind == "error"
    assert "ValueError" in text
    assert micp._run_in_child(abs, -3, 30.0) == ("ok", 3)
