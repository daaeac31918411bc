"""Scenario validation: every bad document is refused with one line naming the field path.

The contract: unknown keys, wrong types/shapes, non-positive physical quantities, duplicate ids,
an empty swarm, positions outside the geofence, starts/goals closer than the separation, goals out
of reach, boundary speeds above the limit, bad bounds, tau_max < tau0, unknown enum values and
files that are not YAML/JSON all raise :class:`ScenarioError` with ``.field`` and ``.reason``;
nothing else ever escapes ``scenario_from_dict``.
"""

from __future__ import annotations

import copy
import json
import math
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner.errors import ScenarioError
from planner.scenario import Scenario, load_scenario, scenario_from_dict

MISSION_FILES = sorted((Path(__file__).resolve().parent.parent / "missions").glob("*.y*ml"))

_BASE_DOC: dict[str, Any] = {
    "name": "base-doc",
    "separation_m": 5.0,
    "horizon": {"steps": 10, "dt_s": 1.0},
    "discretization": "zoh",
    "bounds_m": {"min": [-20.0, -20.0, 0.0], "max": [20.0, 20.0, 20.0]},
    "weights": {"force": 1.0, "goal_per_step": 0.1},
    "vehicle_defaults": {"mass_kg": 1.2, "max_speed_m_s": 4.0, "max_force_n": 2.0},
    "home": {"lat_deg": 47.397742, "lon_deg": 8.545594, "alt_m": 488.0},
    "planner": {
        "tau0": 1.0,
        "mu": 1.5,
        "tau_max": 1.0e4,
        "epsilon": 1.0e-3,
        "max_iterations": 200,
        "cuts": "latest",
    },
    "vehicles": [
        {"id": "a", "start_m": [-10.0, 0.0, 5.0], "goal_m": [10.0, 0.0, 5.0]},
        {
            "id": "b",
            "start_m": [10.0, 8.0, 5.0],
            "goal_m": [-10.0, 8.0, 5.0],
            "mass_kg": 2.5,
            "max_speed_m_s": 3.0,
            "max_force_n": 1.5,
        },
        {
            "id": "c",
            "start_m": [0.0, -10.0, 10.0],
            "goal_m": [0.0, 10.0, 10.0],
            "start_velocity_m_s": [1.0, 0.0, 0.0],
            "goal_velocity_m_s": [0.0, 0.5, 0.0],
        },
    ],
}


def base_doc() -> dict[str, Any]:
    """A fresh copy of a valid document that spells out every section."""
    return copy.deepcopy(_BASE_DOC)


@pytest.fixture
def doc() -> dict[str, Any]:
    return base_doc()


# --------------------------------------------------------------------------------------------
# Mutation helpers: each returns a function that edits a document in place (or replaces it)
# --------------------------------------------------------------------------------------------

Path_ = tuple[str | int, ...]
Mutation = Callable[[Any], Any]


def _parent(doc: Any, path: Path_) -> Any:
    node = doc
    for part in path[:-1]:
        node = node[part]
    return node


def set_(path: Path_, value: Any) -> Mutation:
    def mutate(doc: Any) -> None:
        _parent(doc, path)[path[-1]] = value

    return mutate


def delete(path: Path_) -> Mutation:
    def mutate(doc: Any) -> None:
        del _parent(doc, path)[path[-1]]

    return mutate


class _Replaced:
    """Returned by a mutation that swaps the whole document (None included) for another value."""

    def __init__(self, value: Any) -> None:
        self.value = copy.deepcopy(value)


def replace_doc(value: Any) -> Mutation:
    return lambda _doc: _Replaced(value)


def both(*mutations: Mutation) -> Mutation:
    def mutate(doc: Any) -> None:
        for m in mutations:
            m(doc)

    return mutate


def apply(mutation: Mutation) -> Any:
    doc = base_doc()
    out = mutation(doc)
    return out.value if isinstance(out, _Replaced) else doc


