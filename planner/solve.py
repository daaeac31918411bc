"""``plan(scenario, method=...)``: the one entry point that runs a planning method."""

from __future__ import annotations

from collections.abc import Callable

from planner.errors import OptionError
from planner.limits import MAX_TIME_LIMIT_S
from planner.plan import IterationRecord, Method, PlanResult
from planner.scenario import Scenario


def plan(
    scenario: Scenario,
    method: Method | str = Method.DCA,
    *,
    time_limit_s: float | None = None,
    progress: Callable[[IterationRecord], None] | None = None,
    micp_levels: int = 2,
) -> PlanResult:
    """Plan collision-free trajectories for ``scenario``.

    Args:
        scenario: a validated scenario (see :func:`planner.load_scenario`).
        method: ``dca`` (penalty DC algorithm, default) or ``micp`` (mixed-integer baseline).
        time_limit_s: wall-time limit [s], held in every phase (status ``time_limit``): DCA
            stops its warm start, gives each subproblem the remaining time and starts no
            lazy-pair check past it; MICP builds and solves within it (default 300 s for MICP,
            none for DCA).
        progress: DCA only, called with each iteration's record.
        micp_levels: MICP only, polyhedral approximation level L (2 = the paper's cube).

    Returns:
        The plan. A solver failure is a plan with status ``solver_error`` and
        ``solver_info["solver"]`` / ``["reason"]``, never an exception.

    Raises:
        OptionError: unknown method or invalid option value (a time limit above
            :data:`planner.limits.MAX_TIME_LIMIT_S`, an MICP above
            :data:`planner.limits.MAX_MICP_BINARIES` binaries included).
    """
    try:
        method = Method(method)
    except ValueError:
        choices = ", ".join(m.value for m in Method)
        raise OptionError("method", f"unknown method {method!r} (choose {choices})") from None
    if time_limit_s is not None and not 0 < time_limit_s <= MAX_TIME_LIMIT_S:
        bound = f"must be positive and at most {MAX_TIME_LIMIT_S:g} s"
        raise OptionError("time_limit_s", f"{bound}, got {time_limit_s}")
    if method is Method.DCA:
        from planner.dca import solve_dca

        return solve_dca(scenario, time_limit_s=time_limit_s, progress=progress)
    from planner.micp import solve_micp

    return solve_micp(
        scenario,
        time_limit_s=300.0 if time_limit_s is None else time_limit_s,
        levels=micp_levels,
    )
