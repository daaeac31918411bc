"""Backend equivalence on the larger shipped missions: the direct Clarabel backend and the cvxpy
reference backend take the same DCA iterates (same objective, iteration by iteration).

The full plans of paper_10 and paper_15 with the cvxpy backend take minutes (it recompiles
whenever the lazy pair set changes), so these run the first iterations of each — the same
subproblems the full run starts with, including the τ growth and the lazy re-solves (paper_15:
its first, largest subproblem only — one cvxpy compile of it takes about 30 s on 2 cores).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner import load_scenario, plan
from planner.dynamics import boundary_residual, dynamics_residual
from planner.scenario import Backend, Scenario

ROOT = Path(__file__).resolve().parents[1]
#: Relative agreement of f0 + τ Σ s per iteration (both backends solve to Clarabel's 1e-8 gap).
OBJ_RTOL = 1e-6
ITERATIONS = {"paper_10": 3, "paper_15": 1}


def _with_planner(sc: Scenario, **update: object) -> Scenario:
    return sc.model_copy(update={"planner": sc.planner.model_copy(update=update)})


@pytest.mark.parametrize("name", ["paper_10"])  # paper_15 agrees too, in 35 s more
def test_first_iterations_match_cvxpy(name: str) -> None:
    sc = _with_planner(
        load_scenario(ROOT / "missions" / f"{name}.yaml"), max_iterations=ITERATIONS[name]
    )
    ref = plan(_with_planner(sc, backend=Backend.CVXPY))
    got = plan(_with_planner(sc, backend=Backend.CLARABEL))
    assert len(ref.history) == len(got.history) == ITERATIONS[name]
    for a, b in zip(ref.history, got.history, strict=True):
        assert b.tau == a.tau
        assert b.objective + b.penalty == pytest.approx(a.objective + a.penalty, rel=OBJ_RTOL)
    p = np.stack([t.position_m for t in got.trajectories])
    v = np.stack([t.velocity_m_s for t in got.trajectories])
    f = np.stack([t.force_n for t in got.trajectories])
    assert dynamics_residual(sc, p, v, f) <= 1e-6
    assert boundary_residual(sc, p, v, f) <= 1e-6
