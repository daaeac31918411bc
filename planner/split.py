"""Split coupling: the DCA subproblem as small SOCPs of vehicle groups, joined by planes.

A linearised cut of the joint mode (:mod:`planner.cuts`) ties two vehicles' states:
``n̂_r · (q_i(x) − q_j(x)) ≥ D_r − s_r`` with ``q`` a vehicle's position at the row's cut time
and ``D_r`` its target (``d + margin``, plus the intersample margin between plan points).
With a plane offset ``c_r`` it is implied by two half-spaces, one per vehicle::

    n̂_r · q_i(x) ≥ c_r + D_r/2 − s_ir,        n̂_r · q_j(x) ≤ c_r − D_r/2 + s_jr,

whose sum is the cut with slack ``s_ir + s_jr``. ``c_r`` is the plane through the midpoint of
the two positions in the linearisation point x̂ (``c_r = n̂_r·(q_i(x̂) + q_j(x̂))/2``): a
buffered-Voronoi plane, met by x̂ on both sides wherever x̂ meets the cut.

Each DCA iteration partitions the swarm into groups of at most :data:`GROUP_MAX_VEHICLES`
vehicles, merging first the pairs that pressed hardest on each other in the last solve (the
largest cut multipliers; the most close pair-steps before any solve). A cut between two
members stays a joint cut; a cut between groups becomes its two half-spaces. With the planes
fixed the subproblem then separates into one small SOCP per group (its members' objective
terms and τ times their slacks, over their dynamics, limits and geofence), solved in parallel
(:mod:`planner.vehicle_solve`). The DCA loop (:mod:`planner.dca`) then moves every normal and
every plane to the new iterate.

**Guarantee.** A half-space pair met with zero slack implies the linearised cut, which implies
the true distance (``‖Δ‖ ≥ n̂·Δ``), as does a joint cut. The rows are chosen and checked as in
the joint mode (:class:`planner.lazy.PairScreen`: close pair-steps with banked closest-approach
times; every other pair-step of the full problem is checked after the solve, against both
halves, and added — the groups of its two vehicles solved again — if violated), and the plan is
accepted only with zero slack and the exact continuous minimum ≥ d + margin: the joint mode's
stopping rule and acceptance.

**Trade-off.** With a plane fixed, the two vehicles cannot trade the room between them within
one solve, so where a cut between groups binds on both sides with unequal multipliers the split
iterate stops short of the joint one (``∂f0/∂c_r = λ_i − λ_j`` ≠ 0). Grouping the
hardest-pressing pairs anew every iteration lets most of these trades happen inside a group.
Each solve is small and the solves are independent, so the cost per iteration grows about
linearly in N instead of with the dense fronts of the coupled KKT factor.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from planner.cuts import CutSet, Linearisation
from planner.dca_run import SLACK_TOL_M
from planner.errors import SolverError
from planner.lazy import PairScreen, Screened, merge
from planner.limits import Deadline
from planner.obstacle_cuts import ObstacleRows, ObstacleScreen, empty_rows, join_rows
from planner.scenario import Backend, Coupling, CutPolicy, Scenario
from planner.subproblem import SubproblemSolution, SubproblemStatus
from planner.trajectory import PairSteps
from planner.vehicle_solve import GroupPool, GroupSolution, GroupTask, available_cpus

#: Cut margin of the split mode's rows as a fraction of d (pair-steps closer than d + this at
#: x̂ start in the subproblems; the rest are checked after the solve).
SPLIT_CUT_MARGIN_FRACTION = 0.5
#: Extra separation [m] the split mode asks of cuts between plan points (the joint mode's is
#: :data:`planner.cuts.INTERSAMPLE_MARGIN_M`). The split iterates keep drifting by small
#: amounts long after the objective has settled, so the closest approaches keep moving
#: between banked cut times; measured shortfalls of the continuous minimum on the 50-UAV
#: circle swap were up to 1.2e-4 m with the joint mode's 0.1 mm. 2 mm absorbs them.
SPLIT_INTERSAMPLE_MARGIN_M = 2e-3
#: Most vehicles in one group subproblem at first (1 would put every vehicle alone).
#: Measured before the imbalance weight and the extrapolated tail (default model, 2 workers;
#: objective vs. the joint mode): groups of 1 / 4 / 8
#: vehicles: circle swap 15 UAVs +3.1 / +1.5 / +1.0 %, random box 25 UAVs +2.0 / +0.6 /
#: +0.6 %; 8 / 16: random box 50 +0.7 / +0.3 % (12 / 9 s), random box 100 +0.9 / +0.4 %
#: (30 / 46 s), circle swap 50 +4.0 / +1.8 % (40 / 99 s).
GROUP_MAX_VEHICLES = 8
#: Grouping weight of a pair: its summed cut multipliers plus this × their imbalance
#: ``|λ_i − λ_j|`` (nonzero only across groups, where a joint solve would trade room). With
#: 10 instead of 0: circle swap 25 UAVs +1.4 % in 18 s instead of +2.7 % in 22 s, random box
#: 50 +0.1 % instead of +0.3 %, circle swap 15 +0.6 % either way.
IMBALANCE_WEIGHT = 10.0
#: When the split iterates meet the stopping rule with groups smaller than this, the group
#: size doubles and the DCA goes on: larger groups trade more room inside one solve. 8 → 16
#: on the circle swap of 25 UAVs: +2.7 % in 22 s (8 alone: +4.7 % in 4 s; 4 → 32: +1.4 %
#: in 29 s, where the joint mode takes 29 s).
GROUP_MAX_FINAL = 16
#: Relative stopping tolerance ε_rel of ``split`` (with the adaptive schedule) when
#: ``planner.epsilon_rel`` is not given. See the README's Performance section for the
#: measured objective loss against stopping at the paper's absolute ε.
SPLIT_EPSILON_REL = 1e-4
#: ``coupling: auto`` plans with ``split`` from this many vehicles on, ``joint`` below. The
#: joint mode takes 4 / 29 s at 25 UAVs (random box / circle swap) and 30 / 156 s at 50, the
#: split mode 3 / 22 s and about 12 / 60 s (benchmarks/results/scaling.md); below the
#: crossover the joint mode's plans are also up to a few per cent cheaper.
SPLIT_FROM_VEHICLES = 32
#: With no ``planner.workers``, worker processes are used from this many vehicles on (below,
#: the solves are too few to share).
POOL_FROM_VEHICLES = 40
#: Statuses in order of precedence when combining the groups' outcomes (worst first).
_PRECEDENCE = (
    SubproblemStatus.FAILED,
    SubproblemStatus.TIME_LIMIT,
    SubproblemStatus.INFEASIBLE,
    SubproblemStatus.INACCURATE,
    SubproblemStatus.SOLVED,
)


def coupling_of(scenario: Scenario) -> Coupling:
    """The coupling a plan of ``scenario`` uses: ``planner.coupling``, with ``auto`` resolved
    by swarm size (``joint`` wherever ``split`` does not apply: accumulated cuts, cvxpy)."""
    opts = scenario.planner
    if opts.coupling is not Coupling.AUTO:
        return opts.coupling
    joint_only = opts.cuts is CutPolicy.ACCUMULATE or opts.backend is Backend.CVXPY
    if joint_only or scenario.n_vehicles < SPLIT_FROM_VEHICLES:
        return Coupling.JOINT
    return Coupling.SPLIT


def workers_of(scenario: Scenario) -> int:
    """Worker processes of a split plan: ``planner.workers``, else the CPUs available (one
    process, this one, below :data:`POOL_FROM_VEHICLES` vehicles)."""
    if scenario.planner.workers is not None:
        return scenario.planner.workers
    if scenario.n_vehicles < POOL_FROM_VEHICLES:
        return 1
    return min(available_cpus(), scenario.n_vehicles)


@dataclass(frozen=True)
class SplitStats:
    """What the split mode did in one DCA subproblem (for the progress line and the plan)."""

    planes: int
    """Cut rows in the subproblem (joint cuts inside groups, plane pairs between them)."""
    groups: int
    """Groups the swarm was split into."""
    group_solves: int
    """Group subproblems solved (the groups, plus those solved again for added rows)."""
    slowest_solve_s: float
    """Longest single group build-and-solve [s]."""


@dataclass(frozen=True)
class Grouping:
    """A partition of the swarm for one subproblem."""

    group: np.ndarray
    """(N,) group of each vehicle (groups numbered by their smallest member)."""
    local: np.ndarray
    """(N,) index of each vehicle among its group's members (ascending order)."""
    members: list[np.ndarray]
    """Members of each group, ascending."""


