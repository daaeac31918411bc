"""The send gate covers everything that decides safety (issue 12, items 1, 2, 8, 13, 15, 17, 23).

One real ``dcaswarm run missions/demo_3.yaml`` (plan, validate, export) is shared; each case
tampers with a copy of its folder and drives ``export`` / ``upload`` / ``stream`` through the
real CLI: each must refuse with exit 2 and one line naming the file and the field, and write
nothing. Then unit tests of :func:`mavlink_bridge.gate.verdict`, the all-or-nothing export
(ENOSPC on the k-th write) and the physics-engine failure during validation.
"""

from __future__ import annotations

import copy
import dataclasses
import errno
import importlib
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from test_pipeline import dcaswarm
from validated_plan import lane_plan, write_validated

from dcaswarm.delivery import MissionOptions, build_missions
from dcaswarm.pipeline import ValidateOptions, ValidationEngineError, validate_plan
from mavlink_bridge import gate
from mavlink_bridge.errors import (
    BridgeError,
    ExportError,
    PlanMismatchError,
    PlanNotFlyableError,
    RecordFieldError,
    ValidationFailedError,
    VerdictError,
)
from mavlink_bridge.export import export_missions
from mavlink_bridge.records import ValidationDoc
from planner.plan import PlanStatus
from planner.trajectory import SwarmTrajectory
from sim.errors import PhysicsBackendError, UnflyablePlanError
from sim.monte_carlo import monte_carlo
from sim.validate import validate

ROOT = Path(__file__).resolve().parents[1]
#: The module (``sim.validate`` the attribute is the function of the same name).
sim_validate = importlib.import_module("sim.validate")


