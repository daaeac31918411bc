"""A solver crash is a result, not bad input (issue 12, item 23).

Failures injected into the backends' solve (our SolverError, cvxpy's, a Rust panic, numpy's
LinAlgError, MemoryError) end the plan with status ``solver_error``, the failing solver named
(``CLARABEL`` / ``cvxpy/CLARABEL`` / ``SCIP``) and its reason; ``dcaswarm plan`` writes
plan.json and exits 1. Anything else (a bug) still propagates.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cvxpy as cp
import numpy as np
import pytest
from typer.testing import CliRunner

from planner import PlanResult, PlanStatus, load_scenario, plan, row_managers
from planner import micp as micp_module
from planner.backend_clarabel import LatestClarabelSubproblem
from planner.errors import SolverError
from planner.plan import Method
from planner.scenario import Backend, CutPolicy, Scenario

ROOT = Path(__file__).resolve().parents[1]
DEMO = ROOT / "missions" / "demo_3.yaml"


class PanicException(BaseException):
    """Stands in for ``pyo3_runtime.PanicException`` (a Rust panic in Clarabel)."""


def _demo(backend: Backend = Backend.CLARABEL) -> Scenario:
    sc = load_scenario(DEMO)
    return sc.model_copy(update={"planner": sc.planner.model_copy(update={"backend": backend})})


def _fail_on_call(
    monkeypatch: pytest.MonkeyPatch, cls: type, error: BaseException, call: int = 1
) -> None:
    """Make ``cls.solve`` raise ``error`` on its ``call``-th call (1-based)."""
    real = cls.solve
    calls = {"n": 0}

    def solve(self: Any, *args: Any, **kwargs: Any) -> Any:
        calls["n"] += 1
        if calls["n"] >= call:
            raise error
        return real(self, *args, **kwargs)

    monkeypatch.setattr(cls, "solve", solve)


def _assert_solver_error(result: PlanResult, solver: str, *needles: str) -> None:
    assert result.status is PlanStatus.SOLVER_ERROR
    assert result.solver_info.solver == solver
    reason = result.solver_info.reason
    assert "\n" not in reason
    for needle in needles:
        assert needle in reason, reason
    assert not result.flyable
    again = PlanResult.from_dict(json.loads(json.dumps(result.to_dict(), allow_nan=False)))
    assert again.status is PlanStatus.SOLVER_ERROR
    assert again.solver_info == result.solver_info


@pytest.mark.parametrize(
    ("error", "needles"),
    [
        (
            SolverError("CLARABEL", "injected failure"),
            ("CLARABEL returned injected failure", "in iteration 1"),
        ),
        (PanicException("index out of bounds\nat src/x.rs"), ("PanicException", "index out")),
        (np.linalg.LinAlgError("Singular matrix"), ("LinAlgError: Singular matrix",)),
        (MemoryError("cannot allocate"), ("MemoryError",)),
    ],
)
def test_clarabel_failure_through_plan(
    monkeypatch: pytest.MonkeyPatch, error: BaseException, needles: tuple[str, ...]
) -> None:
    _fail_on_call(monkeypatch, LatestClarabelSubproblem, error)
    result = plan(_demo())
    _assert_solver_error(result, "CLARABEL", *needles)
    assert result.trajectories == () and result.iterations == 0
    assert result.solver_info.failed_iteration == 1


def test_failure_later_keeps_the_latest_iterate(monkeypatch: pytest.MonkeyPatch) -> None:
    _fail_on_call(monkeypatch, LatestClarabelSubproblem, SolverError("CLARABEL", "late"), call=3)
    result = plan(_demo())  # the third solve (lazy re-solves count) is in a later iteration
    failed = result.iterations + 1
    _assert_solver_error(result, "CLARABEL", "late", f"in iteration {failed}")
    assert result.iterations >= 1 and result.has_trajectories
    assert result.solver_info.failed_iteration == failed


def test_cvxpy_backend_is_named_as_such(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(self: Any, *args: Any, **kwargs: Any) -> Any:
        raise cp.error.SolverError("Solver 'CLARABEL' failed. Try another solver")

    monkeypatch.setattr(cp.Problem, "solve", broken)
    result = plan(_demo(Backend.CVXPY))
    _assert_solver_error(result, "cvxpy/CLARABEL", "cvxpy/CLARABEL returned Solver 'CLARABEL'")


@pytest.mark.parametrize("cuts", [CutPolicy.LATEST, CutPolicy.ACCUMULATE])
def test_too_many_cut_rows_is_a_solver_error(
    monkeypatch: pytest.MonkeyPatch, cuts: CutPolicy
) -> None:
    monkeypatch.setattr(row_managers, "MAX_CUT_ROWS", 5)
    sc = _demo()
    result = plan(sc.model_copy(update={"planner": sc.planner.model_copy(update={"cuts": cuts})}))
    _assert_solver_error(
        result, "CLARABEL", "collision cut rows, above the limit 5", "planner.limits.MAX_CUT_ROWS"
    )
    assert result.iterations == 0


def test_bugs_are_not_hidden(monkeypatch: pytest.MonkeyPatch) -> None:
    _fail_on_call(monkeypatch, LatestClarabelSubproblem, KeyError("a bug"))
    with pytest.raises(KeyError):
        plan(_demo())


def test_micp_process_failure_is_a_solver_error(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_process(*args: Any, **kwargs: Any) -> Any:
        raise OSError(11, "Resource temporarily unavailable")

    monkeypatch.setattr(micp_module, "_run_in_child", no_process)
    result = plan(load_scenario(DEMO), Method.MICP, time_limit_s=5.0)
    _assert_solver_error(result, "SCIP", "could not run the solver process")


def test_cli_writes_the_plan_and_exits_1(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    from dcaswarm.cli import app

    _fail_on_call(monkeypatch, LatestClarabelSubproblem, SolverError("CLARABEL", "injected"))
    out = tmp_path / "out"
    proc = CliRunner().invoke(app, ["plan", str(DEMO), "-o", str(out)])
    assert proc.exit_code == 1, proc.output
    assert "Traceback" not in proc.output
    doc = json.loads((out / "plan.json").read_text(encoding="utf-8"))
    assert doc["status"] == "solver_error"
    assert doc["solver_info"]["solver"] == "CLARABEL"
    assert "injected" in doc["solver_info"]["reason"]
    assert doc["vehicles"] == []