def partition(
    n: int, pairs_i: np.ndarray, pairs_j: np.ndarray, weight: np.ndarray, cap: int
) -> Grouping:
    """Greedy groups of at most ``cap`` vehicles: merge the heaviest pairs first.

    Pairs are visited by weight (descending; ties by ``(i, j)``) and their two groups merged
    when the union has at most ``cap`` members (union-find). Deterministic.
    """
    parent = list(range(n))
    size = [1] * n

    def root(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    order = np.lexsort((pairs_j, pairs_i, -weight))
    for a, b in zip(pairs_i[order].tolist(), pairs_j[order].tolist(), strict=True):
        ra, rb = root(a), root(b)
        if ra != rb and size[ra] + size[rb] <= cap:
            ra, rb = min(ra, rb), max(ra, rb)
            parent[rb] = ra
            size[ra] += size[rb]
    roots = np.array([root(a) for a in range(n)])
    _, group = np.unique(roots, return_inverse=True)
    members = [np.flatnonzero(group == g) for g in range(int(group.max()) + 1)]
    local = np.empty(n, dtype=np.int64)
    for m in members:
        local[m] = np.arange(len(m))
    return Grouping(group, local, members)


@dataclass(frozen=True)
class _Rows:
    """The rows of every group subproblem for one row set, flattened and sorted by group.

    Slots: row r's joint cut or i-half is slot r, its j-half slot M + r, obstacle row q slot
    2M + q (so the subproblem's slack and multiplier vectors have 2M + Q entries; a joint cut's
    second slot stays 0).
    """

    grouping: Grouping
    internal: np.ndarray
    """(M,) True where row r joins two members of one group (a joint cut)."""
    group: np.ndarray
    """(E,) group of each entry, ascending."""
    first: np.ndarray
    second: np.ndarray
    k: np.ndarray
    lin: Linearisation
    slot: np.ndarray
    """(E,) slot of each entry."""
    bounds: np.ndarray
    """(groups + 1,) entry range of each group."""


def _rows(
    cuts: CutSet,
    lin: Linearisation,
    offsets_m: np.ndarray,
    grouping: Grouping,
    obstacle_rows: ObstacleRows,
) -> _Rows:
    """The entries of every group: joint cuts inside groups, half-spaces across them, and each
    member's obstacle rows (slots 2M + q)."""
    m, q = len(cuts), len(obstacle_rows)
    g, loc = grouping.group, grouping.local
    internal = g[cuts.i] == g[cuts.j]
    cross = np.flatnonzero(~internal)
    inner = np.flatnonzero(internal)
    half = 0.5 * lin.target_m[cross]
    take = np.concatenate([inner, cross, cross])
    sign = np.concatenate([np.ones(len(inner) + len(cross)), -np.ones(len(cross))])[:, None]
    target = np.concatenate([lin.target_m[inner], offsets_m[cross] + half, half - offsets_m[cross]])
    owner = np.concatenate([cuts.i[inner], cuts.i[cross], cuts.j[cross], obstacle_rows.vehicle])
    second = np.concatenate([loc[cuts.j[inner]], -np.ones(2 * len(cross) + q, dtype=np.int64)])
    slot = np.concatenate([inner, cross, m + cross, 2 * m + np.arange(q)])
    group = g[owner]
    order = np.argsort(group, kind="stable")
    ob = obstacle_rows.lin
    both = Linearisation(
        a_p=np.concatenate([sign * lin.a_p[take], ob.a_p])[order],
        a_v=np.concatenate([sign * lin.a_v[take], ob.a_v])[order],
        a_f=np.concatenate([sign * lin.a_f[take], ob.a_f])[order],
        sigma_s=np.concatenate([lin.sigma_s[take], ob.sigma_s])[order],
        target_m=np.concatenate([target, ob.target_m])[order],
    )
    bounds = np.searchsorted(group[order], np.arange(len(grouping.members) + 1))
    return _Rows(
        grouping,
        internal,
        group[order],
        loc[owner][order],
        second[order],
        np.concatenate([cuts.k[take], obstacle_rows.k])[order],
        both,
        slot[order],
        bounds,
    )


class SplitPairs:
    """Row manager of ``coupling: split``: lazy rows as the joint mode, group solves.

    Args:
        scenario: the problem.
        intersample: cuts between plan points, or at plan points only.
        lazy: start with the close pair-steps only (else every pair-step).
        workers: processes solving group subproblems (1: this process).
        group_max: most vehicles per group.
    """

    #: Constraint-generation rounds per iteration before giving up (never seen).
    MAX_ROUNDS = 20

    def __init__(
        self,
        scenario: Scenario,
        intersample: bool,
        lazy: bool,
        workers: int,
        group_max: int = GROUP_MAX_VEHICLES,
    ) -> None:
        d = scenario.separation_m
        self.scenario = scenario
        self.intersample = intersample
        self.group_max = group_max
        self.screen = PairScreen(
            scenario,
            intersample,
            margin_m=d,
            all_pairs=not lazy,
            cut_margin_m=SPLIT_CUT_MARGIN_FRACTION * d,
            split=True,
            intersample_margin_m=SPLIT_INTERSAMPLE_MARGIN_M,
        )
        self.obstacles = ObstacleScreen(scenario, all_rows=not lazy)
        self.pool = GroupPool(scenario, intersample, workers)
        self.resolves = 0
        self.max_active = 0
        self.max_pair_steps = 0
        self.last_stats: SplitStats | None = None
        self.last_penalty_groups = 0
        """Groups of the last :meth:`solve` solved again with the full penalty weight."""
        self._pressure: tuple[np.ndarray, np.ndarray] | None = None
        """Sorted vehicle-pair keys ``i·N + j`` and their summed multipliers, last solve."""

    def close(self) -> None:
        """Stop the worker processes."""
        self.pool.close()

    def widen(self) -> bool:
        """Double the group size up to :data:`GROUP_MAX_FINAL`; False when already there."""
        if self.group_max >= min(GROUP_MAX_FINAL, self.scenario.n_vehicles):
            return False
        self.group_max = min(2 * self.group_max, GROUP_MAX_FINAL)
        return True

    def solve(
        self,
        hat: tuple[np.ndarray, np.ndarray, np.ndarray],
        tau: float,
        deadline: Deadline,
        tau_full: float | None = None,
    ) -> tuple[SubproblemSolution, int]:
        """Solve the split subproblem linearised at ``hat``; returns ``(solution, rows)``.

        Every group is solved with penalty weight ``tau``. With ``tau_full`` > ``tau`` (the
        adaptive tail's τ' < τ, :func:`planner.dca.solver_tau`), a group whose solution keeps
        slack is solved again with ``tau_full``: the groups' subproblems are independent, so a
        group with zero slack at τ' already solves its part of ``P_τ``, and only the others
        need the full weight. Past ``deadline`` no round starts (status ``TIME_LIMIT``).
        """
        n = self.scenario.n_vehicles
        chosen = self.screen.select(*hat)
        obstacle_rows = self.obstacles.select(hat[0], hat[1]) if self.obstacles else empty_rows()
        grouping = self._grouping(chosen.rows)
        p, v, f = (np.array(a, dtype=float) for a in hat)
        todo = np.arange(len(grouping.members))
        group_tau = np.full(len(grouping.members), float(tau))
        full = float(tau if tau_full is None else max(tau_full, tau))
        solved: dict[int, GroupSolution] = {}
        wall = slowest = 0.0
        solves = 0
        self.last_penalty_groups = 0
        for _round in range(self.MAX_ROUNDS):
            if deadline.expired():
                return _timed_out(wall), len(chosen.rows)
            rows = self._build(chosen, hat, grouping, obstacle_rows)
            t0 = time.perf_counter()
            results = self.pool.solve(self._tasks(rows, todo, group_tau, deadline))
            wall += time.perf_counter() - t0
            solves += len(results)
            slowest = max([slowest, *(r.wall_s for r in results)])
            solved.update(zip(todo.tolist(), results, strict=True))
            status = _combined(list(solved.values()))
            if status not in (SubproblemStatus.SOLVED, SubproblemStatus.INACCURATE):
                return self._failed(status, solved, wall), len(chosen.rows)
            for r in results:
                p[r.vehicles], v[r.vehicles], f[r.vehicles] = r.solution.arrays()[:3]
            if deadline.expired():
                return _timed_out(wall), len(chosen.rows)
            retry = _slack_groups(todo, results, group_tau, full)
            group_tau[retry] = full
            self.last_penalty_groups += len(retry)
            extra = self.screen.violated(chosen.rows, hat, (p, v, f))
            more = (
                self.obstacles.violated(obstacle_rows, hat[:2], (p, v))
                if self.obstacles
                else empty_rows()
            )
            if not len(extra.rows) and not len(more) and not len(retry):
                break
            if len(extra.rows) or len(more):
                self.resolves += 1
            vehicles = np.concatenate([extra.rows.i, extra.rows.j, more.vehicle])
            todo = np.unique(np.concatenate([grouping.group[vehicles], retry]))
            chosen = merge(chosen, extra)
            obstacle_rows = join_rows(obstacle_rows, more)
        else:
            raise SolverError("CLARABEL", "split: violated rows kept appearing")
        slack, mult = _slot_values(rows, solved, 2 * len(chosen.rows) + len(obstacle_rows))
        self._remember(chosen.rows, rows.internal, mult, n)
        self.max_active = max(self.max_active, len(chosen.rows))
        self.max_pair_steps = max(self.max_pair_steps, self.screen.hold(chosen.rows))
        n_rows = len(chosen.rows) + len(obstacle_rows)
        self.last_stats = SplitStats(n_rows, len(grouping.members), solves, slowest)
        sol = SubproblemSolution(status, status.value, wall, p, v, f, slack, mult)
        return sol, n_rows

    def _build(
        self,
        chosen: Screened,
        hat: tuple[np.ndarray, np.ndarray, np.ndarray],
        grouping: Grouping,
        obstacle_rows: ObstacleRows,
    ) -> _Rows:
        """Linearise ``chosen`` at x̂ and lay out every group's rows (and obstacle rows)."""
        cuts = CutSet(self.scenario, self.intersample, chosen.rows, SPLIT_INTERSAMPLE_MARGIN_M)
        lin = cuts.linearise(*hat, sigma=chosen.sigma_s)
        offsets = cuts.midpoint_offsets(lin, *hat)
        return _rows(cuts, lin, offsets, grouping, obstacle_rows)

    def _grouping(self, rows: PairSteps) -> Grouping:
        """Groups for this subproblem: the pairs' last multipliers, else their row counts."""
        n = self.scenario.n_vehicles
        keys, counts = np.unique(rows.i * n + rows.j, return_counts=True)
        weight = 1e-9 * counts
        if self._pressure is not None and len(keys):
            known, pressure = self._pressure
            pos = np.minimum(np.searchsorted(known, keys), max(len(known) - 1, 0))
            if len(known):
                weight = weight + np.where(known[pos] == keys, pressure[pos], 0.0)
        return partition(n, keys // n, keys % n, weight, self.group_max)

    def _remember(self, rows: PairSteps, internal: np.ndarray, mult: np.ndarray, n: int) -> None:
        """Keep each vehicle pair's summed cut multipliers of this solve (for the grouping)."""
        m = len(rows)
        lam_i, lam_j = mult[:m], np.where(internal, mult[:m], mult[m : 2 * m])
        per_row = IMBALANCE_WEIGHT * np.abs(lam_i - lam_j) + lam_i + lam_j
        keys, inv = np.unique(rows.i * n + rows.j, return_inverse=True)
        self._pressure = (keys, np.bincount(inv, weights=per_row, minlength=len(keys)))

    def _tasks(
        self, rows: _Rows, groups: np.ndarray, tau: np.ndarray, deadline: Deadline
    ) -> list[GroupTask]:
        """One task per group in ``groups``, group ``g`` with penalty weight ``tau[g]``."""
        limit = deadline.solver_limit_s()
        tasks = []
        for g in groups.tolist():
            sl = slice(int(rows.bounds[g]), int(rows.bounds[g + 1]))
            members = rows.grouping.members[g]
            lin = rows.lin.take(sl)
            weight = float(tau[g])
            tasks.append(
                GroupTask(members, rows.first[sl], rows.second[sl], rows.k[sl], lin, weight, limit)
            )
        return tasks

    def _failed(
        self, status: SubproblemStatus, solved: dict[int, GroupSolution], wall: float
    ) -> SubproblemSolution:
        """The combined outcome when a group's solve was not usable (names its vehicles)."""
        bad = next(r for _, r in sorted(solved.items()) if r.status is status)
        names = ", ".join(self.scenario.ids[i] for i in bad.vehicles.tolist())
        return SubproblemSolution(status, f"vehicles {names}: {bad.solution.solver_status}", wall)


def _slack_groups(
    groups: np.ndarray, results: list[GroupSolution], tau: np.ndarray, tau_full: float
) -> np.ndarray:
    """Groups of this round solved below ``tau_full`` whose solution kept slack."""
    out = [
        g
        for g, r in zip(groups.tolist(), results, strict=True)
        if tau[g] < tau_full
        and r.solution.slack is not None
        and float(r.solution.slack.max(initial=0.0)) > SLACK_TOL_M
    ]
    return np.asarray(out, dtype=np.int64)


def _timed_out(wall_s: float) -> SubproblemSolution:
    return SubproblemSolution(SubproblemStatus.TIME_LIMIT, "deadline", wall_s)


def _combined(results: list[GroupSolution]) -> SubproblemStatus:
    """The worst status among the groups' outcomes."""
    present = {r.status for r in results}
    return next(s for s in _PRECEDENCE if s in present)


def _slot_values(
    rows: _Rows, solved: dict[int, GroupSolution], n_slots: int
) -> tuple[np.ndarray, np.ndarray]:
    """(2M,) slacks and multipliers by slot, from each group's solution."""
    slack = np.zeros(n_slots)
    mult = np.zeros(n_slots)
    for g, r in solved.items():
        sl = slice(int(rows.bounds[g]), int(rows.bounds[g + 1]))
        sol = r.solution
        if sol.slack is not None and sol.multipliers is not None:
            slack[rows.slot[sl]] = sol.slack
            mult[rows.slot[sl]] = sol.multipliers
    return slack, mult
