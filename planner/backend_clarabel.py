"""Direct Clarabel backend of the DCA subproblems: the conic form assembled with numpy/scipy.

The same SOCP as :mod:`planner.backend_cvxpy`, written straight into Clarabel's standard form
``min qᵀx  s.t.  A x + s_c = b,  s_c ∈ K`` with no modelling layer in the hot path.

Variable vector (``R = N·K`` plan rows, row ``r = i·K + k``; ``M`` cut rows)::

    x = [P (3R), V (3R), F (3R), t_f (R), t_g (R), s (M)]

with ``P[r, axis]`` at ``3r + axis`` (so ``x[:3R].reshape(N, K, 3)`` is p), ``t_f ≥ ‖f_r‖``
and ``t_g ≥ ‖p_r − goal_i‖`` the objective's epigraph variables. Constraint rows, in order:

* zero cone: boundary states, ``f[K−1] = 0``, dynamics;
* nonnegative cone: box bounds, ``s ≥ 0``;
* SOC(4) cones: ``‖v‖ ≤ vmax``, ``‖f‖ ≤ fmax``, ``‖f‖ ≤ t_f``, ``‖p − goal‖ ≤ t_g``;
* nonnegative cone (last, so the rest never moves): cut rows
  ``−(a_p·ΔP + a_v·ΔV + a_f·ΔF/m) − s ≤ −d``, one block per kept linearisation.

``latest`` builds the CSC matrix and the solver once and then only rewrites the cut
coefficients (fixed positions in ``A.data``, through a precomputed index map) and the τ entries
of ``q`` with Clarabel's data-update API; ``accumulate`` rebuilds per solve as the block grows.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

import clarabel
import numpy as np
import scipy.sparse as sp

from planner.cuts import CutSet, Linearisation
from planner.dynamics import force_gains, goal_weights
from planner.errors import SolverError
from planner.scenario import Scenario
from planner.subproblem import SubproblemSolution, SubproblemStatus

#: Clarabel's status names → ours (explicit; anything not listed is a failure).
STATUS_MAP: dict[str, SubproblemStatus] = {
    "Solved": SubproblemStatus.SOLVED,
    "AlmostSolved": SubproblemStatus.INACCURATE,
    "PrimalInfeasible": SubproblemStatus.INFEASIBLE,
    "AlmostPrimalInfeasible": SubproblemStatus.INFEASIBLE,
}

#: Settings applied on top of Clarabel's defaults. Presolve must be off for data updates (it
#: would only drop rows with infinite bounds, of which there are none). Iterative refinement
#: off: on all 43 subproblems of the 15-UAV circle swap it changed no IPM iteration count and
#: no objective beyond 7e-10 (relative), and took 18 % of the solve time; termination is still
#: judged on Clarabel's exact residuals. The factorisation is chosen per problem
#: (:func:`solve_method`) unless ``direct_solve_method`` is overridden.
DEFAULT_SETTINGS: dict[str, Any] = {
    "verbose": False,
    "presolve_enable": False,
    "iterative_refinement_enable": False,
}
#: :func:`solve_method` picks faer (supernodal) from this many variables and cut rows on.
#: Per IPM iteration, first subproblem of each scaling scenario (same run, 2 shared cores),
#: qdldl / faer: circle swap 15 UAVs 21 / 52 ms, 25 UAVs 141 / 108 ms, 50 UAVs 2.8 / 0.57 s,
#: 100 UAVs (K = 40) 14.2 / 1.8 s; random box 25 UAVs 26 / 61 ms, 50 UAVs 0.39 / 0.32 s,
#: 100 UAVs 2.1 / 0.58 s; continuous-safe circle swap 25 UAVs 94 / 199 ms.
FAER_MIN_VARIABLES = 15_000
FAER_MIN_CUT_ROWS = 2_000


def solve_method(cuts: CutSet) -> str:
    """Clarabel ``direct_solve_method`` for a subproblem with these cut rows.

    QDLDL (simplicial) is several times faster while the KKT factor is small; once many cut
    rows couple many vehicles per step the factor has large dense fronts, which faer's
    supernodal factorisation handles up to 8× faster (see :data:`FAER_MIN_VARIABLES`).
    """
    sc = cuts.scenario
    n_x = 11 * sc.n_vehicles * sc.horizon.steps + len(cuts)
    big = n_x >= FAER_MIN_VARIABLES and len(cuts) >= FAER_MIN_CUT_ROWS
    return "faer" if big else "qdldl"


def _csc(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> tuple[sp.csc_matrix,
                                                                            np.ndarray]:
    """CSC pattern of COO entries without duplicates, and where each entry lands in ``data``.

    Returns
    -------
    (matrix, where)
        ``matrix`` has the pattern (values still to fill); ``where`` is ``(nnz,)`` with
        ``matrix.data[where[e]]`` the slot of COO entry ``e``.
    """
    order = np.lexsort((rows, cols))
    indptr = np.zeros(shape[1] + 1, dtype=np.int64)
    np.cumsum(np.bincount(cols, minlength=shape[1]), out=indptr[1:])
    where = np.empty(len(order), dtype=np.int64)
    where[order] = np.arange(len(order))
    mat = sp.csc_matrix((np.zeros(len(order)), rows[order], indptr), shape=shape)
    return mat, where


class ConicLayout:
    """Index arrays of the fixed part of the conic problem for one scenario and cut set.

    Attributes
    ----------
    n_x : int
        Number of variables, ``11·N·K + M``.
    rows, cols, vals : numpy.ndarray
        ``(nnz,)`` COO entries of the fixed rows of ``A``.
    b : numpy.ndarray
        ``(n_fixed,)`` right-hand side of the fixed rows.
    cones : list
        Clarabel cones of the fixed rows, in row order.
    """

    def __init__(self, scenario: Scenario, cuts: CutSet) -> None:
        n, k = scenario.n_vehicles, scenario.horizon.steps
        dt = scenario.horizon.dt_s
        r3 = 3 * n * k
        self.n_rows_plan = nr = n * k
        self.m = m = len(cuts)
        self.off_p, self.off_v, self.off_f = 0, r3, 2 * r3
        self.off_tf, self.off_tg, self.off_s = 3 * r3, 3 * r3 + nr, 3 * r3 + 2 * nr
        self.n_x = self.off_s + m
        self.scenario, self.cuts = scenario, cuts
        ax = np.arange(3)

        def xyz(off: int, plan_rows: np.ndarray) -> np.ndarray:
            """(len(plan_rows)·3,) column indices of a 3-vector variable block."""
            return (off + 3 * plan_rows[:, None] + ax[None, :]).ravel()

        rows: list[np.ndarray] = []
        cols: list[np.ndarray] = []
        vals: list[np.ndarray] = []
        b: list[np.ndarray] = []
        top = 0

        def add(r: np.ndarray, c: np.ndarray, v: np.ndarray | float) -> None:
            rows.append(top + r)
            cols.append(c)
            vals.append(np.broadcast_to(np.asarray(v, dtype=float), r.shape))

        # Zero cone: boundary states and f[K-1] = 0.
        first = np.arange(n) * k
        last = first + k - 1
        fixed = [(self.off_p, first, scenario.starts_m),
                 (self.off_v, first, scenario.start_velocities_m_s),
                 (self.off_p, last, scenario.goals_m),
                 (self.off_v, last, scenario.goal_velocities_m_s),
                 (self.off_f, last, np.zeros((n, 3)))]
        for off, plan_rows, value in fixed:
            idx = np.arange(3 * n)
            add(idx, xyz(off, plan_rows), 1.0)
            b.append(np.asarray(value, dtype=float).ravel())
            top += 3 * n
        # Zero cone: dynamics, one row per (vehicle, step < K-1, axis).
        cur = (first[:, None] + np.arange(k - 1)[None, :]).ravel()
        nxt = cur + 1
        pos_gain, vel_gain = force_gains(scenario)
        n_dyn = 3 * len(cur)
        idx = np.arange(n_dyn)
        vg = np.repeat(np.repeat(vel_gain, k - 1), 3)
        pg = np.repeat(np.repeat(pos_gain, k - 1), 3)
        for c, v in ((xyz(self.off_v, nxt), 1.0), (xyz(self.off_v, cur), -1.0),
                     (xyz(self.off_f, cur), -vg)):
            add(idx, c, v)
        top += n_dyn
        b.append(np.zeros(n_dyn))
        terms = [(xyz(self.off_p, nxt), 1.0), (xyz(self.off_p, cur), -1.0),
                 (xyz(self.off_v, cur), -dt)]
        if np.any(pos_gain):
            terms.append((xyz(self.off_f, cur), -pg))
        for c, v in terms:
            add(idx, c, v)
        top += n_dyn
        b.append(np.zeros(n_dyn))
        n_zero = top
        # Nonnegative cone: lo ≤ P ≤ hi and s ≥ 0.
        all_rows = np.arange(nr)
        lo = np.tile(np.asarray(scenario.bounds_m.min, dtype=float), nr)
        hi = np.tile(np.asarray(scenario.bounds_m.max, dtype=float), nr)
        idx = np.arange(3 * nr)
        add(idx, xyz(self.off_p, all_rows), -1.0)
        b.append(-lo)
        top += 3 * nr
        add(idx, xyz(self.off_p, all_rows), 1.0)
        b.append(hi)
        top += 3 * nr
        add(np.arange(m), self.off_s + np.arange(m), -1.0)
        b.append(np.zeros(m))
        top += m
        n_nonneg = top - n_zero
        # SOC(4) cones [t; x]: s_c = b − A x, so t enters as −t_col or as a constant in b.
        goal_rows = np.repeat(scenario.goals_m, k, axis=0)
        socs = [(self.off_v, None, np.repeat(scenario.max_speed_m_s, k), None),
                (self.off_f, None, np.repeat(scenario.max_force_n, k), None),
                (self.off_f, self.off_tf, np.zeros(nr), None),
                (self.off_p, self.off_tg, np.zeros(nr), goal_rows)]
        head = 4 * all_rows
        for off, t_off, t_const, centre in socs:
            if t_off is not None:
                add(head, t_off + all_rows, -1.0)
            tail = (head[:, None] + 1 + ax[None, :]).ravel()
            add(tail, xyz(off, all_rows), -1.0)
            rhs = np.zeros((nr, 4))
            rhs[:, 0] = t_const
            if centre is not None:
                rhs[:, 1:] = -centre
            b.append(rhs.ravel())
            top += 4 * nr
        self.n_fixed = top
        self.rows = np.concatenate(rows)
        self.cols = np.concatenate(cols)
        self.vals = np.concatenate(vals)
        self.b = np.concatenate(b)
        self.cones: list[Any] = [clarabel.ZeroConeT(n_zero), clarabel.NonnegativeConeT(n_nonneg)]
        self.cones += [clarabel.SecondOrderConeT(4) for _ in range(4 * nr)]
        self.q_base = np.zeros(self.n_x)
        self.q_base[self.off_tf:self.off_tg] = scenario.weights.force
        self.q_base[self.off_tg:self.off_s] = np.tile(goal_weights(scenario), n)
        self._cut_pattern()

    def _cut_pattern(self) -> None:
        """COO pattern of one cut block: ``(M, ·)`` entries per difference term and axis."""
        cuts, m = self.cuts, self.m
        diff = cuts.diff.tocoo()
        scaled = cuts.diff_scaled.tocoo()
        if not (np.array_equal(diff.row, scaled.row) and np.array_equal(diff.col, scaled.col)):
            raise ValueError("CutSet.diff and diff_scaled must share one sparsity pattern")
        terms = [("a_p", self.off_p, diff.data)]
        if cuts.uses_velocity:
            terms.append(("a_v", self.off_v, diff.data))
            if cuts.force_coef != 0.0:
                terms.append(("a_f", self.off_f, scaled.data))
        ax = np.arange(3)
        self.cut_terms = [(name, w) for name, _, w in terms]
        self.cut_src = diff.row  # cut row of each nonzero of diff
        row_parts = [np.repeat(diff.row, 3) for _ in terms] + [np.arange(m)]
        col_parts = [(off + 3 * diff.col[:, None] + ax[None, :]).ravel() for _, off, _ in terms]
        col_parts.append(self.off_s + np.arange(m))
        self.cut_rows = np.concatenate(row_parts)
        self.cut_cols = np.concatenate(col_parts)

    def cut_values(self, lin: Linearisation) -> np.ndarray:
        """Values of one cut block's entries, in the order of ``cut_rows``/``cut_cols``."""
        parts = [(-w[:, None] * getattr(lin, name)[self.cut_src]).ravel()
                 for name, w in self.cut_terms]
        parts.append(-np.ones(self.m))
        return np.concatenate(parts)

    def assemble(self, n_blocks: int) -> tuple[sp.csc_matrix, np.ndarray, np.ndarray, list[Any]]:
        """Pattern of ``A`` with ``n_blocks`` cut blocks, and ``b`` and the cones.

        Returns
        -------
        (A, where, b, cones)
            ``A`` is ``(n_fixed + n_blocks·M, n_x)`` with the fixed values filled and the cut
            values zero; ``where`` maps the COO entries (fixed first, then each block in turn)
            to slots of ``A.data``.
        """
        block = np.arange(n_blocks)
        rows = np.concatenate([self.rows, (self.n_fixed + self.m * block[:, None]
                                           + self.cut_rows[None, :]).ravel()])
        cols = np.concatenate([self.cols, np.tile(self.cut_cols, n_blocks)])
        n_rows = self.n_fixed + n_blocks * self.m
        mat, where = _csc(rows, cols, (n_rows, self.n_x))
        mat.data[where[: len(self.vals)]] = self.vals
        # Cut rows' right-hand sides −d are overwritten per solve from Linearisation.target_m.
        b = np.concatenate([self.b, np.full(n_blocks * self.m, -self.scenario.separation_m)])
        cones = list(self.cones)
        if n_blocks * self.m:
            cones.append(clarabel.NonnegativeConeT(n_blocks * self.m))
        return mat, where, b, cones

    def q(self, tau: float) -> np.ndarray:
        """(n_x,) objective vector for penalty weight τ."""
        q = self.q_base.copy()
        q[self.off_s:] = tau
        return q


