"""The interface between the DCA loop and a convex-subproblem backend.

A backend builds the SOCP ``min f0 + τ Σ s  s.t. Ω, cuts, s ≥ 0`` once for a scenario and a
:class:`~planner.cuts.CutSet`, then solves it for new cut coefficients and τ each iteration.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np

from planner.cuts import CutSet, Linearisation
from planner.errors import OptionError, SolverError
from planner.scenario import Backend, CutPolicy, Scenario


class SubproblemStatus(str, Enum):
    """Outcome of one convex solve."""

    #: Solved to the solver's tolerances.
    SOLVED = "solved"
    #: Solved, but the solver reports reduced accuracy; the iterate is still used.
    INACCURATE = "inaccurate"
    #: The convex constraints admit no point.
    INFEASIBLE = "infeasible"
    #: The solver stopped at its time limit (the plan's remaining time): no usable iterate.
    TIME_LIMIT = "time_limit"
    #: Anything else (numerical failure, iteration limit): no usable iterate.
    FAILED = "failed"


@dataclass(frozen=True)
class SubproblemSolution:
    """What a backend returns for one subproblem."""

    status: SubproblemStatus
    solver_status: str
    """The solver's own status string."""
    solve_time_s: float
    """Solver time [s]."""
    p: np.ndarray | None = None
    """(N, K, 3) positions [m], ENU; None unless solved."""
    v: np.ndarray | None = None
    """(N, K, 3) velocities [m/s]."""
    f: np.ndarray | None = None
    """(N, K, 3) forces [N]."""
    slack: np.ndarray | None = None
    """(M,) slacks s ≥ 0 [m], one per cut row."""
    multipliers: np.ndarray | None = None
    """Multipliers λ ≥ 0 of the cut rows (every block) [cost units per m]; None if unknown."""

    @property
    def usable(self) -> bool:
        """True when the solution can be the next iterate."""
        return self.status in (SubproblemStatus.SOLVED, SubproblemStatus.INACCURATE)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(p, v, f, slack)`` of a usable solution (the backends fill all four then).

        Raises:
            ValueError: if the solution has no arrays (it is not usable).
        """
        if self.p is None or self.v is None or self.f is None or self.slack is None:
            raise ValueError(f"a {self.status.value} subproblem solution has no arrays")
        return self.p, self.v, self.f, self.slack


class Subproblem(Protocol):
    """A convex subproblem family, built once, solved once per DCA iteration."""

    def solve(
        self, lins: Sequence[Linearisation], tau: float, time_limit_s: float | None = None
    ) -> SubproblemSolution:
        """Solve with the given linearisations (only the last one for ``latest``) and τ,
        stopping after ``time_limit_s`` seconds (status ``TIME_LIMIT``; None: no limit)."""
        ...


def solver_name(scenario: Scenario) -> str:
    """The solver as reported in plans: ``CLARABEL`` (direct) or ``cvxpy/CLARABEL``."""
    return "cvxpy/CLARABEL" if scenario.planner.backend is Backend.CVXPY else "CLARABEL"


def solver_failure(err: BaseException) -> tuple[str | None, str] | None:
    """``(solver or None, one-line reason)`` when ``err`` is a solver failure, else None.

    Solver failures are what the planners turn into status ``solver_error``: our
    :class:`~planner.errors.SolverError`, cvxpy's ``SolverError``, Clarabel's exceptions and
    Rust panics (``pyo3_runtime.PanicException``, a ``BaseException``), numpy's
    ``LinAlgError`` and ``MemoryError``. Anything else is a bug and propagates.
    """
    solver: str | None = None
    if isinstance(err, SolverError):
        solver, text = err.solver, str(err)
    elif isinstance(err, (np.linalg.LinAlgError, MemoryError)):
        text = f"{type(err).__name__}: {err}"
    elif type(err).__name__ == "PanicException" or _is_cvxpy_solver_error(err):
        text = f"{type(err).__name__}: {err}"
    else:
        return None
    return solver, " ".join(text.split()) or type(err).__name__


def _is_cvxpy_solver_error(err: BaseException) -> bool:
    cvxpy = sys.modules.get("cvxpy")  # only loaded when the cvxpy backend ran
    return cvxpy is not None and isinstance(err, cvxpy.error.SolverError)


def make_subproblem(scenario: Scenario, cuts: CutSet) -> Subproblem:
    """The subproblem for ``scenario.planner.backend`` and ``scenario.planner.cuts``."""
    opts = scenario.planner
    if opts.backend is Backend.CVXPY:
        from planner.backend_cvxpy import AccumulateCvxpySubproblem, LatestCvxpySubproblem

        cls = LatestCvxpySubproblem if opts.cuts is CutPolicy.LATEST else AccumulateCvxpySubproblem
        return cls(scenario, cuts)
    if opts.backend is Backend.CLARABEL:
        from planner.backend_clarabel import (
            AccumulateClarabelSubproblem,
            LatestClarabelSubproblem,
        )

        latest = opts.cuts is CutPolicy.LATEST
        return (LatestClarabelSubproblem if latest else AccumulateClarabelSubproblem)(
            scenario, cuts
        )
    raise OptionError("planner.backend", f"unknown backend {opts.backend!r}")
