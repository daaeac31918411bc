"""Penalty DC algorithm (paper Section V) for collision-free multi-UAV trajectories.

The collision constraint ``d − ‖p_i − p_j‖ ≤ s_ijk`` is a difference of convex functions; each
iteration replaces the concave ``−‖p_i − p_j‖`` by its linearisation at an earlier iterate
``x̂`` and solves the SOCP

    min  f0(p, f) + τ Σ s     s.t.  (p, v, f) ∈ Ω,  n̂_ijk · (p_ik − p_jk) ≥ d − s_ijk,  s ≥ 0,

where ``n̂_ijk = (x̂_ik − x̂_jk)/‖x̂_ik − x̂_jk‖`` (the constant terms of the linearisation cancel:
``g(x̂) − ∇g(x̂)·x̂ = 0``).  Because ‖·‖ is convex, a point meeting a linearised constraint with
``s = 0`` meets the true one, so a zero-slack solution is collision-free at every plan point.
With ``intersample: on`` (default) the cuts sit at each pair's closest approach between plan
points instead (see :mod:`planner.cuts`), which makes the plan safe in continuous time.
τ grows as ``τ_{m+1} = min(μ τ_m, τ_max)``; the loop stops when ``τ = τ_max`` and
``|δ_m| ≤ ε`` with ``δ_m`` the change of ``f0 + τ Σ s`` between consecutive iterations.

``schedule: paper`` is exactly that. ``schedule: adaptive`` (default) keeps the stopping rule
and changes two things (see :func:`next_tau` and :func:`_extrapolated`): τ jumps to τ_max as soon
as an iterate has zero slack (the penalty is exact there, so larger τ changes nothing), and at
τ_max, while the zero-slack iterates keep improving, each subproblem is linearised at the
extrapolated point ``x_m + (x_m − x_{m−1})`` instead of ``x_m``, which shortens the slow tail.
``initial`` picks the first linearisation point: :func:`initial_guess` (``straight``) or the
repulsion warm start of :mod:`planner.warm_start` (default).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from planner.cuts import CutSet, straight_line_state
from planner.dca_run import SLACK_TOL_M, Run, plan_of, timed_out
from planner.dynamics import objective_terms
from planner.errors import SolverError
from planner.limits import Deadline
from planner.obstacle_clearance import closest_obstacle_approach
from planner.obstacle_start import clear_of_obstacles
from planner.plan import IterationRecord, PlanResult, PlanStatus
from planner.row_managers import AllPairs, ScreenedPairs
from planner.scenario import (
    Coupling,
    CutPolicy,
    InitialPoint,
    Intersample,
    PairSelection,
    Scenario,
    Schedule,
)
from planner.split import SPLIT_EPSILON_REL, SplitPairs, coupling_of, workers_of
from planner.subproblem import (
    SubproblemSolution,
    SubproblemStatus,
    solver_failure,
    solver_name,
)
from planner.trajectory import SwarmTrajectory, continuous_min_separation
from planner.warm_start import repulsion_start

log = logging.getLogger(__name__)

#: Size of the symmetry-breaking bump on the straight-line initial point, as a fraction of d.
PERTURBATION_FRACTION = 0.01
#: Seed of the deterministic perturbation directions.
PERTURBATION_SEED = 20231
#: β of the adaptive schedule's extrapolated linearisation point ``x_m + β (x_m − x_{m−1})``
#: (measured on swaps, random boxes and the shipped missions, 5–25 UAVs: 1.0 needed the fewest
#: iterations overall; 0.5, 0.7 and 1.5 more on most, objectives within 0.7 % of each other).
EXTRAPOLATION = 1.0
#: The adaptive tail hands the solver τ' = this × the largest cut multiplier of the previous
#: subproblem (at least τ0) when that is below τ_max (see :func:`solver_tau`). IPM iterations
#: over a plan with τ_max itself / 10·λ / 5·λ / 3·λ (λ ≈ 2.5–3, so τ' ≈ 25–30 at 10·λ): paper
#: model, circle swap 15 UAVs 627 / 547 / 526 / 524, random box 15 UAVs 322 / 291 / 299 / 303,
#: random box 50 UAVs 858 / 763 / 749 / –; the same iterates, and no τ_max re-solve in any.
TAIL_TAU_FACTOR = 10.0


def initial_guess(scenario: Scenario) -> np.ndarray:
    """Straight lines start→goal, bent by a small deterministic bump that breaks symmetry.

    Returns:
        (N, K, 3) positions [m], ENU. The bump is ``0.01·d·sin(π t)`` along a fixed random unit
        direction per vehicle, so head-on swaps through a shared point never give coincident
        linearisation points.
    """
    k = scenario.horizon.steps
    s = np.linspace(0.0, 1.0, k)
    starts, goals = scenario.starts_m, scenario.goals_m
    line = starts[:, None, :] + s[None, :, None] * (goals - starts)[:, None, :]
    rng = np.random.default_rng(PERTURBATION_SEED)
    direction = rng.normal(size=(scenario.n_vehicles, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    bump = PERTURBATION_FRACTION * scenario.separation_m * np.sin(np.pi * s)
    return line + bump[None, :, None] * direction[:, None, :]


def initial_point(scenario: Scenario, deadline: Deadline | None = None) -> np.ndarray:
    """The first linearisation point chosen by ``planner.initial``: (N, K, 3) positions [m].

    ``straight`` is :func:`initial_guess`; ``repulsion`` bends those lines apart first
    (:func:`planner.warm_start.repulsion_start`, which stops early past ``deadline``), with
    ``coupling: split`` after a right-hand detour for dense encounters. With obstacles, either
    is first bent over or around them (:func:`planner.obstacle_start.clear_of_obstacles`;
    without obstacles nothing changes).
    """
    straight = clear_of_obstacles(scenario, initial_guess(scenario))
    if scenario.planner.initial is InitialPoint.STRAIGHT:
        return straight
    split = coupling_of(scenario) is Coupling.SPLIT
    # The pair repulsion may push a path back towards an obstacle: clear them once more.
    return clear_of_obstacles(scenario, repulsion_start(scenario, straight, deadline, detour=split))


def next_tau(scenario: Scenario, tau: float, max_slack_m: float) -> float:
    """τ for the next iteration under ``planner.schedule``.

    ``paper``: ``min(μ τ, τ_max)``. ``adaptive``: the same while some slack is positive, and
    ``τ_max`` as soon as the iterate has zero slack (≤ :data:`SLACK_TOL_M`). Why that loses
    nothing: at a zero-slack solution the slack's KKT condition reads ``τ = λ + ν`` with ``ν ≥ 0``
    (λ the cut multipliers), so ``λ ≤ τ`` and the same point stays optimal for every larger τ —
    the penalty is exact, the τ ramp only decides what happens while the slack is positive. The
    iterate also meets its own linearised cuts with zero slack (‖·‖ is convex), so the next
    subproblem at ``τ_max`` starts from a zero-penalty point and the paper's stopping rule
    (``τ = τ_max`` and ``|δ| ≤ ε``) applies from the next iteration on, with ``δ`` the change
    of ``f0`` alone.
    """
    opts = scenario.planner
    if opts.schedule is Schedule.ADAPTIVE and max_slack_m <= SLACK_TOL_M:
        return opts.tau_max
    return min(opts.mu * tau, opts.tau_max)


def solver_tau(scenario: Scenario, tau: float, multipliers: np.ndarray | None) -> float:
    """The penalty weight handed to the solver for the subproblem P_τ (adaptive tail only).

    At ``τ = τ_max`` the adaptive schedule solves ``P_τ'`` with ``τ' = min(τ, max(τ0,
    TAIL_TAU_FACTOR·λ))``, λ the largest cut multiplier of the previous subproblem. A
    zero-slack solution of ``P_τ'`` solves ``P_τ`` for every ``τ ≥ τ'``: its KKT conditions
    differ only in the slack's ``τ = λ + ν``, which stays true with ``ν`` raised by ``τ − τ'``.
    The caller re-solves with τ itself whenever the slack is not zero, so every iterate solves
    the paper's ``P_τ``; the smaller weight only spares the interior-point method a penalty
    four orders of magnitude above the objective's own weights, which cost it iterations.
    ``paper`` always gets τ, and so does ``cuts: accumulate`` (its re-solve would stack the
    same linearisation twice).
    """
    opts = scenario.planner
    if (
        opts.schedule is not Schedule.ADAPTIVE
        or opts.cuts is not CutPolicy.LATEST
        or tau < opts.tau_max
        or multipliers is None
        or not len(multipliers)
    ):
        return tau
    return min(tau, max(opts.tau0, TAIL_TAU_FACTOR * float(multipliers.max())))


def _extrapolated(
    current: tuple[np.ndarray, np.ndarray, np.ndarray],
    previous: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The linearisation point ``x_m + β (x_m − x_{m−1})`` of the adaptive tail (β = EXTRAPOLATION).

    An affine combination of two iterates, so it meets the dynamics and boundary equalities; it
    may leave the speed/force limits, which does not matter for a linearisation point: every
    subproblem still solves over Ω, and a zero-slack cut with *any* unit normal implies the true
    separation (``n̂·(p_i − p_j) ≤ ‖p_i − p_j‖``), so safety never depends on the point. Fixed
    points are those of the plain DCA (the step vanishes there). This is the extrapolated
    ("accelerated") DCA of Nhat Phan, Le & Le Thi (IJCAI 2018) with a restart whenever an
    iterate fails to improve.
    """
    (p, v, f), (p0, v0, f0) = current, previous
    b = EXTRAPOLATION
    return p + b * (p - p0), v + b * (v - v0), f + b * (f - f0)