# (id, mutation, expected field path, expected substring of the reason)
BAD_CASES: list[tuple[str, Mutation, str, str]] = [
    # unknown keys, at every level
    ("unknown-top", set_(("colour",), "red"), "colour", "unknown key"),
    ("unknown-horizon", set_(("horizon", "stpes"), 10), "horizon.stpes", "unknown key"),
    ("unknown-planner", set_(("planner", "cut"), "latest"), "planner.cut", "unknown key"),
    ("unknown-vehicle", set_(("vehicles", 1, "colour"), "red"), "vehicles[1].colour", "unknown"),
    ("unknown-home", set_(("home", "alt"), 1.0), "home.alt", "unknown key"),
    ("unknown-key-newline", set_(("vehicles", 0, "a\nb"), 1), "vehicles[0]['a\\nb']", "unknown"),
    ("unknown-key-bracket", set_(("bounds_m", "max[0]"), 1), "bounds_m['max[0]']", "unknown"),
    ("unknown-key-dotted", set_(("weights", "force.n"), 1), "weights['force.n']", "unknown"),
    # wrong types
    ("separation-str", set_(("separation_m",), "5"), "separation_m", "valid number"),
    ("separation-bool", set_(("separation_m",), True), "separation_m", "valid number"),
    ("separation-null", set_(("separation_m",), None), "separation_m", "valid number"),
    ("steps-float", set_(("horizon", "steps"), 10.0), "horizon.steps", "valid integer"),
    ("steps-str", set_(("horizon", "steps"), "ten"), "horizon.steps", "valid integer"),
    ("steps-bool", set_(("horizon", "steps"), True), "horizon.steps", "valid integer"),
    ("dt-str", set_(("horizon", "dt_s"), "1s"), "horizon.dt_s", "valid number"),
    ("name-int", set_(("name",), 5), "name", "valid string"),
    ("name-pattern", set_(("name",), "my plan"), "name", "pattern"),
    ("id-int", set_(("vehicles", 2, "id"), 3), "vehicles[2].id", "valid string"),
    ("id-empty", set_(("vehicles", 2, "id"), ""), "vehicles[2].id", "at least 1 character"),
    ("id-pattern", set_(("vehicles", 2, "id"), "uav 3"), "vehicles[2].id", "pattern"),
    ("horizon-list", set_(("horizon",), [10, 1.0]), "horizon", "valid dictionary"),
    ("bounds-null", set_(("bounds_m",), None), "bounds_m", "valid dictionary"),
    ("home-str", set_(("home",), "zurich"), "home", "valid dictionary"),
    ("vehicles-dict", set_(("vehicles",), {"a": {}}), "vehicles", "valid list"),
    ("vehicles-str", set_(("vehicles",), "a,b"), "vehicles", "valid list"),
    ("vehicle-str", set_(("vehicles", 1), "b"), "vehicles[1]", "valid dictionary"),
    ("mass-str", set_(("vehicle_defaults", "mass_kg"), "1"), "vehicle_defaults.mass_kg", "number"),
    ("key-not-str", set_((7,), 1), "[7]", "keys should be strings"),
    # wrong shapes
    ("start-2", set_(("vehicles", 1, "start_m"), [1.0, 2.0]), "vehicles[1].start_m", "3 numbers"),
    (
        "goal-4",
        set_(("vehicles", 0, "goal_m"), [1.0, 2.0, 3.0, 4.0]),
        "vehicles[0].goal_m",
        "list of 3 numbers, got 4",
    ),
    ("start-scalar", set_(("vehicles", 0, "start_m"), 1.0), "vehicles[0].start_m", "3 numbers"),
    ("start-str", set_(("vehicles", 0, "start_m"), "1,2,3"), "vehicles[0].start_m", "3 numbers"),
    ("start-dict", set_(("vehicles", 0, "start_m"), {"x": 1.0}), "vehicles[0].start_m", "3 num"),
    (
        "goal-element-str",
        set_(("vehicles", 2, "goal_m"), [0.0, "ten", 10.0]),
        "vehicles[2].goal_m[1]",
        "valid number",
    ),
    (
        "velocity-nested",
        set_(("vehicles", 2, "goal_velocity_m_s"), [[0.0], 0.0, 0.0]),
        "vehicles[2].goal_velocity_m_s[0]",
        "valid number",
    ),
    ("bounds-min-2", set_(("bounds_m", "min"), [0.0, 0.0]), "bounds_m.min", "3 numbers, got 2"),
    # non-finite numbers
    ("dt-nan", set_(("horizon", "dt_s"), math.nan), "horizon.dt_s", "finite"),
    ("separation-inf", set_(("separation_m",), math.inf), "separation_m", "finite"),
    (
        "start-nan",
        set_(("vehicles", 0, "start_m"), [0.0, math.nan, 1.0]),
        "vehicles[0].start_m[1]",
        "finite",
    ),
    ("alt-neg-inf", set_(("home", "alt_m"), -math.inf), "home.alt_m", "finite"),
    ("separation-too-big-int", set_(("separation_m",), 10**400), "separation_m", "valid number"),
    # non-positive mass / limits / dt / steps
    ("mass-zero", set_(("vehicle_defaults", "mass_kg"), 0.0), "vehicle_defaults.mass_kg", "> 0"),
    ("mass-neg", set_(("vehicle_defaults", "mass_kg"), -1.0), "vehicle_defaults.mass_kg", "> 0"),
    ("mass-override-zero", set_(("vehicles", 1, "mass_kg"), 0.0), "vehicles[1].mass_kg", "> 0"),
    (
        "speed-zero",
        set_(("vehicle_defaults", "max_speed_m_s"), 0.0),
        "vehicle_defaults.max_speed_m_s",
        "> 0",
    ),
    (
        "speed-override-neg",
        set_(("vehicles", 2, "max_speed_m_s"), -4.0),
        "vehicles[2].max_speed_m_s",
        "> 0",
    ),
    (
        "force-neg",
        set_(("vehicle_defaults", "max_force_n"), -2.0),
        "vehicle_defaults.max_force_n",
        "> 0",
    ),
    (
        "force-override-zero",
        set_(("vehicles", 0, "max_force_n"), 0),
        "vehicles[0].max_force_n",
        ">",
    ),
    ("separation-zero", set_(("separation_m",), 0.0), "separation_m", "> 0"),
    ("dt-zero", set_(("horizon", "dt_s"), 0.0), "horizon.dt_s", "> 0"),
    ("dt-neg", set_(("horizon", "dt_s"), -1.0), "horizon.dt_s", "> 0"),
    ("steps-zero", set_(("horizon", "steps"), 0), "horizon.steps", ">= 2"),
    ("steps-one", set_(("horizon", "steps"), 1), "horizon.steps", ">= 2"),
    ("steps-neg", set_(("horizon", "steps"), -5), "horizon.steps", ">= 2"),
    ("steps-huge", set_(("horizon", "steps"), 10**400), "horizon.steps", "less than or equal"),
    ("tau0-zero", set_(("planner", "tau0"), 0.0), "planner.tau0", "> 0"),
    ("epsilon-neg", set_(("planner", "epsilon"), -1e-3), "planner.epsilon", "> 0"),
    ("iterations-zero", set_(("planner", "max_iterations"), 0), "planner.max_iterations", ">= 1"),
    ("mu-below-one", set_(("planner", "mu"), 0.5), "planner.mu", ">= 1"),
    ("weight-neg", set_(("weights", "force"), -1.0), "weights.force", ">= 0"),
    ("lat-out-of-range", set_(("home", "lat_deg"), 91.0), "home.lat_deg", "<= 90"),
    # missing required fields
    ("missing-name", delete(("name",)), "name", "required field missing"),
    ("missing-dt", delete(("horizon", "dt_s")), "horizon.dt_s", "required field missing"),
    ("missing-bounds-min", delete(("bounds_m", "min")), "bounds_m.min", "required field missing"),
    ("missing-goal", delete(("vehicles", 1, "goal_m")), "vehicles[1].goal_m", "required"),
    # swarm size and ids
    ("no-vehicles", set_(("vehicles",), []), "vehicles", "at least 1 item"),
    ("missing-vehicles", delete(("vehicles",)), "vehicles", "required field missing"),
    ("duplicate-id", set_(("vehicles", 2, "id"), "a"), "vehicles[2].id", "duplicate id 'a'"),
    # geometry against the geofence
    (
        "start-outside",
        set_(("vehicles", 0, "start_m"), [-10.0, 0.0, -1.0]),
        "vehicles[0].start_m",
        "outside bounds_m",
    ),
    (
        "goal-outside",
        set_(("vehicles", 2, "goal_m"), [0.0, 25.0, 10.0]),
        "vehicles[2].goal_m",
        "outside bounds_m",
    ),
    (
        "bounds-equal",
        set_(("bounds_m", "max"), [20.0, 20.0, 0.0]),
        "bounds_m.max[2]",
        "greater than bounds_m.min",
    ),
    (
        "bounds-inverted",
        set_(("bounds_m", "min"), [30.0, -20.0, 0.0]),
        "bounds_m.max[0]",
        "greater than bounds_m.min",
    ),
    # separation at the boundary states
    (
        "starts-too-close",
        set_(("vehicles", 1, "start_m"), [-10.0, 3.0, 5.0]),
        "vehicles[1].start_m",
        "closer than separation_m",
    ),
    (
        "goals-too-close",
        set_(("vehicles", 2, "goal_m"), [10.0, 3.0, 5.0]),
        "vehicles[2].goal_m",
        "closer than separation_m",
    ),
    (
        "identical-starts",
        set_(("vehicles", 2, "start_m"), [-10.0, 0.0, 5.0]),
        "vehicles[2].start_m",
        "0.000 m from vehicles[0].start_m",
    ),
    # reachability: |goal - start| <= max_speed * dt * (steps - 1)
    ("goal-out-of-reach", set_(("horizon", "steps"), 5), "vehicles[0].goal_m", "farther than"),
    (
        "goal-out-of-reach-override",
        set_(("vehicles", 1, "max_speed_m_s"), 2.0),
        "vehicles[1].goal_m",
        "farther than",
    ),
    # boundary speeds
    (
        "start-speed",
        set_(("vehicles", 2, "start_velocity_m_s"), [3.0, 3.0, 0.0]),
        "vehicles[2].start_velocity_m_s",
        "above max_speed_m_s",
    ),
    (
        "goal-speed-override",
        set_(("vehicles", 1, "goal_velocity_m_s"), [0.0, 0.0, 3.5]),
        "vehicles[1].goal_velocity_m_s",
        "above max_speed_m_s 3",
    ),
    (
        "start-speed-overflows",
        set_(("vehicles", 0, "start_velocity_m_s"), [1e308, 1e308, 0.0]),
        "vehicles[0].start_velocity_m_s",
        "above max_speed_m_s",
    ),
    # planner options and enums
    (
        "tau-max-below-tau0",
        both(set_(("planner", "tau0"), 10.0), set_(("planner", "tau_max"), 5.0)),
        "planner.tau_max",
        "at least planner.tau0",
    ),
    ("discretization-rk4", set_(("discretization",), "rk4"), "discretization", "'zoh' or 'euler'"),
    ("discretization-int", set_(("discretization",), 4), "discretization", "'zoh' or 'euler'"),
    ("cuts-all", set_(("planner", "cuts"), "all"), "planner.cuts", "'latest' or 'accumulate'"),
    (
        "schedule-fast",
        set_(("planner", "schedule"), "fast"),
        "planner.schedule",
        "'paper' or 'adaptive'",
    ),
    ("schedule-int", set_(("planner", "schedule"), 1), "planner.schedule", "'paper' or 'adaptive'"),
    (
        "initial-random",
        set_(("planner", "initial"), "random"),
        "planner.initial",
        "'straight' or 'repulsion'",
    ),
    # top level not a mapping
    ("top-list", replace_doc([_BASE_DOC]), "", "top level must be a mapping"),
    ("top-str", replace_doc("name: x"), "", "top level must be a mapping"),
    ("top-null", replace_doc(None), "", "top level must be a mapping"),
    ("top-number", replace_doc(3.0), "", "top level must be a mapping"),
]

