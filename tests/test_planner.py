"""Physics and optimality of DCA plans on every shipped mission and on reference scenarios."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import MISSIONS

from planner import Method, PlanResult, PlanStatus, dca, load_scenario, plan
from planner.dynamics import boundary_residual, closest_approach, dynamics_residual
from planner.scenario import (
    Coupling,
    CutPolicy,
    InitialPoint,
    Intersample,
    PairSelection,
    Scenario,
    Schedule,
)
from planner.solver_info import DcaInfo

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).parent / "data"

#: Residual / limit tolerances of the contract (absolute metres, relative limits).
TOL = 1e-6


def with_planner(sc: Scenario, **update: object) -> Scenario:
    """A copy of ``sc`` with planner options replaced."""
    return sc.model_copy(update={"planner": sc.planner.model_copy(update=update)})


def assert_physical(result: PlanResult) -> None:
    """Dynamics, boundary states, limits and separation of a plan, to the contract's tolerance."""
    sc = result.scenario
    p, v, f = result.positions_m, result.velocities_m_s, result.forces_n
    assert dynamics_residual(sc, p, v, f) <= TOL
    assert boundary_residual(sc, p, v, f) <= TOL
    speed = np.linalg.norm(v, axis=2)
    force = np.linalg.norm(f, axis=2)
    assert np.all(speed <= sc.max_speed_m_s[:, None] * (1 + TOL))
    assert np.all(force <= sc.max_force_n[:, None] * (1 + TOL))
    lo, hi = np.array(sc.bounds_m.min), np.array(sc.bounds_m.max)
    assert np.all(p >= lo - TOL) and np.all(p <= hi + TOL)
    n = sc.n_vehicles
    if n > 1:
        dist = np.linalg.norm(p[:, None] - p[None, :], axis=3)
        dist[np.arange(n), np.arange(n)] = np.inf
        assert dist.min() >= sc.separation_m - TOL


@pytest.mark.parametrize("name", [p.stem for p in MISSIONS])
def test_shipped_mission_plan_is_physical_and_safe(mission_plans, name: str) -> None:
    result, saved = mission_plans[name]
    assert result.status is PlanStatus.CONVERGED
    assert_physical(result)
    # Default planner is continuous-time safe: exact minimum between plan points too.
    assert result.min_separation_continuous_m >= result.scenario.separation_m - TOL
    # plan.json round trip: same trajectories, and its objective equals the recomputed one.
    doc = json.loads(saved.read_text())
    loaded = PlanResult.load(saved)
    np.testing.assert_array_equal(loaded.positions_m, result.positions_m)
    recomputed = loaded.objective
    assert doc["objective"]["total"] == pytest.approx(recomputed.total, rel=1e-12)
    assert doc["objective"]["force"] + doc["objective"]["goal"] == pytest.approx(
        doc["objective"]["total"], rel=1e-12
    )
    assert doc["min_separation_m"] == pytest.approx(closest_approach(result.positions_m).distance_m)
    assert doc["status"] == "converged" and doc["feasible"] is True
    # The history ends on the stopping rule: τ at its cap and |δ| ≤ ε, zero slack.
    last = result.history[-1]
    opts = result.scenario.planner
    assert last.tau == opts.tau_max and abs(last.delta) <= opts.epsilon
    assert last.max_slack <= 1e-6
    assert len(doc["history"]) == result.iterations
    # Issue 6: the default schedule and warm start need at most 40 iterations on every mission.
    assert result.iterations <= 40


def test_solver_info_is_typed_and_round_trips_unknown_keys(mission_plans) -> None:
    result, saved = mission_plans["demo_3"]
    info = result.solver_info
    assert isinstance(info, DcaInfo)
    assert info.coupling is Coupling.JOINT and info.pairs is PairSelection.LAZY
    assert info.pair_steps is not None and info.pair_steps > 0 and info.penalty_resolves == 0
    doc = json.loads(saved.read_text())
    assert doc["solver_info"] == info.to_dict()
    assert doc["solver_info"]["coupling"] == "joint"  # enums are written as their values
    assert "reason" not in doc["solver_info"] and "max_slack_m" not in doc["solver_info"]
    doc["solver_info"]["written_by_a_newer_version"] = {"a": [1, 2]}
    again = PlanResult.from_dict(doc)
    assert again.solver_info.extra == {"written_by_a_newer_version": {"a": [1, 2]}}
    assert again.to_dict()["solver_info"] == doc["solver_info"]


def test_straight_lines_collide_in_every_shipped_mission() -> None:
    """The missions are congested: flown straight at constant speed, some pair comes within d."""
    for path in MISSIONS:
        sc = load_scenario(path)
        t = np.linspace(0.0, 1.0, 400)
        lines = sc.starts_m[:, None] + t[None, :, None] * (sc.goals_m - sc.starts_m)[:, None]
        assert closest_approach(lines).distance_m < sc.separation_m, path.name


#: The paper's algorithm exactly: its τ ramp and the straight-line start.
PAPER_DCA = {"schedule": Schedule.PAPER, "initial": InitialPoint.STRAIGHT}