def _continuous_gap(scenario: Scenario, p: np.ndarray, v: np.ndarray, f: np.ndarray) -> float:
    """How far [m] the continuous trajectories of an iterate fall short of ``d + margin_m``.

    ≤ 0 means the iterate keeps the planned clearance (the cuts' target) at every instant.
    """
    traj = SwarmTrajectory(
        scenario.ids, scenario.horizon.dt_s, scenario.discretization, p, v, f, scenario.mass_kg
    )
    clearance = scenario.separation_m + scenario.planner.margin_m
    return clearance - continuous_min_separation(traj)[0]


def _obstacle_gap(scenario: Scenario, p: np.ndarray, v: np.ndarray, f: np.ndarray) -> float:
    """How far [m] the continuous trajectories of an iterate fall short of an obstacle's
    clearance plus ``margin_m`` (≤ 0: every obstacle kept at that distance at every instant)."""
    traj = SwarmTrajectory(
        scenario.ids, scenario.horizon.dt_s, scenario.discretization, p, v, f, scenario.mass_kg
    )
    approach = closest_obstacle_approach(traj, scenario.convex_obstacles())
    return approach.shortfall_m + scenario.planner.margin_m


def solve_dca(
    scenario: Scenario,
    *,
    time_limit_s: float | None = None,
    progress: Callable[[IterationRecord], None] | None = None,
) -> PlanResult:
    """Run the penalty DCA on ``scenario`` with its ``planner`` options.

    Args:
        scenario: the validated problem.
        time_limit_s: wall-time limit [s], held in every phase: the warm start stops its
            sweeps, each subproblem gets the remaining time as the solver's time limit, and
            no lazy-pair check starts after it; the plan then has status ``time_limit`` and
            the latest complete iterate (none if the first subproblem did not finish).
        progress: called with each iteration's record as soon as it is solved.

    Returns:
        The plan. ``converged`` only when the stopping rule held with all slack ≤ 1e-6 m;
        positive final slack gives ``infeasible`` with ``solver_info.max_slack_m``. A
        solver failure (see :func:`planner.subproblem.solver_failure`) gives
        ``solver_error`` with ``solver_info.solver`` and ``.reason`` — never an
        exception.
    """
    t0 = time.perf_counter()
    deadline = Deadline(time_limit_s, t0)
    run = Run()
    manager: _Manager | None = None
    try:
        manager = _manager(scenario, run)
        _iterate(scenario, manager, run, deadline, progress)
    except BaseException as err:  # noqa: BLE001 - solver failures become a status, not a crash
        failure = solver_failure(err)
        if failure is None:
            raise
        run.status = PlanStatus.SOLVER_ERROR
        run.info = replace(
            run.info,
            solver=failure[0] or solver_name(scenario),
            reason=failure[1],
            failed_iteration=len(run.history) + 1,
        )
        log.warning("DCA stopped by a solver failure: %s", failure[1])
    finally:
        if isinstance(manager, SplitPairs):
            manager.close()
    if time_limit_s is not None:
        run.info = replace(run.info, time_limit_s=float(time_limit_s))
    return plan_of(scenario, manager, run, time.perf_counter() - t0)


