"""Lazy collision pairs: exactly as safe as all pairs, on the benchmark's congested scenarios."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from planner import DcaInfo, PlanStatus, plan, row_managers, scenario_from_dict
from planner.dynamics import closest_approach
from planner.lazy import PairScreen
from planner.scenario import PairSelection
from planner.trajectory import SwarmTrajectory

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from scenarios import make  # noqa: E402

#: Sub-samples per step of the independent check (brute force over all pairs, no screening).
DENSE = 100


def dense_min_separation(result) -> float:
    """All pairs, every one of DENSE sub-samples per step: independent of the exact search."""
    traj = SwarmTrajectory.from_plan(result)
    t = np.linspace(0.0, traj.duration_s, DENSE * (traj.steps - 1) + 1)
    pos, _, _ = traj.state_at(t)
    return closest_approach(pos).distance_m


@pytest.mark.parametrize(
    ("family", "n"),
    # circle_swap at 25 (a minute of joint planning) is left to the split mode's dense
    # all-pairs check at 30 and 50 vehicles (test_split.py), which uses the same lazy rows
    [(f, n) for f in ("circle_swap", "random_box") for n in (5, 10, 15)] + [("random_box", 25)],
)
def test_lazy_plan_is_collision_free_under_all_pairs_check(family: str, n: int) -> None:
    sc = scenario_from_dict(make(family, n, model="default"))
    result = plan(sc)
    assert result.status is PlanStatus.CONVERGED
    info = result.solver_info
    assert isinstance(info, DcaInfo) and info.pairs is PairSelection.LAZY
    assert info.max_active_pair_steps is not None and info.pair_steps is not None
    assert info.max_active_pair_steps < info.pair_steps
    d = sc.separation_m
    assert closest_approach(result.positions_m).distance_m >= d - 1e-6  # plan points
    assert dense_min_separation(result) >= d - 1e-6  # and between them


@pytest.mark.parametrize("family", ["circle_swap", "random_box"])
@pytest.mark.parametrize(("model", "n"), [("paper", 10), ("default", 5)])
def test_lazy_and_all_pairs_reach_the_same_plan(family: str, model: str, n: int) -> None:
    """Constraint generation is exact: same iterations, same objective as every pair cut."""
    sc = scenario_from_dict(make(family, n, model=model))
    lazy = plan(sc)
    full = plan(
        sc.model_copy(
            update={"planner": sc.planner.model_copy(update={"pairs": PairSelection.ALL})}
        )
    )
    assert lazy.iterations == full.iterations
    assert lazy.objective.total == pytest.approx(full.objective.total, rel=1e-6)
    # Positions agree to solver accuracy along directions where the optimum is flat.
    assert np.abs(lazy.positions_m - full.positions_m).max() < 1e-2


@pytest.mark.parametrize(
    ("family", "model", "n"), [("circle_swap", "default", 10), ("random_box", "paper", 10)]
)
def test_cut_margin_changes_the_subproblems_not_the_plan(
    monkeypatch: pytest.MonkeyPatch, family: str, model: str, n: int
) -> None:
    """Starting lean (close pair-steps within 0.2·d) re-solves more but reaches the same plan
    as starting with every close pair-step: banked times of the ones left out are checked.

    At plan points the iterates are the same. With intersample cuts the banks of far rows
    found violated depend on the intermediate solves, so the stopping test may pass an
    iteration apart (see :mod:`planner.lazy`); the plan's objective still agrees."""
    sc = scenario_from_dict(make(family, n, model=model))
    lean = plan(sc)
    monkeypatch.setattr(row_managers, "CUT_MARGIN_FRACTION", 1.0)
    wide = plan(sc)
    assert lean.status is wide.status is PlanStatus.CONVERGED
    assert lean.solver_info.max_cut_rows < wide.solver_info.max_cut_rows
    assert abs(lean.iterations - wide.iterations) <= (1 if model == "default" else 0)
    assert lean.objective.total == pytest.approx(wide.objective.total, rel=1e-6)
    # An iteration apart, positions still agree to centimetres (largest seen: 1.01 cm).
    tol_m = 5e-2 if model == "default" else 1e-2
    assert np.abs(lean.positions_m - wide.positions_m).max() < tol_m


@pytest.mark.parametrize(
    ("family", "model", "n"), [("circle_swap", "paper", 15), ("random_box", "paper", 15)]
)
def test_keep_margin_reuses_solvers_and_keeps_the_iterates(
    monkeypatch: pytest.MonkeyPatch, family: str, model: str, n: int
) -> None:
    """Hysteresis (held rows start while within d + keep margin) makes consecutive row sets
    repeat, so fewer subproblems are set up, and the iterates are those without it."""
    sc = scenario_from_dict(make(family, n, model=model))
    builds: list[int] = []
    real = row_managers.make_subproblem

    def counting(*args, **kwargs):
        builds.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(row_managers, "make_subproblem", counting)
    held = plan(sc)
    n_held = len(builds)
    builds.clear()
    monkeypatch.setattr(row_managers, "KEEP_MARGIN_FRACTION", row_managers.CUT_MARGIN_FRACTION)
    plain = plan(sc)
    assert held.status is plain.status is PlanStatus.CONVERGED
    assert n_held < len(builds)
    assert held.iterations == plain.iterations
    assert [r.objective for r in held.history] == pytest.approx(
        [r.objective for r in plain.history], rel=1e-6
    )  # solver tolerance (seen: 1.8e-7)
    assert np.abs(held.positions_m - plain.positions_m).max() < 1e-3  # seen: 0.14 mm


def test_keep_margin_must_lie_between_cut_and_bank_margins() -> None:
    sc = scenario_from_dict(make("circle_swap", 3, model="default"))
    with pytest.raises(ValueError, match="keep_margin_m"):
        PairScreen(sc, True, margin_m=2.0, cut_margin_m=1.0, keep_margin_m=0.5)
    with pytest.raises(ValueError, match="keep_margin_m"):
        PairScreen(sc, True, margin_m=2.0, cut_margin_m=1.0, keep_margin_m=3.0)


def test_cut_margin_cannot_exceed_bank_margin() -> None:
    sc = scenario_from_dict(make("circle_swap", 3, model="default"))
    with pytest.raises(ValueError, match="cut_margin_m"):
        PairScreen(sc, True, margin_m=1.0, cut_margin_m=2.0)
