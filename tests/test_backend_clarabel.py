"""The direct Clarabel backend solves the same subproblems as the cvxpy reference backend."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from planner import PlanStatus, load_scenario, plan, scenario_from_dict
from planner.backend_clarabel import (
    FAER_MIN_INTERSAMPLE_ROWS,
    FAER_MIN_PLAN_ROWS,
    STATUS_MAP,
    AccumulateClarabelSubproblem,
    LatestClarabelSubproblem,
    solve_method,
)
from planner.backend_cvxpy import AccumulateCvxpySubproblem, LatestCvxpySubproblem
from planner.cuts import CutSet, Linearisation, straight_line_state
from planner.dca import initial_guess
from planner.dynamics import boundary_residual, dynamics_residual, objective_terms
from planner.scenario import Backend, Scenario
from planner.subproblem import SubproblemSolution, SubproblemStatus, make_subproblem

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from scenarios import make  # noqa: E402

CASES = {
    "demo_3": ROOT / "missions" / "demo_3.yaml",
    "paper_5": ROOT / "missions" / "paper_5.yaml",
    "ref_swap_N5": ROOT / "tests" / "data" / "ref_swap_N5.yaml",
}
#: Relative agreement of f0 + τ Σ s between the backends (both solve to Clarabel's 1e-8 gap).
OBJ_RTOL = 1e-6
#: Position agreement [m]. Looser than the objective: the optimum is flat along some
#: directions, so 1e-8 in cost leaves ~1e-4 m of freedom (largest seen: 2.5e-4 m).
POS_ATOL_M = 5e-4


def _with_planner(sc: Scenario, **update: object) -> Scenario:
    return sc.model_copy(update={"planner": sc.planner.model_copy(update=update)})


def _merit(sc: Scenario, sol: SubproblemSolution, tau: float) -> float:
    assert sol.p is not None and sol.f is not None and sol.slack is not None
    return objective_terms(sc, sol.p, sol.f).total + tau * float(sol.slack.sum())


def _assert_same(
    sc: Scenario, ref: SubproblemSolution, got: SubproblemSolution, tau: float
) -> None:
    assert ref.status is SubproblemStatus.SOLVED
    assert got.status is SubproblemStatus.SOLVED, got.solver_status
    assert got.p is not None and ref.p is not None and got.slack is not None
    assert got.p.shape == ref.p.shape == (sc.n_vehicles, sc.horizon.steps, 3)
    assert got.slack.shape == ref.slack.shape
    assert _merit(sc, got, tau) == pytest.approx(_merit(sc, ref, tau), rel=OBJ_RTOL)
    np.testing.assert_allclose(got.p, ref.p, rtol=0, atol=POS_ATOL_M)
    assert dynamics_residual(sc, got.p, got.v, got.f) <= 1e-6
    assert boundary_residual(sc, got.p, got.v, got.f) <= 1e-6
    assert got.solve_time_s > 0


@pytest.fixture(
    scope="module",
    params=[(name, inter) for name in CASES for inter in (False, True)],
    ids=lambda c: f"{c[0]}-intersample_{'on' if c[1] else 'off'}",
)
def case(request: pytest.FixtureRequest) -> tuple[Scenario, CutSet, Linearisation]:
    """A scenario, its cut set and the first linearisation (as the DCA loop builds them)."""
    name, intersample = request.param
    sc = load_scenario(CASES[name])
    cuts = CutSet(sc, intersample=intersample)
    p = initial_guess(sc)
    v, f = straight_line_state(p, sc.horizon.dt_s)
    return sc, cuts, cuts.linearise(p, v, f)


def test_latest_matches_cvxpy(case: tuple[Scenario, CutSet, Linearisation]) -> None:
    sc, cuts, lin1 = case
    ref, got = LatestCvxpySubproblem(sc, cuts), LatestClarabelSubproblem(sc, cuts)
    first = ref.solve([lin1], 1.0)
    _assert_same(sc, first, got.solve([lin1], 1.0), 1.0)
    # Second solve goes through the data-update path with new cuts and τ.
    assert first.p is not None
    lin2 = cuts.linearise(first.p, first.v, first.f)
    _assert_same(sc, ref.solve([lin2], 1.5), got.solve([lin2], 1.5), 1.5)


def _assert_kkt_multipliers(
    cuts: CutSet, lin: Linearisation, sol: SubproblemSolution, tau: float
) -> None:
    """The reported cut multipliers satisfy the subproblem's KKT conditions for the cut rows:
    0 ≤ λ ≤ τ, (τ − λ)·s = 0 (so λ = τ where the slack is clearly positive) and λ · (cut
    residual) = 0, to the solver's accuracy."""
    lam, s = sol.multipliers, sol.slack
    assert lam is not None and s is not None and lam.shape == s.shape == (len(cuts),)
    assert np.all(lam >= 0) and np.all(lam <= tau * (1 + 1e-6) + 1e-8)
    assert np.abs((tau - lam) * s).max(initial=0.0) <= 1e-5 * max(1.0, tau)  # slack's ν·s = 0
    np.testing.assert_allclose(lam[s > 1e-3], tau, rtol=1e-4)
    residual = cuts.cut_values(lin, sol.p, sol.v, sol.f) - (lin.target_m - s)
    assert np.all(residual >= -1e-6)
    assert np.abs(lam * residual).max(initial=0.0) <= 1e-5 * max(1.0, tau)


def test_cut_multipliers_are_kkt_multipliers(case: tuple[Scenario, CutSet, Linearisation]) -> None:
    """Both backends report multipliers the adaptive tail can size τ' from (planner.dca)."""
    sc, cuts, lin1 = case
    for sub in (LatestCvxpySubproblem(sc, cuts), LatestClarabelSubproblem(sc, cuts)):
        for tau in (1.0, 1e4):
            _assert_kkt_multipliers(cuts, lin1, sub.solve([lin1], tau), tau)