_Manager = AllPairs | ScreenedPairs | SplitPairs


def _manager(scenario: Scenario, run: Run) -> _Manager:
    """The row manager for ``scenario``'s options; records them in ``run.info``."""
    opts = scenario.planner
    intersample = opts.intersample is Intersample.ON
    lazy = opts.pairs is PairSelection.LAZY and opts.cuts is CutPolicy.LATEST
    coupling = coupling_of(scenario)
    run.info = replace(
        run.info,
        cuts_policy=opts.cuts,
        intersample=opts.intersample,
        pairs=PairSelection.LAZY if lazy else PairSelection.ALL,
        pair_steps=len(CutSet.full_rows(scenario, intersample)),
        schedule=opts.schedule,
        initial=opts.initial,
        coupling=coupling,
        epsilon_rel=epsilon_rel_of(scenario),
    )
    if opts.cuts is CutPolicy.ACCUMULATE:
        return AllPairs(scenario, intersample)
    if coupling is Coupling.SPLIT:
        workers = workers_of(scenario)
        run.info = replace(run.info, workers=workers)
        return SplitPairs(scenario, intersample, lazy, workers)
    return ScreenedPairs(scenario, intersample, lazy)


def epsilon_rel_of(scenario: Scenario) -> float:
    """ε_rel in force: ``planner.epsilon_rel``, else :data:`SPLIT_EPSILON_REL` for ``split``
    with the adaptive schedule and 0 (the paper's absolute rule only) otherwise."""
    opts = scenario.planner
    if opts.epsilon_rel is not None:
        return opts.epsilon_rel
    split = coupling_of(scenario) is Coupling.SPLIT
    return SPLIT_EPSILON_REL if split and opts.schedule is Schedule.ADAPTIVE else 0.0