@pytest.fixture(scope="module")
def demo(tmp_path_factory) -> Path:
    """``dcaswarm run missions/demo_3.yaml -o OUT``: a real plan, validation and export."""
    out = tmp_path_factory.mktemp("gate") / "demo"
    proc = dcaswarm("run", "missions/demo_3.yaml", "-o", str(out), cwd=ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


@pytest.fixture(scope="module")
def coarse(demo, tmp_path_factory) -> Path:
    """The demo exported with ``--waypoint-every 9``: its missions fail in mission mode."""
    out = tmp_path_factory.mktemp("coarse") / "demo"
    shutil.copytree(demo, out)
    proc = dcaswarm("export", str(out), "--waypoint-every", "9")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert json.loads((out / "manifest.json").read_text())["mission_validation"]["passed"] is False
    return out


def snapshot(out: Path) -> dict[str, bytes]:
    """Every file under ``out`` (relative path → bytes)."""
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def edit_json(path: Path, change: Callable[[Any], Any]) -> None:
    doc = json.loads(path.read_text())
    result = change(doc)
    path.write_text(json.dumps(doc if result is None else result))


def refused(out: Path, command: str, *names: str, code: int = 2) -> str:
    """Run ``command`` on ``out``; assert it refuses with ``code``, one line naming every one of
    ``names``, no traceback, and nothing written. Returns stderr."""
    before = snapshot(out)
    args = {
        "export": ["export", str(out), "--waypoint-every", "6"],
        "upload": [
            "upload",
            str(out),
            "--vehicle",
            "uav1=udpin://127.0.0.1:15999",
            "--timeout",
            "2",
        ],
        "stream": [
            "stream",
            str(out),
            "--vehicle",
            "uav1=udpin://127.0.0.1:15998@1",
            "--vehicle",
            "uav2=udpin://127.0.0.1:15997@2",
            "--vehicle",
            "uav3=udpin://127.0.0.1:15996@3",
        ],
    }[command]
    proc = dcaswarm(*args, cwd=ROOT)
    err = proc.stderr.strip()
    assert proc.returncode == code, f"{command}: exit {proc.returncode}\n{proc.stdout}{err}"
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for name in names:
        assert name in err, f"{name!r} not in: {err}"
    assert snapshot(out) == before, f"{command} wrote files although it refused"
    assert not (out / "upload.json").exists() and not (out / "flight.json").exists()
    return err


@pytest.fixture
def folder(demo, tmp_path) -> Path:
    out = tmp_path / "demo"
    shutil.copytree(demo, out)
    return out


# -- item 1: plan.json is bound -------------------------------------------------------------------
def _lower_d(doc: dict, d: float) -> None:
    doc["scenario"]["separation_m"] = d


def _raise_speed(doc: dict) -> None:
    doc["scenario"]["vehicle_defaults"]["max_speed_m_s"] = 40.0
    for v in doc["scenario"]["vehicles"]:
        v["max_speed_m_s"] = 40.0


def _enlarge_bounds(doc: dict) -> None:
    doc["scenario"]["bounds_m"] = {"min": [-400, -400, 0], "max": [400, 400, 300]}


def _move_home(doc: dict) -> None:
    doc["scenario"]["home"]["lat_deg"] += 0.01


def _infeasible(doc: dict) -> None:
    doc["status"] = "infeasible"


def _edit_trajectory(doc: dict) -> None:
    doc["vehicles"][1]["position_m"][7][0] += 0.5


PLAN_EDITS = {
    "separation_3.5": (lambda d: _lower_d(d, 3.5), "plan_sha256"),
    "max_speed": (_raise_speed, "plan_sha256"),
    "bounds": (_enlarge_bounds, "plan_sha256"),
    "home": (_move_home, "plan_sha256"),
    "trajectory": (_edit_trajectory, "plan_sha256"),
    "infeasible": (_infeasible, "status"),
}


@pytest.mark.parametrize("case", sorted(PLAN_EDITS))
def test_edited_plan_is_refused_by_export(folder, case):
    change, field = PLAN_EDITS[case]
    edit_json(folder / "plan.json", change)
    refused(folder, "export", field, "plan.json")


def test_lowered_separation_is_refused_by_stream_and_upload(folder):
    edit_json(folder / "plan.json", lambda d: _lower_d(d, 1.0))
    refused(folder, "stream", "validation.json", "plan_sha256", "plan.json")
    refused(folder, "upload", "validation.json", "plan_sha256")


def test_infeasible_status_is_refused_by_stream(folder):
    edit_json(folder / "plan.json", _infeasible)
    refused(folder, "stream", "plan.json", "status", "infeasible")


# -- item 2: hand-edited validation records -------------------------------------------------------
def _flip_failed(doc: dict) -> None:
    doc["checks"][0]["passed"] = False
    doc["min_separation_m"] = 0.5
    doc["passed"] = True


def _drop_check(doc: dict) -> None:
    doc["checks"] = [c for c in doc["checks"] if c["name"] != "max_speed"]


def _set(path: list, value: Any) -> Callable[[dict], None]:
    def change(doc: dict) -> None:
        node = doc
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return change


VALIDATION_EDITS = {
    "passed_flipped_failing_check": (_flip_failed, "checks[0].passed"),
    "min_separation_below_d": (_set(["min_separation_m"], 0.5), "min_separation_m"),
    "check_removed": (_drop_check, "max_speed missing"),
    "required_separation": (_set(["required_separation_m"], 3.5), "required_separation_m"),
    "check_limit": (_set(["checks", 0, "limit"], 3.5), "checks[0].limit"),
    "check_value": (_set(["checks", 2, "value"], 1.5), "checks[2].value"),
    "limits_record": (
        _set(["limits", "max_speed_m_s"], [40.0, 40.0, 40.0]),
        "limits.max_speed_m_s",
    ),
    "informational": (_set(["checks", 5, "informational"], True), "checks[5].informational"),
    "plan_status": (_set(["plan_status"], "optimal"), "plan_status"),
    "stream_hash": (_set(["stream_sha256"], "a" * 64), "stream_sha256"),
    "passed_not_bool": (_set(["passed"], "yes"), "passed"),
    "rate_string": (_set(["rate_hz"], "20"), "rate_hz"),
    "checks_not_list": (_set(["checks"], {"separation": True}), "checks"),
}


@pytest.mark.parametrize("case", sorted(VALIDATION_EDITS))
def test_edited_validation_is_refused_by_export(folder, case):
    change, field = VALIDATION_EDITS[case]
    edit_json(folder / "validation.json", change)
    refused(folder, "export", "validation.json", field)


def test_edited_validation_is_refused_by_stream(folder):
    edit_json(folder / "validation.json", _flip_failed)
    refused(folder, "stream", "validation.json", "checks[0].passed")


def test_mission_validation_flipped_and_deleted_is_refused_by_upload(coarse, tmp_path):
    out = tmp_path / "c"
    shutil.copytree(coarse, out)
    edit_json(out / "manifest.json", _set(["mission_validation", "passed"], True))
    refused(out, "upload", "mission_validation.json")  # the record's own verdict: failed
    (out / "mission_validation.json").unlink()
    refused(out, "upload", "mission_validation.json", "no such file")


def test_edited_mission_validation_is_refused_by_upload(folder):
    edit_json(folder / "mission_validation.json", _set(["min_separation_m"], 9.0))
    refused(folder, "upload", "manifest.json", "mission_validation.sha256")


def test_mission_validation_for_other_routes_is_refused_by_upload(folder):
    edit_json(folder / "manifest.json", _set(["mission_options", "end"], "land"))
    refused(folder, "upload", "manifest.json", "routes_sha256")


# -- item 13 / 17 / 12: malformed records ---------------------------------------------------------
MANIFEST_EDITS = {
    "betaflight": (_set(["autopilot"], "betaflight"), "autopilot"),
    "end_7": (_set(["mission_options", "end"], 7), "mission_options.end"),
    "deviation_abc": (
        _set(["mission_options", "max_deviation_m"], "abc"),
        "mission_options.max_deviation_m",
    ),
    "mission_validation_list": (_set(["mission_validation"], [1, 2]), "mission_validation"),
    "format": (_set(["format"], "other/1"), "format"),
}


@pytest.mark.parametrize("case", sorted(MANIFEST_EDITS))
def test_bad_manifest_field_is_refused_by_upload(folder, case):
    change, field = MANIFEST_EDITS[case]
    edit_json(folder / "manifest.json", change)
    refused(folder, "upload", "manifest.json", field)


def _nested(depth: int) -> str:
    return "[" * depth + "]" * depth


@pytest.mark.parametrize("name", ["validation.json", "manifest.json"])
def test_nested_and_duplicate_key_records_are_refused(folder, name):
    command = "export" if name == "validation.json" else "upload"
    text = (folder / name).read_text()
    (folder / name).write_text(text[:-2] + f', "deep": {_nested(5000)}}}')
    refused(folder, command, name, "nested")
    (folder / name).write_text(text[:-2] + ', "format": "dcaswarm-validation/1"}')
    refused(folder, command, name, "duplicate key 'format'")


def test_validation_json_as_a_folder(folder):
    (folder / "validation.json").unlink()
    (folder / "validation.json").mkdir()
    refused(folder, "export", "validation.json", "folder")
    refused(folder, "stream", "validation.json", "folder")


def test_untouched_demo_passes_the_gate(demo):
    """The control case: the real records pass, and the record carries what others read."""
    streams = SwarmTrajectory.from_plan(lane_plan(1)).sample(20.0)  # any streams: wrong ones
    from planner.plan import PlanResult

    plan = PlanResult.load(demo)
    rate = json.loads((demo / "validation.json").read_text())["rate_hz"]
    record = gate.require_validated(demo, SwarmTrajectory.from_plan(plan).sample(rate))
    assert record.required_separation_m == 5.0 and record.min_separation_m >= 5.0
    assert record.plan_sha256 == json.loads((demo / "validation.json").read_text())["plan_sha256"]
    with pytest.raises(BridgeError):
        gate.require_validated(demo, streams)


# -- verdict: unit tests ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def lanes() -> tuple:
    """A real 3-vehicle plan and the document of its real validation."""
    plan = lane_plan(3)
    streams = SwarmTrajectory.from_plan(plan).sample(20.0)
    return plan, validate(plan, streams).to_dict(), streams


def _problems(plan, doc: dict, modes=gate.STREAM_MODES) -> list:
    return gate.verdict(ValidationDoc.model_validate(doc), plan, modes)


def test_verdict_accepts_an_honest_record(lanes):
    plan, doc, _ = lanes
    assert _problems(plan, doc) == []


@pytest.mark.parametrize(
    "change, field",
    [
        (_set(["checks", 0, "value"], 0.9), "checks[0].value"),
        (_set(["checks", 0, "passed"], False), "checks[0].passed"),
        (_set(["checks", 4, "limit"], 10.0), "checks[4].limit"),
        (_set(["checks", 3, "value"], 2), "checks[3].value"),
        (_set(["checks", 6, "value"], 1), "checks[6].value"),
        (_set(["checks", 5, "value"], 0.3), "checks[5].value"),
        (_set(["min_separation_m"], 0.99), "min_separation_m"),
        (_set(["required_separation_m"], 0.5), "required_separation_m"),
        (_set(["limits", "separation_m"], 0.5), "limits.separation_m"),
        (_set(["limits", "bounds_m", "max"], [99.0, 50.0, 50.0]), "limits.bounds_m"),
        (_set(["plan_sha256"], "0" * 64), "plan_sha256"),
        (_set(["scenario_sha256"], "0" * 64), "scenario_sha256"),
        (_set(["passed"], False), "passed"),
        (_set(["status"], "engine_error"), "status"),
        (_set(["mode"], "mission"), "mode"),
        (_set(["per_vehicle"], [{"id": "uav1"}]), "per_vehicle"),
        (_set(["max_speed_ratio"], 1.5), "max_speed_ratio"),
        (_set(["geofence_violations"], 3), "geofence_violations"),
        (lambda d: d["checks"].append(dict(d["checks"][0])), "checks"),
        (lambda d: d["checks"].append({**d["checks"][0], "name": "vibes"}), "checks[7].name"),
        (lambda d: d["checks"].pop(6), "checks"),
    ],
)
def test_verdict_finds_each_inconsistency(lanes, change, field):
    plan, doc, _ = lanes
    doc = copy.deepcopy(doc)
    change(doc)
    problems = _problems(plan, doc)
    assert problems and any(p.field.startswith(field) for p in problems), problems


def test_verdict_binds_the_plan(lanes):
    plan, doc, _ = lanes
    other = dataclasses.replace(plan, status=PlanStatus.MAX_ITERATIONS)
    fields = {p.field for p in _problems(other, doc)}
    assert {"plan_sha256", "plan_status"} <= fields
    wider = lane_plan(3, home={"lat_deg": 47.0, "lon_deg": 8.0, "alt_m": 400.0})
    assert {"plan_sha256", "scenario_sha256"} <= {p.field for p in _problems(wider, doc)}


def test_verdict_checks_monte_carlo(lanes):
    plan, _, streams = lanes
    doc = monte_carlo(plan, streams, runs=2).to_dict()
    assert _problems(plan, doc) == []
    bad = copy.deepcopy(doc)
    bad["monte_carlo"]["per_run"][1]["passed"] = False
    assert any(p.field == "monte_carlo.per_run[1]" for p in _problems(plan, bad))
    bad = copy.deepcopy(doc)
    bad["checks"] = [c for c in bad["checks"] if c["name"] != "monte_carlo"]
    assert any("monte_carlo missing" in p.reason for p in _problems(plan, bad))
    bad = copy.deepcopy(doc)
    bad["monte_carlo"] = None
    assert any(p.field == "monte_carlo" for p in _problems(plan, bad))


def test_recorded_limits_are_the_scenarios(demo, lanes):
    from planner.check_limits import CheckLimits
    from planner.plan import PlanResult

    plan = PlanResult.load(demo)
    recorded = json.loads((demo / "validation.json").read_text())["limits"]
    assert recorded == CheckLimits.of(plan.scenario).to_dict()
    assert recorded["separation_m"] == 5.0 and recorded["tracking_error_m"] == 1.25
    assert recorded["goal_error_m"] == 0.25
    assert gate.RATIO_RTOL == sim_validate.FORCE_RTOL == sim_validate.SPEED_RTOL


def test_require_validated_errors_keep_their_cause(lanes, tmp_path):
    plan, _, streams = lanes
    write_validated(tmp_path, plan)
    edit_json(tmp_path / "validation.json", _set(["checks", 1, "value"], 1.2))
    with pytest.raises(VerdictError) as info:
        gate.require_validated(tmp_path, streams)
    assert info.value.field == "checks[1].value" and info.value.found == 1.2
    assert info.value.path == str(tmp_path / "validation.json")
    edit_json(tmp_path / "validation.json", _set(["rate_hz"], None))
    with pytest.raises(RecordFieldError) as field_info:
        gate.require_validated(tmp_path, streams)
    assert field_info.value.field == "rate_hz"
    write_validated(tmp_path, plan)
    edit_json(tmp_path / "plan.json", lambda d: _lower_d(d, 0.5))
    with pytest.raises(PlanMismatchError) as plan_info:
        gate.require_validated(tmp_path, streams)
    assert plan_info.value.field == "plan_sha256" and plan_info.value.plan_path.endswith(
        "plan.json"
    )
    edit_json(tmp_path / "plan.json", _infeasible)
    with pytest.raises(PlanNotFlyableError) as status_info:
        gate.require_validated(tmp_path, streams)
    assert status_info.value.status == "infeasible"


# -- item 8: all-or-nothing export ----------------------------------------------------------------
def _count_replaces(monkeypatch, fail_at: int | None) -> list[int]:
    """Patch ``os.replace`` (every atomic file write and every swap rename ends in one) to
    raise ENOSPC on call number ``fail_at``; returns the running count."""
    real, count = os.replace, [0]

    def replace(src, dst, *args, **kwargs):
        count[0] += 1
        if count[0] == fail_at:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", replace)
    return count


def test_export_is_all_or_nothing_on_a_full_disk(tmp_path, monkeypatch):
    """ENOSPC on every single write or rename of a re-export in turn: the previous export
    stays exactly as it was, and no staging folder is left."""
    plan = lane_plan(3)
    streams = SwarmTrajectory.from_plan(plan).sample(20.0)
    out, probe = tmp_path / "out", tmp_path / "probe"
    write_validated(out, plan)
    export_missions(out, plan, streams)
    shutil.copytree(out, probe)
    count = _count_replaces(monkeypatch, None)
    export_missions(probe, plan, streams, end="land", extra_files={"extra.json": b"{}\n"})
    monkeypatch.undo()
    writes = count[0]
    assert writes >= 9 + 2 + 4  # 9 files, extra + manifest, the swap renames
    assert snapshot(probe) != snapshot(out)  # the re-export does change the folder
    before = snapshot(out)
    for k in range(1, writes + 1):
        _count_replaces(monkeypatch, k)
        with pytest.raises(ExportError, match="No space left") as info:
            export_missions(out, plan, streams, end="land", extra_files={"extra.json": b"{}\n"})
        monkeypatch.undo()
        assert "\n" not in str(info.value)
        assert snapshot(out) == before, f"write {k} of {writes} changed the export"
        assert not list(out.glob(".export-*")), f"write {k} left its staging folder"


def test_failed_first_export_leaves_nothing(tmp_path, monkeypatch):
    plan = lane_plan(2)
    write_validated(tmp_path, plan)
    before = snapshot(tmp_path)
    streams = SwarmTrajectory.from_plan(plan).sample(20.0)
    _count_replaces(monkeypatch, 4)
    with pytest.raises(ExportError):
        export_missions(tmp_path, plan, streams)
    monkeypatch.undo()
    assert snapshot(tmp_path) == before
    assert not (tmp_path / "missions").exists() and not list(tmp_path.glob(".export-*"))


def test_non_finite_mission_writes_nothing(tmp_path):
    """Item 15: a NaN/inf anywhere in a mission is refused before any file is written."""
    plan = lane_plan(2)
    write_validated(tmp_path, plan)
    before = snapshot(tmp_path)
    streams = SwarmTrajectory.from_plan(plan).sample(20.0)

    missions = build_missions(plan, streams, MissionOptions())
    bad = dict(missions)
    wp = missions["uav2"].waypoint_enu_m.copy()
    wp[1, 2] = np.inf
    bad["uav2"] = dataclasses.replace(missions["uav2"], waypoint_enu_m=wp)
    with pytest.raises(ExportError, match=r"missions/uav2.*waypoint_enu_m"):
        export_missions(tmp_path, plan, streams, missions=bad)
    assert snapshot(tmp_path) == before


# -- item 23 and validate on an unflyable plan ----------------------------------------------------
def test_engine_failure_is_recorded_and_not_an_input_error(tmp_path, monkeypatch):
    plan = lane_plan(2)
    write_validated(tmp_path, plan)  # a previous pass must not survive the failure

    def crash(*args, **kwargs):
        raise PhysicsBackendError("step", "pybullet segfaulted (simulated)")

    monkeypatch.setattr(sim_validate, "replay", crash)
    with pytest.raises(ValidationEngineError) as info:
        validate_plan(plan, tmp_path, ValidateOptions(figures=False))
    err = info.value
    assert not isinstance(err, BridgeError) and err.operation == "step"
    assert "segfaulted" in err.reason and "\n" not in str(err)
    doc = json.loads((tmp_path / "validation.json").read_text())
    assert doc["passed"] is False and doc["status"] == "engine_error"
    assert "segfaulted" in doc["reason"]
    streams = SwarmTrajectory.from_plan(plan).sample(20.0)
    with pytest.raises(ValidationFailedError) as gate_info:
        gate.require_validated(tmp_path, streams)
    assert gate_info.value.status == "engine_error"


def test_pybullet_error_is_an_engine_failure(tmp_path, monkeypatch):
    import pybullet

    def crash(*args, **kwargs):
        raise pybullet.error("Not connected to physics server.")

    monkeypatch.setattr(sim_validate, "replay", crash)
    with pytest.raises(ValidationEngineError, match="Not connected"):
        validate_plan(lane_plan(2), tmp_path, ValidateOptions(figures=False))
    assert json.loads((tmp_path / "validation.json").read_text())["status"] == "engine_error"


@pytest.mark.parametrize("status", [PlanStatus.INFEASIBLE, PlanStatus.SOLVER_ERROR])
def test_validate_refuses_an_unflyable_plan(tmp_path, status):
    plan = dataclasses.replace(lane_plan(2), status=status)
    with pytest.raises(UnflyablePlanError, match=status.value) as info:
        validate_plan(plan, tmp_path, ValidateOptions(figures=False))
    assert info.value.field == "status"
    assert not (tmp_path / "validation.json").exists()


def test_engine_failure_in_mission_mode_writes_nothing(tmp_path, monkeypatch):
    import dcaswarm.delivery as delivery

    plan = lane_plan(2)
    write_validated(tmp_path, plan)
    before = snapshot(tmp_path)

    def crash(*args, **kwargs):
        raise PhysicsBackendError("connect", "no physics server (simulated)")

    monkeypatch.setattr(delivery, "validate_missions", crash)
    with pytest.raises(ValidationEngineError) as info:
        delivery.export_plan(tmp_path)
    assert info.value.operation == "connect"
    assert str(info.value).startswith(str(tmp_path / "mission_validation.json"))
    assert snapshot(tmp_path) == before


def test_cli_validate_refuses_an_infeasible_plan(folder):
    edit_json(folder / "plan.json", _infeasible)
    before = snapshot(folder)
    proc = dcaswarm("validate", str(folder), cwd=ROOT)
    err = proc.stderr.strip()
    assert proc.returncode == 2 and len(err.splitlines()) == 1, proc.stdout + err
    assert "plan.json: status:" in err and "infeasible" in err
    assert snapshot(folder) == before
