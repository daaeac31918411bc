"""The joint mode's row managers: which collision and obstacle rows each DCA subproblem holds.

:class:`AllPairs` cuts every pair-step (the paper; required for ``cuts: accumulate``);
:class:`ScreenedPairs` chooses them per iteration with a :class:`~planner.lazy.PairScreen`
(lazy or all pairs) and solves again with any row of the full problem found violated. Both
add the obstacle rows of :mod:`planner.obstacle_cuts`. The split mode's manager is
:class:`planner.split.SplitPairs`.
"""

from __future__ import annotations

import numpy as np

from planner.cuts import CutSet, Linearisation
from planner.errors import SolverError, SubproblemTooLargeError
from planner.lazy import CUT_MARGIN_FRACTION, KEEP_MARGIN_FRACTION, PairScreen, Screened, merge
from planner.limits import MAX_CUT_ROWS, Deadline
from planner.obstacle_cuts import (
    ObstacleRows,
    ObstacleScreen,
    empty_rows,
    join_linearisations,
    join_rows,
    with_obstacle_rows,
)
from planner.scenario import CutPolicy, Scenario
from planner.subproblem import (
    Subproblem,
    SubproblemSolution,
    SubproblemStatus,
    make_subproblem,
    solver_name,
)

#: What a manager returns when the deadline passed before (or between) its solves.
TIMED_OUT = SubproblemSolution(SubproblemStatus.TIME_LIMIT, "deadline", 0.0)


class AllPairs:
    """Every pair-step in every subproblem (the paper; required for ``accumulate``), and every
    vehicle-step of every obstacle."""

    def __init__(self, scenario: Scenario, intersample: bool) -> None:
        rows = CutSet.full_rows(scenario, intersample)
        self.obstacles = ObstacleScreen(scenario, all_rows=True)
        extra = (
            len(self.obstacles.obstacles) * 3 * scenario.n_vehicles * (scenario.horizon.steps - 1)
        )
        _check_rows(scenario, len(rows) + extra)  # one block; accumulate stacks one per iteration
        self.cuts = CutSet(scenario, intersample=intersample, rows=rows)
        self.sub: Subproblem | None = None
        self.accumulate = scenario.planner.cuts is CutPolicy.ACCUMULATE
        self.pair_lins: list[Linearisation] = []
        """The pair cuts' linearisations kept (every visited one with ``accumulate``)."""
        self.lins: list[Linearisation] = []
        """The blocks of the next solve: pair cuts, then the latest obstacle rows."""
        self.resolves = 0

    def solve(
        self, hat: tuple[np.ndarray, np.ndarray, np.ndarray], tau: float, deadline: Deadline
    ) -> tuple[SubproblemSolution, int]:
        """Solve P^m_τ linearised at ``hat`` within the deadline; returns ``(solution, cut
        rows in the problem)``."""
        if deadline.expired():
            return TIMED_OUT, 0
        # Every vehicle-step of every obstacle, always in the same order (one fixed row set).
        obstacle_rows = self.obstacles.select(hat[0], hat[1]) if self.obstacles else empty_rows()
        cuts = with_obstacle_rows(self.cuts, obstacle_rows)
        if self.sub is None:
            self.sub = make_subproblem(cuts.scenario, cuts)
        if len(self.cuts):
            self.pair_lins.append(self.cuts.linearise(*hat))
            if not self.accumulate:
                self.pair_lins = self.pair_lins[-1:]
        # Obstacle planes are never accumulated: planes met at different iterates may face
        # different sides of an obstacle, and together they would forbid every way around.
        # Every block repeats the latest ones.
        self.lins = [join_linearisations(lin, obstacle_rows.lin) for lin in self.pair_lins]
        if not self.lins and len(obstacle_rows):
            self.lins = [obstacle_rows.lin]
        sol = self.sub.solve(self.lins, tau, deadline.solver_limit_s())
        return sol, len(cuts) * max(1, len(self.lins))


