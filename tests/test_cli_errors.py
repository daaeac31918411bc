"""``dcaswarm plan`` on bad input: exit code 2, one line on stderr, no traceback, nothing written.

Runs the real command line in a subprocess (``python -m dcaswarm``), so what is checked is exactly
what a user sees.
"""

from __future__ import annotations

import copy
import json
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import yaml

EXIT_BAD_INPUT = 2

_GOOD: dict[str, Any] = {
    "name": "cli-bad",
    "separation_m": 5.0,
    "horizon": {"steps": 10, "dt_s": 1.0},
    "bounds_m": {"min": [-20.0, -20.0, 0.0], "max": [20.0, 20.0, 20.0]},
    "planner": {"tau0": 1.0, "tau_max": 1.0e4},
    "vehicles": [
        {"id": "a", "start_m": [-10.0, 0.0, 5.0], "goal_m": [10.0, 0.0, 5.0]},
        {"id": "b", "start_m": [10.0, 8.0, 5.0], "goal_m": [-10.0, 8.0, 5.0]},
    ],
}


def _run(*args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "COLUMNS": "60", "PYTHONWARNINGS": "default"}  # narrow: wrapping shows
    env.pop("FORCE_COLOR", None)
    return subprocess.run(
        [sys.executable, "-m", "dcaswarm", *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _assert_refused(proc: subprocess.CompletedProcess[str], out: Path, *needles: str) -> str:
    """Exit 2, exactly one non-empty stderr line holding every needle, no traceback, no output."""
    everything = proc.stdout + proc.stderr
    assert "Traceback" not in everything, everything
    assert proc.returncode == EXIT_BAD_INPUT, everything
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    line = lines[0]
    assert line.strip()
    for needle in needles:
        assert needle in line, f"{needle!r} not in {line!r}"
    assert not out.exists(), f"{out} was created"
    assert not (out / "plan.json").exists()
    return line


def _edit(path: tuple[str | int, ...], value: Any) -> Callable[[dict[str, Any]], None]:
    def mutate(doc: dict[str, Any]) -> None:
        node: Any = doc
        for part in path[:-1]:
            node = node[part]
        node[path[-1]] = value

    return mutate


# (id, mutation of the good document, field path the message must name, reason substring)
DOC_CASES = [
    ("unknown-key", _edit(("vehicles", 1, "colour"), "red"), "vehicles[1].colour", "unknown key"),
    ("wrong-type", _edit(("horizon", "steps"), "ten"), "horizon.steps", "integer"),
    ("wrong-shape", _edit(("vehicles", 0, "start_m"), [1.0, 2.0]), "vehicles[0].start_m", "3"),
    (
        "non-positive-mass",
        _edit(("vehicle_defaults",), {"mass_kg": 0.0}),
        "vehicle_defaults.mass_kg",
        "greater than 0",
    ),
    ("duplicate-id", _edit(("vehicles", 1, "id"), "a"), "vehicles[1].id", "duplicate id"),
    ("no-vehicles", _edit(("vehicles",), []), "vehicles", "at least 1"),
    (
        "goal-outside",
        _edit(("vehicles", 1, "goal_m"), [-10.0, 8.0, 25.0]),
        "vehicles[1].goal_m",
        "outside bounds_m",
    ),
    (
        "starts-too-close",
        _edit(("vehicles", 1, "start_m"), [-10.0, 3.0, 5.0]),
        "vehicles[1].start_m",
        "closer than separation_m",
    ),
    ("goal-unreachable", _edit(("horizon", "steps"), 4), "vehicles[0].goal_m", "farther than"),
    (
        "start-speed",
        _edit(("vehicles", 0, "start_velocity_m_s"), [1e308, 1e308, 0.0]),
        "vehicles[0].start_velocity_m_s",
        "above max_speed_m_s",
    ),
    ("bounds", _edit(("bounds_m", "max"), [20.0, -20.0, 20.0]), "bounds_m.max[1]", "greater"),
    ("tau", _edit(("planner", "tau_max"), 0.5), "planner.tau_max", "planner.tau0"),
    ("enum", _edit(("discretization",), "rk4"), "discretization", "'zoh' or 'euler'"),
    ("cuts", _edit(("planner", "cuts"), "all"), "planner.cuts", "'latest' or 'accumulate'"),
    ("schedule", _edit(("planner", "schedule"), "fast"), "planner.schedule", "'paper' or"),
    ("initial", _edit(("planner", "initial"), "zero"), "planner.initial", "'straight' or"),
]


# Every case as YAML; the JSON reader is exercised on a subset (each run costs ~1 s of imports).
_JSON_TOO = {"unknown-key", "wrong-type", "duplicate-id", "goal-outside", "tau"}


@pytest.mark.parametrize(
    ("fmt", "mutate", "field", "reason"),
    [
        pytest.param(fmt, m, f, r, id=f"{i}-{fmt}")
        for i, m, f, r in DOC_CASES
        for fmt in ("yaml", "json")
        if fmt == "yaml" or i in _JSON_TOO
    ],
)
def test_bad_document_refused(
    tmp_path: Path, fmt: str, mutate: Callable[[dict[str, Any]], None], field: str, reason: str
) -> None:
    doc = copy.deepcopy(_GOOD)
    mutate(doc)
    path = tmp_path / f"scenario.{fmt}"
    path.write_text(yaml.safe_dump(doc) if fmt == "yaml" else json.dumps(doc), encoding="utf-8")
    out = tmp_path / "out"
    proc = _run("plan", path, "-o", out, cwd=tmp_path)
    line = _assert_refused(proc, out, str(path), field, reason)
    assert f"{path}: {field}" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("name", "content", "reason"),
    [
        ("garbage.yaml", bytes(range(256)) * 16, "cannot read"),
        ("control.yaml", b"\x00\x01\x02binary\x03", "not valid YAML/JSON"),
        ("empty.yaml", b"", "top level must be a mapping"),
        ("empty.json", b"", "not valid YAML/JSON"),
        ("broken.yaml", b"name: x\nhorizon: {steps: 10\n", "not valid YAML/JSON"),
        ("broken.json", b'{"name": "x", }', "not valid YAML/JSON"),
        ("list.yaml", b"- name: x\n", "top level must be a mapping"),
        ("deep.json", b"[" * 100_000 + b"]" * 100_000, "not valid YAML/JSON"),
    ],
)
def test_unreadable_file_refused(tmp_path: Path, name: str, content: bytes, reason: str) -> None:
    path = tmp_path / name
    path.write_bytes(content)
    out = tmp_path / "out"
    _assert_refused(_run("plan", path, "-o", out, cwd=tmp_path), out, str(path), reason)


def test_missing_file_refused(tmp_path: Path) -> None:
    path = tmp_path / "does-not-exist.yaml"
    out = tmp_path / "out"
    _assert_refused(_run("plan", path, "-o", out, cwd=tmp_path), out, str(path), "no such file")


def test_directory_refused(tmp_path: Path) -> None:
    folder = tmp_path / "a-folder.yaml"
    folder.mkdir()
    out = tmp_path / "out"
    _assert_refused(_run("plan", folder, "-o", out, cwd=tmp_path), out, str(folder), "a folder")


def test_default_out_dir_not_created(tmp_path: Path) -> None:
    doc = copy.deepcopy(_GOOD)
    doc["vehicles"][1]["id"] = "a"
    path = tmp_path / "dup.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    proc = _run("plan", path, cwd=tmp_path)  # no -o: would write out/cli-bad/
    _assert_refused(proc, tmp_path / "out", str(path), "vehicles[1].id")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dup.yaml"]


def test_unknown_method_refused(tmp_path: Path, missions_dir: Path) -> None:
    out = tmp_path / "out"
    proc = _run("plan", missions_dir / "demo_3.yaml", "--method", "rrt", "-o", out, cwd=tmp_path)
    assert proc.returncode == EXIT_BAD_INPUT, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stdout + proc.stderr
    assert "--method" in proc.stderr
    assert not out.exists()


@pytest.mark.parametrize("folder", ["[", "[red]"])
def test_path_with_markup_characters(tmp_path: Path, folder: str) -> None:
    (tmp_path / folder).mkdir()
    path = tmp_path / folder / "x].yaml"  # ".../[/x].yaml" or ".../[red]/x].yaml"
    path.write_text("- not a mapping\n", encoding="utf-8")
    out = tmp_path / "out"
    _assert_refused(_run("plan", path, "-o", out, cwd=tmp_path), out, str(path), "mapping")


def test_cli_app_has_every_command_once_imported() -> None:
    """``dcaswarm.cli.app`` is the whole command line on import, in a fresh interpreter (no
    registration step), and every ``@app.command`` of the command modules is on it."""
    code = (
        "import typer; from dcaswarm.cli import app; "
        "print(' '.join(sorted(typer.main.get_command(app).commands)))"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=60
    )
    declared = sorted(
        line.split('"')[1]
        for path in (Path(__file__).resolve().parents[1] / "dcaswarm").glob("commands_*.py")
        for line in path.read_text(encoding="utf-8").splitlines()
        if line.startswith("@app.command(")
    )
    assert len(declared) >= 9
    assert proc.stdout.split() == declared
