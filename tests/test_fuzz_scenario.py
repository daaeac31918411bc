"""Property-based fuzzing of scenario *files* (issue 12): whatever the text, ``load_scenario``
returns a Scenario or raises a one-line ScenarioError naming the file — nothing else.

Documents are a valid scenario with random edits — keys dropped, duplicated (in the text) or
given other types, numbers replaced by raw tokens the serialisers cannot write (5000-digit
integers, ``1e999``, NaN/inf spellings), values nested far too deep, long strings and
path-like names — written as JSON or YAML. A small sample goes through the real command line.
"""

from __future__ import annotations

import copy
import json
import subprocess
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from planner import limits
from planner.documents import MAX_DEPTH
from planner.errors import ScenarioError
from planner.scenario import Scenario, load_scenario

_BASE: dict[str, Any] = {
    "name": "fuzz",
    "separation_m": 5.0,
    "horizon": {"steps": 10, "dt_s": 1.0},
    "bounds_m": {"min": [-20.0, -20.0, 0.0], "max": [20.0, 20.0, 20.0]},
    "weights": {"force": 1.0, "goal_per_step": 0.1},
    "vehicle_defaults": {"mass_kg": 1.0, "max_speed_m_s": 4.0, "max_force_n": 2.0},
    "home": {"lat_deg": 47.4, "lon_deg": 8.5, "alt_m": 488.0},
    "planner": {"tau0": 1.0, "tau_max": 1.0e4, "max_iterations": 50},
    "vehicles": [
        {"id": "a", "start_m": [-10.0, 0.0, 5.0], "goal_m": [10.0, 0.0, 5.0]},
        {
            "id": "b",
            "start_m": [10.0, 8.0, 5.0],
            "goal_m": [-10.0, 8.0, 5.0],
            "origin_enu_m": [0.0, 0.0, 0.0],
        },
    ],
}

Path_ = tuple[str | int, ...]


def _paths(node: Any, prefix: Path_ = ()) -> list[Path_]:
    items: Any = (
        node.items()
        if isinstance(node, dict)
        else (enumerate(node) if isinstance(node, list) else ())
    )
    out: list[Path_] = []
    for key, child in items:
        out.append((*prefix, key))
        out += _paths(child, (*prefix, key))
    return out


def _node(doc: Any, path: Path_) -> Any:
    for part in path:
        doc = doc[part]
    return doc


_NAMES = [
    "..",
    ".",
    "...",
    "../x",
    "../../etc/passwd",
    "/tmp/x",
    "a/b",
    "a\\b",
    "~",
    "",
    " ",
    "con",
    "x" * 65,
    "x" * 300,
    "é",
    "a\nb",
    "-rf",
]
_DIGITS = st.integers(min_value=300, max_value=6000).map(lambda n: "9" * n)
_TOKENS = {
    "json": ["NaN", "Infinity", "-Infinity", "1e999", "-1e999", "1e308", "5e-324", "-0"],
    "yaml": [".nan", ".inf", "-.inf", "1e999", "-1e999", "1e308", "5e-324", "-0", "0x10"],
}
_values = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(),
        st.floats(allow_nan=False),
        st.text(max_size=8),
        st.sampled_from(_NAMES),
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


@st.composite
def _raw_token(draw: st.DrawFn, fmt: str) -> tuple[str, int]:
    """A raw value the serialisers would not write, and its nesting depth."""
    kind = draw(st.sampled_from(["digits", "special", "deep"]))
    if kind == "digits":
        return draw(st.sampled_from(["", "-"])) + draw(_DIGITS), 0
    if kind == "special":
        return draw(st.sampled_from(_TOKENS[fmt])), 0
    depth = draw(st.sampled_from([MAX_DEPTH - 5, MAX_DEPTH + 1, 200, 5000]))
    return "[" * depth + "]" * depth, depth


