"""The state of one DCA run and the plan it becomes, however the run ends.

:func:`planner.dca.solve_dca` fills a :class:`Run` as it iterates; when it stops — converged,
out of iterations, at the time limit or by a solver failure — :func:`plan_of` turns whatever
it has into the :class:`~planner.plan.PlanResult`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field, replace
from typing import Protocol, runtime_checkable

import numpy as np

from planner.plan import IterationRecord, Method, PlanResult, PlanStatus, VehicleTrajectory
from planner.scenario import Scenario
from planner.solver_info import DcaInfo

log = logging.getLogger("planner.dca")

#: Largest final slack [m] still counted as zero (Clarabel's feasibility accuracy is ~1e-8).
SLACK_TOL_M = 1e-6


class _Manager(Protocol):
    """What :func:`plan_of` reads from the DCA's row manager."""

    resolves: int
    """Subproblems solved again because the lazy check found violated rows."""


@runtime_checkable
class _ScreenedManager(_Manager, Protocol):
    """A row manager that screens pairs (lazy or all-pairs rows) and counts its rows."""

    max_active: int
    """Most cut rows in one subproblem."""
    max_pair_steps: int
    """Most pair-steps in one subproblem (a pair-step may have several rows)."""


@dataclass
class Run:
    """What a DCA run has so far: enough to build its plan whenever and however it stops."""

    status: PlanStatus = PlanStatus.MAX_ITERATIONS
    """How it ended (so far)."""
    history: list[IterationRecord] = field(default_factory=list)
    """One record per solved iteration."""
    solution: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    """The latest iterate (p, v, f), each (N, K, 3)."""
    max_slack: float = 0.0
    """Largest slack of the latest iterate [m]."""
    penalty_resolves: int = 0
    """Subproblems solved again with τ_max after τ' left slack."""
    extrapolation_rollbacks: int = 0
    """Split subproblems solved again at the iterate after the extrapolated point left slack."""
    info: DcaInfo = field(default_factory=DcaInfo)
    """``solver_info`` so far (replaced, never mutated, as facts arrive)."""


def timed_out(run: Run, phase: str) -> None:
    """End ``run`` at the time limit, in ``phase``."""
    run.status = PlanStatus.TIME_LIMIT
    run.info = replace(run.info, time_limit_phase=phase)
    log.warning("DCA stopped at the time limit (%s)", phase)


def plan_of(
    scenario: Scenario,
    manager: _Manager | None,
    run: Run,
    wall_time_s: float,
) -> PlanResult:
    """The plan of a finished (or stopped) run."""
    if manager is not None:
        run.info = replace(
            run.info,
            resolves=manager.resolves,
            penalty_resolves=run.penalty_resolves,
            extrapolation_rollbacks=run.extrapolation_rollbacks or None,
        )
        if isinstance(manager, _ScreenedManager):  # the screened (lazy or all-pairs) rows
            run.info = replace(
                run.info,
                max_cut_rows=manager.max_active,  # rows: a pair-step may have several
                max_active_pair_steps=manager.max_pair_steps,
            )
    status = run.status
    if run.solution is not None and run.max_slack > SLACK_TOL_M:
        run.info = replace(run.info, max_slack_m=run.max_slack)
        if status is PlanStatus.CONVERGED or status is PlanStatus.MAX_ITERATIONS:
            status = PlanStatus.INFEASIBLE
            reason = f"final slack {run.max_slack:.3g} m > {SLACK_TOL_M:g} m: paths collide"
            run.info = replace(run.info, reason=reason)
    trajectories: tuple[VehicleTrajectory, ...] = ()
    if run.solution is not None:
        p, v, f = run.solution
        f = f.copy()
        f[:, -1] = 0.0
        trajectories = tuple(
            VehicleTrajectory(id=vid, position_m=p[i], velocity_m_s=v[i], force_n=f[i])
            for i, vid in enumerate(scenario.ids)
        )
    return PlanResult(
        scenario=scenario,
        method=Method.DCA,
        status=status,
        trajectories=trajectories,
        iterations=len(run.history),
        wall_time_s=wall_time_s,
        history=tuple(run.history),
        solver_info=run.info,
    )
