"""One input-error family across the packages; everything else is a job that failed.

Only :class:`planner.errors.InputError` (scenario, options, origins, key files, replay inputs,
records read back, command-line inputs) becomes exit code 2. A solver, the physics engine, a
link or a vehicle failing is exit code 1, with one line.
"""

from __future__ import annotations

import inspect
import socket
from pathlib import Path
from types import ModuleType

import pytest
from validated_plan import lane_plan, write_validated

import dcaswarm.errors
import mavlink_bridge.errors
import planner.errors
import sim.errors
from dcaswarm.cli import EXIT_BAD_INPUT, EXIT_FAILED, main
from planner.errors import InputError

#: Every deliberate error class that means "this input is unusable".
INPUT_ERRORS = {
    "planner": {"InputError", "ScenarioError", "DocumentError", "OptionError", "WorkLimitError"}
    | {"PlanFileError"},
    "sim": {"ReplayInputError", "UnflyablePlanError", "SwarmConfigError"},
    "mavlink_bridge": {
        "OriginConfigError",
        "MissingHomeError",
        "MissionBuildError",
        "ExportOptionError",
        "ValidationGateError",
        "ValidationMissingError",
        "ValidationUnreadableError",
        "ValidationFailedError",
        "RecordFieldError",
        "RecordMissingError",
        "PlanNotFlyableError",
        "PlanMismatchError",
        "RecordHashMismatchError",
        "VerdictError",
        "StreamMismatchError",
        "EndpointError",
        "AutopilotMismatchError",
        "StreamInputError",
        "KeyFileError",
        "OutputNotWritableError",
        "ParamFileError",
    },
    "dcaswarm": {"InputError", "OutputLocationError"},
}
MODULES: dict[str, ModuleType] = {
    "planner": planner.errors,
    "sim": sim.errors,
    "mavlink_bridge": mavlink_bridge.errors,
    "dcaswarm": dcaswarm.errors,
}


def _classes(module: ModuleType) -> dict[str, type]:
    return {
        name: cls
        for name, cls in inspect.getmembers(module, inspect.isclass)
        if issubclass(cls, Exception) and cls.__module__ == module.__name__
    }


@pytest.mark.parametrize("package", sorted(MODULES))
def test_every_error_class_is_classified(package: str) -> None:
    """Each class of each ``errors.py`` is in the input family exactly when it is listed."""
    classes = _classes(MODULES[package])
    assert INPUT_ERRORS[package] <= set(classes)
    inputs = {name for name, cls in classes.items() if issubclass(cls, InputError)}
    assert inputs == INPUT_ERRORS[package]


def test_link_and_solver_failures_are_not_input_errors() -> None:
    for cls in (
        planner.errors.SolverError,
        sim.errors.PhysicsBackendError,
        sim.errors.ValidationEngineError,
        mavlink_bridge.errors.NoHeartbeatError,
        mavlink_bridge.errors.DiscoveryTimeoutError,
        mavlink_bridge.errors.VehicleNotFoundError,
        mavlink_bridge.errors.CommandFailedError,
        mavlink_bridge.errors.UploadTimeoutError,
        mavlink_bridge.errors.VehicleIdentityError,
        mavlink_bridge.errors.ExportWriteError,
        dcaswarm.errors.JobFailedError,
    ):
        assert not issubclass(cls, InputError), cls


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _exit_code(argv: list[str]) -> int:
    with pytest.raises(SystemExit) as info:
        main(argv)
    return int(info.value.code or 0)


def test_no_vehicle_on_the_link_exits_1_not_bad_input(tmp_path: Path, capsys) -> None:
    """Streaming to an endpoint where nothing answers: the job failed (exit 1, one line),
    after the stream's discovery timeout (10 s)."""
    write_validated(tmp_path, lane_plan(1))
    url = f"uav1=udpin://127.0.0.1:{_free_udp_port()}@1"
    code = _exit_code(["stream", str(tmp_path), "--vehicle", url])
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
    assert code == EXIT_FAILED, err
    assert len(err) == 1 and "uav1" in err[0] and "heartbeat" in err[0], err


def test_a_bad_signing_key_file_is_bad_input(tmp_path: Path, capsys) -> None:
    write_validated(tmp_path, lane_plan(1))
    key = tmp_path / "key.hex"
    key.write_text("not a key")
    url = f"uav1=udpin://127.0.0.1:{_free_udp_port()}@1"
    argv = ["stream", str(tmp_path), "--vehicle", url, "--signing-key-file", str(key)]
    assert _exit_code(argv) == EXIT_BAD_INPUT
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "--signing-key-file" in err[0], err
