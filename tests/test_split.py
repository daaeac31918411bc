"""Split coupling: as safe as the joint mode, deterministic, close to its objective."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dcaswarm.progress import format_record
from planner import PlanStatus, load_scenario, plan, scenario_from_dict, vehicle_solve
from planner.dca import epsilon_rel_of
from planner.dynamics import closest_approach, objective_terms
from planner.errors import ScenarioError
from planner.scenario import Coupling, Scenario
from planner.split import SPLIT_EPSILON_REL, SPLIT_FROM_VEHICLES, coupling_of, partition
from planner.trajectory import SwarmTrajectory

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from scenarios import make  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
#: Sub-samples per step of the independent check (brute force over all pairs, no screening).
DENSE = 60
#: Objective target of the split mode against the joint mode [relative].
QUALITY = 0.03


def with_planner(sc: Scenario, **options: object) -> Scenario:
    return sc.model_copy(update={"planner": sc.planner.model_copy(update=options)})


def split(sc: Scenario, workers: int = 1) -> Scenario:
    return with_planner(sc, coupling=Coupling.SPLIT, workers=workers)


def crossing_scenario(n: int, seed: int) -> Scenario:
    """Random 3-D crossings in a box (not a benchmark family): starts on two opposite faces,
    goals on the others, paired at random, everything ≥ d + 1 m apart."""
    rng = np.random.default_rng(seed)
    side, top, d = (40.0, 30.0, 5.0) if n <= 30 else (60.0, 45.0, 5.0)
    pts: list[np.ndarray] = []
    while len(pts) < 2 * n:
        p = rng.uniform([-side / 2, -side / 2, 5.0], [side / 2, side / 2, top])
        p[len(pts) % 2] = side / 2 * (1 if len(pts) % 4 < 2 else -1)
        if all(np.linalg.norm(p - q) >= d + 1.0 for q in pts):
            pts.append(p)
    starts, goals = np.array(pts[0::2]), np.array(pts[1::2])[rng.permutation(n)]
    doc = {
        "name": f"crossing_{n}_{seed}",
        "separation_m": d,
        "horizon": {"steps": 30, "dt_s": 1.0},
        "bounds_m": {
            "min": [-side / 2 - 5, -side / 2 - 5, 0],
            "max": [side / 2 + 5] * 2 + [top + 5],
        },
        "weights": {"force": 1.0, "goal_per_step": 0.01},
        "vehicle_defaults": {"mass_kg": 1.0, "max_speed_m_s": 5.0, "max_force_n": 2.0},
        "vehicles": [
            {"id": f"v{i}", "start_m": starts[i].tolist(), "goal_m": goals[i].tolist()}
            for i in range(n)
        ],
    }
    return scenario_from_dict(doc)


def check_physics(sc: Scenario, result) -> None:
    """Dense all-pairs separation, dynamics residual, speed/force limits and the geofence."""
    traj = SwarmTrajectory.from_plan(result)
    t = np.linspace(0.0, traj.duration_s, DENSE * (traj.steps - 1) + 1)
    pos, vel, _ = traj.state_at(t)
    assert closest_approach(pos).distance_m >= sc.separation_m - 1e-6
    p, v, f = result.positions_m, result.velocities_m_s, result.forces_n
    dt, m = sc.horizon.dt_s, sc.mass_kg[:, None, None]
    step_p = p[:, :-1] + dt * v[:, :-1] + dt**2 / (2 * m) * f[:, :-1]
    assert np.abs(p[:, 1:] - step_p).max() < 1e-6
    assert np.abs(v[:, 1:] - (v[:, :-1] + dt / m * f[:, :-1])).max() < 1e-6
    assert np.linalg.norm(v, axis=2).max() <= sc.max_speed_m_s.max() * (1 + 1e-6)
    assert np.linalg.norm(f, axis=2).max() <= sc.max_force_n.max() * (1 + 1e-6)
    lo, hi = np.array(sc.bounds_m.min), np.array(sc.bounds_m.max)
    assert (pos >= lo - 1e-6).all() and (pos <= hi + 1e-6).all()
    assert np.linalg.norm(vel, axis=2).max() <= sc.max_speed_m_s.max() * (1 + 1e-6)


@pytest.mark.parametrize(("n", "seed"), [(12, 1), (30, 2), (50, 3)])
def test_split_plans_pass_an_independent_dense_check(n: int, seed: int) -> None:
    sc = split(crossing_scenario(n, seed), workers=2)
    result = plan(sc)
    assert result.status is PlanStatus.CONVERGED
    assert result.solver_info.coupling == "split"
    check_physics(sc, result)


@pytest.mark.parametrize("family", ["sphere_swap", "formation_shuffle", "random_assignment"])
def test_split_is_safe_on_the_harder_families(family: str) -> None:
    sc = split(scenario_from_dict(make(family, 12, model="default")))
    result = plan(sc)
    assert result.status is PlanStatus.CONVERGED
    check_physics(sc, result)


def test_same_input_same_plan_whatever_the_workers() -> None:
    sc = crossing_scenario(16, 4)
    one, two = plan(split(sc, workers=1)), plan(split(sc, workers=2))
    assert one.iterations == two.iterations
    assert np.array_equal(one.positions_m, two.positions_m)
    assert np.array_equal(one.forces_n, two.forces_n)
    assert [h.objective for h in one.history] == [h.objective for h in two.history]


def test_objective_close_to_joint_on_the_shipped_missions(mission_plans: dict) -> None:
    for stem, (joint, _) in mission_plans.items():
        sc = joint.scenario
        result = plan(split(sc))
        assert result.status is PlanStatus.CONVERGED, stem
        check_physics(sc, result)
        gap = result.objective.total / joint.objective.total - 1.0
        assert gap <= QUALITY, f"{stem}: split {gap:+.2%} above joint"


@pytest.mark.parametrize(
    ("family", "n"), [("circle_swap", 15), ("random_box", 15), ("random_box", 25)]
)
def test_objective_close_to_joint_on_benchmark_scenarios(family: str, n: int) -> None:
    sc = scenario_from_dict(make(family, n, model="default"))
    joint = plan(with_planner(sc, coupling=Coupling.JOINT))
    result = plan(split(sc))
    assert joint.status is PlanStatus.CONVERGED and result.status is PlanStatus.CONVERGED
    gap = result.objective.total / joint.objective.total - 1.0
    assert gap <= QUALITY, f"{family} N={n}: split {gap:+.2%} above joint"


def test_split_objective_is_the_sum_of_the_vehicles_terms() -> None:
    """The history's f0 is the paper objective of the combined iterate."""
    sc = split(crossing_scenario(8, 5))
    result = plan(sc)
    final = objective_terms(sc, result.positions_m, result.forces_n).total
    assert result.history[-1].objective == pytest.approx(final, rel=1e-9)