# pydantic words its bounds; the table uses the short forms.
_REASON_ALIASES = {
    "> 0": "greater than 0",
    ">= 2": "greater than or equal to 2",
    ">= 1": "greater than or equal to 1",
    ">= 0": "greater than or equal to 0",
    "<= 90": "less than or equal to 90",
    ">": "greater than",
}


def test_base_doc_is_valid(doc: dict[str, Any]) -> None:
    sc = scenario_from_dict(doc)
    assert sc.n_vehicles == 3
    assert sc.ids == ["a", "b", "c"]


@pytest.mark.filterwarnings("error")  # e.g. a numpy overflow warning: an extra stderr line
@pytest.mark.parametrize(
    ("mutation", "field", "reason"),
    [pytest.param(m, f, r, id=i) for i, m, f, r in BAD_CASES],
)
def test_bad_document_names_field(mutation: Mutation, field: str, reason: str) -> None:
    bad = apply(mutation)
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(bad)
    err = info.value
    assert err.field == field
    assert _REASON_ALIASES.get(reason, reason) in err.reason
    assert err.source is None
    message = str(err)
    assert message.splitlines() == [message]
    assert message == (f"{field}: {err.reason}" if field else err.reason)


def test_bad_case_ids_are_unique() -> None:
    ids = [case[0] for case in BAD_CASES]
    assert len(ids) == len(set(ids))