@dataclass
class _Loop:
    """The DCA loop's state between iterations."""

    tau: float
    """Penalty weight of the next subproblem."""
    point: tuple[np.ndarray, np.ndarray, np.ndarray]
    """The current iterate (p, v, f), each (N, K, 3): the next linearisation point."""
    previous: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    """The iterate before it (for the extrapolated tail); None at the start."""
    merit: float | None = None
    """f0 + penalty of the current iterate."""
    extrapolate: bool = False
    """Linearise the next subproblem at the extrapolated point."""
    multipliers: np.ndarray | None = None
    """The current iterate's cut multipliers (for τ' in the adaptive tail)."""


def _iterate(
    scenario: Scenario,
    manager: _Manager,
    run: Run,
    deadline: Deadline,
    progress: Callable[[IterationRecord], None] | None,
) -> None:
    """The DCA loop: iterate until a stopping rule, filling ``run`` as it goes."""
    opts = scenario.planner
    t_start = time.perf_counter()
    p = initial_point(scenario, deadline)
    run.info = replace(run.info, initial_point_s=time.perf_counter() - t_start)
    if deadline.expired():
        timed_out(run, "warm start")
        return
    loop = _Loop(tau=opts.tau0, point=(p, *straight_line_state(p, scenario.horizon.dt_s)))
    for m in range(opts.max_iterations):
        sol, n_cuts = _solve_at(scenario, manager, run, loop, deadline, m)
        if _unusable(scenario, run, sol, m):
            break
        record = _advance(scenario, manager, run, loop, sol, n_cuts, m)
        if progress is not None:
            progress(record)
        if _converged(scenario, manager, record, loop.point):
            run.status = PlanStatus.CONVERGED
            break
        if deadline.expired():
            timed_out(run, f"after iteration {m + 1}")
            break
        loop.tau = next_tau(scenario, loop.tau, record.max_slack)


