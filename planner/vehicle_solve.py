"""The small SOCPs of the split mode, and the worker processes that solve them.

With the separating planes fixed (:mod:`planner.split`) the subproblem of the whole swarm
falls apart into one small SOCP per *group* of vehicles: the group's dynamics, limits,
geofence and objective terms, the joint cuts between two members
(``n̂·(q_a − q_b) ≥ D − s``, as in :mod:`planner.cuts`) and one half-space row
``u·q_a ≥ t − s`` per plane towards a vehicle of another group, where ``q`` is a vehicle's
position at the row's cut time (``p_k + σ v_k + c σ² f_k/m``). Each is built with the same
conic layout as the joint subproblem (:class:`planner.backend_clarabel.ConicLayout`, on a
scenario holding the group's vehicles only) and solved by Clarabel.

:class:`GroupPool` solves a batch of them in this process (``workers = 1``) or in worker
processes. A solve depends only on its task, so the plan is the same whatever the number of
workers or the order in which they finish.
"""

from __future__ import annotations

import math
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

import numpy as np

from planner.backend_clarabel import LatestClarabelSubproblem
from planner.cuts import Linearisation, RowCuts
from planner.errors import SolverError
from planner.scenario import Scenario
from planner.subproblem import SubproblemSolution, SubproblemStatus, solver_failure


@dataclass(frozen=True)
class GroupTask:
    """One group's subproblem: its members, their rows and the penalty weight."""

    vehicles: np.ndarray
    """(G,) scenario indices of the members, ascending."""
    first: np.ndarray
    """(M,) member (index into ``vehicles``) whose state enters each row with ``+``."""
    second: np.ndarray
    """(M,) member entering with ``−`` (a joint cut), or −1 (a half-space row)."""
    k: np.ndarray
    """(M,) step of each row."""
    lin: Linearisation
    """(M,) rows ``a_p·Δp_k + a_v·Δv_k + a_f·Δf_k/m ≥ target_m − s`` (``target_m`` [m])."""
    tau: float
    """Penalty weight on the slack sum."""
    time_limit_s: float | None
    """Solver time limit [s] (None: none)."""


@dataclass(frozen=True)
class GroupSolution:
    """What one group's solve returned."""

    vehicles: np.ndarray
    """(G,) scenario indices of the members."""
    solution: SubproblemSolution
    """The group subproblem's outcome: (G, K, 3) arrays and (M,) slacks and multipliers of
    the task's rows when usable; on a failure the status and the one-line reason."""
    wall_s: float
    """Wall time of the build and solve [s]."""

    @property
    def status(self) -> SubproblemStatus:
        return self.solution.status


def group_scenario(scenario: Scenario, vehicles: np.ndarray) -> Scenario:
    """``scenario`` with only ``vehicles`` (their own limits kept, nothing re-validated)."""
    members = [scenario.vehicles[i] for i in vehicles.tolist()]
    return scenario.model_copy(update={"vehicles": members})


class _Solver:
    """Solves :class:`GroupTask` s of one scenario (one instance per process)."""

    def __init__(self, scenario: Scenario, intersample: bool) -> None:
        self.scenario = scenario
        # Obstacle rows hold the step's middle control point p + ΔT/2·v (planner.obstacle_cuts).
        self.velocity = intersample or bool(scenario.obstacles)

    def solve(self, task: GroupTask) -> GroupSolution:
        t0 = time.perf_counter()
        try:
            return self._solve(task, t0)
        except BaseException as err:  # noqa: BLE001 - a solver failure is a status
            failure = solver_failure(err)
            if failure is None:
                raise
            elapsed = time.perf_counter() - t0
            failed = SubproblemSolution(SubproblemStatus.FAILED, failure[1], elapsed)
            return GroupSolution(task.vehicles, failed, elapsed)

    def _solve(self, task: GroupTask, t0: float) -> GroupSolution:
        sub_sc = group_scenario(self.scenario, task.vehicles)
        cuts = RowCuts(sub_sc, self.velocity, task.first, task.second, task.k)
        sol = LatestClarabelSubproblem(sub_sc, cuts).solve([task.lin], task.tau, task.time_limit_s)
        return GroupSolution(task.vehicles, sol, time.perf_counter() - t0)


_WORKER: _Solver | None = None
"""The worker process's solver (set by :func:`_start_worker`)."""


def _start_worker(scenario: Scenario, intersample: bool) -> None:
    global _WORKER  # noqa: PLW0603 - per-process state of a process-pool worker
    _WORKER = _Solver(scenario, intersample)


def _solve_in_worker(tasks: list[GroupTask]) -> list[GroupSolution]:
    if _WORKER is None:
        raise RuntimeError("group worker used before its initializer ran")
    return [_WORKER.solve(task) for task in tasks]


def available_cpus() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


class GroupPool:
    """Solves batches of group subproblems, in this process or in ``workers`` processes.

    Args:
        scenario: the problem.
        intersample: rows between plan points (velocity and force terms) or at plan points.
        workers: processes to use; 1 solves in this process.
    """

    def __init__(self, scenario: Scenario, intersample: bool, workers: int) -> None:
        self.workers = max(1, int(workers))
        self._local = _Solver(scenario, intersample)
        self._executor: ProcessPoolExecutor | None = None
        if self.workers > 1:
            # fork: workers start in milliseconds with the modules loaded, and a caller's
            # script needs no ``if __name__ == "__main__"`` guard (spawn would re-run it).
            methods = multiprocessing.get_all_start_methods()
            ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
            self._executor = ProcessPoolExecutor(
                self.workers,
                mp_context=ctx,
                initializer=_start_worker,
                initargs=(scenario, intersample),
            )

    def solve(self, tasks: list[GroupTask]) -> list[GroupSolution]:
        """Solutions of ``tasks``, in task order."""
        if self._executor is None or len(tasks) < 2:
            return [self._local.solve(task) for task in tasks]
        # Contiguous chunks, a few per worker, so a slow chunk does not idle the others.
        n_chunks = min(len(tasks), 4 * self.workers)
        size = math.ceil(len(tasks) / n_chunks)
        chunks = [tasks[i : i + size] for i in range(0, len(tasks), size)]
        out: list[GroupSolution] = []
        try:
            for part in self._executor.map(_solve_in_worker, chunks):
                out.extend(part)
        except BrokenProcessPool as err:
            raise SolverError("CLARABEL", f"a worker process died: {err}") from err
        return out

    def close(self) -> None:
        """Stop the worker processes (idempotent)."""
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
            self._executor = None
