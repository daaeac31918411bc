"""Input limits (issue 12, items 9–13, 15, 16, 20): names, sizes, magnitudes, work estimates,
the time limit in every phase, and plan.json read with the scenario's discipline.

Each refusal is a :class:`ScenarioError` / :class:`PlanFileError` / :class:`WorkLimitError`
with one line naming the field, raised before any solve, sample or replay.
"""

from __future__ import annotations

import contextlib
import copy
import json
import subprocess
import sys
import time
import tracemalloc
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from planner import PlanResult, PlanStatus, limits, load_scenario, plan, scenario_from_dict
from planner.errors import OptionError, PlanFileError, ScenarioError, WorkLimitError
from planner.limits import estimate_work
from planner.plan import Method
from planner.plan_schema import PlanDoc
from planner.scenario import Backend, Discretization
from planner.trajectory import SwarmTrajectory

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from scenarios import FAMILIES, MODELS, circle_swap, make  # noqa: E402

_GOOD: dict[str, Any] = {
    "name": "limits",
    "separation_m": 5.0,
    "horizon": {"steps": 10, "dt_s": 1.0},
    "bounds_m": {"min": [-20.0, -20.0, 0.0], "max": [20.0, 20.0, 20.0]},
    "home": {"lat_deg": 47.4, "lon_deg": 8.5, "alt_m": 488.0},
    "vehicles": [
        {"id": "a", "start_m": [-10.0, 0.0, 5.0], "goal_m": [10.0, 0.0, 5.0]},
        {"id": "b", "start_m": [10.0, 8.0, 5.0], "goal_m": [-10.0, 8.0, 5.0]},
    ],
}


def good() -> dict[str, Any]:
    return copy.deepcopy(_GOOD)


def _set(doc: dict[str, Any], path: tuple[str | int, ...], value: Any) -> dict[str, Any]:
    node: Any = doc
    for part in path[:-1]:
        node = node[part]
    node[path[-1]] = value
    return doc


#: Most memory a refused document may allocate while being refused [bytes]: far below what
#: building any swarm it describes would take (measured: ≤ 0.2 MB for every case here).
REFUSAL_MEMORY_BYTES = 16 * 2**20


class _Peak:
    bytes = 0


@contextlib.contextmanager
def peak_allocation() -> Iterator[_Peak]:
    """The peak Python allocation [bytes] inside the block (tracemalloc)."""
    peak = _Peak()
    tracemalloc.start()
    try:
        yield peak
    finally:
        peak.bytes = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()


def _refused(doc: Any) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(doc)
    message = str(info.value)
    assert message.splitlines() == [message]
    return info.value


