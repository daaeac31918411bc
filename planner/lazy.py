"""Lazy collision pairs: cut only the pair-steps that can matter, prove the rest are met.

Each DCA subproblem of the paper has a cut for every pair at every step — ``N(N−1)/2·K`` rows,
almost all far from binding. Here a subproblem starts with the *active* rows: pair-steps whose
distance in the linearisation point ``x̂`` is below ``d + margin``. After the solve every other
row of the full problem is checked at the new point ``x``; any violated row is added and the
subproblem solved again. The full problem's constraints therefore all hold at the returned
point, and since the lazy problem is a relaxation of the full one (a missing row is a row whose
slack is zero), its optimum is the full subproblem's optimum: the DCA iterates are those of the
all-pairs algorithm, with far fewer rows in each solve.

The check is cheap for far rows. With ``LB_r(x̂)`` a lower bound on row r's distance at x̂
(:func:`planner.trajectory.distance_lower_bound`) and ``E_i`` the largest displacement of
vehicle i between x̂ and x on the step, the cut value obeys

    n̂_r · Δ_r(x) = ‖Δ_r(x̂)‖ + n̂_r · (Δ_r(x) − Δ_r(x̂)) ≥ LB_r(x̂) − E_i − E_j,

so a row with ``LB_r(x̂) − E_i − E_j ≥ d`` is met without computing its linearisation; only
the remaining rows are linearised at x̂ and evaluated exactly.

Two distances define the rows. The *bank* margin (``margin_m``, d in the DCA) says which
pair-steps are close enough to record their closest-approach times; together with the bank it
fixes the full problem, so it is kept as it was. The *cut* margin (``cut_margin_m``, smaller)
says which of them start in the subproblem; close pair-steps left out are checked after the
solve at σ* and at every banked time, like any other omitted row. The KKT fill grows much faster
than the row count, so starting lean and re-solving now and then is cheaper: on the 15-UAV
circle swap, ``0.2·d`` takes 3× less solver time than ``d``. At plan points (no banks) the
iterates are the same. With intersample cuts a far pair-step found violated banks its σ*, and
which ones are found depends on the intermediate solves of the constraint-generation rounds
(as it did before), so the continuous-safe iterates can drift apart at solver-tolerance level:
same final objective to 4e-7 (relative) on the 10- and 15-UAV scaling scenarios, the stopping
test passed one iteration later on the 10-UAV circle swap.

A third, the *keep* margin (``keep_margin_m``, between the two), is hysteresis: a pair-step that
was in the last solved subproblem (:meth:`PairScreen.hold`) starts again while it is within
``d + keep_margin_m``. Any row set that contains the cut-margin rows gives the same subproblem
optimum (the rest are checked), so this changes no iterate beyond solver tolerance; it only
makes consecutive row sets repeat, and a repeated set reuses its solver (data update) instead
of a new setup. The DCA uses it at plan points only: with intersample cuts the banks change the
row set almost every iteration anyway.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner.cuts import INTERSAMPLE_MARGIN_M, CutSet, Linearisation
from planner.scenario import Scenario
from planner.trajectory import PairSteps, closest_on_rows, distance_lower_bound

#: Cut value shortfall [m] tolerated before a row counts as violated (solver accuracy).
VIOLATION_TOL_M = 1e-7
#: Cut margin of lazy subproblems as a fraction of d (see the module docstring). Measured on the
#: 15-UAV scaling scenarios (solver CPU time, margin 1.0 / 0.5 / 0.2 / 0 · d): circle swap
#: 11.3 / 5.0 / 3.6 / 7.1 s, random box 2.1 / 1.8 / 1.8 / 4.1 s; at 0 most iterations re-solve.
CUT_MARGIN_FRACTION = 0.2
#: Keep margin (hysteresis, see the module docstring) as a fraction of d. Paper model, 15 UAVs,
#: keep margin 0.2 (none) / 0.35 / 0.7 / 1.0 · d: solver setups on the circle swap 32 / 19 /
#: 18 / 18 (31 solves), on the random box 14 / 12 / 12 / 12 (18 → 16 solves, fewer re-solves);
#: from 0.7 on the larger rows cost more per IPM iteration than the setups save.
KEEP_MARGIN_FRACTION = 0.35


@dataclass(frozen=True)
class Screened:
    """The rows chosen at a linearisation point, with their cut times."""

    rows: PairSteps
    """Active pair-steps."""
    sigma_s: np.ndarray
    """(M,) their cut times [s]."""


class PairScreen:
    """Chooses the cut rows at x̂ and finds rows of the full problem violated at x.

    With intersample cuts a close pair-step keeps a *bank* of cut times: the closest-approach
    time σ* of every iterate in which it was close (distinct to ΔT/64, at most
    :data:`MAX_SAMPLES_PER_STEP`), plus σ = 0 (its plan point). Each subproblem cuts the pair at
    all of them, linearised at the current x̂. The constraint "distance ≥ d at every instant"
    is semi-infinite; cutting only at the latest σ* lets the iterates cycle as the minimiser
    moves, while the bank (an exchange method) keeps every time that has mattered, so the
    iterates settle and the limit is safe at every instant.

    Args:
        scenario: the problem.
        intersample: cuts between plan points, or at plan points only.
        margin_m: a pair-step is *close* when its distance at x̂ is below ``d + margin_m``;
            close pair-steps bank their closest-approach times.
        all_pairs: cut every pair-step (far ones at their σ* only) instead of the close ones.
        cut_margin_m: close pair-steps below ``d + cut_margin_m`` start in the subproblem, the
            rest only when :meth:`violated` finds them (default ``margin_m``; ≤ ``margin_m``;
            ignored with ``all_pairs``).
        keep_margin_m: pair-steps of the last held row set (:meth:`hold`) start while below
            ``d + keep_margin_m`` (default ``cut_margin_m``, i.e. no hysteresis; between
            ``cut_margin_m`` and ``margin_m``).
        split: rows are pairs of half-spaces around the midpoint planes
            (:mod:`planner.split`): :meth:`violated` checks both halves instead of the cut.
        intersample_margin_m: the cuts' extra separation between plan points [m] (see
            :class:`~planner.cuts.CutSet`).
    """

    #: Cap on the cut times banked per pair-step.
    MAX_SAMPLES_PER_STEP = 24

    def __init__(
        self,
        scenario: Scenario,
        intersample: bool,
        margin_m: float,
        all_pairs: bool = False,
        cut_margin_m: float | None = None,
        keep_margin_m: float | None = None,
        split: bool = False,
        intersample_margin_m: float = INTERSAMPLE_MARGIN_M,
    ) -> None:
        self.scenario = scenario
        self.split = split
        self.intersample_margin_m = intersample_margin_m
        self.intersample = intersample
        self.margin_m = float(margin_m)
        self.cut_margin_m = self.margin_m if cut_margin_m is None else float(cut_margin_m)
        if self.cut_margin_m > self.margin_m:
            raise ValueError("cut_margin_m must not exceed margin_m")
        self.keep_margin_m = self.cut_margin_m if keep_margin_m is None else float(keep_margin_m)
        if not self.cut_margin_m <= self.keep_margin_m <= self.margin_m:
            raise ValueError("keep_margin_m must lie between cut_margin_m and margin_m")
        self.all_pairs = all_pairs
        self.full = CutSet.full_rows(scenario, intersample)
        self._probe = CutSet(scenario, intersample, PairSteps(*(np.zeros(0, int),) * 3))
        self._bank: dict[int, list[float]] = {}
        self._min_gap_s = scenario.horizon.dt_s / 64.0
        self._band = np.zeros(0, dtype=np.int64)
        """Sorted keys of the close pair-steps left out of the subproblem at the last x̂."""
        self._held = np.zeros(0, dtype=np.int64)
        """Sorted keys of the pair-steps of the last solved subproblem (:meth:`hold`)."""

    def _lower_bound(self, p: np.ndarray, v: np.ndarray, f: np.ndarray) -> np.ndarray:
        """(Q,) lower bounds on every full row's distance at (p, v, f) [m]."""
        full = self.full
        if not self.intersample:
            return np.linalg.norm(p[full.i, full.k] - p[full.j, full.k], axis=1)
        traj = self._probe.trajectory(p, v, f)
        return distance_lower_bound(traj, full, traj.max_speeds_m_s())

    def _exact(
        self, rows: PairSteps, p: np.ndarray, v: np.ndarray, f: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """(sigma (Q,), distance (Q,)) of ``rows`` at (p, v, f)."""
        if not self.intersample:
            dist = np.linalg.norm(p[rows.i, rows.k] - p[rows.j, rows.k], axis=1)
            return np.zeros(len(rows)), dist
        return closest_on_rows(self._probe.trajectory(p, v, f), rows)

    def _key(self, rows: PairSteps) -> np.ndarray:
        n, steps = self.scenario.n_vehicles, self.scenario.horizon.steps
        return (rows.i * n + rows.j) * steps + rows.k

    def hold(self, rows: PairSteps) -> int:
        """Remember the rows of the subproblem just solved (for the keep margin).

        Returns:
            How many distinct pair-steps they are.
        """
        self._held = np.unique(self._key(rows))
        return len(self._held)

    def _times(self, key: int, k: int, s: float, record: bool) -> list[float]:
        """Cut times of pair-step ``key`` (on step ``k``) with current σ* ``s`` [s].

        With ``record`` the bank first keeps ``s`` (if distinct and not full); without, the
        bank is only read (the expansion :meth:`bank` gave or would give for this ``s``).
        """
        times = self._bank.get(key)
        if times is None:
            times = [0.0] if k > 0 else []
            if record:
                self._bank[key] = times
        distinct = all(abs(s - t) > self._min_gap_s for t in times)
        if record and distinct and len(times) < self.MAX_SAMPLES_PER_STEP:
            times.append(s)
        # The current σ* is always cut, banked or not: at a fixed point that is the cut
        # at the exact minimiser, which makes the limit safe at every instant.
        return times if s in times else [*times, s]

    def bank(
        self, rows: PairSteps, sigma: np.ndarray, record: bool = True
    ) -> tuple[Screened, np.ndarray]:
        """Record ``sigma`` for close ``rows`` and expand each into its banked cut times.

        Returns:
            ``(screened, owner)``: the expanded rows and, for each, the index (into ``rows``)
            of the pair-step it came from. ``record=False`` only expands.
        """
        if not self.intersample:
            return Screened(rows, sigma), np.arange(len(rows))
        out_s: list[float] = []
        counts = np.empty(len(rows), dtype=np.intp)
        for q, (key, k, s) in enumerate(
            zip(self._key(rows).tolist(), rows.k.tolist(), sigma.tolist(), strict=True)
        ):
            cut = self._times(key, k, s, record)
            counts[q] = len(cut)
            out_s += cut
        owner = np.repeat(np.arange(len(rows)), counts)
        return Screened(rows.subset(owner), np.asarray(out_s, float)), owner

    def select(self, p: np.ndarray, v: np.ndarray, f: np.ndarray) -> Screened:
        """The cut rows at the linearisation point (p, v, f)."""
        limit = self.scenario.separation_m + self.scenario.planner.margin_m + self.margin_m
        if self.all_pairs:
            candidates = self.full
        else:
            candidates = self.full.subset(self._lower_bound(p, v, f) < limit)
        sigma, dist = self._exact(candidates, p, v, f)
        close = dist < limit
        if self.all_pairs:
            chosen, _ = self.bank(candidates.subset(close), sigma[close])
            return merge(chosen, Screened(candidates.subset(~close), sigma[~close]))
        start = dist < limit - self.margin_m + self.cut_margin_m
        if len(self._held):
            held = dist < limit - self.margin_m + self.keep_margin_m
            start |= held & np.isin(self._key(candidates), self._held)
        band = close & ~start
        self.bank(candidates.subset(band), sigma[band])  # record only; cut if violated
        self._band = np.sort(self._key(candidates.subset(band)))
        return self.bank(candidates.subset(start), sigma[start])[0]

    def violated(
        self,
        active: PairSteps,
        hat: tuple[np.ndarray, np.ndarray, np.ndarray],
        new: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> Screened:
        """Rows of the full problem, not in ``active``, whose cut at ``hat`` fails at ``new``.

        Args:
            active: rows already in the subproblem.
            hat: (p, v, f) of the linearisation point x̂, each (N, K, 3).
            new: (p, v, f) of the subproblem's solution x.
        """
        d = self.scenario.separation_m + self.scenario.planner.margin_m + self.intersample_margin_m
        p0, v0, f0 = hat
        p1, v1, f1 = new
        full = self.full
        lb = self._lower_bound(p0, v0, f0)
        disp = self._displacement(hat, new)  # (N, K-1) or (N, K)
        e_i, e_j = disp[full.i, full.k], disp[full.j, full.k]
        # A half moves by at most its own vehicle's displacement from ‖Δ(x̂)‖/2 ≥ LB/2.
        moved = 2.0 * np.maximum(e_i, e_j) if self.split else e_i + e_j
        safe = lb - moved >= d + VIOLATION_TOL_M
        suspect = ~safe & ~self._membership(active)
        rows = full.subset(suspect)
        if not len(rows):
            return Screened(rows, np.zeros(0))
        sigma, _ = self._exact(rows, p0, v0, f0)
        # A close pair-step left out would have been cut at all its banked times: check them
        # all. Any other omitted pair-step stands for its cut at σ* only.
        in_band = np.isin(self._key(rows), self._band)
        expanded, owner = self.bank(rows.subset(in_band), sigma[in_band], record=False)
        owner = np.concatenate([np.flatnonzero(in_band)[owner], np.flatnonzero(~in_band)])
        check = merge(expanded, Screened(rows.subset(~in_band), sigma[~in_band]))
        cuts = CutSet(self.scenario, self.intersample, check.rows, self.intersample_margin_m)
        lin: Linearisation = cuts.linearise(p0, v0, f0, check.sigma_s)
        if self.split:
            halves = cuts.half_values(lin, cuts.midpoint_offsets(lin, p0, v0, f0), p1, v1, f1)
            failed = np.any(halves < 0.5 * lin.target_m[:, None] - VIOLATION_TOL_M, axis=1)
        else:
            failed = cuts.cut_values(lin, p1, v1, f1) < lin.target_m - VIOLATION_TOL_M
        bad = np.zeros(len(rows), dtype=bool)
        bad[owner[failed]] = True
        return self.bank(rows.subset(bad), sigma[bad])[0]

    def _displacement(
        self,
        hat: tuple[np.ndarray, np.ndarray, np.ndarray],
        new: tuple[np.ndarray, np.ndarray, np.ndarray],
    ) -> np.ndarray:
        """Largest displacement of each vehicle between x̂ and x on each step/point [m]."""
        dp = new[0] - hat[0]
        if not self.intersample:
            return np.linalg.norm(dp, axis=2)
        dt = self.scenario.horizon.dt_s
        dv = new[1] - hat[1]
        da = (new[2] - hat[2]) / self.scenario.mass_kg[:, None, None]
        coef = self._probe.force_coef
        return (
            np.linalg.norm(dp[:, :-1], axis=2)
            + dt * np.linalg.norm(dv[:, :-1], axis=2)
            + coef * dt**2 * np.linalg.norm(da[:, :-1], axis=2)
        )

    def _membership(self, rows: PairSteps) -> np.ndarray:
        """(Q,) bool: which full rows are in ``rows``."""
        return np.isin(self._key(self.full), self._key(rows))


def merge(a: Screened, b: Screened) -> Screened:
    """The union of two disjoint row sets."""
    return Screened(
        PairSteps(
            np.concatenate([a.rows.i, b.rows.i]),
            np.concatenate([a.rows.j, b.rows.j]),
            np.concatenate([a.rows.k, b.rows.k]),
        ),
        np.concatenate([a.sigma_s, b.sigma_s]),
    )
