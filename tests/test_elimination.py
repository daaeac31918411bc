"""The dynamics elimination: ``x = T y`` meets the rows it drops for *every* reduced vector y."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from planner import load_scenario, scenario_from_dict
from planner.backend_clarabel import ConicLayout
from planner.cuts import CutSet
from planner.dynamics import force_gains
from planner.elimination import expand, substitution
from planner.scenario import Scenario

ROOT = Path(__file__).resolve().parents[1]
#: Exactness of the substitution [m, m/s, N]: only floating-point rounding.
TOL = 1e-9


def _scenario(discretization: str, mass_kg: float = 1.0) -> Scenario:
    sc = load_scenario(ROOT / "missions" / "paper_5.yaml")
    doc = sc.model_dump(mode="json")
    doc["discretization"] = discretization
    for v in doc["vehicles"]:
        v["mass_kg"] = mass_kg * (1.0 + 0.5 * (v["id"] == "uav2"))
    return scenario_from_dict(doc)


def _unpack(sc: Scenario, x: np.ndarray):
    r3 = 3 * sc.n_vehicles * sc.horizon.steps
    shape = (sc.n_vehicles, sc.horizon.steps, 3)
    return x[:r3].reshape(shape), x[r3 : 2 * r3].reshape(shape), x[2 * r3 : 3 * r3].reshape(shape)


@pytest.mark.parametrize("discretization", ["zoh", "euler"])
def test_substituted_states_meet_the_dropped_rows(discretization: str) -> None:
    sc = _scenario(discretization, mass_kg=1.7)
    sub = substitution(sc, n_cuts=4)
    y = np.random.default_rng(3).normal(scale=10.0, size=sub.n_y)
    p, v, f = _unpack(sc, sub.t @ y)
    _, vel_gain = force_gains(sc)
    dt = sc.horizon.dt_s
    # velocity rows and f[K-1] = 0 hold identically in both models
    rv = v[:, 1:] - v[:, :-1] - vel_gain[:, None, None] * f[:, :-1]
    assert np.abs(rv).max() < TOL
    assert np.abs(f[:, -1]).max() == 0.0
    rp = p[:, 1:] - p[:, :-1] - dt * v[:, :-1]
    if discretization == "euler":
        assert sub.dropped_rows == {"dyn_v", "dyn_p", "f_last"}
        assert np.abs(rp).max() < TOL
        assert (
            sub.n_y
            == 3 * sc.n_vehicles * (sc.horizon.steps + 1) + 2 * sc.n_vehicles * sc.horizon.steps + 4
        )
    else:
        assert sub.dropped_rows == {"dyn_v", "f_last"}
        assert np.abs(rp).max() > 1.0  # zoh keeps its position rows as constraints
    # the slacks are copied unchanged
    assert np.array_equal((sub.t @ y)[-4:], y[sub.off_s_y :])


def test_expand_maps_a_matrix_through_t() -> None:
    sc = _scenario("euler")
    sub = substitution(sc, n_cuts=0)
    rng = np.random.default_rng(5)
    n_x = sub.t.shape[0]
    rows = rng.integers(0, 7, 40)
    cols = rng.integers(0, n_x, 40)
    vals = rng.normal(size=40)
    r, c, factor, src = expand(rows, cols, sub.t)
    got = np.zeros((7, sub.n_y))
    np.add.at(got, (r, c), factor * vals[src])
    dense = np.zeros((7, n_x))
    np.add.at(dense, (rows, cols), vals)
    assert np.allclose(got, dense @ sub.t.toarray(), atol=1e-12)


@pytest.mark.parametrize("discretization", ["zoh", "euler"])
def test_layout_has_fewer_variables_and_rows(discretization: str) -> None:
    sc = _scenario(discretization)
    cuts = CutSet(sc, intersample=discretization == "zoh")
    lay = ConicLayout(sc, cuts)
    n, k = sc.n_vehicles, sc.horizon.steps
    full = 11 * n * k + len(cuts)
    eliminated = 3 * n * k + (3 * n * (k - 1) if discretization == "euler" else 0)
    assert lay.n_x == full - eliminated
    # zero cone: boundary rows (4·3N) plus the position dynamics that zoh keeps
    kept_dyn = 3 * n * (k - 1) if discretization == "zoh" else 0
    assert lay.cones[0].__class__.__name__ == "ZeroConeT"
    # nonnegative: box (6NK; with zoh also 6N(K-1) on the arcs' middle points), t_f ≤ F_max
    # (NK), s ≥ 0; then three SOC(4) per plan row
    box = 6 * n * k + (6 * n * (k - 1) if discretization == "zoh" else 0)
    assert lay.n_fixed == 12 * n + kept_dyn + box + n * k + len(cuts) + 12 * n * k