@pytest.mark.parametrize("options", [{}, PAPER_DCA], ids=["default", "paper-schedule"])
@pytest.mark.parametrize(
    ("name", "reference_objective"),
    [
        # Reference DCA (latest cuts) and dccp reached 181.51 on random_N5 and 289.65–289.80 on
        # swap_N5 (shared/reference/anchor-results.md); the same problem must land there.
        ("ref_random_N5", 181.51),
        ("ref_swap_N5", 289.65),
    ],
)
def test_paper_mode_matches_reference_runs(
    name: str, reference_objective: float, options: dict[str, object]
) -> None:
    sc = with_planner(load_scenario(DATA / f"{name}.yaml"), **options)
    assert sc.planner.intersample is Intersample.OFF
    result = plan(sc)
    assert result.status is PlanStatus.CONVERGED
    assert_physical(result)
    assert result.objective.total == pytest.approx(reference_objective, rel=0.01)
    if options:
        # The paper's ramp: τ0 μ^m up to τ_max, at least until τ_max is reached.
        opts = sc.planner
        taus = [h.tau for h in result.history]
        assert taus == [min(opts.tau0 * opts.mu**m, opts.tau_max) for m in range(len(taus))]


@pytest.mark.parametrize(
    "source",
    [
        DATA / "ref_random_N5.yaml",
        DATA / "ref_swap_N5.yaml",
        ROOT / "missions" / "demo_3.yaml",
        ROOT / "missions" / "paper_5.yaml",
    ],
    ids=lambda p: p.stem,
)
def test_default_schedule_is_faster_and_no_worse_than_the_papers(source: Path) -> None:
    """Adaptive τ + repulsion warm start: fewer iterations, objective within 1 % (or better)."""
    sc = load_scenario(source)
    paper = plan(with_planner(sc, **PAPER_DCA))
    default = plan(sc)
    for result in (paper, default):
        assert result.status is PlanStatus.CONVERGED
        assert_physical(result)
        assert result.history[-1].max_slack <= 1e-6
    assert default.iterations < paper.iterations
    assert default.objective.total <= 1.01 * paper.objective.total
    if sc.planner.intersample is Intersample.ON:
        assert default.min_separation_continuous_m >= sc.separation_m - TOL
    # τ jumps to τ_max right after the first zero-slack iterate and stays there.
    first_safe = next(h.iteration for h in default.history if h.max_slack <= 1e-6)
    assert all(h.tau == sc.planner.tau_max for h in default.history[first_safe:])
    assert all(h.tau < sc.planner.tau_max for h in default.history[:first_safe])


def test_paper_mode_can_pass_closer_between_samples_and_default_cannot() -> None:
    """intersample off keeps d at plan points only; the default keeps it at every instant."""
    sc = load_scenario(DATA / "ref_swap_N5.yaml")
    paper = plan(sc)
    assert paper.min_separation_m >= sc.separation_m - TOL
    assert paper.min_separation_continuous_m < sc.separation_m - 0.1
    safe = plan(with_planner(sc, intersample=Intersample.ON))
    assert safe.status is PlanStatus.CONVERGED
    assert safe.min_separation_continuous_m >= sc.separation_m - TOL
    # Safety between samples costs something, but not much.
    assert paper.objective.total <= safe.objective.total <= 1.05 * paper.objective.total


def test_accumulate_policy_is_faithful_and_never_labels_collisions_converged() -> None:
    """The paper's growing cut set: from the paper's straight start it cannot drive the slack
    of a swap to zero (5.04 m left, measured), and that plan is never labelled converged;
    from the repulsion start it converges to a separated plan."""
    sc = with_planner(load_scenario(DATA / "ref_swap_N5.yaml"), cuts=CutPolicy.ACCUMULATE)
    stuck = plan(with_planner(sc, initial=InitialPoint.STRAIGHT))
    assert stuck.iterations >= 2
    cuts = [h.cuts for h in stuck.history]
    assert cuts == [cuts[0] * (m + 1) for m in range(len(cuts))]  # one set added per iteration
    assert stuck.history[-1].max_slack > 1.0
    assert stuck.status is PlanStatus.INFEASIBLE
    assert stuck.solver_info.max_slack_m == pytest.approx(stuck.history[-1].max_slack)
    assert not stuck.flyable  # whatever the paths look like, planning does not vouch
    freed = plan(sc)
    assert freed.status is PlanStatus.CONVERGED and freed.flyable
    assert freed.history[-1].max_slack <= 1e-6
    assert freed.min_separation_m >= sc.separation_m - TOL


def test_single_vehicle_needs_no_cuts_and_is_optimal_straight() -> None:
    doc = {
        "name": "solo",
        "separation_m": 5.0,
        "horizon": {"steps": 15, "dt_s": 1.0},
        "bounds_m": {"min": [-50, -50, 0], "max": [50, 50, 50]},
        "vehicles": [{"id": "a", "start_m": [-10, 0, 10], "goal_m": [10, 0, 10]}],
    }
    from planner import scenario_from_dict

    result = plan(scenario_from_dict(doc))
    assert result.status is PlanStatus.CONVERGED
    assert_physical(result)
    # Without neighbours the optimum flies in the start–goal line (y, z stay put).
    # (to 1e-4 m: the optimum is flat across the line, the solver's 1e-8 gap allows that)
    assert np.abs(result.positions_m[0, :, 1:] - np.array([0, 10])).max() < 1e-4