# --------------------------------------------------------------------------------------------
# Valid documents
# --------------------------------------------------------------------------------------------


def test_missions_exist() -> None:
    assert MISSION_FILES, "no missions/*.yaml found"


@pytest.mark.parametrize("path", MISSION_FILES, ids=lambda p: p.name)
def test_mission_loads_and_round_trips(path: Path) -> None:
    sc = load_scenario(path)
    assert isinstance(sc.planner.tau_max, float)  # written as 1.0e4 in every mission
    assert sc.planner.tau_max == 1.0e4
    doc = sc.normalised()
    doc_json = json.loads(json.dumps(doc, allow_nan=False))  # plain JSON, nothing Python-only
    again = scenario_from_dict(doc_json)
    assert again.normalised() == doc
    # normalised() resolves per-vehicle limits, so it is a fixed point from the first round on
    assert scenario_from_dict(again.normalised()) == again
    for name in ("mass_kg", "max_speed_m_s", "max_force_n", "starts_m", "goals_m"):
        np.testing.assert_array_equal(getattr(again, name), getattr(sc, name))
    assert again.ids == sc.ids
    assert again.horizon == sc.horizon
    assert again.bounds_m == sc.bounds_m


def test_normalised_round_trip_of_base_doc(doc: dict[str, Any]) -> None:
    sc = scenario_from_dict(doc)
    again = scenario_from_dict(sc.normalised())
    assert again.normalised() == sc.normalised()
    assert scenario_from_dict(again.normalised()) == again