def _solve_at(
    scenario: Scenario, manager: _Manager, run: Run, loop: _Loop, deadline: Deadline, m: int
) -> tuple[SubproblemSolution, int]:
    """Iteration ``m``'s subproblem, at the extrapolated point when the tail extrapolates."""
    hat = loop.point
    if loop.extrapolate and loop.previous is not None:
        hat = _extrapolated(hat, loop.previous)
    sol, n_cuts = _solve_subproblem(
        scenario, manager, run, hat, loop.tau, loop.multipliers, deadline, m
    )
    if hat is not loop.point and _split_rollback(manager, sol):
        # The split mode's planes sit at the linearisation point's midpoints; at an
        # extrapolated point they may cut off the current iterate (slack at τ_max): solve
        # again at the iterate itself, where every plane is met.
        run.extrapolation_rollbacks += 1
        sol, n_cuts = _solve_subproblem(
            scenario, manager, run, loop.point, loop.tau, loop.multipliers, deadline, m
        )
    return sol, n_cuts


def _unusable(scenario: Scenario, run: Run, sol: SubproblemSolution, m: int) -> bool:
    """End ``run`` when iteration ``m``'s solution cannot be used (time limit, failure)."""
    if sol.status is SubproblemStatus.TIME_LIMIT:
        timed_out(run, f"subproblem {m + 1}")
        return True
    if not sol.usable:
        first = m == 0 and sol.status is SubproblemStatus.INFEASIBLE
        run.status = PlanStatus.INFEASIBLE if first else PlanStatus.SOLVER_ERROR
        reason = (
            "the dynamics, speed/force limits and geofence admit no trajectory"
            if first
            else f"subproblem {m + 1}: solver status {sol.solver_status}"
        )
        run.info = replace(run.info, reason=reason, solver=None if first else solver_name(scenario))
        log.warning("DCA stopped: %s", reason)
        return True
    if sol.status is SubproblemStatus.INACCURATE:
        log.warning("iteration %d: the solver reports an inaccurate solution", m + 1)
    return False


def _advance(
    scenario: Scenario,
    manager: _Manager,
    run: Run,
    loop: _Loop,
    sol: SubproblemSolution,
    n_cuts: int,
    m: int,
) -> IterationRecord:
    """Make ``sol`` the current iterate: record it and decide whether the tail extrapolates."""
    opts = scenario.planner
    loop.previous = loop.point if m > 0 else None
    loop.multipliers = sol.multipliers
    p, v, f, slack = sol.arrays()
    loop.point = run.solution = (p, v, f)
    run.max_slack = max_slack = float(slack.max(initial=0.0))
    f0 = objective_terms(scenario, p, f).total
    penalty = loop.tau * float(slack.sum())
    delta = None if loop.merit is None else f0 + penalty - loop.merit
    loop.merit = f0 + penalty
    split_stats = manager.last_stats if isinstance(manager, SplitPairs) else None
    record = IterationRecord(
        iteration=m + 1,
        tau=loop.tau,
        objective=f0,
        penalty=penalty,
        max_slack=max_slack,
        delta=delta,
        cuts=n_cuts,
        solve_time_s=sol.solve_time_s,
        groups=split_stats.groups if split_stats else None,
        slowest_group_s=split_stats.slowest_solve_s if split_stats else None,
    )
    run.history.append(record)
    log.debug("iteration %d: tau=%.4g f0=%.6g max_slack=%.3g", m + 1, loop.tau, f0, max_slack)
    # Adaptive tail: extrapolate while the safe iterates keep improving; restart otherwise.
    loop.extrapolate = (
        opts.schedule is Schedule.ADAPTIVE
        and loop.tau >= opts.tau_max
        and max_slack <= SLACK_TOL_M
        and delta is not None
        and delta <= 0.0
    )
    return record