def test_unreachable_goal_under_force_limit_is_infeasible_not_a_crash() -> None:
    from planner import scenario_from_dict

    doc = {
        "name": "weak",
        "separation_m": 5.0,
        "horizon": {"steps": 6, "dt_s": 1.0},
        "bounds_m": {"min": [-50, -50, 0], "max": [50, 50, 50]},
        "vehicle_defaults": {"max_speed_m_s": 10.0, "max_force_n": 0.1},
        "vehicles": [{"id": "a", "start_m": [-20, 0, 10], "goal_m": [20, 0, 10]}],
    }
    result = plan(scenario_from_dict(doc))
    assert result.status is PlanStatus.INFEASIBLE
    assert "admit no trajectory" in result.solver_info.reason
    assert not result.has_trajectories and result.objective is None


def test_dca_beats_cube_micp(mission_plans) -> None:
    """The paper's Table I effect: DCA's sphere constraint is less conservative than the cube."""
    for name in ("demo_3", "paper_5"):
        sc = load_scenario(ROOT / "missions" / f"{name}.yaml")
        micp = plan(sc, Method.MICP, time_limit_s=240.0)
        assert micp.has_trajectories, micp.solver_info
        assert_physical(micp)
        # The paper's comparison: the same problem, separation at the plan points, no margin.
        dca_paper = plan(with_planner(sc, intersample=Intersample.OFF, margin_m=0.0))
        assert dca_paper.objective.total <= micp.objective.total + 1e-6
        if sc.planner.margin_m == 0.0:
            # Even continuous-time safe, DCA stays below the cube MICP here.
            assert mission_plans[name][0].objective.total <= micp.objective.total + 1e-6


@pytest.mark.parametrize(("mission", "margin_m"), [("demo_3", 0.5), ("paper_10", 1.0)])
def test_margin_is_kept_in_continuous_time(mission: str, margin_m: float) -> None:
    """``planner.margin_m`` is clearance at every instant, not only at plan points and cut times."""
    sc = with_planner(load_scenario(ROOT / "missions" / f"{mission}.yaml"), margin_m=margin_m)
    res = plan(sc)
    assert res.status is PlanStatus.CONVERGED
    assert res.min_separation_continuous_m >= sc.separation_m + margin_m - 1e-6


def test_solver_tau_is_reduced_only_in_the_adaptive_tail() -> None:
    sc = load_scenario(ROOT / "missions" / "paper_5.yaml")
    opts = sc.planner
    lam = np.array([0.2, 0.5])
    assert dca.solver_tau(sc, opts.tau_max, lam) == pytest.approx(
        max(opts.tau0, dca.TAIL_TAU_FACTOR * 0.5)
    )
    assert dca.solver_tau(sc, opts.tau0, lam) == opts.tau0  # the ramp gets τ itself
    assert dca.solver_tau(sc, opts.tau_max, None) == opts.tau_max
    assert dca.solver_tau(sc, opts.tau_max, np.zeros(0)) == opts.tau_max
    assert dca.solver_tau(sc, opts.tau_max, np.array([1e9])) == opts.tau_max
    for change in ({"schedule": Schedule.PAPER}, {"cuts": CutPolicy.ACCUMULATE}):
        other = sc.model_copy(update={"planner": opts.model_copy(update=change)})
        assert dca.solver_tau(other, opts.tau_max, lam) == opts.tau_max


@pytest.mark.parametrize("mission", ["paper_5", "paper_10"])
def test_reduced_tail_penalty_gives_the_iterates_of_tau_max(
    monkeypatch: pytest.MonkeyPatch, mission: str
) -> None:
    """τ' from the multipliers (and a τ' far too small, which must fall back to τ_max) give the
    same DCA iterates as handing the solver τ_max itself."""
    sc = load_scenario(ROOT / "missions" / f"{mission}.yaml")
    reduced = plan(sc)
    monkeypatch.setattr(dca, "TAIL_TAU_FACTOR", 1e12)  # τ' = τ_max
    plain = plan(sc)
    tau_max = sc.planner.tau_max
    monkeypatch.setattr(dca, "solver_tau", lambda s, tau, lam: 1e-6 if tau >= tau_max else tau)
    fallback = plan(sc)
    assert fallback.solver_info.penalty_resolves > 0
    assert reduced.solver_info.penalty_resolves == plain.solver_info.penalty_resolves == 0
    for res in (reduced, fallback):
        assert res.status is plain.status is PlanStatus.CONVERGED
        assert res.iterations == plain.iterations
        assert [r.objective for r in res.history] == pytest.approx(
            [r.objective for r in plain.history], rel=1e-6
        )
        assert res.min_separation_m >= sc.separation_m - 1e-6
