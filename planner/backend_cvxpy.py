"""The cvxpy backend of the DCA subproblems: readable reference formulation (Clarabel solver).

``latest`` cuts use one DPP problem compiled once (only the cut coefficients and τ are
parameters); ``accumulate`` rebuilds the problem as the cut set grows.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Sequence

import cvxpy as cp
import numpy as np

from planner.convex import ConvexModel, build_convex_model
from planner.cuts import CutSet, Linearisation
from planner.errors import SolverError
from planner.scenario import Scenario
from planner.subproblem import SubproblemSolution, SubproblemStatus, solver_name

#: cvxpy's status strings → ours (explicit; anything not listed is a failure).
STATUS_MAP = {
    cp.OPTIMAL: SubproblemStatus.SOLVED,
    cp.OPTIMAL_INACCURATE: SubproblemStatus.INACCURATE,
    cp.INFEASIBLE: SubproblemStatus.INFEASIBLE,
    cp.INFEASIBLE_INACCURATE: SubproblemStatus.INFEASIBLE,
}


class _CvxpySubproblem:
    """One convex subproblem family P^m_τ in cvxpy."""

    def __init__(self, scenario: Scenario, cuts: CutSet) -> None:
        self.scenario = scenario
        self.cuts = cuts
        self.model: ConvexModel = build_convex_model(scenario)
        self.slack = cp.Variable(len(cuts), nonneg=True, name="s") if len(cuts) else None
        # Stacked difference rows Δp, Δv, Δf/m of every cut, shared by all linearisations.
        self._dp = cuts.diff @ self.model.P
        self._dv = cuts.diff @ self.model.V if cuts.uses_velocity else None
        self._df = cuts.diff_scaled @ self.model.F if cuts.uses_velocity else None

    def _cut(
        self,
        a_p: np.ndarray | cp.Parameter,
        a_v: np.ndarray | cp.Parameter,
        a_f: np.ndarray | cp.Parameter,
        target: np.ndarray | cp.Parameter,
        index: np.ndarray | None = None,
    ) -> cp.Constraint:
        """The cut rows ``Σ_axis (a_p·ΔP + a_v·ΔV + a_f·ΔF) ≥ target − s`` (coefficients as
        arrays, or as the parameters of the compiled ``latest`` problem)."""

        def rows(expr: cp.Expression) -> cp.Expression:
            return expr if index is None else expr[index]

        lhs = cp.multiply(a_p, rows(self._dp))
        if self._dv is not None and self._df is not None:  # both or neither (uses_velocity)
            lhs = lhs + cp.multiply(a_v, rows(self._dv)) + cp.multiply(a_f, rows(self._df))
        slack = self._slack()
        s = slack if index is None else slack[index]
        return cp.sum(lhs, axis=1) >= target - s

    def _slack(self) -> cp.Variable:
        """The slacks s of the cut rows (only a subproblem with cut rows has them)."""
        if self.slack is None:
            raise ValueError("a subproblem without cut rows has no slack variable")
        return self.slack

    def solve(
        self, lins: Sequence[Linearisation], tau: float, time_limit_s: float | None = None
    ) -> SubproblemSolution:
        raise NotImplementedError

    def _run(self, problem: cp.Problem, time_limit_s: float | None = None) -> SubproblemSolution:
        """Solve with Clarabel through cvxpy, within ``time_limit_s`` seconds (None: no limit;
        the limit is Clarabel's ``time_limit`` setting, cvxpy's compilation time on top)."""
        # Always given: cvxpy may keep Clarabel's settings between solves of one problem.
        limit = math.inf if time_limit_s is None else max(float(time_limit_s), 1e-3)
        options = {"time_limit": limit}
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():  # our status map reports inaccuracy and time-outs
                warnings.filterwarnings("ignore", message="Solution may be inaccurate")
                problem.solve(solver=cp.CLARABEL, **options)
        except cp.error.SolverError as err:
            raise SolverError(solver_name(self.scenario), str(err)) from err
        stats = problem.solver_stats
        solve_time = float(stats.solve_time) if stats and stats.solve_time else 0.0
        status = STATUS_MAP.get(problem.status, SubproblemStatus.FAILED)
        if (
            problem.status == cp.USER_LIMIT
            and time_limit_s is not None
            and time.perf_counter() - t0 >= time_limit_s
        ):
            status = SubproblemStatus.TIME_LIMIT
        if status not in (SubproblemStatus.SOLVED, SubproblemStatus.INACCURATE):
            return SubproblemSolution(status, problem.status, solve_time)
        p, v, f = self.model.unstack()
        slack = np.zeros(0)
        multipliers = np.zeros(0)
        if len(self.cuts):  # the cut rows are the last constraint of either policy
            slack = np.maximum(np.asarray(self._slack().value), 0.0)
            multipliers = np.maximum(np.asarray(problem.constraints[-1].dual_value), 0.0)
        return SubproblemSolution(status, problem.status, solve_time, p, v, f, slack, multipliers)


class LatestCvxpySubproblem(_CvxpySubproblem):
    """Cut policy ``latest``: one DPP problem; only cut coefficients and τ change."""

    def __init__(self, scenario: Scenario, cuts: CutSet) -> None:
        super().__init__(scenario, cuts)
        self.tau = cp.Parameter(nonneg=True, name="tau")
        constraints = list(self.model.constraints)
        objective = self.model.f0
        if len(cuts):
            m = len(cuts)
            self.a_p = cp.Parameter((m, 3), name="a_p")
            self.a_v = cp.Parameter((m, 3), name="a_v")
            self.a_f = cp.Parameter((m, 3), name="a_f")
            self.target = cp.Parameter(m, name="target")
            constraints.append(self._cut(self.a_p, self.a_v, self.a_f, self.target))
            objective = objective + self.tau * cp.sum(self.slack)
        self.problem = cp.Problem(cp.Minimize(objective), constraints)

    def solve(
        self, lins: Sequence[Linearisation], tau: float, time_limit_s: float | None = None
    ) -> SubproblemSolution:
        self.tau.value = tau
        if len(self.cuts):
            self.a_p.value = lins[-1].a_p
            self.a_v.value = lins[-1].a_v
            self.a_f.value = lins[-1].a_f
            self.target.value = lins[-1].target_m
        return self._run(self.problem, time_limit_s)


class AccumulateCvxpySubproblem(_CvxpySubproblem):
    """Cut policy ``accumulate``: every visited linearisation, one slack per pair-step."""

    def solve(
        self, lins: Sequence[Linearisation], tau: float, time_limit_s: float | None = None
    ) -> SubproblemSolution:
        constraints = list(self.model.constraints)
        objective = self.model.f0
        if len(self.cuts):
            index = np.tile(np.arange(len(self.cuts)), len(lins))
            a_p, a_v, a_f, target = (
                np.concatenate([getattr(lin, a) for lin in lins])
                for a in ("a_p", "a_v", "a_f", "target_m")
            )
            constraints.append(self._cut(a_p, a_v, a_f, target, index=index))
            objective = objective + tau * cp.sum(self.slack)
        problem = cp.Problem(cp.Minimize(objective), constraints)
        return self._run(problem, time_limit_s)