def make_settings(overrides: Mapping[str, Any] | None = None) -> Any:
    """Clarabel settings: defaults, then :data:`DEFAULT_SETTINGS`, then ``overrides``."""
    settings = clarabel.DefaultSettings()
    for key, value in {**DEFAULT_SETTINGS, **(overrides or {})}.items():
        setattr(settings, key, value)
    return settings


class _ClarabelSubproblem:
    """Shared parts of both cut policies.

    Parameters
    ----------
    scenario, cuts
        The problem and its collision cut rows.
    settings
        Optional Clarabel setting overrides (e.g. ``{"direct_solve_method": "faer"}``).
    """

    def __init__(self, scenario: Scenario, cuts: CutSet,
                 settings: Mapping[str, Any] | None = None) -> None:
        self.layout = ConicLayout(scenario, cuts)
        self.settings = make_settings(
            {"direct_solve_method": solve_method(cuts), **(settings or {})}
        )
        self.last_wall_s = 0.0
        """Wall time [s] of the last solve call (update/setup + solve + unpack)."""
        self.last_iterations = 0

    def _finish(self, solver: Any, t0: float) -> SubproblemSolution:
        try:
            sol = solver.solve()
        except Exception as err:  # pyo3 surfaces Rust errors as plain exceptions
            raise SolverError("CLARABEL", f"{type(err).__name__}: {err}") from err
        name = str(sol.status)
        status = STATUS_MAP.get(name, SubproblemStatus.FAILED)
        self.last_iterations = int(sol.iterations)
        solve_time = float(sol.solve_time)
        if status not in (SubproblemStatus.SOLVED, SubproblemStatus.INACCURATE):
            self.last_wall_s = time.perf_counter() - t0
            return SubproblemSolution(status, name, solve_time)
        lay = self.layout
        x = np.asarray(sol.x)
        shape = (lay.scenario.n_vehicles, lay.scenario.horizon.steps, 3)
        p = x[lay.off_p:lay.off_v].reshape(shape)
        v = x[lay.off_v:lay.off_f].reshape(shape)
        f = x[lay.off_f:lay.off_tf].reshape(shape)
        slack = np.maximum(x[lay.off_s:], 0.0)
        self.last_wall_s = time.perf_counter() - t0
        return SubproblemSolution(status, name, solve_time, p, v, f, slack)

    def _new_solver(self, a: sp.csc_matrix, q: np.ndarray, b: np.ndarray,
                    cones: list[Any]) -> Any:
        zero = sp.csc_matrix((self.layout.n_x, self.layout.n_x))
        try:
            return clarabel.DefaultSolver(zero, q, a, b, cones, self.settings)
        except Exception as err:
            raise SolverError("CLARABEL", f"{type(err).__name__}: {err}") from err