def test_per_vehicle_overrides_resolve(doc: dict[str, Any]) -> None:
    sc = scenario_from_dict(doc)
    np.testing.assert_array_equal(sc.mass_kg, [1.2, 2.5, 1.2])
    np.testing.assert_array_equal(sc.max_speed_m_s, [4.0, 3.0, 4.0])
    np.testing.assert_array_equal(sc.max_force_n, [2.0, 1.5, 2.0])
    np.testing.assert_array_equal(sc.starts_m[1], [10.0, 8.0, 5.0])
    np.testing.assert_array_equal(sc.goals_m[2], [0.0, 10.0, 10.0])
    np.testing.assert_array_equal(sc.start_velocities_m_s, [[0, 0, 0], [0, 0, 0], [1, 0, 0]])
    np.testing.assert_array_equal(sc.goal_velocities_m_s, [[0, 0, 0], [0, 0, 0], [0, 0.5, 0]])
    for arr in (sc.mass_kg, sc.max_speed_m_s, sc.max_force_n):
        assert arr.shape == (3,) and arr.dtype == float
    vdocs = sc.normalised()["vehicles"]
    assert [v["mass_kg"] for v in vdocs] == [1.2, 2.5, 1.2]
    assert [v["max_speed_m_s"] for v in vdocs] == [4.0, 3.0, 4.0]
    assert [v["max_force_n"] for v in vdocs] == [2.0, 1.5, 2.0]


def test_defaults_fill_optional_sections() -> None:
    minimal = {
        k: v for k, v in base_doc().items() if k in ("name", "separation_m", "horizon", "bounds_m")
    }
    minimal["vehicles"] = [{"id": "solo", "start_m": [0, 0, 1], "goal_m": [5, 0, 1]}]  # ints ok
    sc = scenario_from_dict(minimal)
    assert sc.discretization.value == "zoh"
    assert sc.planner.cuts.value == "latest"
    assert sc.planner.schedule.value == "adaptive"
    assert sc.planner.initial.value == "repulsion"
    assert sc.home is None
    np.testing.assert_array_equal(sc.mass_kg, [1.0])
    np.testing.assert_array_equal(sc.max_speed_m_s, [4.0])
    np.testing.assert_array_equal(sc.start_velocities_m_s, [[0.0, 0.0, 0.0]])