class ScreenedPairs:
    """Cut rows chosen per iteration by a :class:`~planner.lazy.PairScreen`.

    Lazy: only pair-steps within ``d + margin`` of each other, plus any found violated after a
    solve, so the solution meets every cut of the all-pairs problem (see :mod:`planner.lazy`).
    """

    #: Constraint-generation rounds per iteration before giving up on exactness (never seen).
    MAX_ROUNDS = 20

    def __init__(self, scenario: Scenario, intersample: bool, lazy: bool) -> None:
        self.scenario = scenario
        self.intersample = intersample
        self.screen = PairScreen(
            scenario,
            intersample,
            margin_m=scenario.separation_m,
            all_pairs=not lazy,
            cut_margin_m=CUT_MARGIN_FRACTION * scenario.separation_m,
            keep_margin_m=_keep_fraction(intersample) * scenario.separation_m,
        )
        self.obstacles = ObstacleScreen(scenario, all_rows=not lazy)
        self.resolves = 0
        self.max_active = 0
        self.max_pair_steps = 0
        self._cached: tuple[bytes, CutSet, Subproblem] | None = None

    def _subproblem(
        self, chosen: Screened, obstacle_rows: ObstacleRows
    ) -> tuple[CutSet, Subproblem]:
        """The pair cuts and the subproblem for these rows; the subproblem is reused (only
        data updated) when the rows repeat."""
        key = np.stack([chosen.rows.i, chosen.rows.j, chosen.rows.k]).tobytes()
        key += np.stack([obstacle_rows.vehicle, obstacle_rows.k]).tobytes()
        if self._cached is None or self._cached[0] != key:
            cuts = CutSet(self.scenario, self.intersample, chosen.rows)
            sub = make_subproblem(self.scenario, with_obstacle_rows(cuts, obstacle_rows))
            self._cached = (key, cuts, sub)
        return self._cached[1], self._cached[2]

    def solve(
        self, hat: tuple[np.ndarray, np.ndarray, np.ndarray], tau: float, deadline: Deadline
    ) -> tuple[SubproblemSolution, int]:
        """Solve P^m_τ linearised at ``hat``; returns ``(solution, active cut rows)``.

        Past ``deadline`` no solve or lazy-pair check starts: the result is then status
        ``TIME_LIMIT`` (an unchecked lazy solution is not an iterate of the full problem).
        """
        chosen = _canonical(self.screen.select(*hat))
        obstacle_rows = self.obstacles.select(hat[0], hat[1]) if self.obstacles else empty_rows()
        for _ in range(self.MAX_ROUNDS):
            n_rows = len(chosen.rows) + len(obstacle_rows)
            if deadline.expired():
                return TIMED_OUT, n_rows
            _check_rows(self.scenario, n_rows)
            cuts, sub = self._subproblem(chosen, obstacle_rows)
            lin = cuts.linearise(*hat, sigma=chosen.sigma_s)
            sol = sub.solve(
                [join_linearisations(lin, obstacle_rows.lin)], tau, deadline.solver_limit_s()
            )
            if not sol.usable:
                break
            if deadline.expired():
                return TIMED_OUT, n_rows
            new = sol.arrays()[:3]
            extra = self.screen.violated(chosen.rows, hat, new)
            more = (
                self.obstacles.violated(obstacle_rows, hat[:2], new[:2])
                if self.obstacles
                else empty_rows()
            )
            if not len(extra.rows) and not len(more):
                break
            self.resolves += 1
            chosen = _canonical(merge(chosen, extra))
            obstacle_rows = join_rows(obstacle_rows, more)
        else:
            raise SolverError(
                solver_name(self.scenario), "lazy pairs: violated rows kept appearing"
            )
        self.max_active = max(self.max_active, len(chosen.rows) + len(obstacle_rows))
        self.max_pair_steps = max(self.max_pair_steps, self.screen.hold(chosen.rows))
        return sol, len(chosen.rows) + len(obstacle_rows)


def _check_rows(scenario: Scenario, rows: int) -> None:
    """Refuse a subproblem above :data:`planner.limits.MAX_CUT_ROWS` before building it."""
    if rows > MAX_CUT_ROWS:
        raise SubproblemTooLargeError(solver_name(scenario), rows, MAX_CUT_ROWS)


def _keep_fraction(intersample: bool) -> float:
    """Keep margin of the lazy rows as a fraction of d: hysteresis at plan points only.

    With intersample cuts the banked cut times change the row set almost every iteration
    anyway (25-UAV continuous-safe swap: a setup for each of 48 solves without it, of 50 with
    it), so held rows only add rows: up to 4,973 instead of 4,053, and 1.6× the time per IPM
    iteration.
    """
    return CUT_MARGIN_FRACTION if intersample else max(KEEP_MARGIN_FRACTION, CUT_MARGIN_FRACTION)


def _canonical(chosen: Screened) -> Screened:
    """Rows in a fixed order (pair, step, time), so a repeated row set reuses its subproblem."""
    r = chosen.rows
    order = np.lexsort((chosen.sigma_s, r.k, r.j, r.i))
    return Screened(r.subset(order), chosen.sigma_s[order])
