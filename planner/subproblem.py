"""The interface between the DCA loop and a convex-subproblem backend.

A backend builds the SOCP ``min f0 + τ Σ s  s.t. Ω, cuts, s ≥ 0`` once for a scenario and a
:class:`~planner.cuts.CutSet`, then solves it for new cut coefficients and τ each iteration.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Protocol

import numpy as np

from planner.cuts import CutSet, Linearisation
from planner.errors import OptionError
from planner.scenario import Backend, CutPolicy, Scenario


class SubproblemStatus(str, Enum):
    """Outcome of one convex solve."""

    #: Solved to the solver's tolerances.
    SOLVED = "solved"
    #: Solved, but the solver reports reduced accuracy; the iterate is still used.
    INACCURATE = "inaccurate"
    #: The convex constraints admit no point.
    INFEASIBLE = "infeasible"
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


class Subproblem(Protocol):
    """A convex subproblem family, built once, solved once per DCA iteration."""

    def solve(self, lins: Sequence[Linearisation], tau: float) -> SubproblemSolution:
        """Solve with the given linearisations (only the last one for ``latest``) and τ."""
        ...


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