def test_single_vehicle_goal_exactly_at_reach(doc: dict[str, Any]) -> None:
    doc["vehicles"] = [{"id": "a", "start_m": [-18.0, 0.0, 5.0], "goal_m": [18.0, 0.0, 5.0]}]
    assert scenario_from_dict(doc).n_vehicles == 1  # 36 m = 4 m/s * 1 s * 9 steps


# --------------------------------------------------------------------------------------------
# Files: YAML vs JSON, number spellings, unreadable input
# --------------------------------------------------------------------------------------------


def test_json_and_yaml_of_same_document_are_equal(tmp_path: Path, doc: dict[str, Any]) -> None:
    (tmp_path / "s.json").write_text(json.dumps(doc), encoding="utf-8")
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(doc), encoding="utf-8")
    (tmp_path / "s.yml").write_text(yaml.safe_dump(doc, default_flow_style=True), encoding="utf-8")
    from_json = load_scenario(tmp_path / "s.json")
    assert load_scenario(tmp_path / "s.yaml") == from_json
    assert load_scenario(str(tmp_path / "s.yml")) == from_json
    assert from_json == scenario_from_dict(doc)


_HAND_YAML = """\
# hand-written, numbers spelled the way people write them
name: hand
separation_m: 5            # an int is a fine float
horizon: {{steps: 10, dt_s: {dt}}}
bounds_m:
  min: [-20, -20, 0]
  max: [20, 20, 20]
planner: {{tau0: 1, tau_max: {tau_max}, epsilon: {epsilon}}}
vehicles:
  - id: a
    start_m: [-10, 0, 5]
    goal_m: [10, 0, 5]
"""

_HAND_JSON = {
    "name": "hand",
    "separation_m": 5,
    "horizon": {"steps": 10, "dt_s": 1.0},
    "bounds_m": {"min": [-20, -20, 0], "max": [20, 20, 20]},
    "planner": {"tau0": 1, "tau_max": 10000.0, "epsilon": 0.001},
    "vehicles": [{"id": "a", "start_m": [-10, 0, 5], "goal_m": [10, 0, 5]}],
}


@pytest.mark.parametrize(
    ("tau_max", "epsilon", "dt"),
    [
        ("1.0e4", "1.0e-3", "1.0"),
        ("1e4", "1e-3", "1e0"),
        ("1.0E+4", "1E-3", "10e-1"),
        ("10000.0", "0.001", "1."),
        ("10000", ".001", "1"),
    ],
)
def test_yaml_exponent_numbers_read_as_floats(
    tmp_path: Path, tau_max: str, epsilon: str, dt: str
) -> None:
    path = tmp_path / "hand.yaml"
    path.write_text(_HAND_YAML.format(tau_max=tau_max, epsilon=epsilon, dt=dt), encoding="utf-8")
    sc = load_scenario(path)
    assert sc.planner.tau_max == 1.0e4
    assert sc.planner.epsilon == pytest.approx(1.0e-3)
    assert sc.horizon.dt_s == 1.0
    (tmp_path / "hand.json").write_text(json.dumps(_HAND_JSON), encoding="utf-8")
    assert load_scenario(tmp_path / "hand.json") == sc


def _file_error(path: Path) -> ScenarioError:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    err = info.value
    message = str(err)
    assert message.splitlines() == [message]
    assert err.source == str(path)
    assert message.startswith(str(path) + ": ")
    return err


