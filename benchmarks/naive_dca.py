"""A paper-faithful, deliberately naive penalty DCA (benchmark baseline only).

Every iteration builds a *fresh* cvxpy problem: the convex set Ω and objective f0 (the same set
as :func:`planner.convex.build_convex_model`), plus one linearised collision constraint for
every pair ``i < j`` at every plan point ``k = 1..K`` (latest cuts only),

    n̂_ijk · (p_ik − p_jk) ≥ d − s_ijk,   s ≥ 0,   n̂_ijk = (x̂_ik − x̂_jk)/‖x̂_ik − x̂_jk‖,

minimises ``f0 + τ Σ s`` with Clarabel, and updates τ as in the paper (τ0, μ, τ_max, stop when
τ = τ_max and |δ| ≤ ε with δ the change of ``f0 + τ Σ s``). No problem reuse, no pair
screening, no DPP: this is what a direct transcription of the paper costs.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from planner.convex import build_convex_model
from planner.dca import SLACK_TOL_M, initial_guess
from planner.dynamics import objective_terms, pair_indices
from planner.scenario import Scenario
from planner.trajectory import SwarmTrajectory, continuous_min_separation

log = logging.getLogger(__name__)

_OK = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)


@dataclass
class NaiveResult:
    """Outcome of :func:`solve_naive` (plain values, JSON-able through :meth:`to_dict`)."""

    status: str
    iterations: int
    wall_time_s: float
    objective: float | None = None
    max_slack_m: float | None = None
    min_separation_m: float | None = None
    min_separation_continuous_m: float | None = None
    pair_steps: int = 0
    reason: str | None = None
    p: np.ndarray | None = field(default=None, repr=False)

    def to_dict(self) -> dict[str, object]:
        """The scalar fields (no trajectories)."""
        return {
            "status": self.status,
            "iterations": self.iterations,
            "wall_time_s": self.wall_time_s,
            "objective": self.objective,
            "max_slack_m": self.max_slack_m,
            "min_separation_m": self.min_separation_m,
            "min_separation_continuous_m": self.min_separation_continuous_m,
            "pair_steps": self.pair_steps,
            "reason": self.reason,
        }


def _normals(p_hat: np.ndarray, pi: np.ndarray, pj: np.ndarray) -> np.ndarray:
    """(P·K, 3) unit vectors (x̂_i − x̂_j)/‖·‖, pair-major; +z where the points coincide."""
    diff = (p_hat[pi] - p_hat[pj]).reshape(-1, 3)
    norm = np.linalg.norm(diff, axis=1, keepdims=True)
    out = np.tile([0.0, 0.0, 1.0], (len(diff), 1))
    ok = norm[:, 0] > 1e-12
    out[ok] = diff[ok] / norm[ok]
    return out


def solve_naive(scenario: Scenario, *, time_limit_s: float | None = None) -> NaiveResult:
    """Run the naive penalty DCA on ``scenario`` (its ``planner`` τ options are used).

    Uses ``scenario.separation_m`` plus ``planner.margin_m`` as the cut target. Statuses follow
    :class:`planner.plan.PlanStatus`: ``converged``, ``infeasible`` (final slack > 1e-6 m),
    ``max_iterations``, ``time_limit``, ``solver_error``.
    """
    t0 = time.perf_counter()
    opts = scenario.planner
    n, k = scenario.n_vehicles, scenario.horizon.steps
    d = scenario.separation_m + opts.margin_m
    pi, pj = pair_indices(n)
    steps = np.arange(k)
    rows_i = (pi[:, None] * k + steps[None, :]).ravel()
    rows_j = (pj[:, None] * k + steps[None, :]).ravel()
    m_rows = len(rows_i)

    p_hat = initial_guess(scenario)
    tau = opts.tau0
    prev_merit: float | None = None
    status, reason = "max_iterations", None
    solution: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
    max_slack = 0.0
    iterations = 0
    for m in range(opts.max_iterations):
        model = build_convex_model(scenario)
        constraints = list(model.constraints)
        objective = model.f0
        if m_rows:
            s = cp.Variable(m_rows, nonneg=True, name="s")
            nrm = _normals(p_hat, pi, pj)
            gap = cp.sum(cp.multiply(nrm, model.P[rows_i] - model.P[rows_j]), axis=1)
            constraints.append(gap >= d - s)
            objective = objective + tau * cp.sum(s)
        prob = cp.Problem(cp.Minimize(objective), constraints)
        try:
            prob.solve(solver=cp.CLARABEL)
        except cp.SolverError as err:
            status, reason = "solver_error", f"iteration {m + 1}: {err}"
            break
        iterations = m + 1
        if prob.status not in _OK:
            first = m == 0 and prob.status == cp.INFEASIBLE
            status = "infeasible" if first else "solver_error"
            reason = f"iteration {m + 1}: cvxpy status {prob.status}"
            break
        p, v, f = model.unstack()
        solution = (p, v, f)
        slack = np.asarray(s.value) if m_rows else np.zeros(0)
        slack = np.maximum(slack, 0.0)
        max_slack = float(slack.max(initial=0.0))
        merit = objective_terms(scenario, p, f).total + tau * float(slack.sum())
        delta = None if prev_merit is None else merit - prev_merit
        log.debug(
            "naive iteration %d: tau=%.4g merit=%.6g slack=%.3g", m + 1, tau, merit, max_slack
        )
        prev_merit = merit
        p_hat = p
        if tau >= opts.tau_max and delta is not None and abs(delta) <= opts.epsilon:
            status = "converged"
            break
        if time_limit_s is not None and time.perf_counter() - t0 > time_limit_s:
            status = "time_limit"
            break
        tau = min(opts.mu * tau, opts.tau_max)

    wall = time.perf_counter() - t0
    result = NaiveResult(
        status=status, iterations=iterations, wall_time_s=wall, pair_steps=m_rows, reason=reason
    )
    if solution is not None:
        p, v, f = solution
        f = f.copy()
        f[:, -1] = 0.0
        if max_slack > SLACK_TOL_M and status in ("converged", "max_iterations"):
            result.status = "infeasible"
            result.reason = f"final slack {max_slack:.3g} m > {SLACK_TOL_M:g} m"
        result.objective = objective_terms(scenario, p, f).total
        result.max_slack_m = max_slack
        result.p = p
        fill_separations(result.__dict__, scenario, p, v, f)
    return result


def fill_separations(
    out: dict[str, object], scenario: Scenario, p: np.ndarray, v: np.ndarray, f: np.ndarray
) -> None:
    """Store plan-point and continuous-time minimum separations of ``(p, v, f)`` in ``out``."""
    if scenario.n_vehicles < 2:
        return
    pi, pj = pair_indices(scenario.n_vehicles)
    out["min_separation_m"] = float(np.linalg.norm(p[pi] - p[pj], axis=2).min())
    traj = SwarmTrajectory(
        scenario.ids, scenario.horizon.dt_s, scenario.discretization, p, v, f, scenario.mass_kg
    )
    out["min_separation_continuous_m"] = continuous_min_separation(traj)[0]
