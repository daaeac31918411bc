"""Collision constraints of the DCA subproblems and their linearisation.

A cut row ``r`` constrains the separation of vehicles ``i < j`` at time ``σ`` into step ``k``:

    Δ_r(x) = (p_ik − p_jk) + σ (v_ik − v_jk) + c σ² (f_ik/m_i − f_jk/m_j),

affine in the decision variables, with ``c = 1/2`` for zoh and ``c = 0`` for euler (see
:mod:`planner.trajectory`). Linearising ``‖Δ_r‖`` at the iterate ``x̂`` gives the cut
``n̂_r · Δ_r(x) ≥ d − s_r`` with ``n̂_r = Δ_r(x̂)/‖Δ_r(x̂)‖``; since ``‖·‖`` is convex,
``‖Δ_r(x)‖ ≥ n̂_r · Δ_r(x)``, so a cut met with zero slack is met by the true distance.

Two families:

* ``grid`` (``intersample: off``, the paper): ``σ = 0`` at the free plan points k = 1..K−2.
* ``intervals`` (default): one row per pair and step k = 0..K−2, placed at the time ``σ*`` of
  the pair's closest approach on that step in the current iterate (exact, see
  :func:`planner.trajectory.step_closest_approach`). At a fixed point ``x̂ = x`` the cut
  sits at the minimiser of the distance over the whole closed step, so meeting it means the
  continuous trajectories keep ``d`` at every instant, not only at the plan points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from planner.scenario import Discretization, Scenario
from planner.trajectory import PairSteps, SwarmTrajectory, closest_on_rows

#: Extra separation [m] asked of cuts between plan points. The closest-approach time moves a
#: little from one iterate to the next, so the limit meets its cut at a time a hair away from
#: the true minimiser; 0.1 mm absorbs that (measured shortfalls ≤ 2e-5 m), costs nothing
#: measurable in the objective, and makes the continuous minimum ≥ d.
INTERSAMPLE_MARGIN_M = 1e-4
#: Seed of the fixed directions used where the gradient of ‖Δ‖ is undefined (Δ = 0).
_DEGENERATE_SEED = 20232


@dataclass(frozen=True)
class Linearisation:
    """Coefficients of one set of cuts: ``Σ_axis (a_p·ΔP + a_v·ΔV + a_f·ΔF) ≥ d − s``."""

    a_p: np.ndarray
    """(M, 3) multiplies the stacked position difference rows."""
    a_v: np.ndarray
    """(M, 3) multiplies the velocity difference rows (σ n̂)."""
    a_f: np.ndarray
    """(M, 3) multiplies the mass-scaled force difference rows (c σ² n̂)."""
    sigma_s: np.ndarray
    """(M,) cut times into their steps [s] (0 for plan-point cuts)."""
    target_m: np.ndarray
    """(M,) right-hand sides: d + ``planner.margin_m`` at plan points, plus
    :data:`INTERSAMPLE_MARGIN_M` between them."""

    def take(self, rows: np.ndarray | slice) -> Linearisation:
        """The rows ``rows`` (indices, mask or slice) of every field."""
        return Linearisation(
            self.a_p[rows], self.a_v[rows], self.a_f[rows], self.sigma_s[rows], self.target_m[rows]
        )


class CutSet:
    """Which pair-steps get a collision cut, and the sparse maps that build ``Δ_r``.

    Args:
        scenario: the problem.
        intersample: cuts between plan points (steps k = 0..K−2, σ = closest approach) or at
            the free plan points only (k = 1..K−2, σ = 0).
        rows: the pair-steps to cut; default every pair on every step (see :meth:`full_rows`).
        intersample_margin_m: extra separation asked of cuts between plan points [m].
    """

    def __init__(
        self,
        scenario: Scenario,
        intersample: bool,
        rows: PairSteps | None = None,
        intersample_margin_m: float = INTERSAMPLE_MARGIN_M,
    ) -> None:
        self.intersample_margin_m = intersample_margin_m
        n, steps = scenario.n_vehicles, scenario.horizon.steps
        self.scenario = scenario
        self.intersample = intersample
        self.rows = self.full_rows(scenario, intersample) if rows is None else rows
        self.i, self.j, self.k = self.rows.i, self.rows.j, self.rows.k
        m = len(self.i)
        idx = np.concatenate([np.arange(m), np.arange(m)])
        cols = np.concatenate([self.i * steps + self.k, self.j * steps + self.k])
        shape = (m, n * steps)
        self.diff = sp.csr_matrix(
            (np.concatenate([np.ones(m), -np.ones(m)]), (idx, cols)), shape=shape
        )
        inv_m = 1.0 / scenario.mass_kg
        self.diff_scaled = sp.csr_matrix(
            (np.concatenate([inv_m[self.i], -inv_m[self.j]]), (idx, cols)), shape=shape
        )
        self.force_coef = force_coefficient(scenario)

    @staticmethod
    def full_rows(scenario: Scenario, intersample: bool) -> PairSteps:
        """Every pair on every step (intersample) or at every free plan point (grid)."""
        rows = PairSteps.all(scenario.n_vehicles, scenario.horizon.steps)
        return rows if intersample else rows.subset(rows.k >= 1)

    def __len__(self) -> int:
        return len(self.i)

    @property
    def uses_velocity(self) -> bool:
        """True when cuts involve velocities and forces (intersample cuts)."""
        return self.intersample

    def trajectory(self, p: np.ndarray, v: np.ndarray, f: np.ndarray) -> SwarmTrajectory:
        """The continuous trajectories of an iterate (p, v, f), each (N, K, 3)."""
        sc = self.scenario
        return SwarmTrajectory(sc.ids, sc.horizon.dt_s, sc.discretization, p, v, f, sc.mass_kg)

    def times(self, p: np.ndarray, v: np.ndarray, f: np.ndarray) -> np.ndarray:
        """(M,) cut times σ_r into their steps [s] for iterate (p, v, f), each (N, K, 3)."""
        if not self.intersample:
            return np.zeros(len(self))
        return closest_on_rows(self.trajectory(p, v, f), self.rows)[0]

    def positions(
        self,
        p: np.ndarray,
        v: np.ndarray,
        f: np.ndarray,
        vehicle: np.ndarray,
        sigma: np.ndarray,
    ) -> np.ndarray:
        """(M, 3) positions [m] of ``vehicle[r]`` at ``sigma[r]`` into step ``k_r`` (ENU).

        The model of the cut rows: ``q = p_k + σ v_k + c σ² f_k/m`` (see the module docstring).
        """
        k = self.k
        s = sigma[:, None]
        accel = f[vehicle, k] / self.scenario.mass_kg[vehicle][:, None]
        return p[vehicle, k] + s * v[vehicle, k] + self.force_coef * s**2 * accel

    def separations(
        self, p: np.ndarray, v: np.ndarray, f: np.ndarray, sigma: np.ndarray
    ) -> np.ndarray:
        """(M, 3) ``Δ_r`` of iterate (p, v, f) at the cut times ``sigma`` (M,) [m]."""
        return self.positions(p, v, f, self.i, sigma) - self.positions(p, v, f, self.j, sigma)

    def linearise(
        self, p: np.ndarray, v: np.ndarray, f: np.ndarray, sigma: np.ndarray | None = None
    ) -> Linearisation:
        """Cut coefficients at iterate (p, v, f), each (N, K, 3).

        Args:
            sigma: (M,) cut times if already known (else found with :meth:`times`).
        """
        sigma = self.times(p, v, f) if sigma is None else sigma
        delta = self.separations(p, v, f, sigma)
        norm = np.linalg.norm(delta, axis=1)
        bad = norm < 1e-9
        if np.any(bad):
            fallback = np.random.default_rng(_DEGENERATE_SEED).normal(size=(int(bad.sum()), 3))
            delta[bad] = fallback
            norm[bad] = np.linalg.norm(fallback, axis=1)
        n_hat = delta / norm[:, None]
        s = sigma[:, None]
        d = self.scenario.separation_m + self.scenario.planner.margin_m
        target = np.where(sigma > 0.0, d + self.intersample_margin_m, d)
        return Linearisation(
            a_p=n_hat,
            a_v=s * n_hat,
            a_f=self.force_coef * s**2 * n_hat,
            sigma_s=sigma,
            target_m=target,
        )

    def cut_values(
        self, lin: Linearisation, p: np.ndarray, v: np.ndarray, f: np.ndarray
    ) -> np.ndarray:
        """(M,) left-hand sides ``n̂_r · Δ_r(x)`` of the cuts ``lin`` at a point x = (p, v, f)."""
        delta = self.separations(p, v, f, lin.sigma_s)
        return np.sum(delta * lin.a_p, axis=1)

    def midpoint_offsets(
        self, lin: Linearisation, p: np.ndarray, v: np.ndarray, f: np.ndarray
    ) -> np.ndarray:
        """(M,) offsets ``c_r = n̂_r · (q_i + q_j)/2`` [m] of the planes through the midpoints
        of each row's two positions at (p, v, f) (the separating planes of the split mode)."""
        mid = self.positions(p, v, f, self.i, lin.sigma_s) + self.positions(
            p, v, f, self.j, lin.sigma_s
        )
        return 0.5 * np.sum(mid * lin.a_p, axis=1)

    def half_values(
        self,
        lin: Linearisation,
        offsets_m: np.ndarray,
        p: np.ndarray,
        v: np.ndarray,
        f: np.ndarray,
    ) -> np.ndarray:
        """(M, 2) how far [m] vehicle i and vehicle j of each row stand on their sides of the
        plane ``n̂_r · q = c_r``: ``n̂·q_i − c`` and ``c − n̂·q_j``. They sum to the cut value,
        so both ≥ target/2 implies the cut (see :mod:`planner.split`)."""
        qi = np.sum(self.positions(p, v, f, self.i, lin.sigma_s) * lin.a_p, axis=1)
        qj = np.sum(self.positions(p, v, f, self.j, lin.sigma_s) * lin.a_p, axis=1)
        return np.stack([qi - offsets_m, offsets_m - qj], axis=1)