def test_accumulate_matches_cvxpy(case: tuple[Scenario, CutSet, Linearisation]) -> None:
    sc, cuts, lin1 = case
    ref, got = AccumulateCvxpySubproblem(sc, cuts), AccumulateClarabelSubproblem(sc, cuts)
    first = ref.solve([lin1], 1.0)
    _assert_same(sc, first, got.solve([lin1], 1.0), 1.0)
    assert first.p is not None
    lin2 = cuts.linearise(first.p, first.v, first.f)
    _assert_same(sc, ref.solve([lin1, lin2], 2.0), got.solve([lin1, lin2], 2.0), 2.0)


def test_faer_factorisation_matches_cvxpy(case: tuple[Scenario, CutSet, Linearisation]) -> None:
    """faer (``direct_solve_method`` override) gives the same answers as the default QDLDL."""
    sc, cuts, lin1 = case
    got = LatestClarabelSubproblem(sc, cuts, settings={"direct_solve_method": "faer"})
    assert got.settings.direct_solve_method == "faer"
    _assert_same(
        sc, LatestCvxpySubproblem(sc, cuts).solve([lin1], 1.0), got.solve([lin1], 1.0), 1.0
    )


def test_solve_method_is_qdldl_unless_thousands_of_intersample_rows() -> None:
    sc = load_scenario(CASES["paper_5"])
    cuts = CutSet(sc, intersample=True)
    assert solve_method(cuts) == "qdldl"
    assert LatestClarabelSubproblem(sc, cuts).settings.direct_solve_method == "qdldl"
    assert (
        LatestClarabelSubproblem(
            sc, cuts, settings={"direct_solve_method": "faer"}
        ).settings.direct_solve_method
        == "faer"
    )
    big = scenario_from_dict(make("circle_swap", 100, model="default"))
    assert big.n_vehicles * big.horizon.steps >= FAER_MIN_PLAN_ROWS
    rows = CutSet.full_rows(big, True)
    dense = CutSet(big, True, rows.subset(np.arange(FAER_MIN_INTERSAMPLE_ROWS)))
    assert solve_method(dense) == "faer"
    few = CutSet(big, True, rows.subset(np.arange(FAER_MIN_INTERSAMPLE_ROWS - 1)))
    assert solve_method(few) == "qdldl"
    mid = scenario_from_dict(make("circle_swap", 50, model="default"))  # N·K = 1500
    assert solve_method(CutSet(mid, intersample=True)) == "qdldl"
    paper = scenario_from_dict(make("circle_swap", 100))  # cuts at plan points only
    paper_rows = CutSet.full_rows(paper, False)
    assert solve_method(CutSet(paper, False, paper_rows.subset(np.arange(20_000)))) == "qdldl"


def test_make_subproblem_selects_clarabel() -> None:
    sc = load_scenario(CASES["demo_3"])
    cuts = CutSet(sc, intersample=True)
    sub = make_subproblem(_with_planner(sc, backend=Backend.CLARABEL), cuts)
    assert isinstance(sub, LatestClarabelSubproblem)
    sub = make_subproblem(_with_planner(sc, backend=Backend.CLARABEL, cuts="accumulate"), cuts)
    assert isinstance(sub, AccumulateClarabelSubproblem)
    assert Backend("clarabel") is Backend.CLARABEL


def test_status_map_is_explicit() -> None:
    assert STATUS_MAP["Solved"] is SubproblemStatus.SOLVED
    assert STATUS_MAP["AlmostSolved"] is SubproblemStatus.INACCURATE
    assert STATUS_MAP["PrimalInfeasible"] is SubproblemStatus.INFEASIBLE
    assert STATUS_MAP["AlmostPrimalInfeasible"] is SubproblemStatus.INFEASIBLE
    assert STATUS_MAP["MaxTime"] is SubproblemStatus.TIME_LIMIT  # only with the plan's limit
    assert "MaxIterations" not in STATUS_MAP and "NumericalError" not in STATUS_MAP


def test_infeasible_box_is_reported() -> None:
    # Squeeze the geofence below the start altitude: Ω is empty, cuts or not.
    sc = load_scenario(CASES["demo_3"])
    tight = sc.model_copy(
        update={"bounds_m": sc.bounds_m.model_copy(update={"max": (40.0, 40.0, 5.0)})}
    )
    cuts = CutSet(tight, intersample=False)
    p = initial_guess(tight)
    lin = cuts.linearise(p, *straight_line_state(p, tight.horizon.dt_s))
    sol = LatestClarabelSubproblem(tight, cuts).solve([lin], 1.0)
    assert sol.status is SubproblemStatus.INFEASIBLE
    assert not sol.usable and sol.p is None


@pytest.mark.parametrize("name", ["demo_3", "paper_5"])
def test_plan_matches_cvxpy(name: str) -> None:
    sc = load_scenario(CASES[name])
    ref = plan(_with_planner(sc, backend=Backend.CVXPY))
    got = plan(_with_planner(sc, backend=Backend.CLARABEL))
    assert ref.status is PlanStatus.CONVERGED
    assert got.status is PlanStatus.CONVERGED
    last_ref, last_got = ref.history[-1], got.history[-1]
    assert last_got.objective + last_got.penalty == pytest.approx(
        last_ref.objective + last_ref.penalty, rel=OBJ_RTOL
    )
    p = np.stack([t.position_m for t in got.trajectories])
    v = np.stack([t.velocity_m_s for t in got.trajectories])
    f = np.stack([t.force_n for t in got.trajectories])
    assert dynamics_residual(sc, p, v, f) <= 1e-6