@pytest.mark.parametrize(
    ("name", "content", "reason"),
    [
        ("garbage.yaml", bytes(range(256)) * 8, "cannot read"),
        ("garbage.json", b"\xff\xfe\x00\x01 not json", "cannot read"),
        ("control.yaml", b"name: \x00\x01\x02\x03", "not valid YAML/JSON"),
        ("broken.yaml", b"name: x\nhorizon: [1, 2\n", "not valid YAML/JSON (line"),
        ("tabs.yaml", b"name: x\n\tseparation_m: 5\n", "not valid YAML/JSON"),
        ("broken.json", b'{"name": "x",\n "horizon": }', "not valid YAML/JSON (line 2)"),
        ("yaml-in.json", b"name: x\nseparation_m: 5\n", "not valid YAML/JSON"),
        ("empty.yaml", b"", "top level must be a mapping"),
        ("blank.yaml", b"\n# only a comment\n", "top level must be a mapping"),
        ("empty.json", b"", "not valid YAML/JSON"),
        ("list.yaml", b"- 1\n- 2\n", "top level must be a mapping"),
        ("scalar.json", b"42", "top level must be a mapping"),
        ("deep.json", b"[" * 100_000 + b"]" * 100_000, "not valid YAML/JSON"),
        ("deep.yaml", b"[" * 100_000 + b"]" * 100_000, "not valid YAML/JSON"),
        ("list-key.yaml", b"? [1, 2]\n: 3\n", "not valid YAML/JSON"),
    ],
)
def test_unreadable_files(tmp_path: Path, name: str, content: bytes, reason: str) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    err = _file_error(path)
    assert err.field == ""
    assert reason in err.reason


def test_missing_file(tmp_path: Path) -> None:
    err = _file_error(tmp_path / "nope.yaml")
    assert (err.field, err.reason) == ("", "no such file")


def test_directory(tmp_path: Path) -> None:
    err = _file_error(tmp_path)
    assert err.field == "" and "cannot read" in err.reason


def test_file_error_names_file_and_field(tmp_path: Path, doc: dict[str, Any]) -> None:
    doc["vehicles"][2]["goal_m"] = [0.0, 25.0, 10.0]
    for path in (tmp_path / "bad.yaml", tmp_path / "bad.json"):
        path.write_text(yaml.safe_dump(doc) if path.suffix == ".yaml" else json.dumps(doc))
        err = _file_error(path)
        assert err.field == "vehicles[2].goal_m"
        assert err.reason.startswith("outside bounds_m: y = 25 > max ")  # the value and bound
        assert str(err) == f"{path}: vehicles[2].goal_m: {err.reason}"


# --------------------------------------------------------------------------------------------
# Property tests: nothing but Scenario or ScenarioError, and always one line
# --------------------------------------------------------------------------------------------

_SPECIAL_NUMBERS = [
    0,
    0.0,
    -0.0,
    -1,
    -1.0,
    1,
    2,
    5e-324,
    1e-300,
    1e308,
    -1e308,
    2**53 + 1,
    2**63,
    10**400,
    -(10**400),
    math.nan,
    math.inf,
    -math.inf,
    True,
    False,
]
numbers = st.one_of(
    st.floats(),  # includes nan, +-inf, subnormals, huge
    st.integers(),
    st.integers(min_value=-(10**500), max_value=10**500),
    st.sampled_from(_SPECIAL_NUMBERS),
)
keys = st.one_of(
    st.text(max_size=12),
    st.sampled_from(["id", "name", "start_m", "goal_m", "min", "max", "steps", "a\nb", "x[0]"]),
)
json_scalars = st.one_of(st.none(), st.booleans(), numbers, st.text(max_size=12))
json_values = st.recursive(
    json_scalars,
    lambda children: st.one_of(
        st.lists(children, max_size=5),
        st.dictionaries(keys, children, max_size=5),
    ),
    max_leaves=15,
)


def _paths(node: Any, prefix: Path_ = ()) -> Iterator[Path_]:
    """Every path into a document (not the root itself)."""
    items: Any = (
        node.items()
        if isinstance(node, dict)
        else enumerate(node)
        if isinstance(node, list)
        else ()
    )
    for key, child in items:
        path = (*prefix, key)
        yield path
        yield from _paths(child, path)


def _containers(doc: Any) -> list[Path_]:
    out: list[Path_] = [()] if isinstance(doc, (dict, list)) else []
    for path in _paths(doc):
        node = doc
        for part in path:
            node = node[part]
        if isinstance(node, (dict, list)):
            out.append(path)
    return out