def _swarm(n: int, steps: int = 10, dt_s: float = 1.0) -> dict[str, Any]:
    """A valid-looking document with ``n`` vehicles on a grid (only the schema matters)."""
    doc = good()
    doc["horizon"] = {"steps": steps, "dt_s": dt_s}
    side = int(np.ceil(np.sqrt(n)))
    doc["bounds_m"] = {"min": [0.0, 0.0, 0.0], "max": [10.0 * side, 10.0 * side, 20.0]}
    doc["vehicles"] = [
        {
            "id": f"v{i}",
            "start_m": [10.0 * (i % side), 10.0 * (i // side), 5.0],
            "goal_m": [10.0 * (i % side), 10.0 * (i // side), 15.0],
        }
        for i in range(n)
    ]
    return doc


# -- item 9 and 16: names and ids are names, not paths ------------------------------------------


@pytest.mark.parametrize("name", [".", "..", "...", "." * 64])
@pytest.mark.parametrize("field", ["name", "id"])
def test_dot_names_are_refused(field: str, name: str) -> None:
    path = ("name",) if field == "name" else ("vehicles", 1, "id")
    err = _refused(_set(good(), path, name))
    assert err.field == ("name" if field == "name" else "vehicles[1].id")
    assert "path component" in err.reason


@pytest.mark.parametrize("name", ["../x", "a/b", "/abs", "a\\b", "x\x00", "~", "a b"])
def test_path_like_names_are_refused(name: str) -> None:
    assert _refused(_set(good(), ("name",), name)).field == "name"
    assert _refused(_set(good(), ("vehicles", 0, "id"), name)).field == "vehicles[0].id"


def test_name_and_id_length() -> None:
    longest = "n" * limits.MAX_NAME_LENGTH
    sc = scenario_from_dict(_set(_set(good(), ("name",), longest), ("vehicles", 0, "id"), longest))
    assert sc.name == longest and sc.ids[0] == longest
    for path, field in ((("name",), "name"), (("vehicles", 0, "id"), "vehicles[0].id")):
        err = _refused(_set(good(), path, "n" * 300))
        assert err.field == field and "at most 64 characters" in err.reason
    for fine in ("a.b", ".hidden", "uav-1_x"):
        assert scenario_from_dict(_set(good(), ("name",), fine)).name == fine


def test_cli_dot_dot_name_writes_nothing(tmp_path: Path) -> None:
    """The original finding: ``name: ..`` with no ``-o`` wrote ./plan.json."""
    work = tmp_path / "work"
    work.mkdir()
    path = work / "dots.yaml"
    path.write_text(yaml.safe_dump(_set(good(), ("name",), "..")), encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, "-m", "dcaswarm", "plan", str(path)],
        cwd=work,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and f"{path}: name:" in lines[0], proc.stderr
    assert sorted(p.name for p in work.iterdir()) == ["dots.yaml"]
    assert not (tmp_path / "plan.json").exists()


# -- item 11: sizes ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("doc", "field", "reason"),
    [
        (lambda: _swarm(limits.MAX_VEHICLES + 1), "vehicles", "at most 200 items"),
        (lambda: _swarm(10_000), "vehicles", "at most 200 items"),
        (lambda: _swarm(2, steps=limits.MAX_STEPS + 1), "horizon.steps", "less than or equal"),
        (lambda: _swarm(2, steps=200_000), "horizon.steps", "less than or equal to 1000"),
        (lambda: _swarm(2, steps=10**6), "horizon.steps", "less than or equal to 1000"),
        (lambda: _swarm(100, steps=201), "horizon.steps", "20,100 plan points"),
        (lambda: _swarm(200, steps=41), "horizon.steps", "8,200 plan points"),
        (lambda: _swarm(2, steps=10, dt_s=500.0), "horizon.dt_s", "4500 s is above the limit"),
        (lambda: _swarm(2, steps=10, dt_s=1e6), "horizon.dt_s", "less than or equal to 3600"),
        (lambda: _swarm(2, steps=10, dt_s=1e-4), "horizon.dt_s", "below the smallest"),
    ],
)
def test_size_limits(doc: Any, field: str, reason: str) -> None:
    document = doc()
    with peak_allocation() as peak:
        err = _refused(document)
    # refused up front, before anything of the swarm's size is allocated (measured: ≤ 0.2 MB)
    assert peak.bytes < REFUSAL_MEMORY_BYTES
    assert err.field == field
    assert reason in err.reason


def test_limits_admit_the_benchmarks_and_missions() -> None:
    """Every shipped mission and benchmark scenario (up to 100 UAVs, K = 40) is within the
    limits, and its streams at 400 Hz and replay at 240 Hz are too."""
    scenarios = [load_scenario(p) for p in sorted((ROOT / "missions").glob("*.yaml"))]
    scenarios += [
        scenario_from_dict(make(family, n, model=model))
        for family in FAMILIES
        for model in MODELS
        for n in (5, 15, 25, 50, 100)
    ]
    for sc in scenarios:
        est = estimate_work(sc, 400.0, 240.0)
        assert est.stream_samples <= limits.MAX_STREAM_SAMPLES
    assert max(sc.n_vehicles for sc in scenarios) == 100


def test_cli_huge_swarm_is_refused_fast(tmp_path: Path) -> None:
    path = tmp_path / "big.json"
    path.write_text(json.dumps(_swarm(2000)), encoding="utf-8")
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", "dcaswarm", "plan", str(path), "-o", str(out), "--time-limit", "5"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert not out.exists()  # refused before the first stage: nothing written
    assert proc.stderr.splitlines() == [proc.stderr.strip()]
    assert f"{path}: vehicles: " in proc.stderr and "at most 200" in proc.stderr
    assert not out.exists()


# -- item 15: magnitudes -----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("path", "value", "field", "reason"),
    [
        (("vehicles", 0, "start_m"), [1e308, 0.0, 5.0], "vehicles[0].start_m[0]", "100000"),
        (("vehicles", 1, "goal_m"), [0.0, -2e5, 5.0], "vehicles[1].goal_m[1]", "-100000"),
        (("bounds_m", "max"), [20.0, 20.0, 1e308], "bounds_m.max[2]", "less than or equal"),
        (("bounds_m", "min"), [-1e6, -20.0, 0.0], "bounds_m.min[0]", "greater than or equal"),
        (
            ("vehicles", 0, "origin_enu_m"),
            [0.0, 0.0, 1e308],
            "vehicles[0].origin_enu_m[2]",
            "less than or equal",
        ),
        (("home", "alt_m"), 1e308, "home.alt_m", "less than or equal to 10000"),
        (("home", "alt_m"), -1000.0, "home.alt_m", "greater than or equal to -500"),
        (("vehicle_defaults",), {"mass_kg": 1e-6}, "vehicle_defaults.mass_kg", "below the small"),
        (("vehicles", 1, "mass_kg"), 1e-300, "vehicles[1].mass_kg", "below the smallest"),
        (("vehicle_defaults",), {"mass_kg": 1e5}, "vehicle_defaults.mass_kg", "less than"),
        (("vehicle_defaults",), {"max_force_n": 1e300}, "vehicle_defaults.max_force_n", "less"),
        (("vehicles", 0, "max_speed_m_s"), 1e4, "vehicles[0].max_speed_m_s", "less than"),
        (("separation_m",), 1e300, "separation_m", "less than or equal"),
        (("weights",), {"force": 1e300}, "weights.force", "less than or equal"),
        (("weights",), {"goal_per_step": 1e7}, "weights.goal_per_step", "less than"),
        (("planner",), {"tau_max": 1e300}, "planner.tau_max", "less than or equal"),
        (("planner",), {"tau0": 1e10}, "planner.tau0", "less than or equal"),
        (("planner",), {"mu": 1e300}, "planner.mu", "less than or equal"),
        (("planner",), {"epsilon": 1e300}, "planner.epsilon", "less than or equal"),
        (("planner",), {"margin_m": 1e300}, "planner.margin_m", "less than or equal"),
        (("planner",), {"max_iterations": 10**9}, "planner.max_iterations", "less than"),
    ],
)
def test_magnitude_limits(path: tuple[str | int, ...], value: Any, field: str, reason: str) -> None:
    err = _refused(_set(good(), path, value))
    assert err.field == field
    assert reason in err.reason


def test_magnitudes_at_the_limits_plan_finite_numbers() -> None:
    """At the largest accepted coordinates the plan and its JSON stay finite."""
    big = limits.MAX_COORDINATE_M
    doc = good()
    doc["bounds_m"] = {
        "min": [big - 40.0, -big, limits.MIN_HOME_ALT_M],
        "max": [big, -big + 40.0, limits.MIN_HOME_ALT_M + 20.0],
    }
    doc["home"]["alt_m"] = limits.MAX_HOME_ALT_M
    low = limits.MIN_HOME_ALT_M + 5.0
    west, east, y = big - 30.0, big - 10.0, -big + 20.0
    doc["vehicles"] = [
        {"id": "a", "start_m": [west, y, low], "goal_m": [east, y, low]},
        {"id": "b", "start_m": [east, y + 8.0, low], "goal_m": [west, y + 8.0, low]},
    ]
    result = plan(scenario_from_dict(doc))
    assert result.has_trajectories
    json.dumps(result.to_dict(), allow_nan=False)


# -- item 10 and 12: huge integers and deep nesting through every reader -----------------------


def _doc_text(fmt: str, placeholder_value: str, path: tuple[str | int, ...]) -> str:
    doc = _set(good(), path, "@@RAW@@")
    text = json.dumps(doc) if fmt == "json" else yaml.safe_dump(doc)
    token = '"@@RAW@@"' if fmt == "json" else "'@@RAW@@'"
    if token not in text:
        token = "@@RAW@@"
    return text.replace(token, placeholder_value)


@pytest.mark.parametrize("fmt", ["json", "yaml"])
@pytest.mark.parametrize(
    ("raw", "path", "reason"),
    [
        ("9" * 5000, ("separation_m",), "unreadable number"),
        ("9" * 5000, ("horizon", "steps"), "unreadable number"),
        ("9" * 4000, ("horizon", "steps"), "less than or equal to 1000"),
        ("9" * 400, ("separation_m",), "valid number"),
        ("-" + "9" * 400, ("vehicles", 0, "start_m", 0), "valid number"),
        ("[" * 200 + "]" * 200, ("home",), "nested more than 32 levels"),
        ("[" * 100_000 + "]" * 100_000, ("planner",), "not valid YAML/JSON"),
    ],
)
def test_huge_numbers_and_deep_nesting_in_scenario_files(
    tmp_path: Path, fmt: str, raw: str, path: tuple[str | int, ...], reason: str
) -> None:
    file = tmp_path / f"s.{fmt}"
    file.write_text(_doc_text(fmt, raw, path), encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(file)
    message = str(info.value)
    assert message.splitlines() == [message]
    assert message.startswith(f"{file}: ")
    assert reason in message


def test_yaml_alias_bomb_is_refused(tmp_path: Path) -> None:
    lines = ["a0: &a0 [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]"]
    lines += [f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 10)]
    file = tmp_path / "laughs.yaml"
    file.write_text("\n".join(lines) + "\n" + yaml.safe_dump(good()), encoding="utf-8")
    with peak_allocation() as peak, pytest.raises(ScenarioError) as info:
        load_scenario(file)
    assert peak.bytes < REFUSAL_MEMORY_BYTES  # 10^10 values were never built
    assert "more than 5,000,000 values" in info.value.reason


# -- item 20: duplicate keys -------------------------------------------------------------------

_DUP_YAML = {
    "top": "separation_m: 5.0\nseparation_m: 0.001\n",
    "nested": "separation_m: 5.0\nhorizon: {steps: 10, dt_s: 1.0, dt_s: 0.5}\n",
    "block": "separation_m: 5.0\nhorizon:\n  steps: 10\n  dt_s: 1.0\n  steps: 12\n",
}


@pytest.mark.parametrize("case", sorted(_DUP_YAML))
def test_duplicate_keys_in_yaml_are_refused(tmp_path: Path, case: str) -> None:
    rest = {k: v for k, v in good().items() if k not in ("separation_m", "horizon")}
    if case == "top":
        rest["horizon"] = good()["horizon"]
    file = tmp_path / "dup.yaml"
    file.write_text(_DUP_YAML[case] + yaml.safe_dump(rest), encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(file)
    assert "duplicate key" in info.value.reason
    assert str(info.value).startswith(f"{file}: ")


@pytest.mark.parametrize(
    ("old", "new"),
    [
        ('"separation_m": 5.0', '"separation_m": 5.0, "separation_m": 0.001'),
        ('"dt_s": 1.0', '"dt_s": 1.0, "dt_s": 0.5'),
        ('"id": "a"', '"id": "a", "id": "z"'),
    ],
)
def test_duplicate_keys_in_json_are_refused(tmp_path: Path, old: str, new: str) -> None:
    text = json.dumps(good())
    assert old in text
    file = tmp_path / "dup.json"
    file.write_text(text.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(file)
    assert "duplicate key" in info.value.reason
    assert str(info.value).splitlines() == [str(info.value)]


# -- item 11: work after planning --------------------------------------------------------------


def test_estimate_matches_the_streams() -> None:
    sc = load_scenario(ROOT / "missions" / "demo_3.yaml")
    result = plan(sc)
    traj = SwarmTrajectory.from_plan(result)
    for rate in (1.0, 7.0, 20.0, 400.0):
        est = estimate_work(sc, rate, 240.0, replays=3, settle_s=2.0)
        streams = traj.sample(rate)
        assert est.samples_per_vehicle == len(streams[0].t_s)
        assert est.stream_samples == sum(len(s.t_s) for s in streams)
        assert est.physics_steps == int(np.ceil((sc.horizon.duration_s + 2.0) * 240.0 - 1e-9))
        assert est.physics_vehicle_steps == 3 * sc.n_vehicles * est.physics_steps
        assert est.stream_bytes > 0


def _long(n: int) -> Any:
    return scenario_from_dict(_swarm(n, steps=8, dt_s=500.0))


def test_estimate_refuses_too_many_samples_and_physics_steps() -> None:
    sc = _long(3)  # 3500 s
    assert sc.horizon.duration_s == 3500.0
    with pytest.raises(WorkLimitError) as info:
        estimate_work(sc, 400.0, 240.0)  # 3 × 1.4 M samples
    err = info.value
    assert err.option == "rate_hz" and "setpoint samples" in err.reason
    assert err.estimate.stream_samples == 3 * 1_400_001
    assert str(err).splitlines() == [str(err)]
    assert estimate_work(sc, 20.0, 240.0).physics_vehicle_steps == 3 * 840_000
    with pytest.raises(WorkLimitError) as info:
        estimate_work(sc, 20.0, 240.0, replays=2)
    assert info.value.option == "physics_hz" and "vehicle-steps" in info.value.reason
    for kwargs in (
        {"rate_hz": float("nan")},
        {"physics_hz": 0.0},
        {"replays": 0},
        {"settle_s": -1.0},
        {"settle_s": float("inf")},
    ):
        args = {"rate_hz": 20.0, "physics_hz": 240.0, **kwargs}
        with pytest.raises(WorkLimitError):
            estimate_work(sc, **args)


def test_sampling_refuses_before_allocating() -> None:
    n, k = 3, 2
    zeros = np.zeros((n, k, 3))
    traj = SwarmTrajectory(
        ["a", "b", "c"], 3600.0, Discretization.ZOH, zeros, zeros, zeros, np.ones(n)
    )
    with pytest.raises(WorkLimitError) as info:
        traj.sample(400.0)
    assert "above the limit" in info.value.reason
    assert len(traj.sample(1.0)[0].t_s) == 3601


# -- item 11: the time limit holds in every phase ----------------------------------------------


def test_time_limit_holds_on_a_60_vehicle_swap() -> None:
    sc = scenario_from_dict(circle_swap(60, model="default"))
    result = plan(sc, time_limit_s=2.0)
    assert result.status is PlanStatus.TIME_LIMIT
    assert result.solver_info.time_limit_s == 2.0
    assert result.solver_info.time_limit_phase
    json.dumps(result.to_dict(), allow_nan=False)


def test_time_limit_in_the_warm_start_gives_an_empty_time_limit_plan() -> None:
    sc = scenario_from_dict(circle_swap(60, model="default"))
    result = plan(sc, time_limit_s=1e-6)
    assert result.status is PlanStatus.TIME_LIMIT
    assert result.solver_info.time_limit_phase == "warm start"
    assert result.trajectories == () and not result.flyable
    assert PlanResult.from_dict(json.loads(json.dumps(result.to_dict()))).status is (
        PlanStatus.TIME_LIMIT
    )


@pytest.mark.parametrize("backend", ["clarabel", "cvxpy"])
def test_subproblem_gets_the_remaining_time(backend: str) -> None:
    from planner.cuts import CutSet
    from planner.dca import initial_guess
    from planner.subproblem import SubproblemStatus, make_subproblem

    sc = load_scenario(ROOT / "missions" / "paper_5.yaml")
    options = sc.planner.model_copy(update={"backend": Backend(backend)})
    sc = sc.model_copy(update={"planner": options})
    cuts = CutSet(sc, intersample=True)
    p = initial_guess(sc)
    from planner.cuts import straight_line_state

    v, f = straight_line_state(p, sc.horizon.dt_s)
    lin = cuts.linearise(p, v, f)
    sub = make_subproblem(sc, cuts)
    assert sub.solve([lin], 1.0).status is SubproblemStatus.SOLVED
    assert sub.solve([lin], 1.0, time_limit_s=1e-3).status is SubproblemStatus.TIME_LIMIT
    assert sub.solve([lin], 1.0).status is SubproblemStatus.SOLVED  # the limit is lifted again


def test_micp_build_past_the_deadline_is_a_time_limit() -> None:
    from planner import micp

    sc = load_scenario(ROOT / "missions" / "demo_3.yaml")
    data = micp._payload(sc, 5.0, 2, 1e-4)
    data["deadline_epoch_s"] = time.time() - 1.0
    out = micp._solve_in_process(data)
    assert out["scip_status"] == "timelimit" and out["p"] is None
    assert "built" in out["reason"]


@pytest.mark.parametrize(
    ("kwargs", "option", "needle"),
    [
        ({"time_limit_s": 1e300}, "time_limit_s", "at most 1e+06 s"),
        ({"time_limit_s": float("nan")}, "time_limit_s", "must be positive"),
        ({"method": Method.MICP, "micp_levels": 30}, "levels", "from 2 to 5"),
        ({"method": Method.MICP, "time_limit_s": 1e300}, "time_limit_s", "at most"),
    ],
)
def test_planning_options_are_bounded(kwargs: dict[str, Any], option: str, needle: str) -> None:
    sc = load_scenario(ROOT / "missions" / "demo_3.yaml")
    with pytest.raises(OptionError) as info:
        plan(sc, **kwargs)
    assert info.value.option == option and needle in info.value.reason


def test_micp_size_is_estimated_and_refused(monkeypatch: pytest.MonkeyPatch) -> None:
    import planner.micp as micp

    def never(*_args: object) -> None:
        raise AssertionError("the model was built: the size check came too late")

    monkeypatch.setattr(micp, "_payload", never)  # refused before building anything
    sc = scenario_from_dict(circle_swap(60, model="paper"))  # 1,770 pairs × 28 steps × 6
    with pytest.raises(WorkLimitError) as info:
        plan(sc, Method.MICP, time_limit_s=5.0)
    assert info.value.option == "method"
    assert "297,360 binaries, above the limit 200,000" in info.value.reason
    assert limits.check_micp_size(15, 30, 2) == 17_640  # paper_15's cube MICP fits


# -- item 13: plan.json fields -----------------------------------------------------------------


@pytest.fixture(scope="module")
def plan_doc() -> dict[str, Any]:
    return plan(load_scenario(ROOT / "missions" / "demo_3.yaml")).to_dict()


_PLAN_CASES: list[tuple[str, Any, str]] = [
    ("iterations-inf", lambda d: d.update(iterations="@@1e999@@"), "iterations: input should"),
    ("iterations-float", lambda d: d.update(iterations=1.5), "iterations: input should"),
    ("iterations-huge", lambda d: d.update(iterations=10**30), "iterations: input should"),
    ("iterations-neg", lambda d: d.update(iterations=-1), "iterations: input should"),
    ("iterations-missing", lambda d: d.pop("iterations"), "iterations: required"),
    ("wall-str", lambda d: d.update(wall_time_s="abc"), "wall_time_s: input should"),
    ("wall-nan", lambda d: d.update(wall_time_s="@@NaN@@"), "wall_time_s: input should"),
    ("method", lambda d: d.update(method="rrt"), "method: input should be 'dca' or 'micp'"),
    ("status", lambda d: d.update(status="flying"), "status: input should"),
    ("feasible", lambda d: d.update(feasible="yes"), "feasible: input should"),
    ("objective", lambda d: d.update(objective=[1, 2]), "objective: input should"),
    ("history-entry", lambda d: d["history"].__setitem__(0, "x"), "history[0]: input"),
    ("history-tau", lambda d: d["history"][0].update(tau="abc"), "history[0].tau: input"),
    ("history-extra", lambda d: d["history"][0].update(colour=1), "history[0].colour: unknown"),
    ("history-list", lambda d: d.update(history={"a": 1}), "history: input should"),
    ("solver-info", lambda d: d.update(solver_info=[1, 2]), "solver_info: input should"),
    (
        "solver-info-inf",
        lambda d: d["solver_info"].update(x=["@@1e999@@"]),
        "solver_info: holds a non-finite number",
    ),
    (
        "solver-info-int",
        lambda d: d["solver_info"].update(x={"y": 2**64}),
        "solver_info: holds an integer beyond",
    ),
    (
        "solver-info-typed",
        lambda d: d["solver_info"].update(resolves="3"),
        "solver_info.resolves: input should be a valid integer",
    ),
    (
        "solver-info-enum",
        lambda d: d["solver_info"].update(coupling="ring"),
        "solver_info.coupling: input should be 'joint', 'split' or 'auto'",
    ),
    (
        "solver-info-negative",
        lambda d: d["solver_info"].update(initial_point_s=-1.0),
        "solver_info.initial_point_s: input should be greater than or equal to 0",
    ),
    ("vehicles-dict", lambda d: d.update(vehicles={"a": 1}), "vehicles: input should"),
    (
        "position-short",
        lambda d: d["vehicles"][0]["position_m"].__setitem__(3, [1.0, 2.0]),
        "vehicles[0].position_m[3]",
    ),
    (
        "position-huge",
        lambda d: d["vehicles"][1]["position_m"][2].__setitem__(0, 1e308),
        "vehicles[1].position_m[2][0]: input should be less than or equal",
    ),
    (
        "force-str",
        lambda d: d["vehicles"][2]["force_n"][0].__setitem__(1, "0"),
        "vehicles[2].force_n[0][1]",
    ),
    ("rows", lambda d: d["vehicles"][0]["velocity_m_s"].pop(), "vehicles[0].velocity_m_s: 19 rows"),
    ("id", lambda d: d["vehicles"][1].update(id="x"), "vehicles[1].id: 'x' is not"),
    ("count", lambda d: d["vehicles"].pop(), "vehicles: 2 trajectories for 3 vehicles"),
    ("dt", lambda d: d.update(dt_s=2.0), "dt_s: differs from scenario"),
    ("discretization", lambda d: d.update(discretization="euler"), "discretization: differs"),
    ("scenario", lambda d: d["scenario"].update(separation_m=-1.0), "scenario.separation_m:"),
    ("scenario-name", lambda d: d["scenario"].update(name=".."), "scenario.name:"),
    ("format", lambda d: d.update(format="dcaswarm-plan/9"), "not a dcaswarm-plan/1 document"),
]


@pytest.mark.parametrize(
    ("mutate", "needle"), [pytest.param(m, n, id=i) for i, m, n in _PLAN_CASES]
)
def test_bad_plan_fields_are_refused(
    tmp_path: Path, plan_doc: dict[str, Any], mutate: Any, needle: str
) -> None:
    doc = copy.deepcopy(plan_doc)
    mutate(doc)
    text = json.dumps(doc).replace('"@@', "").replace('@@"', "")
    file = tmp_path / "plan.json"
    file.write_text(text, encoding="utf-8")
    with pytest.raises(PlanFileError) as info:
        PlanResult.load(tmp_path)
    message = str(info.value)
    assert message.splitlines() == [message]
    assert message.startswith(f"{file}: ")
    assert needle in info.value.reason, info.value.reason


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ('"iterations": ', '"iterations": 1, "iterations": ', "duplicate key 'iterations'"),
        ('"iterations": ', '"iterations": ' + "9" * 5000 + ', "x": ', "unreadable number"),
        (
            '"solver_info": ',
            '"solver_info": ' + "[" * 100 + "]" * 100 + ', "y": ',
            "nested more than 32 levels",
        ),
        (
            '"solver_info": ',
            '"solver_info": ' + "[" * 100_000 + "]" * 100_000 + ', "y": ',
            "not valid YAML/JSON",
        ),
    ],
)
def test_plan_file_text_is_read_with_the_document_rules(
    tmp_path: Path, plan_doc: dict[str, Any], old: str, new: str, needle: str
) -> None:
    text = json.dumps(plan_doc)
    assert old in text
    (tmp_path / "plan.json").write_text(text.replace(old, new, 1), encoding="utf-8")
    with pytest.raises(PlanFileError) as info:
        PlanResult.load(tmp_path / "plan.json")
    assert needle in info.value.reason
    assert str(info.value).splitlines() == [str(info.value)]


def test_plan_round_trip_and_unknown_top_level_fields(
    tmp_path: Path, plan_doc: dict[str, Any]
) -> None:
    doc = copy.deepcopy(plan_doc)
    doc["added_later"] = {"anything": [1, 2]}  # the format only ever adds fields
    loaded = PlanResult.from_dict(doc)
    assert loaded.to_dict() == plan_doc
    (tmp_path / "plan.json").write_text(json.dumps(plan_doc), encoding="utf-8")
    assert PlanResult.load(tmp_path).to_dict() == plan_doc


def test_plan_schema_literals_match_the_enums() -> None:
    fields = PlanDoc.model_fields
    assert set(fields["method"].annotation.__args__) == {m.value for m in Method}
    assert set(fields["status"].annotation.__args__) == {s.value for s in PlanStatus}
    assert set(fields["discretization"].annotation.__args__[0].__args__) == {
        d.value for d in Discretization
    }
