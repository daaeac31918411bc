"""Dynamics elimination for the direct Clarabel backend: fewer variables, a sparser KKT factor.

The conic layout (:class:`planner.backend_clarabel.ConicLayout`) is written over the full
vector ``x = [P, V, F, t_f, t_g, s]``. Most of the dynamics rows only *define* a variable from
its neighbours, so the solver is handed a reduced vector ``y`` instead, with ``x = T y``:

* ``zoh``: ``f_k = (v_{k+1} − v_k) m/ΔT`` for ``k < K−1`` and ``f_{K−1} = 0``;
  ``y = [P, V, t_f, t_g, s]``. The velocity rows and ``f_{K−1} = 0`` hold identically and are
  dropped; the position rows stay.
* ``euler``: additionally ``v_k = (p_{k+1} − p_k)/ΔT`` for ``k < K−1`` (``v_{K−1}`` stays, fixed
  by its boundary row), so ``f_k`` is a second difference of positions;
  ``y = [P, V_{K−1}, t_f, t_g, s]`` and all dynamics rows are dropped.

The reduced problem is the same SOSCP (``T`` is a bijection between its feasible points and the
full problem's), so solutions and objectives agree to solver accuracy. Every cone row keeps its
meaning: it is the full row times ``T``. Measured (Clarabel, QDLDL, one subproblem from the
repulsion start, cvxpy-built forms): per IPM iteration 1.4× faster on the 15-UAV circle swap,
1.7× on a 50-UAV random box and 2.3× on the 50-UAV circle swap, where KKT fill dominates.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from planner.dynamics import force_gains
from planner.scenario import Discretization, Scenario


@dataclass(frozen=True)
class Substitution:
    """``x = T y`` for one scenario.

    Attributes:
        t: ``(n_x, n_y)`` CSR substitution matrix.
        off_s_y: offset of the slack block ``s`` in ``y`` (``s`` is copied unchanged).
        dropped_rows: names of the fixed row blocks that hold identically under ``T``.
    """

    t: sp.csr_matrix
    off_s_y: int
    dropped_rows: frozenset[str]

    @property
    def n_y(self) -> int:
        """Number of reduced variables."""
        return self.t.shape[1]


def substitution(scenario: Scenario, n_cuts: int) -> Substitution:
    """The substitution for ``scenario`` with ``n_cuts`` slack variables.

    Full layout (plan row ``r = i·K + k``, ``R = N·K``): ``P`` at ``3r + axis``, then ``V`` at
    ``3R + …``, ``F`` at ``6R + …``, ``t_f`` at ``9R + r``, ``t_g`` at ``10R + r``, ``s`` at
    ``11R + c``.
    """
    n, k = scenario.n_vehicles, scenario.horizon.steps
    dt = scenario.horizon.dt_s
    r3 = 3 * n * k
    nr = n * k
    euler = scenario.discretization is Discretization.EULER
    _, vel_gain = force_gains(scenario)

    vehicle = np.repeat(np.arange(n), k)
    step = np.tile(np.arange(k), n)
    inner = step < k - 1  # plan rows with a successor
    cur = np.flatnonzero(inner)  # plan row r with k < K−1; its successor is r + 1

    def block3(plan_rows: np.ndarray) -> np.ndarray:
        return (3 * plan_rows[:, None] + np.arange(3)[None, :]).ravel()

    # Velocity in terms of the reduced unknowns: (3R, n_y_v) where the reduced velocity part
    # is either all of V (zoh) or only V_{K−1} (euler, indexed per vehicle).
    if euler:
        last = np.flatnonzero(~inner)  # one per vehicle, in vehicle order
        n_vy = 3 * n
        rows = [block3(cur), block3(cur), block3(last)]
        cols = [block3(cur + 1), block3(cur), r3 + np.arange(3 * n)]
        vals = [np.full(3 * len(cur), 1.0 / dt), np.full(3 * len(cur), -1.0 / dt), np.ones(3 * n)]
        n_y_pv = r3 + n_vy
    else:
        rows, cols, vals = [np.arange(r3)], [r3 + np.arange(r3)], [np.ones(r3)]
        n_y_pv = 2 * r3
    t_v = sp.csr_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(r3, n_y_pv)
    )
    # Force from velocities: f_k = (v_{k+1} − v_k)/g_i for k < K−1, f_{K−1} = 0.
    gain = np.repeat(vel_gain[vehicle[cur]], 3)
    d_v = sp.csr_matrix(
        (
            np.concatenate([1.0 / gain, -1.0 / gain]),
            (
                np.concatenate([block3(cur), block3(cur)]),
                np.concatenate([block3(cur + 1), block3(cur)]),
            ),
        ),
        shape=(r3, r3),
    )
    t_f = (d_v @ t_v).tocsr()
    t_p = sp.csr_matrix((np.ones(r3), (np.arange(r3), np.arange(r3))), shape=(r3, n_y_pv))
    n_rest = 2 * nr + n_cuts
    n_y = n_y_pv + n_rest
    rest = sp.csr_matrix(
        (np.ones(n_rest), (np.arange(n_rest), n_y_pv + np.arange(n_rest))), shape=(n_rest, n_y)
    )

    def widen(m: sp.csr_matrix) -> sp.csr_matrix:
        return sp.hstack([m, sp.csr_matrix((m.shape[0], n_rest))], format="csr")

    t = sp.vstack([widen(t_p), widen(t_v), widen(t_f), rest], format="csr")
    t.sum_duplicates()
    t.sort_indices()
    dropped = {"dyn_v", "f_last"} | ({"dyn_p"} if euler else set())
    return Substitution(t=t, off_s_y=n_y_pv + 2 * nr, dropped_rows=frozenset(dropped))


def expand(
    rows: np.ndarray, cols: np.ndarray, t: sp.csr_matrix
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """COO entries ``(row, col)`` of a matrix over ``x`` mapped to entries over ``y`` by ``T``.

    Returns:
        ``(rows_y, cols_y, factor, src)``, each ``(E,)``: entry ``e`` of ``A·T`` gets
        ``factor[e] · value[src[e]]`` at ``(rows_y[e], cols_y[e])`` (entries may repeat; sum
        them).
    """
    counts = np.diff(t.indptr)[cols]
    src = np.repeat(np.arange(len(cols)), counts)
    starts = np.repeat(t.indptr[cols], counts)
    within = np.arange(len(src)) - np.repeat(np.cumsum(counts) - counts, counts)
    pos = starts + within
    return rows[src], t.indices[pos], t.data[pos], src