@st.composite
def mutated_docs(draw: st.DrawFn) -> Any:
    """The valid base document with one to five random edits at random paths."""
    doc: Any = base_doc()
    for _ in range(draw(st.integers(min_value=1, max_value=5))):
        op = draw(st.sampled_from(["delete", "replace", "number", "extra_key", "append"]))
        if op in ("delete", "replace", "number"):
            paths = list(_paths(doc))
            if not paths:
                continue
            path = draw(st.sampled_from(paths))
            parent = _parent(doc, path)
            if op == "delete":
                del parent[path[-1]]
            else:
                parent[path[-1]] = draw(numbers if op == "number" else json_values)
        else:
            target_path = draw(st.sampled_from(_containers(doc) or [()]))
            target = doc
            for part in target_path:
                target = target[part]
            if isinstance(target, dict):
                key = draw(keys) if op == "extra_key" else draw(st.sampled_from(list(_BASE_DOC)))
                target[key] = draw(json_values)
            elif isinstance(target, list):
                if target and draw(st.booleans()):
                    target.append(copy.deepcopy(draw(st.sampled_from(target))))
                else:
                    target.append(draw(json_values))
    return doc


def _assert_scenario_or_clean_error(doc: Any) -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a numpy RuntimeWarning would be an extra stderr line
        try:
            sc = scenario_from_dict(doc)
        except ScenarioError as err:
            message = str(err)
            assert message, "empty message"
            assert "\n" not in message and "\r" not in message
            assert message.splitlines() == [message]
            assert isinstance(err.field, str) and isinstance(err.reason, str)
            assert err.reason.strip()
            if isinstance(doc, dict):
                assert err.field, f"no field path for {message!r}"
            return
    assert isinstance(sc, Scenario)
    again = scenario_from_dict(sc.normalised())
    assert again.normalised() == sc.normalised()


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mutated_docs())
def test_mutated_documents_give_scenario_or_scenario_error(doc: Any) -> None:
    _assert_scenario_or_clean_error(doc)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.one_of(
        json_values,
        st.dictionaries(st.one_of(st.sampled_from(list(_BASE_DOC)), keys), json_values),
    )
)
def test_arbitrary_json_values_give_scenario_or_scenario_error(doc: Any) -> None:
    _assert_scenario_or_clean_error(doc)


@settings(max_examples=150, deadline=None)
@given(
    path=st.sampled_from(list(_paths(_BASE_DOC))),
    value=numbers,
)
def test_any_number_anywhere(path: Path_, value: Any) -> None:
    doc = base_doc()
    _parent(doc, path)[path[-1]] = value
    _assert_scenario_or_clean_error(doc)


def _small_doc() -> dict[str, Any]:
    """A one-vehicle scenario document that loads."""
    return {
        "name": "typo",
        "separation_m": 5.0,
        "horizon": {"steps": 10, "dt_s": 1.0},
        "bounds_m": {"min": [0, 0, 0], "max": [20, 20, 20]},
        "vehicles": [{"id": "a", "start_m": [1, 1, 1], "goal_m": [9, 9, 9]}],
    }


@pytest.mark.parametrize(
    ("change", "field", "suggestion"),
    [
        ({"seperation_m": 5.0}, "seperation_m", "separation_m"),  # the real one goes missing
        ({"planner": {"epsilom": 1e-3}}, "planner.epsilom", "epsilon"),
        (
            {"vehicle_defaults": {"max_sped_m_s": 3.0}},
            "vehicle_defaults.max_sped_m_s",
            "max_speed_m_s",
        ),
    ],
)
def test_unknown_keys_suggest_the_nearest_known_one(change, field, suggestion) -> None:
    from planner.errors import ScenarioError
    from planner.scenario import scenario_from_dict

    doc = _small_doc()
    if "seperation_m" in change:
        del doc["separation_m"]
    doc.update(change)
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(doc)
    assert str(info.value).endswith(f"{field}: unknown key (did you mean {suggestion}?)")


def test_a_far_unknown_key_gets_no_suggestion() -> None:
    from planner.errors import ScenarioError
    from planner.scenario import scenario_from_dict

    doc = {**_small_doc(), "colour": "red"}
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(doc)
    assert str(info.value).endswith("colour: unknown key")