def _converged(
    scenario: Scenario,
    manager: _Manager,
    record: IterationRecord,
    point: tuple[np.ndarray, np.ndarray, np.ndarray],
) -> bool:
    """The stopping rule: τ at its cap, |δ| within tolerance, and (with intersample cuts) safe
    between plan points too; the split mode may first widen its groups instead."""
    opts = scenario.planner
    delta = record.delta
    tolerance = max(opts.epsilon, epsilon_rel_of(scenario) * abs(record.objective))
    if record.tau < opts.tau_max or delta is None or abs(delta) > tolerance:
        return False
    # With intersample cuts the iterate must also be safe between plan points; the cuts move
    # to the new closest approaches, so keep iterating until it is.
    if opts.intersample is Intersample.ON and _continuous_gap(scenario, *point) > SLACK_TOL_M:
        return False
    if scenario.obstacles and _obstacle_gap(scenario, *point) > SLACK_TOL_M:
        return False
    return not (isinstance(manager, SplitPairs) and manager.widen())


def _split_rollback(manager: _Manager, sol: SubproblemSolution) -> bool:
    """True when a split subproblem at an extrapolated point left slack (see :func:`_iterate`)."""
    if not isinstance(manager, SplitPairs) or not sol.usable:
        return False
    return float(sol.arrays()[3].max(initial=0.0)) > SLACK_TOL_M


def _solve_subproblem(
    scenario: Scenario,
    manager: _Manager,
    run: Run,
    hat: tuple[np.ndarray, np.ndarray, np.ndarray],
    tau: float,
    multipliers: np.ndarray | None,
    deadline: Deadline,
    m: int,
) -> tuple[SubproblemSolution, int]:
    """Solve iteration ``m``'s subproblem (with τ' in the adaptive tail, see
    :func:`solver_tau`); a :class:`SolverError` names the iteration."""
    tau_solve = solver_tau(scenario, tau, multipliers)
    try:
        if isinstance(manager, SplitPairs):
            # The split mode re-solves only the groups left with slack (see SplitPairs.solve);
            # a group that failed outright at τ' gets the whole subproblem solved at τ.
            sol, n_cuts = manager.solve(hat, tau_solve, deadline, tau_full=tau)
            again = manager.last_penalty_groups > 0
            if tau_solve < tau and not sol.usable and sol.status is not SubproblemStatus.TIME_LIMIT:
                sol, n_cuts = manager.solve(hat, tau, deadline)
                again = True
            run.penalty_resolves += int(again)
            return sol, n_cuts
        sol, n_cuts = manager.solve(hat, tau_solve, deadline)
        retry = sol.status is not SubproblemStatus.TIME_LIMIT and not (
            sol.usable and sol.arrays()[3].max(initial=0.0) <= SLACK_TOL_M
        )
        if tau_solve < tau and retry:
            run.penalty_resolves += 1  # τ' was below a multiplier: solve P_τ itself
            sol, n_cuts = manager.solve(hat, tau, deadline)
    except SolverError as err:
        raise err.at_iteration(m + 1) from err
    return sol, n_cuts