class LatestClarabelSubproblem(_ClarabelSubproblem):
    """Cut policy ``latest``: one solver; only cut coefficients and τ change per solve."""

    def __init__(self, scenario: Scenario, cuts: CutSet,
                 settings: Mapping[str, Any] | None = None) -> None:
        super().__init__(scenario, cuts, settings)
        lay = self.layout
        self.a, where, self.b, self.cones = lay.assemble(1 if lay.m else 0)
        self.cut_slots = where[len(lay.vals):]
        self.solver: Any = None

    def solve(self, lins: Sequence[Linearisation], tau: float) -> SubproblemSolution:
        """Solve with the last linearisation (ignored without cuts) and penalty weight τ."""
        t0 = time.perf_counter()
        lay = self.layout
        if lay.m:
            self.a.data[self.cut_slots] = lay.cut_values(lins[-1])
            self.b[lay.n_fixed:] = -lins[-1].target_m
        q = lay.q(tau)
        if (self.solver is None or not hasattr(self.solver, "update")
                or not self.solver.is_data_update_allowed()):
            # The first solve sets up (and equilibrates) with real cut data.
            self.solver = self._new_solver(self.a, q, self.b, self.cones)
        else:
            try:
                self.solver.update(q=q, A=self.a.data, b=self.b)
            except Exception as err:
                raise SolverError("CLARABEL", f"data update: {err}") from err
        return self._finish(self.solver, t0)


class AccumulateClarabelSubproblem(_ClarabelSubproblem):
    """Cut policy ``accumulate``: one cut block per visited linearisation, shared slacks."""

    def solve(self, lins: Sequence[Linearisation], tau: float) -> SubproblemSolution:
        """Solve with every linearisation in ``lins`` stacked, and penalty weight τ."""
        t0 = time.perf_counter()
        lay = self.layout
        n_blocks = len(lins) if lay.m else 0
        a, where, b, cones = lay.assemble(n_blocks)
        if n_blocks:
            a.data[where[len(lay.vals):]] = np.concatenate([lay.cut_values(lin) for lin in lins])
            b[lay.n_fixed:] = -np.concatenate([lin.target_m for lin in lins])
        solver = self._new_solver(a, lay.q(tau), b, cones)
        return self._finish(solver, t0)