class RowCuts(CutSet):
    """Rows of two vehicles or of one, in the form the conic layouts read.

    A row of :class:`CutSet` is the difference of two vehicles' states; here a row may also
    hold one vehicle only (coefficient +1, and 1/m on the force): the split mode's half-spaces
    (:mod:`planner.vehicle_solve`) and the obstacle rows (:mod:`planner.obstacle_cuts`).

    Args:
        scenario: the problem (or a group's part of it).
        velocity: rows have velocity and force terms (intersample cuts, obstacle rows).
        first: (M,) vehicle entering each row with ``+``.
        second: (M,) vehicle entering with ``−``, or −1 (a one-vehicle row).
        k: (M,) plan point of each row.
    """

    def __init__(
        self,
        scenario: Scenario,
        velocity: bool,
        first: np.ndarray,
        second: np.ndarray,
        k: np.ndarray,
    ) -> None:
        steps = scenario.horizon.steps
        m = len(k)
        self.scenario = scenario
        self.intersample = velocity
        self.rows = PairSteps(np.asarray(first), np.asarray(second), np.asarray(k))
        self.i, self.j, self.k = self.rows.i, self.rows.j, self.rows.k
        pair = self.j >= 0
        rows = np.concatenate([np.arange(m), np.flatnonzero(pair)])
        veh = np.concatenate([self.i, self.j[pair]])
        sign = np.concatenate([np.ones(m), -np.ones(int(pair.sum()))])
        cols = veh * steps + np.concatenate([self.k, self.k[pair]])
        shape = (m, scenario.n_vehicles * steps)
        self.diff = sp.csr_matrix((sign, (rows, cols)), shape=shape)
        scaled = sign / scenario.mass_kg[veh]
        self.diff_scaled = sp.csr_matrix((scaled, (rows, cols)), shape=shape)
        self.force_coef = force_coefficient(scenario)


def force_coefficient(scenario: Scenario) -> float:
    """``c`` of the cut rows' force term ``c σ² f/m``: 1/2 for zoh, 0 for euler."""
    return 0.5 if scenario.discretization is Discretization.ZOH else 0.0


def straight_line_state(positions_m: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocities and forces that make ``positions_m`` (N, K, 3) piecewise linear in time.

    Used to place the first intersample cuts on the initial point.
    """
    v = np.zeros_like(positions_m)
    v[:, :-1] = np.diff(positions_m, axis=1) / dt_s
    return v, np.zeros_like(positions_m)
