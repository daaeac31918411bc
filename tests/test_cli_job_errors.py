"""A job that ran and failed for a reason that is not its input exits 1 with one line (issue 12,
item 23 and the disk-full case of item 8), and its result says why.

The failures are injected in-process (a crashing physics engine, a full disk), so the command
line runs through :func:`dcaswarm.cli.main` here rather than in a subprocess.
"""

from __future__ import annotations

import errno
import importlib
import json
import os
from pathlib import Path

import pytest
from validated_plan import lane_plan, write_validated

from dcaswarm.cli import EXIT_FAILED, main
from sim.errors import PhysicsBackendError

sim_validate = importlib.import_module("sim.validate")


def _exit_code(argv: list[str]) -> int:
    with pytest.raises(SystemExit) as info:
        main(argv)
    return int(info.value.code or 0)


def _error_lines(text: str) -> list[str]:
    return [
        ln for ln in text.splitlines() if ln.strip() and not ln.startswith("pybullet build time")
    ]


def test_engine_failure_exits_1_with_the_reason_recorded(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    plan = lane_plan(2)
    plan.save(tmp_path)

    def crash(*args: object, **kwargs: object) -> None:
        raise PhysicsBackendError("step", "pybullet lost its physics server (simulated)")

    monkeypatch.setattr(sim_validate, "replay", crash)
    assert _exit_code(["validate", str(tmp_path)]) == EXIT_FAILED
    err = _error_lines(capsys.readouterr().err)
    assert len(err) == 1 and "physics server" in err[0], err
    doc = json.loads((tmp_path / "validation.json").read_text())
    assert doc["passed"] is False and doc["status"] == "engine_error"
    assert "physics server" in doc["reason"]


def test_full_disk_during_export_exits_1_and_keeps_nothing_half_written(
    tmp_path: Path, monkeypatch, capsys
) -> None:
    write_validated(tmp_path, lane_plan(2))
    before = sorted(p.name for p in tmp_path.iterdir())
    real = os.replace

    def full(src: str, dst: str, *args: object, **kwargs: object) -> None:
        if "missions" in str(dst) or "manifest" in str(dst):
            raise OSError(errno.ENOSPC, "No space left on device")
        real(src, dst, *args, **kwargs)

    monkeypatch.setattr(os, "replace", full)
    assert _exit_code(["export", str(tmp_path)]) == EXIT_FAILED
    err = _error_lines(capsys.readouterr().err)
    assert len(err) == 1 and "No space left on device" in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == before