def test_auto_coupling_by_swarm_size() -> None:
    small = crossing_scenario(8, 6)
    assert coupling_of(small) is Coupling.JOINT
    big = scenario_from_dict(make("random_box", SPLIT_FROM_VEHICLES, model="default"))
    assert coupling_of(big) is Coupling.SPLIT
    assert coupling_of(with_planner(big, coupling=Coupling.JOINT)) is Coupling.JOINT


def test_relative_stopping_rule() -> None:
    sc = split(crossing_scenario(8, 7))
    assert epsilon_rel_of(sc) == SPLIT_EPSILON_REL
    assert epsilon_rel_of(with_planner(sc, coupling=Coupling.JOINT)) == 0.0
    assert epsilon_rel_of(with_planner(sc, schedule="paper")) == 0.0
    loose = with_planner(sc, epsilon_rel=0.05)
    result = plan(loose)
    assert result.status is PlanStatus.CONVERGED
    last = result.history[-1]
    assert last.delta is not None and abs(last.delta) <= 0.05 * abs(last.objective)
    # A looser relative tolerance never needs more iterations than the default one.
    assert result.iterations <= plan(sc).iterations


def test_partition_is_greedy_capped_and_deterministic() -> None:
    i = np.array([0, 1, 2, 3, 0])
    j = np.array([1, 2, 3, 4, 4])
    w = np.array([5.0, 4.0, 3.0, 2.0, 1.0])
    g = partition(6, i, j, w, cap=3)
    assert [m.tolist() for m in g.members] == [[0, 1, 2], [3, 4], [5]]
    assert g.local.tolist() == [0, 1, 2, 0, 1, 0]
    alone = partition(6, i, j, w, cap=1)
    assert len(alone.members) == 6


def test_progress_line_names_groups() -> None:
    sc = split(crossing_scenario(8, 8))
    result = plan(sc)
    rec = result.history[-1]
    assert rec.groups is not None and rec.groups >= 1
    line = format_record(rec)
    assert "planes" in line and f"groups {rec.groups}" in line and "slowest group" in line


def test_cli_plan_prints_split_progress(tmp_path: Path) -> None:
    src = (REPO / "missions" / "demo_3.yaml").read_text(encoding="utf-8")
    text = src.replace("cuts: latest,", "cuts: latest, coupling: split,")
    assert text != src
    scenario = tmp_path / "demo_split.yaml"
    scenario.write_text(text, encoding="utf-8")
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "dcaswarm", "plan", str(scenario), "-o", str(out)],
        capture_output=True,
        text=True,
        cwd=REPO,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr
    assert "groups" in proc.stdout and "slowest group" in proc.stdout
    saved = load_scenario(scenario)
    assert saved.planner.coupling is Coupling.SPLIT


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"coupling": "split", "cuts": "accumulate"}, "planner.coupling"),
        ({"coupling": "split", "backend": "cvxpy"}, "planner.coupling"),
        ({"coupling": "sideways"}, "planner.coupling"),
        ({"workers": 0}, "planner.workers"),
        ({"epsilon_rel": 2.0}, "planner.epsilon_rel"),
    ],
)
def test_bad_split_options_name_the_field(options: dict, message: str) -> None:
    doc = crossing_scenario(3, 9).normalised()
    doc["planner"].update(options)
    with pytest.raises(ScenarioError, match=message.replace(".", r"\.")):
        scenario_from_dict(doc)


def _die(tasks: list) -> list:
    """A worker that dies mid-task (stands in for a crash or the OOM killer)."""
    os._exit(3)


def test_a_dying_worker_is_a_solver_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """The real worker processes; one exits mid-task: the plan says so, nothing hangs."""
    monkeypatch.setattr(vehicle_solve, "_solve_in_worker", _die)
    result = plan(split(crossing_scenario(6, 10), workers=2))
    assert result.status is PlanStatus.SOLVER_ERROR
    assert "worker process died" in result.solver_info.reason