@st.composite
def fuzzed_files(draw: st.DrawFn) -> tuple[str, str, bool]:
    """``(format, text, must_refuse)``: a mutated scenario document as file text."""
    fmt = draw(st.sampled_from(["json", "yaml"]))
    doc: Any = copy.deepcopy(_BASE)
    raws: dict[str, tuple[str, int]] = {}
    dups: dict[str, str] = {}
    for n in range(draw(st.integers(min_value=1, max_value=4))):
        op = draw(st.sampled_from(["drop", "retype", "raw", "name", "duplicate"]))
        paths = _paths(doc)
        if op == "name":
            path: Path_ = draw(st.sampled_from([("name",), ("vehicles", 0, "id")]))
            if _valid_parent(doc, path):
                _node(doc, path[:-1])[path[-1]] = draw(st.sampled_from(_NAMES))
        elif op == "duplicate":
            maps = [p for p in [(), *paths] if isinstance(_node(doc, p), dict) and _node(doc, p)]
            if maps:
                parent = _node(doc, draw(st.sampled_from(maps)))
                dups[f"@@DUP{n}@@"] = draw(st.sampled_from(sorted(parent)))
                parent[f"@@DUP{n}@@"] = draw(_values)
        elif paths:
            path = draw(st.sampled_from(paths))
            parent = _node(doc, path[:-1])
            if op == "drop":
                del parent[path[-1]]
            elif op == "retype":
                parent[path[-1]] = draw(_values)
            else:
                raws[f"@@RAW{n}@@"] = draw(_raw_token(fmt))
                parent[path[-1]] = f"@@RAW{n}@@"
    text = json.dumps(doc) if fmt == "json" else yaml.safe_dump(doc, allow_unicode=True)
    must_refuse = False
    for key, (token, depth) in raws.items():
        quoted = f'"{key}"' if fmt == "json" else f"'{key}'"
        if quoted in text:
            text = text.replace(quoted, token)
            must_refuse |= depth > MAX_DEPTH
    for key, real in dups.items():
        quoted = f'"{key}"' if fmt == "json" else f"'{key}'"
        if quoted in text:
            text = text.replace(quoted, json.dumps(real))
            must_refuse = True
    return fmt, text, must_refuse


def _valid_parent(doc: Any, path: Path_) -> bool:
    try:
        parent = _node(doc, path[:-1])
    except (KeyError, IndexError, TypeError):
        return False
    return isinstance(parent, dict)


def _check_scenario(sc: Scenario) -> None:
    """What an accepted scenario promises downstream: safe names, bounded numbers."""
    out = Path("out").resolve()
    for name in (sc.name, *sc.ids):
        assert 1 <= len(name) <= limits.MAX_NAME_LENGTH
        assert (out / name).resolve().parent == out
    for arr in (sc.starts_m, sc.goals_m):
        assert abs(arr).max() <= limits.MAX_COORDINATE_M
    assert sc.n_vehicles <= limits.MAX_VEHICLES
    assert sc.horizon.duration_s <= limits.MAX_DURATION_S
    json.dumps(sc.normalised(), allow_nan=False)


@settings(
    max_examples=250,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
@given(fuzzed_files())
def test_fuzzed_scenario_files_give_scenario_or_one_line_error(
    case: tuple[str, str, bool],
) -> None:
    fmt, text, must_refuse = case
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"scenario.{fmt}"
        path.write_text(text, encoding="utf-8")
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a RuntimeWarning would be a second stderr line
            try:
                sc = load_scenario(path)
            except ScenarioError as err:
                message = str(err)
                assert message.splitlines() == [message] and "\r" not in message
                assert message.startswith(f"{path}: ")
                assert err.reason.strip()
                return
    assert not must_refuse, "a duplicate key or too deep a document was accepted"
    _check_scenario(sc)


# -- the same through the command line ---------------------------------------------------------


def _text_cases() -> list[tuple[str, str, str]]:
    """``(file name, text, needle in the error line)`` for the CLI sample."""
    base = json.dumps(_BASE)
    dotdot = yaml.safe_dump({**_BASE, "name": ".."})
    far = copy.deepcopy(_BASE)
    far["vehicles"][0]["start_m"] = [1e308, 0.0, 5.0]
    return [
        (
            "dup.json",
            base.replace('"separation_m": 5.0', '"separation_m": 5.0, "separation_m": 0.001'),
            "duplicate key",
        ),
        ("dots.yaml", dotdot, "name:"),
        ("digits.yaml", base.replace('"steps": 10', '"steps": ' + "9" * 5000), "unreadable number"),
        (
            "deep.json",
            base.replace('"home": {', '"deep": ' + "[" * 3000 + "]" * 3000 + ', "home": {'),
            "nested more than",
        ),
        ("far.yaml", yaml.safe_dump(far), "vehicles[0].start_m[0]"),
    ]


def test_cli_sample_exits_2_with_one_line(tmp_path: Path) -> None:
    for name, text, needle in _text_cases():
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        out = tmp_path / f"out-{name}"
        proc = subprocess.run(
            [sys.executable, "-m", "dcaswarm", "plan", str(path), "-o", str(out)],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert proc.returncode == 2, (name, proc.stdout + proc.stderr)
        lines = proc.stderr.splitlines()
        assert len(lines) == 1, (name, proc.stderr)
        assert str(path) in lines[0] and needle in lines[0], (name, lines[0])
        assert "Traceback" not in proc.stdout + proc.stderr
        assert not out.exists(), name
    assert not (tmp_path / "plan.json").exists()
