"""The split mode's partial re-solves: only the groups that need it, and still every cut."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from planner import scenario_from_dict
from planner.cuts import CutSet, straight_line_state
from planner.dca import initial_point
from planner.dca_run import SLACK_TOL_M
from planner.dynamics import objective_terms
from planner.limits import Deadline
from planner.scenario import Coupling, Scenario
from planner.split import SPLIT_INTERSAMPLE_MARGIN_M, SplitPairs
from planner.subproblem import SubproblemSolution

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from scenarios import make  # noqa: E402

State = tuple[np.ndarray, np.ndarray, np.ndarray]
#: Penalty weights: one small enough that crowded groups keep slack, and the cap.
TAU_SMALL, TAU_FULL = 0.05, 1e4


def split_scenario(family: str, n: int, **options: object) -> Scenario:
    sc = scenario_from_dict(make(family, n, model="default"))
    opts = {"coupling": Coupling.SPLIT, "workers": 1, **options}
    return sc.model_copy(update={"planner": sc.planner.model_copy(update=opts)})


def warm_point(sc: Scenario) -> State:
    p = initial_point(sc, Deadline(None))
    return (p, *straight_line_state(p, sc.horizon.dt_s))


def solve_once(
    sc: Scenario, hat: State, tau: float, **kw: object
) -> tuple[SplitPairs, SubproblemSolution]:
    manager = SplitPairs(sc, intersample=True, lazy=True, workers=1, group_max=4)
    try:
        sol, _ = manager.solve(hat, tau, Deadline(None), **kw)  # type: ignore[arg-type]
    finally:
        manager.close()
    return manager, sol


def test_only_the_groups_left_with_slack_get_the_full_penalty() -> None:
    """Solving at τ' with the full τ for the groups that kept slack is a solution of P_τ:
    zero slack and the same objective as solving every group at τ."""
    sc = split_scenario("circle_swap", 10)
    hat = warm_point(sc)
    _, small = solve_once(sc, hat, TAU_SMALL)
    groups_with_slack = small.slack is not None and small.slack.max() > SLACK_TOL_M
    assert groups_with_slack, "the small τ should leave slack somewhere"
    manager, mixed = solve_once(sc, hat, TAU_SMALL, tau_full=TAU_FULL)
    _, full = solve_once(sc, hat, TAU_FULL)
    p_mixed, _, f_mixed_n, slack_mixed = mixed.arrays()
    p_full, _, f_full_n, slack_full = full.arrays()
    assert slack_mixed.max() <= SLACK_TOL_M and slack_full.max() <= SLACK_TOL_M
    stats = manager.last_stats
    assert stats is not None
    assert 0 < manager.last_penalty_groups < stats.group_solves
    f_mixed = objective_terms(sc, p_mixed, f_mixed_n).total
    f_full = objective_terms(sc, p_full, f_full_n).total
    assert f_mixed == pytest.approx(f_full, rel=1e-6)


def test_every_cut_of_the_full_problem_holds_after_a_split_solve() -> None:
    """Linearised at the warm start (where the first solve moves vehicles far), the split
    solution has zero slack and meets the cut of every pair-step of the full problem: the
    rows left out of the first round were found and added."""
    sc = split_scenario("circle_swap", 10)
    hat = warm_point(sc)
    manager, sol = solve_once(sc, hat, TAU_FULL)
    assert manager.resolves > 0
    p, v, f, slack = sol.arrays()
    assert slack.max() <= SLACK_TOL_M
    cuts = CutSet(sc, True, CutSet.full_rows(sc, True), SPLIT_INTERSAMPLE_MARGIN_M)
    lin = cuts.linearise(*hat)
    values = cuts.cut_values(lin, p, v, f)
    assert (values >= lin.target_m - 1e-6).all()
